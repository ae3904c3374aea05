"""Absorbing states (DAC) by formula: the share, the absorbing part of L_D and its Adam steps, the terminal reward."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from teamgail.discriminators.absorbing import AbsorbingState, absorbing_share
from teamgail.discriminators.rewards import log_d, logit


def test_share_is_k_over_t_plus_k() -> None:
    term = np.zeros((6, 4), dtype=bool)
    term[1, 2] = term[5, 0] = term[3, 3] = True
    assert absorbing_share(term) == pytest.approx(3 / (24 + 3))
    assert absorbing_share(torch.from_numpy(term)) == pytest.approx(3 / 27)
    assert absorbing_share(np.zeros(0, dtype=bool)) == 0.0
    assert absorbing_share(np.ones(5, dtype=bool)) == pytest.approx(0.5)


def test_fit_is_adam_on_the_weighted_softplus_loss() -> None:
    state = AbsorbingState(3, lr=0.1, gamma=0.9)
    with torch.no_grad():
        state.logit.copy_(torch.tensor([0.5, -1.0, 2.0]))
    b = state.logit.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([b], lr=0.1)
    f_e, f_p = 0.3, 0.1
    want_loss = (f_e * F.softplus(-b) + f_p * F.softplus(b)).mean()
    assert float(state.loss(f_e, f_p)) == pytest.approx(float(want_loss))
    stats = state.fit(f_e, f_p, 4)
    for _ in range(4):
        loss = (f_e * F.softplus(-b) + f_p * F.softplus(b)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.testing.assert_close(state.logit.detach(), b.detach(), rtol=1e-6, atol=1e-7)
    assert stats == {
        "absorbing_logit": pytest.approx(float(b.mean())),
        "absorbing_share_policy": f_p,
        "absorbing_share_expert": f_e,
    }
    frozen = AbsorbingState(3, lr=0.1, gamma=0.9, trainable=False)
    frozen.fit(f_e, f_p, 4)
    assert torch.equal(frozen.logit.detach(), torch.zeros(3))


@pytest.mark.parametrize("transform", [log_d, logit])
def test_terminal_reward_is_the_discounted_absorbing_reward_at_terminated_steps(transform) -> None:
    state = AbsorbingState(2, lr=0.1, gamma=0.8)
    with torch.no_grad():
        state.logit.copy_(torch.tensor([1.5, -0.5]))
    bonus = state.terminal_reward(transform)
    torch.testing.assert_close(bonus, 0.8 / 0.2 * transform(torch.tensor([1.5, -0.5])))
    assert not bonus.requires_grad
    rewards = torch.randn(4, 3, 2, dtype=torch.float64)
    term = torch.zeros(4, 3, dtype=torch.bool)
    term[2, 1] = True
    out = state.add_to(rewards, term, transform)
    assert out.dtype == torch.float64
    want = rewards.clone()
    want[2, 1] += bonus.double()
    torch.testing.assert_close(out, want)


def test_a_zero_discount_is_allowed_and_gives_no_terminal_reward() -> None:
    state = AbsorbingState(2, lr=0.1, gamma=0.0)
    assert torch.equal(state.terminal_reward(log_d), torch.zeros(2))


def test_extra_state_holds_detached_copies_and_no_optimiser_when_untrained() -> None:
    state = AbsorbingState(2, lr=0.1, gamma=0.9)
    saved = state.extra_state()
    assert not saved["logit"].requires_grad and saved["optimizer"] is not None
    assert AbsorbingState(2, lr=0.1, gamma=0.9, trainable=False).extra_state()["optimizer"] is None
