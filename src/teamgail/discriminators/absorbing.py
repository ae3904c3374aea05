"""Absorbing states (Kostrikov et al. 2019, "Discriminator-Actor-Critic") against GAIL's termination bias.

GAIL's ``log D`` reward is ≤ 0 at every step, so ending an episode early is rewarded by itself
(docs/results.md, ``control``: on the pursuit tasks that bias alone beats the thesis method). DAC
removes it: after a *terminated* step the episode enters an absorbing state s_a that loops forever,
and s_a is a state like any other, which the discriminator learns to score from how often expert
and policy episodes reach it. The team's return then counts the absorbing state's reward r_a for
ever after termination, ``r_T + γ r_a / (1 - γ)``: with D = ½ everywhere (an untrained
discriminator) every episode is worth the same whatever its length, and only the discriminator's
verdicts on the steps and on s_a make finishing pay or cost.

s_a is one state (DAC: a zero observation with an absorbing flag, any action), so a network's
logit for it is one number per agent; this module learns that number directly, with the same
Adam learning rate as the discriminator, on the exact expected BCE over transitions padded with
absorbing ones: ``f_E softplus(-b) + f_π softplus(b)`` per agent, where f is the share of
absorbing transitions in expert and policy data (one per terminated episode). The network's own
term keeps its weight (the padding scales it by 1 - f ≈ 0.9, which Adam's invariance to a
constant loss scale makes immaterial). Truncated (time-limit) steps do not enter s_a: their
future is the critic's bootstrap, as before.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teamgail.discriminators.rewards import RewardTransform
from teamgail.errors import TeamGailError


def absorbing_share(terminated: Tensor | np.ndarray) -> float:
    """Share of absorbing transitions once each terminated step is followed by one: K / (T + K).

    ``terminated`` bool [...] over T transitions, K of them terminated (any lead shape).
    """
    t = torch.as_tensor(terminated)
    n, k = t.numel(), int(t.sum())
    return k / (n + k) if n else 0.0


class AbsorbingState(nn.Module):
    """The learned logit b [N] of the absorbing state per agent, its Adam and the terminal reward it implies."""

    def __init__(self, n_agents: int, lr: float, gamma: float, trainable: bool = True) -> None:
        """``lr``: the discriminator's Adam lr; ``gamma``: the PPO discount; ``trainable`` False for ``control``."""
        super().__init__()
        if not 0.0 <= gamma < 1.0:
            raise TeamGailError(f"absorbing states need a discount γ in [0, 1), got {gamma}.")
        self.gamma = gamma
        self.logit = nn.Parameter(torch.zeros(n_agents))
        self.optimizer = torch.optim.Adam([self.logit], lr=lr) if trainable else None

    def loss(self, share_expert: float, share_policy: float) -> Tensor:
        """mean_i [f_E softplus(-b_i) + f_π softplus(b_i)]: the absorbing part of L_D (scalar).

        Its minimum is at sigmoid(b) = f_E / (f_E + f_π): s_a looks expert-like exactly when expert
        episodes reach it more often per transition than the policy's, i.e. when they are shorter.
        """
        return (share_expert * F.softplus(-self.logit) + share_policy * F.softplus(self.logit)).mean()

    def fit(self, share_expert: float, share_policy: float, n_steps: int) -> dict[str, float]:
        """``n_steps`` Adam steps (one per discriminator step); stats ``absorbing_*`` (none made when untrainable)."""
        if self.optimizer is not None:
            for _ in range(n_steps):
                loss = self.loss(share_expert, share_policy)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
        return {
            "absorbing_logit": float(self.logit.detach().mean()),
            "absorbing_share_policy": share_policy,
            "absorbing_share_expert": share_expert,
        }

    @torch.no_grad()
    def terminal_reward(self, transform: RewardTransform) -> Tensor:
        """γ r_a / (1 - γ) [N]: the discounted reward of staying in s_a for ever, added at a terminated step."""
        return self.gamma / (1.0 - self.gamma) * transform(self.logit.detach())

    def add_to(self, rewards: Tensor, terminated: Tensor, transform: RewardTransform) -> Tensor:
        """rewards [T, E, N] with the terminal reward added where ``terminated`` bool [T, E] (not truncated)."""
        bonus = self.terminal_reward(transform).to(rewards.dtype)  # [N]
        return rewards + terminated.to(rewards.dtype).unsqueeze(-1) * bonus

    def extra_state(self) -> dict:
        """The logit and its optimiser (tensors and plain containers, for the run's checkpoint)."""
        # A copy: Adam's state_dict holds its live moment tensors, which the next step updates in place.
        opt = None if self.optimizer is None else copy.deepcopy(self.optimizer.state_dict())
        return {"logit": self.logit.detach().clone(), "optimizer": opt}

    def load_extra_state(self, state: dict) -> None:
        """Restore ``extra_state``."""
        if (state["optimizer"] is None) != (self.optimizer is None):
            raise TeamGailError("the saved absorbing state does not match this run's (trained vs untrained).")
        with torch.no_grad():
            self.logit.copy_(state["logit"])
        if self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])
