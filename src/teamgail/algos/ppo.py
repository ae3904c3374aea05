"""Recurrent multi-agent PPO over truncated-BPTT segments: the losses and the minibatch epoch loop (DESIGN "Losses").

A rollout of T steps × E copies is cut into S = (T/L)·E segments of L whole-team steps; each
minibatch of B segments is re-run from the segments' stored GRU states, so before any update the
PPO ratio is exactly 1. Advantages are recomputed with the current critic at each epoch and
normalised per agent over the minibatch. Extra loss terms (reconstruction, online BC) plug in
per minibatch through ``extra_loss``; they see the same forward pass.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import torch
from torch import Tensor, nn

from teamgail.algos.minibatches import Minibatch, epoch_minibatches, rollout_segments, to_segments
from teamgail.algos.returns import gae, next_values
from teamgail.algos.rollout import RolloutBuffer
from teamgail.algos.step import PopulationStep, member_slice, stack_members
from teamgail.errors import TeamGailError
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy, entropy, log_probs

EASY_SEGMENTS = 8
"""B of the thesis' easy settings (Appendix A): the easy preset's, and B of a PPOConfig that sets none."""


@dataclass(frozen=True)
class PPOConfig:
    """Recurrent PPO hyperparameters (thesis Appendix A, Table 1, where given; each default says where not)."""

    rollout_steps: int = 4096
    """Transitions per iteration over all copies (T = rollout_steps // E steps per copy)."""
    segment_length: int = 8
    """L, whole-team steps per truncated-BPTT segment."""
    segments_per_minibatch: int | None = None
    """B, segments per minibatch (8 easy, 32 medium/hard; None: the preset's, ``EASY_SEGMENTS`` outside a
    TrainConfig)."""
    epochs: int = 3
    """Passes over the rollout per iteration."""
    clip: float = 0.2
    """PPO clipping ε of the probability ratio."""
    gamma: float = 0.99
    """Discount factor γ."""
    gae_lambda: float = 0.5
    """GAE λ."""
    lr: float = 1e-3
    """Adam learning rate of policy + critic (+ any extra modules). Table 1 gives the range it was tuned over,
    [1e-4, 1e-3], not a value: 1e-3 is its upper end."""
    lr_schedule: Literal["constant", "linear"] = "constant"
    """constant (Table 1) or linear: iteration i of I (from 0) steps at lr·(1 − i/I), as PPO's own experiments
    anneal it (beyond the thesis; ``scheduled_lr``)."""
    adam_eps: float = 1e-5
    """Adam ε."""
    max_grad_norm: float = 5.0
    """Clip of the global gradient norm of one update."""
    value_coef: float = 0.5
    """Weight of the MSE value loss (policy and critic parameters are disjoint, so it mainly matters via the clip)."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus (Table 1 lists none; 0 keeps it out)."""
    bootstrap_truncated: bool = True
    """At the time limit, bootstrap from the critic's value of the final observation (False: treat the time limit
    as the end of the task, as the reference code does; the thesis does not say)."""
    normalize_rewards: bool = True
    """Divide rewards by the running std of the discounted return (``ReturnNormalizer``)."""
    reward_std: Literal["pooled", "per-agent"] = "pooled"
    """That std taken over every agent's returns (pooled) or one per agent, as the reference code keeps it
    (the thesis does not say)."""
    target_kl: float | None = None
    """Stop the epochs at the first minibatch whose approx KL from the rollout policy exceeds this (None: never)."""
    # Beyond the thesis (which has no such stop): the late collapses of docs/results.md follow single
    # iterations with a mean KL of 0.25-0.35, against about 0.03 averaged over a run.

    @property
    def batch_segments(self) -> int:
        """B as the update uses it (None is the easy preset's ``EASY_SEGMENTS``)."""
        return self.segments_per_minibatch or EASY_SEGMENTS

    def __post_init__(self) -> None:
        positive = ("rollout_steps", "segment_length", "segments_per_minibatch", "epochs", "lr", "max_grad_norm")
        for name in positive:
            if getattr(self, name) is not None and getattr(self, name) <= 0:
                raise TeamGailError(f"PPOConfig.{name} must be positive, got {getattr(self, name)}.")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0 and 0.0 < self.clip < 1.0):
            raise TeamGailError("PPOConfig needs gamma and gae_lambda in [0, 1] and clip in (0, 1).")
        if self.target_kl is not None and not (self.target_kl > 0 and math.isfinite(self.target_kl)):
            raise TeamGailError(f"PPOConfig.target_kl must be positive and finite (or None), got {self.target_kl}.")


def scheduled_lr(cfg: PPOConfig, done: int, horizon: int) -> float:
    """The policy rate of the iteration after ``done`` of ``horizon`` planned ones under ``cfg.lr_schedule``."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    return cfg.lr * max(0.0, 1.0 - done / horizon)


class ExtraLoss(Protocol):
    """Loss terms added to L_PPO in every minibatch step (e.g. λ1·L_R + λ2·L_BC), differentiated with it.

    ``loss`` runs inside the one compiled step (algos/step.py), so it must only use the modules it
    is handed (the step swaps their parameters in) and the data in its arguments; ``batch`` draws
    the step's own data before it (e.g. the next BC demo segments) and ``advance`` takes the step's
    stats after it (e.g. to carry the BC GRU states on).
    """

    def modules(self) -> dict[str, nn.Module]:
        """Trainable modules the terms own (e.g. the reverse model), optimised by the same Adam."""
        ...

    def batch(self) -> Any:
        """The data of the next step's terms (None if they need none)."""
        ...

    def loss(
        self, policy: TeamPolicy, modules: nn.ModuleDict, mb: Minibatch, batch: Any
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """(scalar loss, stats) on the minibatch (``mb.out`` is the policy's forward pass on it)."""
        ...

    def advance(self, stats: dict[str, Tensor]) -> None:
        """After a step: consume what ``loss`` handed back in ``stats`` (keys starting with ``_``)."""
        ...


@torch.no_grad()
def compute_advantages(
    critic: CentralCritic, buf: RolloutBuffer, rewards: Tensor, cfg: PPOConfig
) -> tuple[Tensor, Tensor]:
    """GAE advantages and returns [T, E, N] of rewards [T, E, N] under the critic's current values."""
    values = critic(buf.obs, buf.actions)
    last = critic(buf.last_obs, buf.last_actions)
    final = critic(buf.final_obs, buf.final_actions)
    nv = next_values(values, last, buf.truncated, final)
    if not cfg.bootstrap_truncated:  # the time limit read as termination: no future after it
        return gae(rewards, values, nv, buf.done, torch.zeros_like(buf.truncated), cfg.gamma, cfg.gae_lambda)
    return gae(rewards, values, nv, buf.terminated, buf.truncated, cfg.gamma, cfg.gae_lambda)


def minibatches_per_epoch(cfg: PPOConfig) -> int:
    """⌈S / B⌉ minibatches in one pass over a rollout of S = rollout_steps / L segments."""
    return -(-(cfg.rollout_steps // cfg.segment_length) // cfg.batch_segments)


def normalize_per_agent(adv: Tensor, eps: float = 1e-8) -> Tensor:
    """Advantages [L, B, N] standardised separately for each agent over the minibatch."""
    mean = adv.mean(dim=(0, 1), keepdim=True)
    std = adv.std(dim=(0, 1), keepdim=True) if adv.shape[0] * adv.shape[1] > 1 else torch.ones_like(mean)
    return (adv - mean) / (std + eps)


def ppo_loss(
    policy: TeamPolicy, critic: CentralCritic, mb: Minibatch, cfg: PPOConfig
) -> tuple[Tensor, dict[str, Tensor], Minibatch]:
    """Clipped surrogate + value + entropy loss of a minibatch; returns (loss, detached stats, mb with ``out``)."""
    out = policy.unroll(mb.obs, mb.h0, mb.starts, mb.channel)
    logp = log_probs(out.logits, mb.actions)  # the rollout's own log-prob function (ratio 1 before any update)
    log_ratio = logp - mb.old_logp
    ratio = log_ratio.exp()
    adv = normalize_per_agent(mb.advantages)
    surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * adv)
    policy_loss = -surrogate.mean()
    value_loss = (critic(mb.obs, mb.actions) - mb.returns).pow(2).mean()
    with torch.set_grad_enabled(cfg.entropy_coef > 0 and torch.is_grad_enabled()):
        ent = entropy(out.logits).mean()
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


class PPOObjective(nn.Module):
    """L_PPO (+ the extra terms) of a minibatch as one module, the loss a ``PopulationStep`` differentiates.

    Its parameters are the policy's, the critic's and the extra terms' modules (each once): the
    one Adam of DESIGN "Losses".
    """

    def __init__(self, policy: TeamPolicy, critic: CentralCritic, cfg: PPOConfig, extra: ExtraLoss | None) -> None:
        super().__init__()
        self.policy, self.critic, self.cfg, self.extra = policy, critic, cfg, extra
        self.extras = nn.ModuleDict({} if extra is None else extra.modules())

    def forward(self, mb: Minibatch, extra_batch: Any) -> tuple[Tensor, dict[str, Tensor]]:
        """(L_PPO + extra loss, stats) of a minibatch; ``extra_batch`` is the extra terms' ``batch()``."""
        loss, stats, mb = ppo_loss(self.policy, self.critic, mb, self.cfg)
        if self.extra is not None:
            extra, extra_stats = self.extra.loss(self.policy, self.extras, mb, extra_batch)
            loss = loss + extra
            stats = {**stats, **extra_stats, "extra_loss": extra.detach()}
        return loss, stats


def ppo_update(
    step: PopulationStep,
    objectives: Sequence[PPOObjective],
    bufs: Sequence[RolloutBuffer],
    rewards: Sequence[Tensor],
    generators: Sequence[torch.Generator],
) -> list[dict[str, float]]:
    """``cfg.epochs`` passes of shuffled B-segment minibatches over each member's rollout; each member's mean stats.

    ``step`` updates all K members at once (``PopulationStep`` over ``objectives``; a single run is
    K = 1): each member draws its own minibatches with its own generator, exactly as it would alone.
    With ``cfg.target_kl`` a member stops at its first minibatch whose KL exceeds it, without
    stepping on it (a gradient-free forward pass checks first); the others go on. ``ppo_updates``
    counts the steps each member took (epochs × minibatches without a stop).
    """
    cfg = objectives[0].cfg
    k_members = len(objectives)
    segs = [rollout_segments(buf) for buf in bufs]
    n_seg, b = segs[0]["h0"].shape[0], cfg.batch_segments
    steps: list[tuple[dict[str, Tensor], Tensor]] = []  # each step's stats [K] and which members took it
    active = torch.ones(k_members, dtype=torch.bool)
    extra_batches: list[Any] = [None] * k_members
    for _ in range(cfg.epochs):
        if not active.any():
            break
        # GAE with each member's current critic at every epoch (DESIGN), then its own shuffle.
        advs = [compute_advantages(o.critic, buf, r, o.cfg) for o, buf, r in zip(objectives, bufs, rewards)]
        cut = [
            (to_segments(a, buf.segment_length), to_segments(r, buf.segment_length)) for (a, r), buf in zip(advs, bufs)
        ]
        # A stopped member draws nothing more from its generator, as it would alone (it placeholds with arange).
        perms = [torch.randperm(n_seg, generator=g) if on else torch.arange(n_seg) for g, on in zip(generators, active)]
        step.begin()
        for mbs in epoch_minibatches(segs, cut, perms, b):  # each stacked over the members: [K, L, B, ...]
            if cfg.target_kl is not None:
                step.end()  # the checks run on the members' current parameters
                for k, o in enumerate(objectives):
                    with torch.no_grad():
                        mb = member_slice(mbs, k)
                        kl = float(ppo_loss(o.policy, o.critic, mb, cfg)[1]["approx_kl"]) if active[k] else 0.0
                    if kl > cfg.target_kl:
                        active[k] = False  # it has moved far enough from the policy that collected its rollout
                step.begin()
            if not active.any():
                break
            for k, o in enumerate(objectives):  # a stopped member's sampler is not advanced: it repeats its batch
                if active[k] and o.extra is not None:
                    extra_batches[k] = o.extra.batch()
            batch = mbs, None if objectives[0].extra is None else stack_members(extra_batches)
            stats = step(*batch, active=active.clone())
            for k, o in enumerate(objectives):
                if active[k] and o.extra is not None:
                    o.extra.advance({key: v[k] for key, v in stats.items() if key.startswith("_")})
            steps.append((stats, active.clone()))
        step.end()
    return _mean_stats(steps, k_members)


def _mean_stats(steps: list[tuple[dict[str, Tensor], Tensor]], k_members: int) -> list[dict[str, float]]:
    """Each member's stats (the ``_``-prefixed ones left out) averaged over the steps it took, and ``ppo_updates``,
    the count of those steps; ``steps`` holds each step's stats [K] and its ``active`` mask [K]."""
    if not steps:
        return [{"ppo_updates": 0.0} for _ in range(k_members)]
    took = torch.stack([on for _, on in steps])  # [steps, K]
    counts = [int(c) for c in took.sum(0)]
    keys = [key for key in steps[0][0] if not key.startswith("_")]
    sums = {key: torch.where(took, torch.stack([s[key] for s, _ in steps]), 0.0).sum(0) for key in keys}
    return [
        {**{key: float(sums[key][k]) / n for key in keys}, "ppo_updates": float(n)} if n else {"ppo_updates": 0.0}
        for k, n in enumerate(counts)
    ]
