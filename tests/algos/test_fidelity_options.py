"""Readings of the thesis text beside the reference code's: D schedule, Eq. 3's reduction, truncation, reward std."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest
import torch

from teamgail.algos.minibatches import minibatch, rollout_segments, to_segments
from teamgail.algos.ppo import (
    PPOConfig,
    compute_advantages,
    minibatches_per_epoch,
    ppo_loss,
)
from teamgail.algos.returns import gae
from teamgail.algos.rollout import collect_rollout
from teamgail.algos.trainer import _collect  # steps 1-4 of an iteration: rollout, rewards, their scaling
from teamgail.data.collect import collect_demonstrations
from teamgail.experiment.build import build_run
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig, resolve
from teamgail.nn.reverse import reconstruction_loss


def _cfg(**imitation: object) -> TrainConfig:
    return resolve(
        TrainConfig(
            env="pp-5x5",
            method="ours",
            num_envs=8,
            model=ModelConfig(hidden=16),
            ppo=PPOConfig(rollout_steps=256, segments_per_minibatch=8),
            imitation=ImitationConfig(**imitation),  # type: ignore[arg-type]
        )
    )


@pytest.fixture(scope="module")
def demos():
    return collect_demonstrations("pp-5x5", 300, seed=0, num_envs=4)


def _rollout(cfg: TrainConfig, demos):
    learner, imitation = build_run(cfg, demos)
    buf, _ = collect_rollout(learner.env, learner.policy, learner.carry, 256, torch.Generator().manual_seed(0), 8)
    assert imitation is not None
    return learner, imitation, buf


def test_minibatches_per_epoch_counts_the_update_loop() -> None:
    # 4096 steps / L 8 = 512 segments; B 8 -> 64 per epoch (the easy preset: 192 updates in 3 epochs).
    assert minibatches_per_epoch(PPOConfig(segments_per_minibatch=8)) == 64
    assert minibatches_per_epoch(PPOConfig(rollout_steps=256, segments_per_minibatch=8)) == 4
    assert minibatches_per_epoch(PPOConfig(rollout_steps=256, segments_per_minibatch=5)) == 7  # a last partial one


@pytest.mark.parametrize(("schedule", "steps"), [("rollout", 256 // 128), ("minibatch", 3 * 4)])
def test_discriminator_schedule_sets_the_steps_per_iteration(demos, schedule: str, steps: int) -> None:
    _, imitation, buf = _rollout(_cfg(disc_schedule=schedule, disc_lr=1e-3), demos)
    before = [p.detach().clone() for p in imitation.trainer.disc.parameters()]
    stats = imitation.fit_reward(buf)
    assert stats["disc_steps"] == steps
    assert any(not torch.equal(a, b) for a, b in zip(before, imitation.trainer.disc.parameters()))


def test_reconstruction_sum_is_the_squared_norm() -> None:
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 5)
    logits, messages = torch.randn(4, 2, 3), torch.randn(4, 2, 5)

    class Reverse(torch.nn.Module):
        def forward(self, lg: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
            return model(lg)

    err = model(logits) - messages  # [4, 2, M]
    mean = reconstruction_loss(Reverse(), logits, messages)
    total = reconstruction_loss(Reverse(), logits, messages, reduction="sum")
    torch.testing.assert_close(mean, err.pow(2).mean())
    torch.testing.assert_close(total, (err**2).sum(-1).mean())  # ||g - m||² averaged over steps and agents
    with pytest.raises(ValueError):
        reconstruction_loss(Reverse(), logits, messages, reduction="max")


def test_reconstruction_reduction_reaches_the_loss_term(demos) -> None:
    values = {}
    for reduction in ("mean", "sum"):
        learner, imitation, buf = _rollout(_cfg(reconstruction_reduction=reduction), demos)
        assert imitation.terms is not None
        rewards = torch.zeros_like(buf.logp)
        adv, ret = compute_advantages(learner.critic, buf, rewards, learner.cfg)
        seg = rollout_segments(buf)
        mb = minibatch(seg, to_segments(adv, 8), to_segments(ret, 8), torch.arange(8))
        _, _, mb = ppo_loss(learner.policy, learner.critic, mb, learner.cfg)
        modules = torch.nn.ModuleDict(imitation.terms.modules())
        _, stats = imitation.terms.loss(learner.policy, modules, mb, imitation.terms.batch())
        values[reduction] = stats["rec_loss"]
    m = 16  # message_dim None: messages are the GRU state, M = H
    torch.testing.assert_close(values["sum"], m * values["mean"])


def _buffer(terminated: torch.Tensor, truncated: torch.Tensor) -> SimpleNamespace:
    t, e = terminated.shape
    k = int(truncated.sum())
    return SimpleNamespace(
        obs=torch.arange(t * e, dtype=torch.float32).reshape(t, e, 1),
        actions=None,
        last_obs=torch.full((e, 1), 100.0),
        last_actions=None,
        final_obs=torch.full((k, 1), 50.0),
        final_actions=None,
        terminated=terminated,
        truncated=truncated,
        done=terminated | truncated,
    )


def test_truncation_is_bootstrapped_or_read_as_termination() -> None:
    critic = lambda obs, actions: obs * 0.1  # noqa: E731  V(o) = o / 10 for every agent (N = 1)
    terminated = torch.tensor([[False], [True], [False], [False]])
    truncated = torch.tensor([[False], [False], [True], [False]])
    buf = _buffer(terminated, truncated)
    rewards = torch.ones(4, 1, 1)
    values = buf.obs * 0.1
    nv = torch.cat([values[1:], torch.full((1, 1, 1), 10.0)])
    nv[2] = 5.0  # V of the final observation of the truncated step
    boot = compute_advantages(critic, buf, rewards, PPOConfig(gamma=0.9, gae_lambda=0.5))
    torch.testing.assert_close(boot[0], gae(rewards, values, nv, terminated, truncated, 0.9, 0.5)[0])
    term = compute_advantages(critic, buf, rewards, PPOConfig(gamma=0.9, gae_lambda=0.5, bootstrap_truncated=False))
    # Read as termination, the truncated step's target is its reward alone: A_2 = r - V(o_2).
    torch.testing.assert_close(term[0][2], rewards[2] - values[2])
    torch.testing.assert_close(boot[0][2], rewards[2] + 0.9 * 5.0 - values[2])
    torch.testing.assert_close(term[0][[0, 1, 3]], boot[0][[0, 1, 3]])  # the other steps are unchanged


@pytest.mark.parametrize("reward_std", ["pooled", "per-agent"])
def test_the_reward_std_option_reaches_the_run_s_rewards(demos, reward_std: str) -> None:
    cfg = _cfg(disc_lr=1e-3)
    cfg = replace(cfg, ppo=replace(cfg.ppo, reward_std=reward_std))
    learner, imitation, _ = _rollout(cfg, demos)
    hooks = {"reward_fn": imitation.reward_fn, "extra_loss": None, "fit_reward": None}
    buf, rewards, _, _ = _collect(learner, hooks)  # type: ignore[arg-type]
    raw = imitation.reward_fn(buf)
    ratio = raw / rewards  # each agent's divisor: one for the team, or one per agent
    per_agent = ratio.reshape(-1, ratio.shape[-1]).mean(0)
    torch.testing.assert_close(per_agent, learner.normalizer.stds().float().expand_as(per_agent), rtol=1e-4, atol=0)
    assert (per_agent.max() - per_agent.min() > 1e-3) == (reward_std == "per-agent")
