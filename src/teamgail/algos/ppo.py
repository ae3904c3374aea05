"""Recurrent multi-agent PPO over truncated-BPTT segments: the losses and the minibatch epoch loop (DESIGN "Losses").

A rollout of T steps × E copies is cut into S = (T/L)·E segments of L whole-team steps; each
minibatch of B segments is re-run from the segments' stored GRU states, so before any update the
PPO ratio is exactly 1. Advantages are recomputed with the current critic at each epoch and
normalised per agent over the minibatch. Extra loss terms (reconstruction, BC of the next
issue) plug in per minibatch through ``extra_loss``; they see the same forward pass.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teamgail.algos.returns import gae, next_values
from teamgail.algos.rollout import RolloutBuffer
from teamgail.errors import TeamGailError
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy, UnrollOut


@dataclass(frozen=True)
class PPOConfig:
    """Recurrent PPO hyperparameters (thesis Appendix A, Table 1)."""

    rollout_steps: int = 4096
    """Transitions per iteration over all copies (T = rollout_steps // E steps per copy)."""
    segment_length: int = 8
    """L, whole-team steps per truncated-BPTT segment."""
    segments_per_minibatch: int | None = None
    """B, segments per minibatch (8 easy, 32 medium/hard; None: the preset's, 8 outside a TrainConfig)."""
    epochs: int = 3
    """Passes over the rollout per iteration."""
    clip: float = 0.2
    """PPO clipping ε of the probability ratio."""
    gamma: float = 0.99
    """Discount factor γ."""
    gae_lambda: float = 0.5
    """GAE λ."""
    lr: float = 1e-3
    """Adam learning rate of policy + critic (+ any extra modules)."""
    adam_eps: float = 1e-5
    """Adam ε."""
    max_grad_norm: float = 5.0
    """Clip of the global gradient norm of one update."""
    value_coef: float = 0.5
    """Weight of the MSE value loss (policy and critic parameters are disjoint, so it mainly matters via the clip)."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus (the thesis uses none)."""
    normalize_rewards: bool = True
    """Divide rewards by the running std of the discounted return (``ReturnNormalizer``)."""
    target_kl: float | None = None
    """Stop the epochs at the first minibatch whose approx KL from the rollout policy exceeds this (None: never)."""
    # Beyond the thesis (which has no such stop): the late collapses of docs/results.md follow single
    # iterations with a mean KL of 0.25-0.35, against about 0.03 averaged over a run.

    @property
    def batch_segments(self) -> int:
        """B as the update uses it (None is the easy preset's 8)."""
        return self.segments_per_minibatch or 8

    def __post_init__(self) -> None:
        positive = ("rollout_steps", "segment_length", "segments_per_minibatch", "epochs", "lr", "max_grad_norm")
        for name in positive:
            if getattr(self, name) is not None and getattr(self, name) <= 0:
                raise TeamGailError(f"PPOConfig.{name} must be positive, got {getattr(self, name)}.")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0 and 0.0 < self.clip < 1.0):
            raise TeamGailError("PPOConfig needs gamma and gae_lambda in [0, 1] and clip in (0, 1).")
        if self.target_kl is not None and not (self.target_kl > 0 and math.isfinite(self.target_kl)):
            raise TeamGailError(f"PPOConfig.target_kl must be positive and finite (or None), got {self.target_kl}.")


class Minibatch(NamedTuple):
    """B segments of L whole-team steps, time-major, plus the current policy's forward pass on them."""

    obs: dict[str, Tensor]
    """{class: [L, B, N_c, O_c]}."""
    actions: Tensor
    """long [L, B, N]."""
    old_logp: Tensor
    """[L, B, N] behaviour log-probs."""
    advantages: Tensor
    """[L, B, N] GAE advantages (not yet normalised)."""
    returns: Tensor
    """[L, B, N] value targets."""
    starts: Tensor
    """bool [L, B] episode starts (GRU zeroed there)."""
    h0: Tensor
    """[B, N, H] stored GRU states at the segment starts."""
    segments: Tensor
    """long [B] segment ids s = k·E + e (segment k of copy e) into the rollout."""
    out: UnrollOut | None = None
    """The policy's ``unroll`` on this minibatch with the current parameters (logits, messages)."""


ExtraLoss = Callable[[Minibatch], Tensor]
"""Adds a scalar loss per minibatch (e.g. λ1·L_R + λ2·L_BC); it may reuse ``minibatch.out``."""


def to_segments(x: Tensor, length: int) -> Tensor:
    """[T, E, ...] -> [L, S, ...] with S = (T/L)·E and segment s = k·E + e holding steps kL..kL+L-1 of copy e."""
    t, e = x.shape[:2]
    k = t // length
    return x.reshape(k, length, e, *x.shape[2:]).transpose(0, 1).reshape(length, k * e, *x.shape[2:])


@torch.no_grad()
def compute_advantages(
    critic: CentralCritic, buf: RolloutBuffer, rewards: Tensor, cfg: PPOConfig
) -> tuple[Tensor, Tensor]:
    """GAE advantages and returns [T, E, N] of rewards [T, E, N] under the critic's current values."""
    values = critic(buf.obs, buf.actions)
    last = critic(buf.last_obs, buf.last_actions)
    final = critic(buf.final_obs, buf.final_actions)
    nv = next_values(values, last, buf.truncated, final)
    return gae(rewards, values, nv, buf.terminated, buf.truncated, cfg.gamma, cfg.gae_lambda)


def normalize_per_agent(adv: Tensor, eps: float = 1e-8) -> Tensor:
    """Advantages [L, B, N] standardised separately for each agent over the minibatch."""
    mean = adv.mean(dim=(0, 1), keepdim=True)
    std = adv.std(dim=(0, 1), keepdim=True) if adv.shape[0] * adv.shape[1] > 1 else torch.ones_like(mean)
    return (adv - mean) / (std + eps)


def ppo_loss(
    policy: TeamPolicy, critic: CentralCritic, mb: Minibatch, cfg: PPOConfig
) -> tuple[Tensor, dict[str, Tensor], Minibatch]:
    """Clipped surrogate + value + entropy loss of a minibatch; returns (loss, detached stats, mb with ``out``)."""
    out = policy.unroll(mb.obs, mb.h0, mb.starts)
    logp_all = F.log_softmax(out.logits, dim=-1)
    logp = logp_all.gather(-1, mb.actions.unsqueeze(-1)).squeeze(-1)
    log_ratio = logp - mb.old_logp
    ratio = log_ratio.exp()
    adv = normalize_per_agent(mb.advantages)
    surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * adv)
    policy_loss = -surrogate.mean()
    value_loss = (critic(mb.obs, mb.actions) - mb.returns).pow(2).mean()
    with torch.set_grad_enabled(cfg.entropy_coef > 0 and torch.is_grad_enabled()):
        ent = -(logp_all.exp() * logp_all).sum(-1).mean()
    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * ent
    with torch.no_grad():
        stats = {
            "policy_loss": policy_loss.detach(),
            "value_loss": value_loss.detach(),
            "entropy": ent.detach(),
            "approx_kl": ((ratio - 1.0) - log_ratio).mean(),
            "clip_frac": ((ratio - 1.0).abs() > cfg.clip).float().mean(),
        }
    return loss, stats, mb._replace(out=out)


LossFn = Callable[[TeamPolicy, CentralCritic, Minibatch, PPOConfig], tuple[Tensor, dict[str, Tensor], Minibatch]]
"""``ppo_loss``'s signature."""


def ppo_update(
    policy: TeamPolicy,
    critic: CentralCritic,
    optimizer: torch.optim.Optimizer,
    params: Sequence[nn.Parameter],
    buf: RolloutBuffer,
    rewards: Tensor,
    cfg: PPOConfig,
    generator: torch.Generator,
    extra_loss: ExtraLoss | None = None,
    loss_fn: LossFn = ppo_loss,
) -> dict[str, float]:
    """``cfg.epochs`` passes of shuffled B-segment minibatches over the rollout; returns mean stats.

    ``loss_fn`` replaces ``ppo_loss`` (e.g. its compiled form, algos/compile.py). With
    ``cfg.target_kl`` the passes stop at the first minibatch whose KL exceeds it, without stepping on
    it; ``ppo_updates`` counts the steps taken (epochs × minibatches without a stop).
    """
    seg = buf.segment_length
    obs = {k: to_segments(v, seg) for k, v in buf.obs.items()}
    actions, old_logp, starts = (to_segments(x, seg) for x in (buf.actions, buf.logp, buf.starts))
    h0 = buf.h_seg.reshape(-1, *buf.h_seg.shape[2:])  # [S, N, H], same s = k·E + e order
    n_seg, b = h0.shape[0], cfg.batch_segments
    totals: dict[str, Tensor] = {}
    updates, stopped = 0, False
    for _ in range(cfg.epochs):
        if stopped:
            break
        adv, ret = compute_advantages(critic, buf, rewards, cfg)  # current critic at every epoch (DESIGN)
        adv, ret = to_segments(adv, seg), to_segments(ret, seg)
        perm = torch.randperm(n_seg, generator=generator)
        for i in range(0, n_seg, b):
            idx = perm[i : i + b]
            mb = Minibatch(
                obs={k: v[:, idx] for k, v in obs.items()},
                actions=actions[:, idx],
                old_logp=old_logp[:, idx],
                advantages=adv[:, idx],
                returns=ret[:, idx],
                starts=starts[:, idx],
                h0=h0[idx],
                segments=idx,
            )
            loss, stats, mb = loss_fn(policy, critic, mb, cfg)
            if cfg.target_kl is not None and float(stats["approx_kl"]) > cfg.target_kl:
                stopped = True  # the policy has moved far enough from the one that collected the rollout
                break
            if extra_loss is not None:
                extra = extra_loss(mb)
                loss = loss + extra
                stats["extra_loss"] = extra.detach()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            stats["grad_norm"] = nn.utils.clip_grad_norm_(params, cfg.max_grad_norm, foreach=True)
            optimizer.step()
            for k, v in stats.items():
                totals[k] = totals[k] + v if k in totals else v
            updates += 1
    return {**{k: float(v) / updates for k, v in totals.items()}, "ppo_updates": float(updates)}
