"""ReturnNormalizer at its edges: the default γ, the std from exactly two returns, and the floor ε of the std."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.algos.normalize import ReturnNormalizer


def test_the_default_discount_is_the_thesis_gamma() -> None:
    assert ReturnNormalizer().gamma == 0.99  # Appendix A, Table 1
    norm = ReturnNormalizer()
    norm.update(torch.ones(2, 1, 1, dtype=torch.float64), torch.zeros(2, 1, dtype=torch.bool))
    assert float(norm.ret) == pytest.approx(1.99)  # G = γ·1 + 1


def test_two_returns_already_give_their_sample_std() -> None:
    norm = ReturnNormalizer(gamma=0.5)
    out = norm(torch.tensor([[[1.0, 4.0]]]), torch.zeros(1, 1, dtype=torch.bool))  # returns 1 and 4
    assert norm.count == 2
    assert norm.std == pytest.approx(np.std([1.0, 4.0], ddof=1))
    torch.testing.assert_close(out, torch.tensor([[[1.0, 4.0]]]) / np.std([1.0, 4.0], ddof=1))


def test_a_std_below_eps_is_floored_at_eps() -> None:
    norm = ReturnNormalizer(gamma=0.0)
    rewards = torch.tensor([[[1e-10, 3e-10]]], dtype=torch.float64)
    out = norm(rewards, torch.zeros(1, 1, dtype=torch.bool))
    assert norm.std < 1e-8
    torch.testing.assert_close(out, rewards / 1e-8)
