"""The centralised discriminator D(o_1..o_n, a_1..a_n) of MA-GAIL (thesis §4.2): one logit shared by the whole team."""

from __future__ import annotations

import torch
from torch import Tensor

from teamgail.discriminators.base import Discriminator, mlp, one_hot_actions
from teamgail.nn.policy import init_parameters
from teamgail.spaces import TeamSpec


def central_features(spec: TeamSpec, obs: dict[str, Tensor], actions: Tensor) -> Tensor:
    """``[o_1, ..., o_n, onehot a_1, ..., onehot a_n]`` in canonical agent order: -> [..., Σ O_j + Σ A_j]."""
    first = obs[spec.classes[0].name]
    onehots = one_hot_actions(spec, actions, first.dtype)
    # obs[c] is [..., N_c, O_c] with agents in canonical order, so flattening the last two axes
    # class by class yields o_1..o_n in canonical order (likewise for the actions).
    parts = [obs[c.name].flatten(-2) for c in spec.classes] + [onehots[c.name].flatten(-2) for c in spec.classes]
    return torch.cat(parts, dim=-1)


class CentralDiscriminator(Discriminator):
    """``central``: one MLP over the joint observation and joint action; its logit is broadcast to every agent."""

    def __init__(self, spec: TeamSpec, hidden: int = 64, generator: torch.Generator | None = None) -> None:
        super().__init__(spec)
        in_dim = sum(c.count * (c.obs_dim + c.n_actions) for c in spec.classes)
        self.mlp = mlp(in_dim, hidden)
        if generator is not None:
            init_parameters(self, generator)

    def features(self, obs: dict[str, Tensor], actions: Tensor) -> dict[str, Tensor]:
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> {"team": [..., 1, Σ O_j + Σ A_j]} (one row)."""
        return {"team": central_features(self.spec, obs, actions).unsqueeze(-2)}

    def row_logits(self, feats: dict[str, Tensor]) -> dict[str, Tensor]:
        """{"team": [..., 1, F]} -> {"team": [..., 1]}: the team's one logit."""
        return {"team": self.mlp(feats["team"]).squeeze(-1)}

    def agent_logits(self, rows: dict[str, Tensor]) -> Tensor:
        """{"team": [..., 1]} -> logits [..., N], equal across agents."""
        shared = rows["team"]
        # expand (a view): every agent's reward is the same team reward; the loss's mean over agents
        # then equals the per-row BCE, so the central variant is the plain single-output GAIL on the team.
        return shared.expand(*shared.shape[:-1], self.spec.n_agents)
