"""The one readable training iteration (DESIGN "Training iteration"): collect → reward → normalise → PPO → stats."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from teamgail.algos.compile import maybe_compile
from teamgail.algos.normalize import ReturnNormalizer
from teamgail.algos.ppo import ExtraLoss, LossFn, PPOConfig, ppo_loss, ppo_update
from teamgail.algos.rollout import RolloutBuffer, RolloutCarry, collect_rollout, rollout_length, start_carry
from teamgail.envs.base import BatchedEnv
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy

RewardFn = Callable[[RolloutBuffer], Tensor]
"""Per-agent rewards [T, E, N] of a rollout (e.g. the discriminator's ``log D``); called without grad."""
RolloutHook = Callable[[RolloutBuffer], dict[str, float]]
"""Work on the fresh rollout before PPO (e.g. the discriminator steps); returns stats to log."""


@dataclass
class Learner:
    """Everything a run's training mutates, in one object (no global state; checkpoint these fields)."""

    env: BatchedEnv
    """E batched copies being stepped."""
    policy: TeamPolicy
    """The team policy being trained."""
    critic: CentralCritic
    """The centralised critic."""
    cfg: PPOConfig
    """PPO hyperparameters."""
    params: list[nn.Parameter]
    """Every parameter the optimizer updates (policy, critic, extra modules), for the grad-norm clip."""
    optimizer: torch.optim.Optimizer
    """One Adam over ``params`` (DESIGN "Losses")."""
    normalizer: ReturnNormalizer
    """Running return-std reward scaler."""
    carry: RolloutCarry
    """Env observations and GRU states handed from one rollout to the next."""
    generator: torch.Generator
    """Action sampling and minibatch shuffling."""
    iteration: int = 0
    """Iterations done."""
    env_steps: int = 0
    """Transitions collected so far."""
    loss_fn: LossFn = ppo_loss
    """The minibatch loss: ``ppo_loss`` or its compiled form (not state: rebuilt, not checkpointed)."""


def make_learner(
    env: BatchedEnv,
    policy: TeamPolicy,
    critic: CentralCritic,
    cfg: PPOConfig,
    seed: int,
    extra_modules: Sequence[nn.Module] = (),
    compile: bool = False,
) -> Learner:
    """One Adam over policy + critic + ``extra_modules``; seeded env and sampler; ``compile``: compiled ppo_loss."""
    rollout_length(cfg.rollout_steps, env.num_envs, cfg.segment_length)  # fail early on a bad shape
    # Unique parameters in a fixed order (a module shared by two roles is optimised once).
    params = list({id(p): p for m in (policy, critic, *extra_modules) for p in m.parameters()}.values())
    # fused Adam: one kernel per tensor; ~2.5x faster than foreach for these small CPU models (measured).
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps, fused=True)
    generator = torch.Generator().manual_seed(seed)
    carry = start_carry(env, policy, seed)
    normalizer = ReturnNormalizer(cfg.gamma)
    loss_fn = maybe_compile(ppo_loss, compile)
    return Learner(env, policy, critic, cfg, params, optimizer, normalizer, carry, generator, loss_fn=loss_fn)


def train_iteration(
    learner: Learner,
    reward_fn: RewardFn | None = None,
    extra_loss: ExtraLoss | None = None,
    on_rollout: RolloutHook | None = None,
) -> dict[str, float]:
    """One iteration; returns its stats (episode stats are those of episodes finished in this rollout)."""
    cfg, t0 = learner.cfg, time.perf_counter()
    policy, critic, gen = learner.policy, learner.critic, learner.generator

    # 1. Collect rollout_steps transitions from E copies; GRU states carried, stored per segment start.
    buf, learner.carry = collect_rollout(learner.env, policy, learner.carry, cfg.rollout_steps, gen, cfg.segment_length)
    t_collect = time.perf_counter()

    # 2. Rewards: the environment's, or a learned one (the discriminator's in GAIL runs), without grad.
    with torch.no_grad():
        rewards = buf.rewards if reward_fn is None else reward_fn(buf)

    # 3. Normalise by the running std of the discounted return (reset at episode ends, no mean shift).
    if cfg.normalize_rewards:
        rewards = learner.normalizer(rewards, buf.done)

    # 4. Work on the fresh rollout before PPO, e.g. the discriminator steps (DESIGN step 3).
    hook_stats = on_rollout(buf) if on_rollout is not None else {}

    # 5. PPO epochs over shuffled minibatches of B segments, GAE recomputed with the current critic.
    ppo_stats = ppo_update(
        policy, critic, learner.optimizer, learner.params, buf, rewards, cfg, gen, extra_loss, learner.loss_fn
    )

    # 6. Stats: the thesis metric is the mean number of steps per finished episode.
    learner.iteration += 1
    learner.env_steps += buf.num_steps
    lengths = buf.episode_length
    t_end = time.perf_counter()
    return {
        "iteration": float(learner.iteration),
        "env_steps": float(learner.env_steps),
        "episodes": float(lengths.size),
        "mean_episode_length": float(lengths.mean()) if lengths.size else float("nan"),
        "success_rate": float(buf.episode_success.mean()) if lengths.size else float("nan"),
        "env_reward": float(buf.rewards.mean()),
        "reward_std": float(learner.normalizer.std),
        **hook_stats,
        **ppo_stats,
        "time_collect": t_collect - t0,
        "time_update": t_end - t_collect,
        "time_iteration": t_end - t0,
    }


def train_rl(
    env: BatchedEnv,
    policy: TeamPolicy,
    critic: CentralCritic,
    cfg: PPOConfig,
    iterations: int,
    seed: int,
    reward_fn: RewardFn | None = None,
    extra_loss: ExtraLoss | None = None,
) -> list[dict[str, float]]:
    """Train for ``iterations`` iterations (env reward unless ``reward_fn``); the stats of each iteration."""
    learner = make_learner(env, policy, critic, cfg, seed)
    return [train_iteration(learner, reward_fn, extra_loss) for _ in range(iterations)]


def summarize(history: Sequence[dict[str, float]], last: int = 10) -> dict[str, float]:
    """Mean of each stat over the last ``last`` iterations (NaNs ignored)."""
    tail = np.array([[h[k] for k in history[-1]] for h in history[-last:]], dtype=np.float64)  # [last, K]
    valid = ~np.isnan(tail)
    means = np.where(valid, tail, 0.0).sum(0) / np.maximum(valid.sum(0), 1)
    return {k: float(m) if v else float("nan") for k, m, v in zip(history[-1], means, np.any(valid, axis=0))}
