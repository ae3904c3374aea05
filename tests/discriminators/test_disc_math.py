"""The discriminator's Adam steps against torch's own loop on the BCE formula, step after step."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from disc_helpers import hetero_spec, random_actions, random_obs

from teamgail.discriminators import DiscriminatorTrainer, make_discriminator


class _Pool:
    """A sampler that hands out fixed batches in turn (both trainers see the same data)."""

    def __init__(self, batches: list) -> None:
        self.batches, self.i = batches, 0

    def __call__(self, batch: int):
        out = self.batches[self.i % len(self.batches)]
        self.i += 1
        return out


@pytest.mark.parametrize("kind", ["mixed", "central"])
def test_steps_equal_a_plain_adam_loop_on_softplus_bce(kind: str) -> None:
    spec = hetero_spec()
    gen = torch.Generator().manual_seed(0)
    disc = make_discriminator(kind, spec, 16, torch.Generator().manual_seed(1))
    ref = copy.deepcopy(disc)
    trainer = DiscriminatorTrainer(disc, 3e-2)
    ref_opt = torch.optim.Adam(ref.parameters(), lr=3e-2)
    batches = [(random_obs(spec, (8,), gen), random_actions(spec, (8,), gen)) for _ in range(6)]
    policy, expert = _Pool(batches[:3]), _Pool([(o, a) for o, a in batches[3:]])
    stats = trainer.train(policy, expert, 3, 8)
    losses = []
    for i in range(3):
        l_e, l_p = ref(*batches[3 + i]), ref(*batches[i])
        loss = F.softplus(-l_e).mean() + F.softplus(l_p).mean()
        ref_opt.zero_grad()
        loss.backward()
        ref_opt.step()
        losses.append(float(loss))
    for p, q in zip(disc.parameters(), ref.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    assert stats["disc_steps"] == 3.0
    assert stats["disc_loss"] == pytest.approx(sum(losses) / 3, rel=1e-5)


def test_the_head_mlp_is_linear_relu_linear_relu_linear() -> None:
    from teamgail.discriminators.base import mlp

    net = mlp(5, 7, 2)
    x = torch.randn(3, 5, generator=torch.Generator().manual_seed(2))
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in lin] == [(5, 7), (7, 7), (7, 2)]
    want = lin[2](torch.relu(lin[1](torch.relu(lin[0](x)))))
    torch.testing.assert_close(net(x), want)
    assert mlp(4, 3)[-1].out_features == 1  # one logit by default


def test_stats_are_detached_exact_rates_and_means() -> None:
    from teamgail.discriminators.base import _stats

    logits_expert = torch.tensor([-1.0, 0.0, 0.5, 2.0], requires_grad=True)
    logits_policy = torch.tensor([-2.0, 0.0, 0.5, 3.0], requires_grad=True)
    loss = (logits_expert * logits_policy).sum()
    stats = _stats(loss, logits_expert, logits_policy)
    assert not any(v.requires_grad for v in stats.values())
    assert float(stats["disc_acc_expert"]) == 0.5  # ℓ > 0 (0 itself is not "expert")
    assert float(stats["disc_acc_policy"]) == 0.25  # ℓ < 0
    assert float(stats["disc_logit_expert"]) == pytest.approx(0.375)
    assert float(stats["disc_logit_policy"]) == pytest.approx(0.375)
    assert float(stats["disc_loss"]) == float(loss)


def test_trainer_defaults_and_its_one_step_mean() -> None:
    from teamgail.discriminators import steps_per_rollout

    spec = hetero_spec()
    gen = torch.Generator().manual_seed(3)
    disc = make_discriminator("mixed", spec, 8, gen)
    trainer = DiscriminatorTrainer(disc, 1e-3)
    sizes: list[int] = []

    def sampler(batch: int):
        sizes.append(batch)
        return random_obs(spec, (batch,), gen), random_actions(spec, (batch,), gen)

    before = copy.deepcopy(disc)
    stats = trainer.train(sampler, sampler, 1)
    assert sizes == [128, 128]  # the thesis' 128 policy + 128 expert transitions per step
    assert stats["disc_steps"] == 1.0 and stats["disc_loss"] > 0
    with torch.no_grad():
        assert any(not torch.equal(p, q) for p, q in zip(disc.parameters(), before.parameters()))
    assert steps_per_rollout(300, 128) == 2 and isinstance(steps_per_rollout(256, 128), int)


def test_a_one_step_train_reports_that_steps_loss() -> None:
    spec = hetero_spec()
    gen = torch.Generator().manual_seed(4)
    disc = make_discriminator("local", spec, 8, torch.Generator().manual_seed(5))
    ref = copy.deepcopy(disc)
    batch = [(random_obs(spec, (6,), gen), random_actions(spec, (6,), gen)) for _ in range(2)]
    stats = DiscriminatorTrainer(disc, 1e-2).train(_Pool(batch[:1]), _Pool(batch[1:]), 1, 6)
    with torch.no_grad():
        want = F.softplus(-ref(*batch[1])).mean() + F.softplus(ref(*batch[0])).mean()
    assert stats["disc_loss"] == pytest.approx(float(want), rel=1e-6)


def test_no_optimiser_for_an_untrainable_discriminator_and_the_logit_sign() -> None:
    spec = hetero_spec()
    disc = make_discriminator("mixed", spec, 8, torch.Generator().manual_seed(6))
    assert disc.logits_expert_is_high
    disc.trainable = False  # its parameters still require grad: the flag alone decides
    assert DiscriminatorTrainer(disc, 1e-3).optimizer is None
    control = make_discriminator("control", spec, 8, torch.Generator().manual_seed(6))
    gen = torch.Generator().manual_seed(7)
    pool = [(random_obs(spec, (5,), gen), random_actions(spec, (5,), gen))]
    stats = DiscriminatorTrainer(control, 1e-3).train(_Pool(pool), None, 3, 5)
    with torch.no_grad():
        assert stats == {"disc_steps": 0.0, "disc_logit_policy": pytest.approx(float(control(*pool[0]).mean()))}


def test_mixed_default_width_and_its_index_is_not_checkpointed() -> None:
    from teamgail.discriminators.mixed import MixedDiscriminator

    disc = MixedDiscriminator(hetero_spec())  # its own hidden default: DESIGN's MLP 64-64
    assert all(m.out_features == 64 for mlp in disc.mlps.values() for m in list(mlp)[:-1] if hasattr(m, "out_features"))
    assert not any("_idx_" in k for k in disc.state_dict())  # rebuilt from the spec, never loaded from a file


def test_the_loss_module_of_the_compiled_step_is_softplus_bce_with_the_trainers_stats() -> None:
    from teamgail.discriminators import DiscriminatorLoss
    from teamgail.discriminators.base import _stats

    spec = hetero_spec()
    gen = torch.Generator().manual_seed(3)
    disc = make_discriminator("mixed", spec, 16, torch.Generator().manual_seed(4))
    policy = (random_obs(spec, (8,), gen), random_actions(spec, (8,), gen))
    expert = (random_obs(spec, (8,), gen), random_actions(spec, (8,), gen))
    loss, stats = DiscriminatorLoss(disc)(*policy, *expert)
    l_e, l_p = disc(*expert), disc(*policy)
    want = F.softplus(-l_e).mean() + F.softplus(l_p).mean()  # expert high: target 1 for the expert's side
    torch.testing.assert_close(loss, want)
    loss.backward()  # the loss carries the gradient into the discriminator
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in disc.parameters())
    for key, value in _stats(want, l_e, l_p).items():
        torch.testing.assert_close(stats[key], value, msg=key)


def test_train_takes_the_step_it_is_given_in_place_of_its_own() -> None:
    spec = hetero_spec()
    gen = torch.Generator().manual_seed(5)
    disc = make_discriminator("mixed", spec, 16, torch.Generator().manual_seed(6))
    before = [p.detach().clone() for p in disc.parameters()]
    trainer = DiscriminatorTrainer(disc, 3e-2)
    batches = [(random_obs(spec, (8,), gen), random_actions(spec, (8,), gen)) for _ in range(2)]
    seen: list[tuple] = []

    def step(policy_batch: tuple, expert_batch: tuple, mix: torch.Tensor | None) -> dict[str, torch.Tensor]:
        assert mix is None  # no gradient penalty: no interpolation weights drawn
        seen.append((policy_batch, expert_batch))
        return {"disc_loss": torch.tensor(0.25)}

    stats = trainer.train(_Pool(batches[:1]), _Pool(batches[1:]), 3, 8, step=step)
    assert len(seen) == 3 and seen[0][0] is batches[0] and seen[0][1] is batches[1]
    assert stats["disc_loss"] == 0.25 and stats["disc_steps"] == 3.0
    assert all(torch.equal(p, q) for p, q in zip(disc.parameters(), before))  # its own step never ran


def test_one_hot_actions_are_exact_per_class() -> None:
    from teamgail.discriminators.base import one_hot_actions

    spec = hetero_spec()
    actions = random_actions(spec, (5,), torch.Generator().manual_seed(7))
    out = one_hot_actions(spec, actions, torch.float32)
    for c in spec.classes:
        want = F.one_hot(actions[..., spec.class_slices[c.name]], c.n_actions).float()
        assert torch.equal(out[c.name], want), c.name
