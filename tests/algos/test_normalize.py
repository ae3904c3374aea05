"""ReturnNormalizer against a naive computation: reset at episode ends, sample std, std 1 below 2 samples, per agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.algos.normalize import ReturnNormalizer
from teamgail.errors import TeamGailError


def naive_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    t_len, n_env, n_ag = rewards.shape
    out = np.zeros_like(rewards)
    for e in range(n_env):
        for i in range(n_ag):
            g = 0.0
            for t in range(t_len):
                g = gamma * g + rewards[t, e, i]
                out[t, e, i] = g
                if dones[t, e]:
                    g = 0.0
    return out


def test_matches_naive_over_several_calls() -> None:
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(30, 4, 2))
    dones = rng.random((30, 4)) < 0.2
    norm = ReturnNormalizer(gamma=0.9)
    outs = [norm(torch.from_numpy(rewards[a:b]), torch.from_numpy(dones[a:b])) for a, b in [(0, 7), (7, 20), (20, 30)]]
    rets = naive_returns(rewards, dones, 0.9)
    assert np.isclose(norm.std, rets.std(ddof=1), rtol=1e-10)
    # Each chunk is scaled by the std of every return seen up to and including that chunk (no mean shift).
    expected_last = rewards[20:30] / rets.std(ddof=1)
    np.testing.assert_allclose(outs[-1].numpy(), expected_last, rtol=1e-10)
    np.testing.assert_allclose(outs[0].numpy(), rewards[:7] / rets[:7].std(ddof=1), rtol=1e-10)


def test_accumulator_resets_at_episode_ends() -> None:
    norm = ReturnNormalizer(gamma=1.0)
    r = torch.ones(4, 1, 1)
    norm.update(r, torch.tensor([[False], [True], [False], [False]]))
    assert float(norm.ret) == 2.0  # 1+1 reset after step 1, then 1+1 again
    # The returns seen were 1, 2, 1, 2: sample std of that.
    assert np.isclose(norm.std, np.std([1, 2, 1, 2], ddof=1))


def test_std_is_one_with_fewer_than_two_samples() -> None:
    norm = ReturnNormalizer()
    assert norm.std == 1.0
    out = norm(torch.full((1, 1, 1), -3.0), torch.zeros(1, 1, dtype=torch.bool))
    assert norm.count == 1 and norm.std == 1.0 and float(out) == -3.0


def test_state_dict_round_trip() -> None:
    rng = np.random.default_rng(1)
    a, b = ReturnNormalizer(0.95), ReturnNormalizer(0.95)
    a(torch.from_numpy(rng.normal(size=(5, 2, 3))), torch.zeros(5, 2, dtype=torch.bool))
    b.load_state_dict(a.state_dict())
    r, d = torch.from_numpy(rng.normal(size=(5, 2, 3))), torch.from_numpy(rng.random((5, 2)) < 0.3)
    torch.testing.assert_close(a(r, d), b(r, d), atol=0, rtol=0)


def test_per_agent_scales_each_agent_by_its_own_returns_std() -> None:
    rng = np.random.default_rng(2)
    # Agents on very different scales: pooled, agent 1's std would swamp agent 0's.
    rewards = rng.normal(size=(25, 3, 2)) * np.array([0.1, 10.0])
    dones = rng.random((25, 3)) < 0.2
    norm = ReturnNormalizer(gamma=0.9, per_agent=True)
    norm(torch.from_numpy(rewards[:10]), torch.from_numpy(dones[:10]))
    out = norm(torch.from_numpy(rewards[10:]), torch.from_numpy(dones[10:]))
    rets = naive_returns(rewards, dones, 0.9)
    stds = rets.reshape(-1, 2).std(axis=0, ddof=1)
    assert norm.count == 75  # returns behind each agent's statistic
    np.testing.assert_allclose(norm.stds().numpy(), stds, rtol=1e-10)
    np.testing.assert_allclose(out.numpy(), rewards[10:] / stds, rtol=1e-10)
    assert np.isclose(norm.std, stds.mean())


def test_per_agent_state_round_trip_and_a_mode_mismatch_is_refused() -> None:
    rng = np.random.default_rng(3)
    a, b = ReturnNormalizer(0.95, per_agent=True), ReturnNormalizer(0.95, per_agent=True)
    a(torch.from_numpy(rng.normal(size=(5, 2, 3))), torch.zeros(5, 2, dtype=torch.bool))
    b.load_state_dict(a.state_dict())
    r, d = torch.from_numpy(rng.normal(size=(5, 2, 3))), torch.from_numpy(rng.random((5, 2)) < 0.3)
    torch.testing.assert_close(a(r, d), b(r, d), atol=0, rtol=0)
    with pytest.raises(TeamGailError, match="reward std is per agent"):
        ReturnNormalizer(0.95).load_state_dict(a.state_dict())


def test_a_checkpoint_from_before_the_option_loads_as_pooled() -> None:
    old = {"gamma": 0.99, "count": 6, "mean": 0.5, "m2": 3.0, "ret": torch.zeros(2, 3, dtype=torch.float64)}
    norm = ReturnNormalizer()
    norm.load_state_dict(old)
    assert norm.std == pytest.approx(np.sqrt(3.0 / 5))
    with pytest.raises(TeamGailError, match="reward std is pooled"):
        ReturnNormalizer(per_agent=True).load_state_dict(old)
