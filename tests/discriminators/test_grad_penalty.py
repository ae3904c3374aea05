"""The discriminator's gradient penalty: its formula against Jacobians, its weight in L_D, its draws, its program."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from disc_helpers import TRAINED_KINDS, hetero_spec, random_actions, random_obs
from torch.autograd.functional import jacobian

from teamgail.algos import imitation as imitation_mod
from teamgail.algos import step as step_mod
from teamgail.discriminators import DiscriminatorLoss, DiscriminatorTrainer, make_discriminator
from teamgail.discriminators.base import gradient_penalty
from teamgail.errors import TeamGailError


def _batches(seed: int, b: int = 6) -> tuple[tuple, tuple]:
    spec, gen = hetero_spec(), torch.Generator().manual_seed(seed)
    policy = (random_obs(spec, (b,), gen), random_actions(spec, (b,), gen))
    expert = ({k: v + 1.0 for k, v in random_obs(spec, (b,), gen).items()}, random_actions(spec, (b,), gen))
    return policy, expert


def _naive_penalty(disc: torch.nn.Module, expert: tuple, policy: tuple, mix: torch.Tensor) -> torch.Tensor:
    """(‖∂ℓ_r/∂x_r‖ − 1)² averaged over every row r of every transition, each gradient read off the full Jacobian."""
    fe, fp = disc.features(*expert), disc.features(*policy)
    terms = []
    for key in fe:
        u = mix[:, None, None]
        point = (u * fe[key] + (1 - u) * fp[key]).detach()

        def rows_of(x: torch.Tensor, key: str = key, point: torch.Tensor = point) -> torch.Tensor:
            return disc.row_logits({k: (x if k == key else v) for k, v in {**fe, key: point}.items()})[key]

        jac = jacobian(rows_of, point, create_graph=True)  # [B, R, B, R, F]
        b, r = point.shape[:2]
        for i in range(b):
            for j in range(r):
                own = jac[i, j, i, j]
                others = jac[i, j].clone()
                others[i, j] = 0
                assert float(others.abs().max()) == 0.0  # a logit depends on its own row alone
                terms.append((torch.linalg.vector_norm(own) - 1.0) ** 2)
    return torch.stack(terms).mean()


@pytest.mark.parametrize("kind", TRAINED_KINDS)
def test_the_penalty_is_the_mean_squared_distance_of_each_rows_gradient_norm_from_one(kind: str) -> None:
    disc = make_discriminator(kind, hetero_spec(), 16, torch.Generator().manual_seed(1))
    policy, expert = _batches(2)
    mix = torch.rand(6, generator=torch.Generator().manual_seed(3))
    ours = gradient_penalty(disc, disc.features(*expert), disc.features(*policy), mix)
    torch.testing.assert_close(ours, _naive_penalty(disc, expert, policy, mix))
    # The interpolation runs from the policy's inputs (u = 0) to the expert's (u = 1), not outside them.
    ends = [gradient_penalty(disc, disc.features(*expert), disc.features(*policy), torch.full((6,), u)) for u in (0, 1)]
    for u, end in zip((0, 1), ends):
        side = policy if u == 0 else expert
        torch.testing.assert_close(end, _naive_penalty(disc, side, side, torch.full((6,), 0.5)))


@pytest.mark.parametrize("kind", TRAINED_KINDS)
def test_the_loss_adds_the_weighted_penalty_and_its_gradient(kind: str) -> None:
    disc = make_discriminator(kind, hetero_spec(), 16, torch.Generator().manual_seed(4))
    policy, expert = _batches(5)
    mix = torch.rand(6, generator=torch.Generator().manual_seed(6))
    loss, stats = DiscriminatorLoss(disc, 10.0)(*policy, *expert, mix)
    l_e, l_p = disc(*expert), disc(*policy)
    bce = F.softplus(-l_e).mean() + F.softplus(l_p).mean()
    naive = _naive_penalty(disc, expert, policy, mix)
    want = bce + 10.0 * naive
    torch.testing.assert_close(loss, want)
    torch.testing.assert_close(stats["disc_grad_penalty"], naive.detach())
    torch.testing.assert_close(stats["disc_loss"], bce.detach())  # the logged L_D stays the thesis' BCE
    grads = torch.autograd.grad(loss, list(disc.parameters()), allow_unused=True)
    wants = torch.autograd.grad(want, list(disc.parameters()), allow_unused=True)
    for g, w in zip(grads, wants):  # the penalty's own gradient reaches the weights (not detached)
        torch.testing.assert_close(torch.zeros(()) if g is None else g, torch.zeros(()) if w is None else w)
    plain, plain_stats = DiscriminatorLoss(disc)(*policy, *expert)
    torch.testing.assert_close(plain, bce)
    assert "disc_grad_penalty" not in plain_stats


def test_a_penalty_needs_its_weights_a_generator_and_a_non_negative_weight() -> None:
    disc = make_discriminator("mixed", hetero_spec(), 16, torch.Generator().manual_seed(7))
    policy, expert = _batches(8)
    with pytest.raises(TeamGailError, match="interpolation weights"):
        DiscriminatorLoss(disc, 1.0)(*policy, *expert)
    with pytest.raises(TeamGailError, match="≥ 0"):
        DiscriminatorLoss(disc, -1.0)
    with pytest.raises(TeamGailError, match="generator"):
        DiscriminatorTrainer(disc, 1e-3, grad_penalty=1.0)


class _Pool:
    def __init__(self, batch: tuple) -> None:
        self.batch = batch

    def __call__(self, n: int) -> tuple:
        return self.batch


def test_the_trainer_draws_a_weight_per_pair_from_its_generator_and_logs_the_penalty() -> None:
    spec = hetero_spec()
    policy, expert = _batches(9)
    disc = make_discriminator("mixed", spec, 16, torch.Generator().manual_seed(10))
    ref = copy.deepcopy(disc)
    trainer = DiscriminatorTrainer(disc, 1e-2, 10.0, torch.Generator().manual_seed(11))
    stats = trainer.train(_Pool(policy), _Pool(expert), 2, 6)
    assert stats["disc_grad_penalty"] > 0 and stats["disc_steps"] == 2.0
    # The same two steps by hand: u ~ U(0, 1) per pair from the same generator, Adam on BCE + 10·GP.
    gen, opt = torch.Generator().manual_seed(11), torch.optim.Adam(ref.parameters(), lr=1e-2)
    for _ in range(2):
        loss, _ = DiscriminatorLoss(ref, 10.0)(*policy, *expert, torch.rand(6, generator=gen))
        opt.zero_grad()
        loss.backward()
        opt.step()
    for p, q in zip(disc.parameters(), ref.parameters()):
        torch.testing.assert_close(p, q)


@pytest.mark.parametrize("kind", ["mixed", "central"])
def test_the_functional_program_takes_the_same_penalised_steps(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # The vmapped functional program torch.compile compiles, run as traced Python (no compiler, to stay fast).
    monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    spec = hetero_spec()
    policy, expert = _batches(12)
    disc = make_discriminator(kind, spec, 16, torch.Generator().manual_seed(13))
    eager = DiscriminatorTrainer(copy.deepcopy(disc), 1e-2, 10.0, torch.Generator().manual_seed(14))
    program_trainer = DiscriminatorTrainer(disc, 1e-2, 10.0, torch.Generator().manual_seed(14))
    want = eager.train(_Pool(policy), _Pool(expert), 3, 6)
    with imitation_mod.DiscriminatorProgram(program_trainer, compile=True, device="cpu") as program:
        got = program_trainer.train(_Pool(policy), _Pool(expert), 3, 6, step=program)
    assert got.keys() == want.keys()
    for key in want:
        assert got[key] == pytest.approx(want[key], rel=1e-4, abs=1e-6), key
    for p, q in zip(disc.parameters(), eager.disc.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("kind", TRAINED_KINDS)
def test_logits_of_rollout_shaped_batches_equal_those_of_the_flat_batch(kind: str) -> None:
    # Rewards score whole rollouts [T, E, ...] at once (imitation_reward): the row logits join along the agents.
    spec, gen = hetero_spec(), torch.Generator().manual_seed(15)
    disc = make_discriminator(kind, spec, 16, torch.Generator().manual_seed(16))
    obs, actions = random_obs(spec, (3, 4), gen), random_actions(spec, (3, 4), gen)
    flat = disc({k: v.flatten(0, 1) for k, v in obs.items()}, actions.flatten(0, 1))
    torch.testing.assert_close(disc(obs, actions), flat.reshape(3, 4, spec.n_agents))
