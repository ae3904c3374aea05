"""Absorbing states (DAC): the share of absorbing transitions, the learned logit's optimum, and no termination bias."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from teamgail.algos.returns import gae
from teamgail.discriminators.absorbing import AbsorbingState, absorbing_share
from teamgail.discriminators.rewards import log_d, logit
from teamgail.errors import TeamGailError

GAMMA = 0.9


def test_share_counts_one_absorbing_transition_per_terminated_step() -> None:
    terminated = torch.tensor([[False, True], [False, False], [True, False]])
    assert absorbing_share(terminated) == pytest.approx(2 / 8)
    assert absorbing_share(np.zeros(5, dtype=bool)) == 0.0 and absorbing_share(np.zeros(0, dtype=bool)) == 0.0


def test_fit_reaches_the_bce_optimum_and_an_untrained_one_stays_put() -> None:
    state = AbsorbingState(3, lr=0.05, gamma=GAMMA)
    stats = state.fit(share_expert=0.1, share_policy=0.05, n_steps=3000)
    # argmin f_E softplus(-b) + f_π softplus(b) is sigmoid(b) = f_E / (f_E + f_π) = 2/3.
    assert torch.sigmoid(state.logit).detach().numpy() == pytest.approx([2 / 3] * 3, abs=1e-3)
    assert stats["absorbing_logit"] == pytest.approx(math.log(2), abs=5e-3)
    frozen = AbsorbingState(3, lr=0.05, gamma=GAMMA, trainable=False)
    frozen.fit(0.1, 0.05, 100)
    assert torch.equal(frozen.logit.detach(), torch.zeros(3))


def _episode_return(length: int, absorbing: AbsorbingState | None) -> float:
    """Discounted return from the start of one terminated episode of constant reward log ½ per step."""
    rewards = torch.full((length, 1, 1), math.log(0.5))
    terminated = torch.zeros(length, 1, dtype=torch.bool)
    terminated[-1] = True
    if absorbing is not None:
        rewards = absorbing.add_to(rewards, terminated, log_d)
    zeros = torch.zeros_like(rewards)
    _, returns = gae(rewards, zeros, zeros, terminated, torch.zeros_like(terminated), GAMMA, lam=1.0)
    return float(returns[0, 0, 0])


def test_at_d_one_half_the_episode_length_no_longer_pays() -> None:
    # Plain log D: a constant cost per step, so the shorter episode has the higher return (the bias).
    assert _episode_return(3, None) > _episode_return(9, None) + 0.5
    # With s_a at D = ½ (logit 0) every episode is worth log ½ / (1 - γ), whatever its length.
    state = AbsorbingState(1, lr=1e-3, gamma=GAMMA)
    for length in (1, 3, 9):
        assert _episode_return(length, state) == pytest.approx(math.log(0.5) / (1 - GAMMA), rel=1e-5)


def test_terminal_reward_goes_to_terminated_steps_only_and_stays_finite() -> None:
    state = AbsorbingState(2, lr=1e-3, gamma=GAMMA)
    with torch.no_grad():
        state.logit.copy_(torch.tensor([-1e4, 3.0]))
    rewards = torch.zeros(3, 2, 2)
    terminated = torch.tensor([[True, False], [False, False], [False, True]])  # a truncated step earns nothing extra
    out = state.add_to(rewards, terminated, logit)
    bonus = GAMMA / (1 - GAMMA) * torch.tensor([-1e4, 3.0])
    assert torch.allclose(out[0, 0], bonus) and torch.allclose(out[2, 1], bonus)
    assert float(out[~terminated].abs().sum()) == 0.0
    assert bool(torch.isfinite(state.add_to(rewards, terminated, log_d)).all())


def test_state_round_trip_and_mismatch() -> None:
    a = AbsorbingState(2, lr=0.1, gamma=GAMMA)
    a.fit(0.2, 0.1, 5)
    b = AbsorbingState(2, lr=0.1, gamma=GAMMA)
    b.load_extra_state(a.extra_state())
    a.fit(0.2, 0.1, 3)
    b.fit(0.2, 0.1, 3)
    assert torch.equal(a.logit, b.logit)  # the optimiser's moments came along
    with pytest.raises(TeamGailError, match="does not match"):
        AbsorbingState(2, lr=0.1, gamma=GAMMA, trainable=False).load_extra_state(a.extra_state())
    with pytest.raises(TeamGailError, match="discount"):
        AbsorbingState(2, lr=0.1, gamma=1.0)
