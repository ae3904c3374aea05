"""The one readable training iteration (DESIGN "Training iteration"): collect → reward → normalise → PPO → stats."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypedDict

import numpy as np
import torch
from torch import Tensor, nn

from teamgail.algos.compile import check_compiler
from teamgail.algos.normalize import ReturnNormalizer
from teamgail.algos.ppo import ExtraLoss, PPOConfig, PPOObjective, ppo_update, scheduled_lr
from teamgail.algos.rollout import RolloutBuffer, RolloutCarry, collect_rollout, rollout_length, start_carry
from teamgail.algos.step import PopulationStep, Precision
from teamgail.envs.base import BatchedEnv
from teamgail.errors import TeamGailError
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy

RewardFn = Callable[[RolloutBuffer], Tensor]
"""Per-agent rewards [T, E, N] of a rollout (e.g. the discriminator's ``log D``); called without grad."""
FitReward = Callable[[RolloutBuffer], dict[str, float]]
"""Fit the learned reward to the fresh rollout before PPO (the discriminator steps); returns stats to log."""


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
    """Every parameter the optimizer updates (policy, critic, extra modules), each once."""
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
    compile: bool = False
    """``torch.compile`` the minibatch step (how the run executes, not what it computes; not checkpointed)."""
    device: str = "cpu"
    """Where the minibatch steps run (``cuda``: on the accelerator; the modules stay on the CPU; not checkpointed)."""
    precision: Precision = "float32"
    """The dtype of the minibatch steps' matmuls (``step.autocast``; not checkpointed: the run's config holds it)."""
    horizon: int | None = None
    """Iterations planned (the run's budget), which a non-constant ``cfg.lr_schedule`` decays over."""
    _alone: dict[int, Population] = field(default_factory=dict, repr=False)
    """The population of this learner alone, per extra-loss object (by id), built on first use (not state)."""

    def state_dict(self) -> dict[str, Any]:
        """Everything training mutates, as tensors and plain containers (numpy arrays as tensors, the env's
        generator as JSON): the learner part of a checkpoint."""
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "policy": self.policy.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "generator": self.generator.get_state(),
            "env_state": {k: torch.from_numpy(np.array(v)) for k, v in self.env.state.items()},
            "env_rng": json.dumps(self.env.rng.bit_generator.state),
            "carry_obs": {k: torch.from_numpy(np.array(v)) for k, v in self.carry.obs.items()},
            "carry_h": self.carry.h.clone(),
            "carry_starts": self.carry.starts.clone(),
            # Messages in flight on a delay-1 channel (None otherwise), so a resumed run hears what it would have.
            "carry_messages": None if self.carry.messages is None else self.carry.messages.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict`` into a learner built from the same config (an untrusted one is checked by the
        caller first: ``experiment.checkpoint.restore_learner``)."""
        self.policy.load_state_dict(state["policy"])
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.normalizer.load_state_dict(state["normalizer"])
        self.generator.set_state(state["generator"])
        # In place, so wrappers sharing this generator object stay in sync.
        self.env.rng.bit_generator.state = json.loads(state["env_rng"])
        if self.env.restorable:
            self.env.set_state({k: v.numpy().copy() for k, v in state["env_state"].items()})
            obs = {k: v.numpy().copy() for k, v in state["carry_obs"].items()}
            # carry_messages: absent from checkpoints written before channel constraints existed
            self.carry = RolloutCarry(obs, state["carry_h"], state["carry_starts"], state.get("carry_messages"))
        else:  # a user's simulator: fresh episodes, seeded from the saved env generator (repeatable resumes)
            self.carry = start_carry(self.env, self.policy, int(self.env.rng.integers(2**31)))
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])

    def alone(self, hooks: Hooks) -> Population:
        """This learner as a population of one with ``hooks`` (built once per extra loss)."""
        key = id(hooks.get("extra_loss"))
        if key not in self._alone:
            self._alone[key] = Population([Member(self, hooks)], compile=self.compile)
        self._alone[key].members[0].hooks = hooks
        return self._alone[key]


class Hooks(TypedDict, total=False):
    """Keyword arguments of ``train_iteration`` that plug an imitation objective into PPO."""

    reward_fn: RewardFn | None
    """The per-step reward instead of the env's (e.g. the discriminator's)."""
    fit_reward: FitReward | None
    """Fit the learned reward to the fresh rollout before PPO (the discriminator steps)."""
    extra_loss: ExtraLoss | None
    """Loss terms added to L_PPO in each minibatch step (reconstruction, online BC)."""


@dataclass
class Member:
    """One run of a population: its learner and its imitation hooks."""

    learner: Learner
    hooks: Hooks


class Population:
    """K runs sharing env and network shapes, trained together: each member collects, rewards and trains its
    discriminator as it would alone; the PPO minibatch steps of all members are one batched program."""

    def __init__(self, members: Sequence[Member], compile: bool = False) -> None:
        first = members[0].learner
        for m in members:
            lrn = m.learner
            if (lrn.cfg.rollout_steps, lrn.cfg.segment_length, lrn.cfg.batch_segments, lrn.cfg.epochs) != (
                first.cfg.rollout_steps,
                first.cfg.segment_length,
                first.cfg.batch_segments,
                first.cfg.epochs,
            ) or lrn.env.num_envs != first.env.num_envs:
                raise TeamGailError("the members of a population need the same rollout, segment and minibatch shape.")
            if lrn.device != first.device:
                raise TeamGailError(
                    f"the members of a population train on one device, not {first.device} and {lrn.device}."
                )
            if lrn.precision != first.precision:
                raise TeamGailError(
                    f"the members of a population train in one precision, not {first.precision} and {lrn.precision}."
                )
        self.members = list(members)
        self.objectives = [
            PPOObjective(m.learner.policy, m.learner.critic, m.learner.cfg, m.hooks.get("extra_loss")) for m in members
        ]
        optimizers = [m.learner.optimizer for m in members]
        try:
            self.step = PopulationStep(
                self.objectives, optimizers, first.cfg.max_grad_norm, compile, first.device, precision=first.precision
            )
        except ValueError as err:
            raise TeamGailError(f"these runs cannot train as one population: {err}") from None

    def iteration(self) -> list[dict[str, float]]:
        """One training iteration of every member; each member's stats (as ``train_iteration`` returns them)."""
        t0 = time.perf_counter()
        collected = [_collect(m.learner, m.hooks) for m in self.members]
        t_collect = time.perf_counter()
        learners = [m.learner for m in self.members]
        rates = [_schedule_rate(lrn) for lrn in learners]
        ppo_stats = ppo_update(
            self.step,
            self.objectives,
            [c[0] for c in collected],
            [c[1] for c in collected],
            [lrn.generator for lrn in learners],
        )
        t_end = time.perf_counter()
        out = []
        for lrn, (buf, _, hook_stats, t_hooks), stats, rate in zip(learners, collected, ppo_stats, rates):
            lrn.iteration += 1
            lrn.env_steps += buf.num_steps
            lengths = buf.episode_length
            out.append(
                {
                    "iteration": float(lrn.iteration),
                    "env_steps": float(lrn.env_steps),
                    "episodes": float(lengths.size),
                    "mean_episode_length": float(lengths.mean()) if lengths.size else float("nan"),
                    "success_rate": float(buf.episode_success.mean()) if lengths.size else float("nan"),
                    "env_reward": float(buf.rewards.mean()),
                    "reward_std": float(lrn.normalizer.std),
                    **hook_stats,
                    **stats,
                    **rate,
                    # Per member: its own collection, its share of the batched update, and its discriminator work.
                    "time_collect": (t_collect - t0) / len(learners) - t_hooks,
                    "time_update": (t_end - t_collect) / len(learners) + t_hooks,
                    "time_iteration": (t_end - t0) / len(learners),
                }
            )
        return out


def _schedule_rate(learner: Learner) -> dict[str, float]:
    """Set the learner's policy rate for its next iteration under ``cfg.lr_schedule`` (a constant one is left as
    the optimiser holds it); the rate as a stat, or none for a constant schedule (its metrics stay as they were)."""
    cfg = learner.cfg
    if cfg.lr_schedule == "constant":
        return {}
    assert learner.horizon is not None, "make_learner checks a decaying schedule has a horizon"
    rate = scheduled_lr(cfg, learner.iteration, learner.horizon)
    # step.py reads each member's rate from its param_groups at every call: no recompile, eager or compiled.
    learner.optimizer.param_groups[0]["lr"] = rate
    return {"lr": rate}


def make_learner(
    env: BatchedEnv,
    policy: TeamPolicy,
    critic: CentralCritic,
    cfg: PPOConfig,
    seed: int,
    extra_modules: Sequence[nn.Module] = (),
    compile: bool = False,
    device: str = "cpu",
    horizon: int | None = None,
    precision: Precision = "float32",
) -> Learner:
    """One Adam over policy + critic + ``extra_modules``; seeded env and sampler; ``compile``: compiled steps;
    ``device``: where the steps run (a torch device the caller has checked, e.g. ``experiment.device``);
    ``precision``: the dtype of the steps' matmuls;
    ``horizon``: the iterations planned, which a decaying ``cfg.lr_schedule`` needs."""
    rollout_length(cfg.rollout_steps, env.num_envs, cfg.segment_length)  # fail early on a bad shape
    if cfg.lr_schedule != "constant" and (horizon is None or horizon < 1):
        raise TeamGailError(f"a {cfg.lr_schedule} lr schedule needs the run's planned iterations, got {horizon}.")
    # Unique parameters in a fixed order (a module shared by two roles is optimised once).
    params = list({id(p): p for m in (policy, critic, *extra_modules) for p in m.parameters()}.values())
    # fused Adam: one kernel per tensor; ~2.5x faster than foreach for these small CPU models (measured).
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps, fused=True)
    generator = torch.Generator().manual_seed(seed)
    carry = start_carry(env, policy, seed)
    normalizer = ReturnNormalizer(cfg.gamma, per_agent=cfg.reward_std == "per-agent")
    if compile:
        check_compiler()  # fail before the run starts, not at the first update
    return Learner(
        env,
        policy,
        critic,
        cfg,
        params,
        optimizer,
        normalizer,
        carry,
        generator,
        compile=compile,
        device=device,
        precision=precision,
        horizon=horizon,
    )


def _collect(learner: Learner, hooks: Hooks) -> tuple[RolloutBuffer, Tensor, dict[str, float], float]:
    """Steps 1-4 of an iteration: rollout, rewards, normalisation, hooks; (buffer, rewards, hook stats, hook time)."""
    cfg = learner.cfg
    # 1. Collect rollout_steps transitions from E copies; GRU states carried, stored per segment start.
    buf, learner.carry = collect_rollout(
        learner.env, learner.policy, learner.carry, cfg.rollout_steps, learner.generator, cfg.segment_length
    )
    # 2. Rewards: the environment's, or a learned one (the discriminator's in GAIL runs), without grad.
    reward_fn, fit_reward = hooks.get("reward_fn"), hooks.get("fit_reward")
    with torch.no_grad():
        rewards = buf.rewards if reward_fn is None else reward_fn(buf)
    # The learned reward's mean per step and agent (absorbing-state rewards included), before normalisation.
    learned = {} if reward_fn is None else {"imitation_reward": float(rewards.mean())}
    # 3. Normalise by the running std of the discounted return (reset at episode ends, no mean shift).
    if cfg.normalize_rewards:
        rewards = learner.normalizer(rewards, buf.done)
    # 4. Fit the learned reward to the fresh rollout before PPO: the discriminator steps (DESIGN step 3).
    t0 = time.perf_counter()
    hook_stats = learned | (fit_reward(buf) if fit_reward is not None else {})
    return buf, rewards, hook_stats, time.perf_counter() - t0


def train_iteration(
    learner: Learner,
    reward_fn: RewardFn | None = None,
    extra_loss: ExtraLoss | None = None,
    fit_reward: FitReward | None = None,
) -> dict[str, float]:
    """One iteration: collect → reward → normalise → hooks → PPO epochs → stats (episode stats are those of
    episodes finished in this rollout); a population of one, so it computes what a population member does."""
    hooks: Hooks = {"reward_fn": reward_fn, "extra_loss": extra_loss, "fit_reward": fit_reward}
    return learner.alone(hooks).iteration()[0]
