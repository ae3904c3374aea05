"""Generalised advantage estimation (GAE, Schulman et al. 2016), pure tensor maths with no model or env in sight.

Termination and truncation are different (DESIGN "Known pitfalls"): after a terminated step the
episode has no future (no bootstrap); after a truncated step (time limit) the future is estimated
by the critic's value of the final observation, which the caller puts in ``next_values``.
"""

from __future__ import annotations

import torch
from torch import Tensor


def next_values(values: Tensor, last_values: Tensor, truncated: Tensor, final_values: Tensor) -> Tensor:
    """Value of the state that follows each step, [T, E, N].

    values [T, E, N]: V of the stored observations; last_values [E, N]: V of the observation after
    the last step; truncated bool [T, E]; final_values [K, N]: V of the final observations of the K
    truncated (t, e) pairs in row-major order (``truncated.nonzero()``). Entries after terminated
    steps are left as they are; ``gae`` ignores them.
    """
    nv = torch.cat([values[1:], last_values.unsqueeze(0)], dim=0)
    nv[truncated] = final_values.to(nv.dtype)
    return nv


def gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    truncated: Tensor,
    gamma: float = 0.99,
    lam: float = 0.5,
) -> tuple[Tensor, Tensor]:
    """Advantages and returns [T, E, N] from rewards, values, next_values [T, E, N] and terminated, truncated [T, E].

    δ_t = r_t + γ (1 - term_t) V_next_t - V_t ;  A_t = δ_t + γ λ (1 - done_t) A_{t+1} with done = term | trunc.
    Returns are A + V (the value targets).
    """
    not_term = (~terminated).to(rewards.dtype).unsqueeze(-1)
    not_done = (~(terminated | truncated)).to(rewards.dtype).unsqueeze(-1)
    delta = rewards + gamma * not_term * next_values - values
    carry = gamma * lam * not_done
    adv = torch.empty_like(rewards)
    acc = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        acc = delta[t] + carry[t] * acc
        adv[t] = acc
    return adv, adv + values
