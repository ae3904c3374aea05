"""The differentiable channel under real constraints: noise, drop-out, bandwidth, range and delay (thesis §8).

The thesis' channel is perfect: every message arrives at once, exactly, from every teammate. A
``ChannelConfig`` degrades it; its defaults are that perfect channel, and then nothing below runs
(the policy's forward is today's, bit for bit). What a receiver gets, in order:

1. ``delay`` 1: the message its sender sent one step earlier (zeros at an episode's first step);
2. ``bits`` B: each message component clamped to [-1, 1] and rounded to one of 2^B levels, the
   gradient passing straight through (identity), so B·M bits per sender and step;
3. ``noise`` σ: plus σ·ε, ε ~ N(0, 1) per sender, component and step (one broadcast, every
   receiver hears the same noisy copy);
4. ``drop`` p and ``range`` R: a receiver hears sender j at step t only if j's message was not
   dropped (probability p per sender and step) and j stands within R cells of it (Chebyshev
   distance on the grid); a message not heard is a zero slot (concat) or a masked key (attention).
   An agent always hears itself.

The random parts (ε, the drop draws) are drawn outside the policy from the run's own generators
(``draw``) and handed in as tensors, so a rollout's draws can be stored and replayed exactly by
PPO (ratio 1 before the first update) and the forward stays vmap-safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


@dataclass(frozen=True)
class ChannelConfig:
    """Constraints of the differentiable channel (defaults: the thesis' perfect channel)."""

    noise: float = 0.0
    """σ of the Gaussian noise added to every message component (0: none)."""
    drop: float = 0.0
    """Probability that a sender's message is lost at a step, for all its receivers (0: none)."""
    bits: int | None = None
    """Bits per message component: each is clamped to [-1, 1] and quantised to 2^B levels (None: full precision)."""
    range: int | None = None
    """Only teammates within this many cells (Chebyshev distance) hear a sender (None: everyone, anywhere)."""
    delay: int = 0
    """Steps a message takes to arrive: 0 (same step, the thesis) or 1 (the previous step's messages)."""

    @property
    def perfect(self) -> bool:
        """No constraint at all: the thesis' channel."""
        return self == ChannelConfig()

    @property
    def masks(self) -> bool:
        """Some messages may not be heard (drop or range): the forward takes a ``hear`` mask."""
        return self.drop > 0 or self.range is not None

    def describe(self) -> str:
        """A short label, e.g. ``noise=0.5,bits=2`` (``perfect`` for the default)."""
        parts = [f"{k}={v}" for k, v in vars(self).items() if v != getattr(ChannelConfig(), k)]
        return ",".join(parts) or "perfect"


PERFECT = ChannelConfig()
"""The thesis' channel (the default of every channel option)."""


def check_channel(cfg: ChannelConfig, where: str = "channel") -> None:
    """One-sentence TeamGailError for an impossible constraint."""
    if not (math.isfinite(cfg.noise) and cfg.noise >= 0):
        raise TeamGailError(f"{where}.noise must be a finite σ ≥ 0, got {cfg.noise}.")
    if not 0.0 <= cfg.drop <= 1.0:
        raise TeamGailError(f"{where}.drop must be a probability in [0, 1], got {cfg.drop}.")
    if cfg.bits is not None and not 1 <= cfg.bits <= 24:
        raise TeamGailError(f"{where}.bits must be an integer from 1 to 24 (or unset), got {cfg.bits}.")
    if cfg.range is not None and cfg.range < 0:
        raise TeamGailError(f"{where}.range must be ≥ 0 cells (or unset), got {cfg.range}.")
    if cfg.delay not in (0, 1):
        raise TeamGailError(f"{where}.delay must be 0 or 1 step, got {cfg.delay}.")


class ChannelDraws(NamedTuple):
    """The per-step inputs of a constrained channel (each None when its constraint is off).

    For ``TeamPolicy.step`` the shapes are [B, ...]; for ``unroll`` ``noise`` and ``hear`` get a
    leading L axis and ``prev`` is the message sent just before the segment's first step.
    """

    noise: Tensor | None = None
    """[(L,) B, N, M] standard normal draws (scaled by σ in the forward)."""
    hear: Tensor | None = None
    """bool [(L,) B, N, N]: receiver i hears sender j (diagonal True)."""
    prev: Tensor | None = None
    """[B, N, M] messages sent one step earlier (delay 1), before the episode-start reset."""


def quantise(m: Tensor, bits: int) -> Tensor:
    """``m`` clamped to [-1, 1] and rounded to 2^bits evenly spaced levels; straight-through gradient (identity)."""
    steps = float(2**bits - 1)
    q = torch.round((m.clamp(-1.0, 1.0) + 1.0) * (steps / 2.0)) * (2.0 / steps) - 1.0
    return m + (q - m).detach()


def transmit(cfg: ChannelConfig, sent: Tensor, noise: Tensor | None) -> Tensor:
    """Bits then noise on the messages being delivered [..., N, M] (the delay is applied before, by the caller)."""
    out = sent
    if cfg.bits is not None:
        out = quantise(out, cfg.bits)
    if cfg.noise > 0:
        assert noise is not None, "channel noise needs its draws (ChannelDraws.noise)"
        out = out + cfg.noise * noise
    return out


def positions(obs: dict[str, np.ndarray], spec: TeamSpec) -> np.ndarray:
    """Grid cells (x, y) int [E, N, 2] of every agent, canonical order, from its observation.

    Every teamgail grid env starts an agent's flat observation with its own position normalised to
    [-1, 1] (ENVS.md, "Flattening"), the env's state as the agent itself sees it; inverted here.
    """
    pos = np.concatenate([obs[c.name][..., :2] for c in spec.classes], axis=-2)
    return np.rint((pos.astype(np.float64) + 1.0) * ((spec.grid_size - 1) / 2.0)).astype(np.int64)


def in_range(obs: dict[str, np.ndarray], spec: TeamSpec, cells: int) -> np.ndarray:
    """bool [E, N, N]: agents i and j stand within ``cells`` of each other (Chebyshev distance)."""
    p = positions(obs, spec)
    return np.abs(p[:, :, None, :] - p[:, None, :, :]).max(-1) <= cells


def draw(
    cfg: ChannelConfig, obs: dict[str, np.ndarray], spec: TeamSpec, message_dim: int, generator: torch.Generator
) -> ChannelDraws:
    """This step's draws for E copies in ``obs``: noise [E, N, M], hear [E, N, N] (``prev`` is the caller's).

    Draws from ``generator`` only for the constraints that are on (the perfect channel draws nothing,
    so a run on it samples exactly what it did before channels existed).
    """
    e = next(iter(obs.values())).shape[0]
    n = spec.n_agents
    noise = torch.randn(e, n, message_dim, generator=generator) if cfg.noise > 0 else None
    hear = None
    if cfg.masks:
        heard = torch.ones(e, n, n, dtype=torch.bool)
        if cfg.drop > 0:
            heard &= (torch.rand(e, n, generator=generator) >= cfg.drop)[:, None, :]
        if cfg.range is not None:
            heard &= torch.from_numpy(in_range(obs, spec, cfg.range))
        hear = heard | torch.eye(n, dtype=torch.bool)
    return ChannelDraws(noise, hear, None)


def delayed(prev: Tensor, sent: Tensor, keep: Tensor) -> Tensor:
    """Messages delivered under delay 1 in a segment: step t gets ``sent[t-1]`` (``prev`` at t = 0), zero at starts.

    prev [B, N, M], sent [L, B, N, M], keep float [L, B] (0 at an episode's first step) -> [L, B, N, M].
    """
    shifted = torch.cat([prev.unsqueeze(0), sent[:-1]], dim=0)
    return shifted * keep[:, :, None, None]


def check_channel_use(
    train: ChannelConfig,
    evaluation: ChannelConfig,
    method: str,
    comm_channel: str | None,
    comm: str | None,
    user_env: bool,
) -> None:
    """A run's training and evaluation channels checked (``check_channel_for`` on each)."""
    check_channel_for(train, "channel", method, comm_channel, comm, user_env)
    check_channel_for(evaluation, "eval_channel", method, comm_channel, comm, user_env)


def check_channel_for(
    cfg: ChannelConfig, where: str, method: str, comm_channel: str | None, comm: str | None, user_env: bool
) -> None:
    """``cfg`` checked, and refused (one sentence) where the run has no differentiable channel to constrain.

    The Discrete(26) comm action of ``comm-lfd`` and ``rl --comm-channel discrete`` is part of the
    env, not of the network, and these constraints are not modelled there (docs/channel.md).
    """
    check_channel(cfg, where)
    if cfg.perfect:
        return
    if comm_channel == "discrete":
        raise TeamGailError(
            f"{where} constrains the differentiable channel, but method {method!r} talks through the env's "
            "discrete comm action; use method 'ours' (or rl --comm-channel differentiable)."
        )
    if comm == "none":
        raise TeamGailError(f"{where} constrains messages, but method {method!r} with comm 'none' sends none.")
    if cfg.range is not None and user_env:
        raise TeamGailError(f"{where}.range needs agent grid positions, which only teamgail's own envs expose.")
