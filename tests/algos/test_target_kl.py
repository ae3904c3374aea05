"""PPOConfig.target_kl: the epochs stop before the first step whose minibatch KL exceeds it; None changes nothing."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from teamgail.algos import PPOConfig, make_learner, train_iteration
from teamgail.algos import ppo as ppo_mod
from teamgail.envs.debug import make_relay
from teamgail.errors import TeamGailError
from teamgail.nn import CentralCritic, TeamPolicy

CFG = PPOConfig(rollout_steps=256, segments_per_minibatch=8, lr=3e-2, epochs=4)
"""A large lr, so the policy moves far within one iteration; 4 epochs × 4 minibatches = 16 steps."""
STEPS = CFG.epochs * (CFG.rollout_steps // CFG.segment_length) // CFG.segments_per_minibatch


def _learner(cfg: PPOConfig, seed: int = 0):
    env = make_relay(32, seed)
    gen = torch.Generator().manual_seed(seed)
    policy, critic = TeamPolicy(env.spec, 16, "concat", generator=gen), CentralCritic(env.spec, 16, generator=gen)
    return make_learner(env, policy, critic, cfg, seed)


def _kls_seen(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The approx KL of every gradient-free check before a step (made when a target is set), in order."""
    seen: list[float] = []
    real = ppo_mod.ppo_loss

    def recording(*args, **kwargs):
        loss, stats, mb = real(*args, **kwargs)
        if not torch.is_grad_enabled():  # the check, not the step's own (vmapped) forward pass
            seen.append(float(stats["approx_kl"]))
        return loss, stats, mb

    monkeypatch.setattr(ppo_mod, "ppo_loss", recording)
    return seen


def _params(learner) -> list[torch.Tensor]:
    return [p.detach().clone() for p in [*learner.policy.parameters(), *learner.critic.parameters()]]


def test_none_takes_every_step_and_an_unreached_target_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    free = _learner(CFG)
    assert train_iteration(free)["ppo_updates"] == STEPS
    seen = _kls_seen(monkeypatch)
    checked = _learner(dataclasses.replace(CFG, target_kl=1e9))
    stats = train_iteration(checked)
    assert stats["ppo_updates"] == STEPS == len(seen)
    assert seen[0] == pytest.approx(0.0, abs=1e-7)  # ratio 1 before any update
    assert max(seen) > 1e-3  # the policy did move, so a small target would have stopped it
    assert all(torch.equal(p, q) for p, q in zip(_params(free), _params(checked)))  # the checks are side-effect free


def test_the_epochs_stop_at_the_first_minibatch_over_the_target(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _kls_seen(monkeypatch)
    train_iteration(_learner(dataclasses.replace(CFG, target_kl=1e9)))
    free_kls = list(seen)
    target = sorted(free_kls)[len(free_kls) // 2]  # the median KL of an unstopped iteration: it stops midway
    first_over = next(i for i, kl in enumerate(free_kls) if kl > target)
    seen.clear()
    stopped = _learner(dataclasses.replace(CFG, target_kl=target))
    stats = train_iteration(stopped)
    # Same seed, same steps up to the stop: the KLs agree, the offending minibatch is the last one checked
    # and its step is not taken.
    assert seen == pytest.approx(free_kls[: first_over + 1], rel=1e-5, abs=1e-8)
    assert stats["ppo_updates"] == first_over < STEPS


def test_target_kl_must_be_positive_and_finite() -> None:
    for bad in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(TeamGailError, match="target_kl"):
            PPOConfig(target_kl=bad)
