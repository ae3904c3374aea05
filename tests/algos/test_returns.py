"""GAE against a naive per-element Python loop, with termination (no bootstrap) and truncation (bootstrap)."""

from __future__ import annotations

import torch
from torch import Tensor

from teamgail.algos.returns import gae, next_values


def naive_gae(
    r: Tensor, v: Tensor, last_v: Tensor, final_v: Tensor, term: Tensor, trunc: Tensor, gamma: float, lam: float
) -> tuple[Tensor, Tensor]:
    """Reference: one scalar at a time, straight from the definition."""
    t_len, n_env, n_ag = r.shape
    adv = torch.zeros_like(r)
    k_of = {}
    k = 0
    for t in range(t_len):
        for e in range(n_env):
            if trunc[t, e]:
                k_of[(t, e)] = k
                k += 1
    for e in range(n_env):
        for i in range(n_ag):
            a_next = 0.0
            for t in reversed(range(t_len)):
                if term[t, e]:
                    nxt, cont = 0.0, 0.0
                elif trunc[t, e]:
                    nxt, cont = float(final_v[k_of[(t, e)], i]), 0.0
                else:
                    nxt = float(v[t + 1, e, i]) if t + 1 < t_len else float(last_v[e, i])
                    cont = 1.0
                delta = float(r[t, e, i]) + gamma * nxt - float(v[t, e, i])
                a_next = delta + gamma * lam * cont * a_next
                adv[t, e, i] = a_next
    return adv, adv + v


def test_gae_matches_naive_loop_with_terminal_and_truncation() -> None:
    gen = torch.Generator().manual_seed(0)
    t_len, n_env, n_ag = 12, 5, 3
    r = torch.randn(t_len, n_env, n_ag, generator=gen, dtype=torch.float64)
    v = torch.randn(t_len, n_env, n_ag, generator=gen, dtype=torch.float64)
    last_v = torch.randn(n_env, n_ag, generator=gen, dtype=torch.float64)
    u = torch.rand(t_len, n_env, generator=gen)
    term, trunc = u < 0.15, (u >= 0.15) & (u < 0.3)
    trunc[-1, 0], term[-1, 1] = True, True  # both kinds at the rollout's last step too
    final_v = torch.randn(int(trunc.sum()), n_ag, generator=gen, dtype=torch.float64)
    for gamma, lam in [(0.99, 0.5), (0.9, 1.0), (0.95, 0.0)]:
        nv = next_values(v, last_v, trunc, final_v)
        adv, ret = gae(r, v, nv, term, trunc, gamma, lam)
        adv_ref, ret_ref = naive_gae(r, v, last_v, final_v, term, trunc, gamma, lam)
        torch.testing.assert_close(adv, adv_ref, atol=1e-12, rtol=0)
        torch.testing.assert_close(ret, ret_ref, atol=1e-12, rtol=0)


def test_gae_special_cases() -> None:
    # One step, terminated: A = r - V. Truncated: A = r + γ V(final) - V. λ = 1, no ends: Monte Carlo + bootstrap.
    r = torch.tensor([[[1.0]]])
    v = torch.tensor([[[0.5]]])
    yes, no = torch.tensor([[True]]), torch.tensor([[False]])
    adv, _ = gae(r, v, torch.tensor([[[2.0]]]), yes, no, 0.9, 0.5)
    assert torch.allclose(adv, torch.tensor(0.5))
    adv, _ = gae(r, v, torch.tensor([[[2.0]]]), no, yes, 0.9, 0.5)
    assert torch.allclose(adv, torch.tensor(1.0 + 0.9 * 2.0 - 0.5))
    r3 = torch.ones(3, 1, 1)
    v3 = torch.zeros(3, 1, 1)
    nv = next_values(v3, torch.full((1, 1), 10.0), torch.zeros(3, 1, dtype=torch.bool), torch.zeros(0, 1))
    adv, ret = gae(r3, v3, nv, torch.zeros(3, 1, dtype=torch.bool), torch.zeros(3, 1, dtype=torch.bool), 0.5, 1.0)
    assert torch.allclose(ret[0, 0, 0], torch.tensor(1 + 0.5 + 0.25 + 0.125 * 10))
