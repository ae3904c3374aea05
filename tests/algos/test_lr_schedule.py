"""PPOConfig.lr_schedule: the linear decay's formula, that the decayed rate is the one the update steps at,
and that a constant schedule leaves runs as they were."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from teamgail.algos import PPOConfig, make_learner, train_iteration
from teamgail.algos.ppo import scheduled_lr
from teamgail.envs.debug import make_relay
from teamgail.errors import TeamGailError
from teamgail.nn import CentralCritic, TeamPolicy

CFG = PPOConfig(rollout_steps=256, segments_per_minibatch=8, lr=1e-2, epochs=1)


def _learner(cfg: PPOConfig, horizon: int | None = None, compile: bool = False):
    env = make_relay(32, 0)
    gen = torch.Generator().manual_seed(0)
    policy, critic = TeamPolicy(env.spec, 16, "concat", generator=gen), CentralCritic(env.spec, 16, generator=gen)
    return make_learner(env, policy, critic, cfg, 0, horizon=horizon, compile=compile)


def _params(learner) -> list[torch.Tensor]:
    return [p.detach().clone() for p in [*learner.policy.parameters(), *learner.critic.parameters()]]


def test_linear_decays_from_lr_to_lr_over_horizon_and_constant_stays() -> None:
    linear = dataclasses.replace(CFG, lr_schedule="linear")
    assert [scheduled_lr(linear, i, 4) for i in range(4)] == pytest.approx([1e-2, 7.5e-3, 5e-3, 2.5e-3])
    assert scheduled_lr(linear, 10, 5) == 0.0  # never negative, even past the horizon
    assert [scheduled_lr(CFG, i, 4) for i in (0, 3)] == [1e-2, 1e-2]


def test_a_decaying_schedule_needs_a_horizon() -> None:
    with pytest.raises(TeamGailError, match="planned iterations"):
        _learner(dataclasses.replace(CFG, lr_schedule="linear"))


@pytest.mark.parametrize("compile", [False, True], ids=["eager", "functional"])
def test_the_update_steps_at_the_decayed_rate(compile: bool) -> None:
    decayed = _learner(dataclasses.replace(CFG, lr_schedule="linear"), horizon=2, compile=compile)
    by_hand = _learner(CFG, compile=compile)  # constant, its rate set by hand to what the schedule gives
    first = train_iteration(decayed)
    assert "lr" not in train_iteration(by_hand) and first["lr"] == pytest.approx(1e-2)
    assert all(torch.equal(p, q) for p, q in zip(_params(decayed), _params(by_hand)))  # iteration 1: the full rate
    by_hand.optimizer.param_groups[0]["lr"] = 5e-3
    assert train_iteration(decayed)["lr"] == pytest.approx(5e-3)
    train_iteration(by_hand)
    torch.testing.assert_close(_params(decayed), _params(by_hand), rtol=0, atol=0)
    constant = _learner(CFG, compile=compile)  # and the full rate would have stepped elsewhere
    train_iteration(constant), train_iteration(constant)
    assert not all(torch.equal(p, q) for p, q in zip(_params(decayed), _params(constant)))
