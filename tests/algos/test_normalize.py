"""ReturnNormalizer against a naive computation: reset at episode ends, sample std, std 1 with < 2 samples."""

from __future__ import annotations

import numpy as np
import torch

from teamgail.algos.normalize import ReturnNormalizer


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
