"""Rollout collection (DESIGN "Training iteration" step 1): E batched copies × T steps, whole-team recurrent policy.

The GRU state is carried across rollouts (``RolloutCarry``) and zeroed at episode starts by the
policy itself (``reset`` flags). The state at the start of every L-step segment is stored so PPO
can restart truncated-BPTT segments from it and reproduce the behaviour log-probs exactly.
Truncated copies get their final observation stored together with actions sampled there, so the
critic of any later epoch can bootstrap them (terminated copies need no bootstrap). On a constrained
channel (``policy.channel``) every step's channel draws are stored too, and with delay 1 the message
sent before each segment, so PPO replays exactly what the team heard.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from teamgail.envs.base import BatchedEnv
from teamgail.errors import TeamGailError
from teamgail.nn.channel import ChannelDraws, draw
from teamgail.nn.policy import TeamPolicy, log_probs, sample_actions


@dataclass(frozen=True)
class RolloutCarry:
    """What one rollout hands to the next: the copies' current observations, GRU states and start flags."""

    obs: dict[str, np.ndarray]
    """{class: float32 [E, N_c, O_c]} observations the next action will be taken on."""
    h: Tensor
    """[E, N, H] GRU states after the last step (not yet reset for copies that just finished)."""
    starts: Tensor
    """bool [E]: the observation in ``obs`` is the first of an episode."""
    messages: Tensor | None = None
    """[E, N, M] messages sent at the last step (delay 1 delivers them next; None on a channel without delay)."""


def start_carry(env: BatchedEnv, policy: TeamPolicy, seed: int | None) -> RolloutCarry:
    """Reset every copy (seeding the env) and start from zero GRU states (and no messages in flight)."""
    obs = env.reset(seed)
    e = env.num_envs
    prev = torch.zeros(e, env.spec.n_agents, policy.message_dim) if policy.channel.delay else None
    return RolloutCarry(obs, policy.initial_state(e), torch.ones(e, dtype=torch.bool), prev)


@dataclass(frozen=True)
class RolloutBuffer:
    """One rollout of T whole-team steps from E copies (T·E transitions), on CPU tensors."""

    obs: dict[str, Tensor]
    """{class: [T, E, N_c, O_c]} observations the actions were taken on."""
    actions: Tensor
    """long [T, E, N] sampled joint actions (canonical order)."""
    logp: Tensor
    """[T, E, N] behaviour log-probabilities log π_i(a_i) of those actions."""
    rewards: Tensor
    """[T, E, N] environment rewards (the discriminator's reward replaces them in GAIL runs)."""
    terminated: Tensor
    """bool [T, E]: the episode terminated at step t (no bootstrap)."""
    truncated: Tensor
    """bool [T, E]: the episode hit the time limit at step t (bootstrap from ``final_obs``)."""
    starts: Tensor
    """bool [T, E]: obs t is the first of an episode (the policy zeroed h before it)."""
    h_seg: Tensor
    """[T // L, E, N, H] carried GRU state at each segment start, before that step's reset."""
    final_obs: dict[str, Tensor]
    """{class: [K, N_c, O_c]} final observations of the K truncated (t, e), row-major (``truncated.nonzero()``)."""
    final_actions: Tensor
    """long [K, N] actions sampled by the policy at those final observations (critic input)."""
    last_obs: dict[str, Tensor]
    """{class: [E, N_c, O_c]} observations after the last step (bootstrap of unfinished episodes)."""
    last_actions: Tensor
    """long [E, N] actions sampled at ``last_obs`` (critic input for that bootstrap)."""
    episode_length: np.ndarray
    """int [D] lengths of the episodes that finished during the rollout."""
    episode_success: np.ndarray
    """bool [D] whether each of them terminated (task completed)."""
    segment_length: int
    """L, steps per truncated-BPTT segment."""
    channel_noise: Tensor | None = None
    """[T, E, N, M] the channel's standard normal draws at each step (None: no noise)."""
    channel_hear: Tensor | None = None
    """bool [T, E, N, N] who heard whom at each step (drop and range; None: everyone)."""
    m_seg: Tensor | None = None
    """[T // L, E, N, M] messages sent just before each segment start (delay 1; None without delay)."""

    def channel_draws(self) -> ChannelDraws:
        """The rollout's channel draws [T, E, ...] (``prev`` per segment [T // L, E, N, M]; fields None when off)."""
        return ChannelDraws(self.channel_noise, self.channel_hear, self.m_seg)

    @property
    def done(self) -> Tensor:
        """bool [T, E]: the episode ended (terminated or truncated) at step t."""
        return self.terminated | self.truncated

    @property
    def num_steps(self) -> int:
        """Transitions T·E in the rollout."""
        return int(self.actions.shape[0] * self.actions.shape[1])


def _tensors(obs: dict[str, np.ndarray]) -> dict[str, Tensor]:
    return {k: torch.from_numpy(v) for k, v in obs.items()}


def rollout_length(rollout_steps: int, num_envs: int, segment_length: int) -> int:
    """T = rollout_steps // E, checked to be a positive multiple of the segment length L."""
    t = rollout_steps // num_envs
    if t < segment_length or t % segment_length:
        raise TeamGailError(
            f"rollout_steps // num_envs = {rollout_steps} // {num_envs} = {t} must be a positive multiple of "
            f"segment_length {segment_length}; change rollout_steps or num_envs."
        )
    return t


@torch.no_grad()
def collect_rollout(
    env: BatchedEnv,
    policy: TeamPolicy,
    carry: RolloutCarry,
    rollout_steps: int,
    generator: torch.Generator,
    segment_length: int = 8,
) -> tuple[RolloutBuffer, RolloutCarry]:
    """Step E copies T = rollout_steps // E times with the policy; return the buffer and the carry for the next."""
    spec, n_envs, seg = env.spec, env.num_envs, segment_length
    steps = rollout_length(rollout_steps, n_envs, seg)
    n = spec.n_agents
    obs_buf = {c.name: torch.empty(steps, n_envs, c.count, c.obs_dim) for c in spec.classes}
    actions = torch.empty(steps, n_envs, n, dtype=torch.long)
    logp = torch.empty(steps, n_envs, n)
    rewards = torch.empty(steps, n_envs, n)
    terminated = torch.empty(steps, n_envs, dtype=torch.bool)
    truncated = torch.empty(steps, n_envs, dtype=torch.bool)
    starts_buf = torch.empty(steps, n_envs, dtype=torch.bool)
    h_seg = torch.empty(steps // seg, n_envs, n, policy.hidden)
    channel, m_dim = policy.channel, policy.message_dim
    noise_buf = torch.empty(steps, n_envs, n, m_dim) if channel.noise > 0 else None
    hear_buf = torch.empty(steps, n_envs, n, n, dtype=torch.bool) if channel.masks else None
    m_seg = torch.empty(steps // seg, n_envs, n, m_dim) if channel.delay else None
    final_obs: dict[str, list[Tensor]] = {c.name: [] for c in spec.classes}
    final_actions: list[Tensor] = []
    lengths: list[np.ndarray] = []
    success: list[np.ndarray] = []
    obs, h, starts, prev = carry.obs, carry.h, carry.starts, carry.messages
    if channel.delay and prev is None:  # a carry from a run without delay: nothing in flight yet
        prev = torch.zeros(n_envs, n, m_dim)

    def draws(o: dict[str, np.ndarray], before: Tensor | None) -> ChannelDraws | None:
        return None if channel.perfect else draw(channel, o, spec, m_dim, generator)._replace(prev=before)

    for t in range(steps):
        o = _tensors(obs)
        if t % seg == 0:
            h_seg[t // seg] = h
            if m_seg is not None and prev is not None:
                m_seg[t // seg] = prev
        d = draws(obs, prev)
        out = policy.step(o, h, starts, d)
        if d is not None:
            if noise_buf is not None and d.noise is not None:
                noise_buf[t] = d.noise
            if hear_buf is not None and d.hear is not None:
                hear_buf[t] = d.hear
        prev = out.messages if channel.delay else None
        a = sample_actions(out.logits, generator)
        for k, v in o.items():
            obs_buf[k][t] = v
        actions[t], logp[t], starts_buf[t] = a, log_probs(out.logits, a), starts
        res = env.step(a.numpy())
        rewards[t] = torch.from_numpy(res.reward)
        terminated[t] = torch.from_numpy(res.terminated)
        truncated[t] = torch.from_numpy(res.truncated)
        h = out.h
        if res.done_idx.size:
            lengths.append(res.episode_length)
            success.append(res.success)
            cut = res.truncated[res.done_idx]
            if cut.any():
                # The final obs continues the episode (no reset): actions for the critic's bootstrap input.
                idx = torch.from_numpy(res.done_idx[cut])
                fo = {k: torch.from_numpy(v[cut]) for k, v in res.final_obs.items()}
                fd = draws({k: v[cut] for k, v in res.final_obs.items()}, None if prev is None else prev[idx])
                fout = policy.step(fo, h[idx], torch.zeros(len(idx), dtype=torch.bool), fd)
                final_actions.append(sample_actions(fout.logits, generator))
                for k, v in fo.items():
                    final_obs[k].append(v)
        starts = torch.from_numpy(res.terminated | res.truncated)
        obs = res.obs
    last = _tensors(obs)
    last_actions = sample_actions(policy.step(last, h, starts, draws(obs, prev)).logits, generator)
    buf = RolloutBuffer(
        obs=obs_buf,
        actions=actions,
        logp=logp,
        rewards=rewards,
        terminated=terminated,
        truncated=truncated,
        starts=starts_buf,
        h_seg=h_seg,
        final_obs={
            c.name: torch.cat(final_obs[c.name]) if final_actions else torch.empty(0, c.count, c.obs_dim)
            for c in spec.classes
        },
        final_actions=torch.cat(final_actions) if final_actions else torch.empty(0, n, dtype=torch.long),
        last_obs={k: v.clone() for k, v in last.items()},
        last_actions=last_actions,
        episode_length=np.concatenate(lengths) if lengths else np.zeros(0, dtype=np.int64),
        episode_success=np.concatenate(success) if success else np.zeros(0, dtype=bool),
        segment_length=seg,
        channel_noise=noise_buf,
        channel_hear=hear_buf,
        m_seg=m_seg,
    )
    return buf, RolloutCarry(obs, h, starts, prev)
