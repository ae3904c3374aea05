"""PPO and the trainer: the extra-loss hook, reward functions, determinism, and learning on the relay task."""

from __future__ import annotations

import torch
from torch import nn

from teamgail.algos import Minibatch, PPOConfig, make_learner, train_iteration
from teamgail.algos.rollout import RolloutBuffer
from teamgail.envs.debug import make_relay
from teamgail.nn import CentralCritic, TeamPolicy

CFG = PPOConfig(rollout_steps=256, segments_per_minibatch=8, lr=3e-3)


def _models(comm: str, seed: int, hidden: int = 16) -> tuple:
    env = make_relay(32, seed)
    gen = torch.Generator().manual_seed(seed)
    return env, TeamPolicy(env.spec, hidden, comm, generator=gen), CentralCritic(env.spec, hidden, generator=gen)


class _MessageNorm:
    """An ExtraLoss: 10·mean m² on the minibatch's own forward pass, with a trainable scale module of its own."""

    def __init__(self) -> None:
        self.scale = nn.Linear(1, 1, bias=False)
        self.seen: list[Minibatch] = []
        self.advanced = 0

    def modules(self) -> dict[str, nn.Module]:
        return {"scale": self.scale}

    def batch(self) -> torch.Tensor:
        return torch.ones(1, 1)

    def loss(self, policy, modules, mb, batch):
        self.seen.append(mb)
        assert mb.out is not None
        loss = 10.0 * mb.out.messages.pow(2).mean() * modules["scale"](batch).squeeze().pow(2)
        return loss, {"_handed_back": torch.ones(3)}

    def advance(self, stats) -> None:
        assert stats["_handed_back"].shape == (3,)
        self.advanced += 1


def test_extra_loss_runs_per_minibatch_on_the_shared_forward_and_trains() -> None:
    env, policy, critic = _models("concat", 0)
    extra = _MessageNorm()
    learner = make_learner(env, policy, critic, CFG, 0, extra_modules=(extra.scale,))
    before = float(learner.policy.groups["speaker"].sets[0].enc.weight.detach().norm())
    scale_before = float(extra.scale.weight.detach())
    stats = train_iteration(learner, extra_loss=extra)
    n_segments = 256 // CFG.segment_length
    assert len(extra.seen) == extra.advanced == CFG.epochs * n_segments // CFG.segments_per_minibatch
    assert extra.seen[0].out.logits.shape == (CFG.segment_length, 8, 2, 2)
    assert "extra_loss" in stats and "_handed_back" not in stats
    assert float(learner.policy.groups["speaker"].sets[0].enc.weight.detach().norm()) != before
    assert float(extra.scale.weight.detach()) != scale_before  # the extra term's own module is optimised too


def test_reward_function_replaces_the_env_reward() -> None:
    env, policy, critic = _models("concat", 1)
    calls: list[RolloutBuffer] = []

    def zero_reward(buf: RolloutBuffer) -> torch.Tensor:
        calls.append(buf)
        assert not torch.is_grad_enabled()
        return torch.zeros_like(buf.rewards)

    learner = make_learner(env, policy, critic, CFG, 1)
    stats = train_iteration(learner, reward_fn=zero_reward)
    assert len(calls) == 1 and stats["env_reward"] > 0.0
    norm = learner.normalizer
    assert norm.count == 256 * 2 and norm.mean == 0.0 and norm.m2 == 0.0  # it saw only the zero rewards


def _train(models: tuple, iterations: int, seed: int) -> list[dict[str, float]]:
    """Each iteration's stats of a fresh env-reward run of ``models`` (env, policy, critic)."""
    learner = make_learner(*models, CFG, seed)
    return [train_iteration(learner) for _ in range(iterations)]


def test_training_is_deterministic_for_a_seed() -> None:
    runs = [_train(_models("attention", 2), 2, seed=2) for _ in range(2)]
    for a, b in zip(*runs):
        assert {k: v for k, v in a.items() if not k.startswith("time")} == {
            k: v for k, v in b.items() if not k.startswith("time")
        }


def test_relay_is_solved_with_communication_and_not_without() -> None:
    # Chance is exactly 0.5 without a channel (the listener's input does not depend on the symbol).
    with_comm = [h["env_reward"] for h in _train(_models("concat", 3), 12, seed=3)[-2:]]
    without = [h["env_reward"] for h in _train(_models("none", 3), 12, seed=3)[-3:]]
    assert sum(with_comm) / 2 > 0.9
    assert abs(sum(without) / 3 - 0.5) < 0.1
