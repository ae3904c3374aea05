"""The decentralised discriminator D_i(o_i, a_i) of MA-GAIL (§4.2): per class an MLP over ``[o_i, onehot a_i]``."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teamgail.discriminators.base import Discriminator, class_logits, mlp, one_hot_actions
from teamgail.nn.policy import init_parameters
from teamgail.spaces import TeamSpec


class LocalDiscriminator(Discriminator):
    """``local``: agent i's logit sees only its own observation and action; parameters shared within a class."""

    def __init__(self, spec: TeamSpec, hidden: int = 64, generator: torch.Generator | None = None) -> None:
        super().__init__(spec)
        self.mlps = nn.ModuleDict({c.name: mlp(c.obs_dim + c.n_actions, hidden) for c in spec.classes})
        if generator is not None:
            init_parameters(self, generator)

    def features(self, obs: dict[str, Tensor], actions: Tensor) -> dict[str, Tensor]:
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> the rows ``[o_i, onehot a_i]``,
        {class: [..., N_c, O_c + A_c]}."""
        first = obs[self.spec.classes[0].name]
        onehots = one_hot_actions(self.spec, actions, first.dtype)
        return {c.name: torch.cat([obs[c.name], onehots[c.name]], dim=-1) for c in self.spec.classes}

    def row_logits(self, feats: dict[str, Tensor]) -> dict[str, Tensor]:
        """{class: [..., N_c, O_c + A_c]} -> {class: [..., N_c]}: one MLP call per class over all its agents at once."""
        return class_logits(self.mlps, feats)
