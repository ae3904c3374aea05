"""Small heterogeneous models, a random rollout buffer and an independent reference of one PPO update.

The reference is written from the definitions (thesis §4.5, Schulman et al. 2017), not from
algos/ppo.py: GAE one step at a time, segments gathered by (k, e) index, the clipped surrogate in
its branch form ``A ≥ 0: min(r, 1+ε)·A; A < 0: max(r, 1-ε)·A``, then torch's own
``clip_grad_norm_`` and ``torch.optim.Adam``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teamgail.algos.minibatches import Minibatch
from teamgail.algos.ppo import PPOConfig
from teamgail.algos.rollout import RolloutBuffer
from teamgail.nn import CentralCritic, TeamPolicy
from teamgail.spaces import AgentClass, TeamSpec

SPEC = TeamSpec("hetero", (AgentClass("a", 2, 3, None, extra_obs=2), AgentClass("b", 1, 4, None, extra_obs=1)), 5, 20)
"""Two classes with different observation sizes (4, 3) and action counts (3, 4): padded logits, 3 agents."""
N_ACTIONS = torch.tensor([3, 3, 4])


def models(seed: int, hidden: int = 8, comm: str = "concat") -> tuple[TeamPolicy, CentralCritic]:
    gen = torch.Generator().manual_seed(seed)
    return TeamPolicy(SPEC, hidden, comm, generator=gen), CentralCritic(SPEC, hidden, generator=gen)


def random_obs(lead: tuple[int, ...], gen: torch.Generator) -> dict[str, Tensor]:
    return {c.name: torch.randn(*lead, c.count, c.obs_dim, generator=gen) for c in SPEC.classes}


def random_actions(lead: tuple[int, ...], gen: torch.Generator) -> Tensor:
    u = torch.rand(*lead, len(N_ACTIONS), generator=gen)
    return (u * N_ACTIONS).long()


def random_buffer(policy: TeamPolicy, seed: int, t_len: int = 8, n_env: int = 2, seg: int = 4) -> RolloutBuffer:
    """A rollout of random data: terminations and truncations at known steps, stored GRU states and behaviour
    log-probs off the current policy's by N(0, 0.3²), so the ratios start on both sides of the clip."""
    gen = torch.Generator().manual_seed(seed)
    n = SPEC.n_agents
    obs = random_obs((t_len, n_env), gen)
    actions = random_actions((t_len, n_env), gen)
    terminated = torch.zeros(t_len, n_env, dtype=torch.bool)
    truncated = torch.zeros(t_len, n_env, dtype=torch.bool)
    terminated[2, 0], truncated[5, 0], truncated[3, 1], terminated[t_len - 1, 1] = True, True, True, True
    starts = torch.zeros(t_len, n_env, dtype=torch.bool)
    starts[0] = True
    starts[1:] = (terminated | truncated)[:-1]
    h_seg = 0.5 * torch.randn(t_len // seg, n_env, n, policy.hidden, generator=gen)
    k = int(truncated.sum())
    buf = RolloutBuffer(
        obs=obs,
        actions=actions,
        logp=torch.zeros(t_len, n_env, n),
        rewards=torch.randn(t_len, n_env, n, generator=gen),
        terminated=terminated,
        truncated=truncated,
        starts=starts,
        h_seg=h_seg,
        final_obs=random_obs((k,), gen),
        final_actions=random_actions((k,), gen),
        last_obs=random_obs((n_env,), gen),
        last_actions=random_actions((n_env,), gen),
        episode_length=np.zeros(0, dtype=np.int64),
        episode_success=np.zeros(0, dtype=bool),
        segment_length=seg,
    )
    with torch.no_grad():  # the current policy's log-probs on the stored segments, perturbed
        logp = torch.empty(t_len, n_env, n)
        for kk in range(t_len // seg):
            for e in range(n_env):
                steps = slice(kk * seg, (kk + 1) * seg)
                o = {c: v[steps, e : e + 1] for c, v in obs.items()}
                out = policy.unroll(o, h_seg[kk, e : e + 1], starts[steps, e : e + 1])
                logp[steps, e] = F.log_softmax(out.logits, -1).gather(-1, actions[steps, e : e + 1, :, None])[
                    :, 0, :, 0
                ]
    noisy = logp + 0.3 * torch.randn(t_len, n_env, n, generator=gen)
    return RolloutBuffer(**{**buf.__dict__, "logp": noisy})


def naive_gae(buf: RolloutBuffer, critic: CentralCritic, rewards: Tensor, gamma: float, lam: float) -> tuple:
    """(advantages, returns) [T, E, N] one scalar step at a time: no bootstrap after termination, the final
    observation's value after truncation (the k-th truncated (t, e) in row-major order)."""
    with torch.no_grad():
        v = critic(buf.obs, buf.actions)
        v_last = critic(buf.last_obs, buf.last_actions)
        v_final = critic(buf.final_obs, buf.final_actions)
    t_len, n_env, n = rewards.shape
    final_of = {(int(t), int(e)): k for k, (t, e) in enumerate(buf.truncated.nonzero())}
    adv = torch.zeros(t_len, n_env, n)
    for e in range(n_env):
        for i in range(n):
            running = 0.0
            for t in reversed(range(t_len)):
                if buf.terminated[t, e]:
                    nxt, cont = 0.0, 0.0
                elif buf.truncated[t, e]:
                    nxt, cont = float(v_final[final_of[(t, e)], i]), 0.0
                else:
                    nxt, cont = float(v[t + 1, e, i] if t + 1 < t_len else v_last[e, i]), 1.0
                running = float(rewards[t, e, i]) + gamma * nxt - float(v[t, e, i]) + gamma * lam * cont * running
                adv[t, e, i] = running
    return adv, adv + v


def gather_minibatch(buf: RolloutBuffer, adv: Tensor, ret: Tensor, idx: Tensor) -> Minibatch:
    """Segments ``idx`` (s = k·E + e: steps kL..kL+L-1 of copy e) stacked on a new batch axis."""
    n_env, seg = buf.actions.shape[1], buf.segment_length
    parts = [(int(s) // n_env, int(s) % n_env) for s in idx]

    def cut(x: Tensor) -> Tensor:
        return torch.stack([x[k * seg : (k + 1) * seg, e] for k, e in parts], dim=1)

    return Minibatch(
        obs={c: cut(v) for c, v in buf.obs.items()},
        actions=cut(buf.actions),
        old_logp=cut(buf.logp),
        advantages=cut(adv),
        returns=cut(ret),
        starts=cut(buf.starts),
        h0=torch.stack([buf.h_seg[k, e] for k, e in parts]),
        segments=idx.clone(),
    )


def reference_loss(policy: TeamPolicy, critic: CentralCritic, mb: Minibatch, cfg: PPOConfig) -> tuple:
    """(loss, stats) of a minibatch straight from the definitions."""
    logits = policy.unroll(mb.obs, mb.h0, mb.starts).logits
    logp_all = F.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, mb.actions[..., None])[..., 0]
    ratio = torch.exp(logp - mb.old_logp)
    a = mb.advantages
    flat = a.reshape(-1, a.shape[-1])  # per agent: over all L·B steps of the minibatch
    a = (a - flat.mean(0)) / (flat.std(0, unbiased=True) + 1e-8)
    eps = cfg.clip
    surrogate = (
        torch.where(a >= 0, torch.minimum(ratio, torch.tensor(1 + eps)), torch.maximum(ratio, torch.tensor(1 - eps)))
        * a
    )
    policy_loss = -surrogate.mean()
    value_loss = ((critic(mb.obs, mb.actions) - mb.returns) ** 2).mean()
    entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
    with torch.no_grad():
        stats = {
            "policy_loss": policy_loss.detach(),
            "value_loss": value_loss.detach(),
            "entropy": entropy.detach(),
            "approx_kl": (ratio - 1 - torch.log(ratio)).mean(),
            "clip_frac": ((ratio > 1 + eps) | (ratio < 1 - eps)).float().mean(),
        }
    return loss, stats


def reference_update(
    policy: TeamPolicy,
    critic: CentralCritic,
    opt: torch.optim.Optimizer,
    buf: RolloutBuffer,
    rewards: Tensor,
    cfg: PPOConfig,
    gen: torch.Generator,
    extra: Any = None,
) -> dict[str, float]:
    """``cfg.epochs`` epochs: GAE with the current critic, a fresh permutation, one Adam step per minibatch
    (plus ``extra.loss`` on ``extra.batch()`` when given, an ``ExtraLoss`` that does not read ``mb.out``)."""
    params: list[nn.Parameter] = [p for g in opt.param_groups for p in g["params"]]
    n_seg = buf.h_seg.shape[0] * buf.h_seg.shape[1]
    sums: dict[str, float] = {}
    steps = 0
    for _ in range(cfg.epochs):
        adv, ret = naive_gae(buf, critic, rewards, cfg.gamma, cfg.gae_lambda)
        perm = torch.randperm(n_seg, generator=gen)
        for i in range(0, n_seg, cfg.batch_segments):
            mb = gather_minibatch(buf, adv, ret, perm[i : i + cfg.batch_segments])
            loss, stats = reference_loss(policy, critic, mb, cfg)
            if extra is not None:
                extra_loss, _ = extra.loss(policy, nn.ModuleDict(extra.modules()), mb, extra.batch())
                loss = loss + extra_loss
                stats["extra_loss"] = extra_loss.detach()
            opt.zero_grad()
            loss.backward()
            stats["grad_norm"] = nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            opt.step()
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            steps += 1
    return {**{k: v / steps for k, v in sums.items()}, "ppo_updates": float(steps)}
