"""Reward scaling by the running std of the discounted return (DESIGN "Losses"; the reference never reset it).

For every (copy, agent) a discounted return ``G ← γ G + r`` is accumulated and reset to 0 after
the copy's episode ends; the std of the G seen so far (sample std, Chan's parallel update) scales
the rewards: one std over every agent's returns (``per_agent=False``, the default) or one per
agent (``per_agent=True``, as the reference code keeps a running moment per agent id). No mean is
subtracted: a per-step cost keeps its sign. With fewer than 2 returns seen the std is 1.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from teamgail.errors import TeamGailError


class ReturnNormalizer:
    """Divides rewards [T, E, N] by the running std of their discounted return; state survives rollouts.

    ``mean`` and ``m2`` are float64 tensors of shape [] (pooled) or [N] (``per_agent``); ``count`` is
    the number of returns behind each of them.
    """

    def __init__(self, gamma: float = 0.99, eps: float = 1e-8, per_agent: bool = False) -> None:
        self.gamma = gamma
        self.eps = eps
        self.per_agent = per_agent
        self.count = 0
        self.mean = torch.zeros((), dtype=torch.float64)
        self.m2 = torch.zeros((), dtype=torch.float64)
        self.ret: Tensor | None = None  # [E, N] running discounted return of the current episodes

    def stds(self) -> Tensor:
        """Sample std of the returns seen so far, [] pooled or [N] per agent (ones with fewer than 2)."""
        if self.count < 2:
            return torch.ones_like(self.m2)
        return (self.m2 / (self.count - 1)).sqrt()

    @property
    def std(self) -> float:
        """The pooled std, or the mean of the agents' stds (the figure a run logs as ``reward_std``)."""
        return float(self.stds().mean())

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
        # Pooled: one statistic over (T, E, N); per agent: one per agent over (T, E).
        dims = (0, 1) if self.per_agent else tuple(range(rets.dim()))
        b_mean = rets.mean(dim=dims)
        n = rets.numel() // b_mean.numel()  # returns behind each statistic
        b_m2 = ((rets - b_mean) ** 2).sum(dim=dims)
        total = self.count + n
        delta = b_mean - self.mean
        self.mean = self.mean + delta * n / total
        self.m2 = self.m2 + b_m2 + delta**2 * self.count * n / total
        self.count = total

    def __call__(self, rewards: Tensor, dones: Tensor) -> Tensor:
        """Update with rewards [T, E, N], dones [T, E]; return the rewards divided by the updated std(s)."""
        self.update(rewards, dones)
        return rewards / self.stds().clamp(min=self.eps).to(rewards.dtype)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly (for checkpoints)."""
        return {
            "gamma": self.gamma,
            "per_agent": self.per_agent,
            "count": self.count,
            "mean": self.mean.clone(),
            "m2": self.m2.clone(),
            "ret": None if self.ret is None else self.ret.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict`` (a checkpoint saved before ``per_agent`` existed holds floats: pooled)."""
        if bool(state.get("per_agent", False)) != self.per_agent:
            saved = "pooled" if self.per_agent else "per agent"
            raise TeamGailError(f"the checkpoint's reward std is {saved}, this run's config asks for the other.")
        self.gamma = float(state["gamma"])
        self.count = int(state["count"])
        self.mean = torch.as_tensor(state["mean"], dtype=torch.float64).clone()
        self.m2 = torch.as_tensor(state["m2"], dtype=torch.float64).clone()
        self.ret = None if state["ret"] is None else state["ret"].clone()
