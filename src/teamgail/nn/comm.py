"""Communication modules: how each agent's head input is formed from the team's GRU states and messages (thesis §4.1).

Every module maps ``h [..., N, H]`` (the agents' new GRU states) and ``m [..., N, M]`` (their
messages of the same time step) to ``z [..., N, D]``, the input of each agent's action head.
Messages are used in the step they are sent and stay in the autograd graph, so the loss of agent
j reaches agent i's encoder and GRU (the "differentiable channel" of §4.1).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teamgail.errors import TeamGailError

COMM_MODES = ("none", "concat", "attention")


class NoComm(nn.Module):
    """``none``: the head sees the agent's own GRU state only (the no-comm baselines)."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.out_dim = hidden

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        """h [..., N, H], m [..., N, M] -> z = h [..., N, H]."""
        return h


class ConcatComm(nn.Module):
    """``concat`` (easy settings): the head sees ``[h_i, m_j for j ≠ i in canonical order]``."""

    others: Tensor

    def __init__(self, n_agents: int, hidden: int, message_dim: int) -> None:
        super().__init__()
        self.out_dim = hidden + (n_agents - 1) * message_dim
        # others[i] = the canonical indices j ≠ i, in order; a fixed table, never shuffled (DESIGN pitfalls).
        table = [[j for j in range(n_agents) if j != i] for i in range(n_agents)]
        self.register_buffer("others", torch.tensor(table, dtype=torch.long).reshape(n_agents, n_agents - 1), False)

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        """h [..., N, H], m [..., N, M] -> z [..., N, H + (N-1)·M]."""
        received = m[..., self.others, :]  # [..., N, N-1, M]
        return torch.cat([h, received.flatten(-2)], dim=-1)


class AttentionComm(nn.Module):
    """``attention`` (medium/hard): ``z = LayerNorm(h + ReLU(MHA(h, m, m)))`` over the N agents of a team.

    With ``m = h`` (no message projection) this is the thesis' self-attention over the agents'
    communication embeddings; with a projection the keys and values are the M-dim messages.
    """

    def __init__(self, hidden: int, message_dim: int, heads: int = 2) -> None:
        super().__init__()
        self.out_dim = hidden
        self.attn = nn.MultiheadAttention(hidden, heads, kdim=message_dim, vdim=message_dim, batch_first=True)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        """h [..., N, H], m [..., N, M] -> z [..., N, H]."""
        lead = h.shape[:-2]
        q = h.reshape(-1, *h.shape[-2:])
        kv = m.reshape(-1, *m.shape[-2:])
        a, _ = self.attn(q, kv, kv, need_weights=False)
        return self.norm(q + torch.relu(a)).reshape(*lead, *h.shape[-2:])


def make_comm(mode: str, n_agents: int, hidden: int, message_dim: int) -> NoComm | ConcatComm | AttentionComm:
    """The communication module called ``mode`` (one of COMM_MODES)."""
    if mode == "none":
        return NoComm(hidden)
    if mode == "concat":
        return ConcatComm(n_agents, hidden, message_dim)
    if mode == "attention":
        return AttentionComm(hidden, message_dim)
    raise TeamGailError(f"unknown comm mode {mode!r}; choose one of {', '.join(COMM_MODES)}.")
