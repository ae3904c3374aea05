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
