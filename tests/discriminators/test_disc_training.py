"""The shared trainer: BCE with logits (values, stability), learning on separable data, sampler, control kind."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from disc_helpers import TRAINED_KINDS, random_actions, random_obs

from teamgail.data.samplers import TransitionSampler
from teamgail.discriminators import (
    DiscriminatorTrainer,
    Transitions,
    discriminator_loss,
    make_discriminator,
    steps_per_rollout,
)
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


def _pool(
    spec: TeamSpec, size: int, shift: float, gen: torch.Generator
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Transitions whose observations are N(shift, 1) and whose actions are 0 (shift < 0) or uniform."""
    obs = {k: v + shift for k, v in random_obs(spec, (size,), gen).items()}
    actions = random_actions(spec, (size,), gen) if shift > 0 else torch.zeros(size, spec.n_agents, dtype=torch.long)
    return obs, actions


def test_loss_matches_the_per_agent_formula() -> None:
    gen = torch.Generator().manual_seed(0)
    le, lp = torch.randn(32, 4, generator=gen) * 3, torch.randn(32, 4, generator=gen) * 3
    naive = torch.stack(
        [-torch.log(torch.sigmoid(le[:, i])).mean() - torch.log(1 - torch.sigmoid(lp[:, i])).mean() for i in range(4)]
    ).mean()
    torch.testing.assert_close(discriminator_loss(le, lp), naive)


@pytest.mark.parametrize("scale", [100.0, 1e4, 1e30])
def test_loss_and_gradient_finite_when_saturated(scale: float) -> None:
    right = discriminator_loss(torch.full((4, 3), scale), torch.full((4, 3), -scale))
    assert 0.0 <= float(right) < 1e-30
    le = torch.full((4, 3), -scale, requires_grad=True)
    lp = torch.full((4, 3), scale, requires_grad=True)
    wrong = discriminator_loss(le, lp)
    wrong.backward()
    assert torch.isfinite(wrong) and wrong.detach().item() == pytest.approx(2 * scale, rel=1e-6)
    assert torch.isfinite(le.grad).all() and torch.isfinite(lp.grad).all()
    assert (le.grad < 0).all() and (lp.grad > 0).all()  # push expert up, policy down


@pytest.mark.parametrize("kind", TRAINED_KINDS)
def test_loss_decreases_on_separable_data(kind: str, hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(1)
    disc = make_discriminator(kind, hetero, hidden=32, generator=gen)
    trainer = DiscriminatorTrainer(disc, lr=3e-3)
    policy = TransitionSampler(*_pool(hetero, 512, -0.5, gen), gen)
    expert = TransitionSampler(*_pool(hetero, 512, 0.5, gen), gen)
    first = trainer.train(policy, expert, n_steps=2, batch=64)
    trainer.train(policy, expert, n_steps=40, batch=64)
    last = trainer.train(policy, expert, n_steps=4, batch=64)
    assert last["disc_loss"] < 0.3 * first["disc_loss"], (first, last)
    assert last["disc_acc_expert"] > 0.95 and last["disc_acc_policy"] > 0.95
    assert last["disc_logit_expert"] > 0 > last["disc_logit_policy"]
    assert last["disc_steps"] == 4


def test_step_stats_from_known_logits(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(2)
    disc = make_discriminator("central", hetero, hidden=8, generator=gen)
    trainer = DiscriminatorTrainer(disc, lr=1e-3)
    batch = Transitions(random_obs(hetero, (16,), gen), random_actions(hetero, (16,), gen))
    with torch.no_grad():
        logit = disc(*batch)
    stats = trainer.step(batch, batch)  # the same data on both sides: accuracies sum to 1
    assert float(stats["disc_acc_expert"] + stats["disc_acc_policy"]) == pytest.approx(1.0)
    assert float(stats["disc_logit_expert"]) == pytest.approx(float(logit.mean()), abs=1e-6)
    assert float(stats["disc_loss"]) == pytest.approx(float(discriminator_loss(logit, logit)), abs=1e-6)


def test_one_step_changes_only_the_discriminator(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(3)
    disc = make_discriminator("mixed", hetero, hidden=8, generator=gen)
    before = [p.detach().clone() for p in disc.parameters()]
    trainer = DiscriminatorTrainer(disc, lr=1e-2)
    trainer.step(_pool(hetero, 32, -0.5, gen), _pool(hetero, 32, 0.5, gen))
    assert all(not torch.equal(b, p) for b, p in zip(before, disc.parameters()))


def test_steps_per_rollout() -> None:
    assert steps_per_rollout(4096) == 32
    assert steps_per_rollout(100) == 1


def test_control_kind_never_trains_and_needs_no_demos(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(4)
    disc = make_discriminator("control", hetero, hidden=8, generator=gen)
    assert not disc.trainable
    before = [p.detach().clone() for p in disc.parameters()]
    trainer = DiscriminatorTrainer(disc, lr=1e-3)
    stats = trainer.train(TransitionSampler(*_pool(hetero, 64, 0.0, gen), gen), None, n_steps=5)
    assert stats["disc_steps"] == 0 and "disc_logit_policy" in stats
    assert all(torch.equal(b, p) for b, p in zip(before, disc.parameters()))
    with pytest.raises(TeamGailError):
        trainer.step(_pool(hetero, 4, 0.0, gen), _pool(hetero, 4, 0.0, gen))


def test_trained_kind_requires_demos_and_positive_lr(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(5)
    disc = make_discriminator("local", hetero, hidden=8, generator=gen)
    with pytest.raises(TeamGailError):
        DiscriminatorTrainer(disc, lr=0.0)
    trainer = DiscriminatorTrainer(disc, lr=1e-3)
    with pytest.raises(TeamGailError):
        trainer.train(TransitionSampler(*_pool(hetero, 8, 0.0, gen), gen), None, n_steps=1)


def test_bce_is_binary_cross_entropy_on_probabilities() -> None:
    le, lp = torch.tensor([[0.3, -1.2]]), torch.tensor([[2.0, 0.1]])
    bce = F.binary_cross_entropy(torch.sigmoid(le), torch.ones_like(le)) + F.binary_cross_entropy(
        torch.sigmoid(lp), torch.zeros_like(lp)
    )
    torch.testing.assert_close(discriminator_loss(le, lp), bce)
