"""Centralised critic (DESIGN "Model"): per class an MLP over ``[o_i, (o_j, onehot a_j) for j ≠ i]`` giving V_i.

The value of agent i is conditioned on the other agents' current actions but never on its own,
so it is a valid baseline for agent i's policy gradient (MA-GAIL's centralised critic). It is not
recurrent: the inputs are the agents' current observations only.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teamgail.nn.policy import init_parameters
from teamgail.spaces import TeamSpec


def _gather_table(spec: TeamSpec) -> dict[str, Tensor]:
    """Per class, int [N_c, D_c]: positions in the flat team feature of ``[o_i, (o_j, onehot a_j) for j ≠ i]``.

    The flat team feature concatenates, per agent j in canonical order, the block ``[o_j, onehot a_j]``
    of width ``O_c(j) + A_c(j)``.
    """
    starts, widths, obs_dims, start = [], [], [], 0
    for c in spec.classes:
        for _ in range(c.count):
            starts.append(start)
            widths.append(c.obs_dim + c.n_actions)
            obs_dims.append(c.obs_dim)
            start += c.obs_dim + c.n_actions
    tables: dict[str, Tensor] = {}
    for c in spec.classes:
        rows = []
        for i in range(spec.class_slices[c.name].start, spec.class_slices[c.name].stop):
            row = list(range(starts[i], starts[i] + obs_dims[i]))
            for j in range(spec.n_agents):
                if j != i:
                    row.extend(range(starts[j], starts[j] + widths[j]))
            rows.append(row)
        tables[c.name] = torch.tensor(rows, dtype=torch.long)
    return tables


class CentralCritic(nn.Module):
    """V_i(o_i, o_{-i}, a_{-i}) for every agent, one MLP (H-H, ReLU) per agent class."""

    def __init__(self, spec: TeamSpec, hidden: int = 64, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.spec = spec
        tables = _gather_table(spec)
        for name, table in tables.items():
            self.register_buffer(f"_idx_{name}", table, persistent=False)
        self.mlps = nn.ModuleDict(
            {
                name: nn.Sequential(
                    nn.Linear(table.shape[1], hidden),
                    nn.ReLU(),
                    nn.Linear(hidden, hidden),
                    nn.ReLU(),
                    nn.Linear(hidden, 1),
                )
                for name, table in tables.items()
            }
        )
        if generator is not None:
            init_parameters(self, generator)

    def forward(self, obs: dict[str, Tensor], actions: Tensor) -> Tensor:
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> V [..., N] (canonical order)."""
        blocks = []
        for c in self.spec.classes:
            a = actions[..., self.spec.class_slices[c.name]]
            o = obs[c.name]
            # one-hot by comparison: F.one_hot checks its values (data-dependent), which vmap cannot batch.
            onehot = (a.unsqueeze(-1) == torch.arange(c.n_actions, device=a.device)).to(o.dtype)
            blocks.append(torch.cat([o, onehot], dim=-1).flatten(-2))
        team = torch.cat(blocks, dim=-1)  # [..., sum_j (O_j + A_j)]
        values = [mlp(team[..., getattr(self, f"_idx_{name}")]) for name, mlp in self.mlps.items()]
        # float32 whatever the matmuls ran in (a bfloat16 step's autocast): the value loss needs its precision.
        return torch.cat(values, dim=-2).squeeze(-1).float()
