"""The mixed discriminator D_i(o_1..o_n, a_i) of thesis §4.2: global observations, local action, per agent class.

Agent i's input is ``[o_i, o_j for j ≠ i in canonical order, onehot a_i]``: its own observation
first so one class MLP serves every agent of the class (each sees "itself" in the same slot), the
others in canonical order, and only its own action (the mixed architecture's point: a
joint-observation single-action pair is far less sparse than a joint action).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teamgail.discriminators.base import Discriminator, class_logits, mlp, one_hot_actions
from teamgail.nn.policy import init_parameters
from teamgail.spaces import TeamSpec


def mixed_index(spec: TeamSpec) -> dict[str, Tensor]:
    """Per class, long [N_c, Σ_j O_j]: positions in the flat team observation of ``[o_i, o_{-i}]`` for each agent i.

    The flat team observation concatenates o_1..o_n in canonical order (``obs[c].flatten(-2)`` class by class).
    """
    starts, dims, start = [], [], 0
    for c in spec.classes:
        for _ in range(c.count):
            starts.append(start)
            dims.append(c.obs_dim)
            start += c.obs_dim
    tables: dict[str, Tensor] = {}
    for c in spec.classes:
        sl = spec.class_slices[c.name]
        rows = []
        for i in range(sl.start, sl.stop):
            order = [i] + [j for j in range(spec.n_agents) if j != i]  # own first, then the others in order
            rows.append([p for j in order for p in range(starts[j], starts[j] + dims[j])])
        tables[c.name] = torch.tensor(rows, dtype=torch.long)
    return tables


def mixed_features(
    spec: TeamSpec, obs: dict[str, Tensor], actions: Tensor, index: dict[str, Tensor] | None = None
) -> dict[str, Tensor]:
    """Inputs of the mixed discriminator: {class: [..., N_c, Σ_j O_j + A_c]} = ``[o_i, o_{-i}, onehot a_i]``."""
    index = mixed_index(spec) if index is None else index
    team = torch.cat([obs[c.name].flatten(-2) for c in spec.classes], dim=-1)  # [..., Σ_j O_j]
    onehots = one_hot_actions(spec, actions, team.dtype)
    return {c.name: torch.cat([team[..., index[c.name]], onehots[c.name]], dim=-1) for c in spec.classes}


class MixedDiscriminator(Discriminator):
    """``mixed``: per class an MLP over ``[o_i, o_{-i}, onehot a_i]``; the thesis' proposed discriminator."""

    def __init__(self, spec: TeamSpec, hidden: int = 64, generator: torch.Generator | None = None) -> None:
        super().__init__(spec)
        total_obs = sum(c.count * c.obs_dim for c in spec.classes)
        for name, table in mixed_index(spec).items():
            self.register_buffer(f"_idx_{name}", table, persistent=False)
        self.mlps = nn.ModuleDict({c.name: mlp(total_obs + c.n_actions, hidden) for c in spec.classes})
        if generator is not None:
            init_parameters(self, generator)

    def features(self, obs: dict[str, Tensor], actions: Tensor) -> dict[str, Tensor]:
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> {class: [..., N_c, Σ_j O_j + A_c]}."""
        index = {c.name: getattr(self, f"_idx_{c.name}") for c in self.spec.classes}
        return mixed_features(self.spec, obs, actions, index)

    def row_logits(self, feats: dict[str, Tensor]) -> dict[str, Tensor]:
        """{class: [..., N_c, Σ_j O_j + A_c]} -> {class: [..., N_c]}, agent i's logit from its own row (expert high)."""
        return class_logits(self.mlps, feats)
