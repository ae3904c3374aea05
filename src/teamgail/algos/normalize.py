"""Reward scaling by the running std of the discounted return (DESIGN "Losses"; the reference never reset it).

For every (copy, agent) a discounted return ``G ← γ G + r`` is accumulated and reset to 0 after
the copy's episode ends; the std of all G seen so far (sample std, Chan's parallel update) scales
the rewards. No mean is subtracted: a per-step cost keeps its sign. With fewer than 2 returns seen
the std is 1.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor


class ReturnNormalizer:
    """Divides rewards [T, E, N] by the running std of their discounted return; state survives rollouts."""

    def __init__(self, gamma: float = 0.99, eps: float = 1e-8) -> None:
        self.gamma = gamma
        self.eps = eps
        self.count = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.ret: Tensor | None = None  # [E, N] running discounted return of the current episodes

    @property
    def std(self) -> float:
        """Sample std of the returns seen so far (1 with fewer than 2)."""
        if self.count < 2:
            return 1.0
        return math.sqrt(self.m2 / (self.count - 1))

    def update(self, rewards: Tensor, dones: Tensor) -> None:
        """Accumulate the returns of rewards [T, E, N] (done bool [T, E]: the episode ended at that step)."""
        if self.ret is None or self.ret.shape != rewards.shape[1:]:
            self.ret = torch.zeros(rewards.shape[1:], dtype=torch.float64)
        keep = (~dones).to(torch.float64).unsqueeze(-1)
        rets = torch.empty(rewards.shape, dtype=torch.float64)
        ret = self.ret
        for t in range(rewards.shape[0]):
            ret = self.gamma * ret + rewards[t].to(torch.float64)
            rets[t] = ret
            ret = ret * keep[t]
        self.ret = ret
        n = rets.numel()
        b_mean = rets.mean().item()
        b_m2 = ((rets - b_mean) ** 2).sum().item()
        total = self.count + n
        delta = b_mean - self.mean
        self.mean += delta * n / total
        self.m2 += b_m2 + delta**2 * self.count * n / total
        self.count = total

    def __call__(self, rewards: Tensor, dones: Tensor) -> Tensor:
        """Update with rewards [T, E, N], dones [T, E]; return the rewards divided by the updated std."""
        self.update(rewards, dones)
        return rewards / max(self.std, self.eps)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly (for checkpoints)."""
        return {
            "gamma": self.gamma,
            "count": self.count,
            "mean": self.mean,
            "m2": self.m2,
            "ret": None if self.ret is None else self.ret.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict``."""
        self.gamma = float(state["gamma"])
        self.count = int(state["count"])
        self.mean = float(state["mean"])
        self.m2 = float(state["m2"])
        self.ret = None if state["ret"] is None else state["ret"].clone()
