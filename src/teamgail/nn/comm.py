"""Communication modules: how each agent's head input is formed from the team's GRU states and messages (thesis §4.1).

Every module maps ``h [..., N, H]`` (the agents' new GRU states) and ``m [..., N, M]`` (their
messages of the same time step) to ``z [..., N, D]``, the input of each agent's action head.
Messages are used in the step they are sent and stay in the autograd graph, so the loss of agent
j reaches agent i's encoder and GRU (the "differentiable channel" of §4.1). An optional ``hear``
mask bool [..., N, N] (receiver i hears sender j; ``teamgail.nn.channel``) silences messages that
were dropped or sent out of range; without it the modules compute exactly what they always did.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teamgail.errors import TeamGailError
from teamgail.nn.attention import attend

COMM_MODES = ("none", "concat", "attention")


class NoComm(nn.Module):
    """``none``: the head sees the agent's own GRU state only (the no-comm baselines)."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.out_dim = hidden

    def forward(self, h: Tensor, m: Tensor, hear: Tensor | None = None) -> Tensor:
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

    def forward(self, h: Tensor, m: Tensor, hear: Tensor | None = None) -> Tensor:
        """h [..., N, H], m [..., N, M] (hear bool [..., N, N]) -> z [..., N, H + (N-1)·M]."""
        received = m[..., self.others, :]  # [..., N, N-1, M]
        if hear is not None:  # an unheard message is an all-zero slot
            heard = torch.gather(hear, -1, self.others.expand(*hear.shape[:-1], -1))  # [..., N, N-1]
            received = received * heard.unsqueeze(-1).to(received.dtype)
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

    def forward(self, h: Tensor, m: Tensor, hear: Tensor | None = None) -> Tensor:
        """h [..., N, H], m [..., N, M] (hear bool [..., N, N]) -> z [..., N, H]."""
        lead = h.shape[:-2]
        q = h.reshape(-1, *h.shape[-2:])
        kv = m.reshape(-1, *m.shape[-2:])
        a, _ = attend(self.attn, q, kv, kv, self._mask(hear))
        return self.norm(q + torch.relu(a)).reshape(*lead, *h.shape[-2:])

    def weights(self, h: Tensor, m: Tensor, hear: Tensor | None = None) -> Tensor:
        """Attention weights [..., N, N] (receiver i over senders j, averaged over heads), for drawing them."""
        q, kv = h.reshape(-1, *h.shape[-2:]), m.reshape(-1, *m.shape[-2:])
        _, w = attend(self.attn, q, kv, kv, self._mask(hear))
        return w.reshape(*h.shape[:-2], h.shape[-2], m.shape[-2])

    def _mask(self, hear: Tensor | None) -> Tensor | None:
        """Additive attention mask [B·heads, N, N]: a large finite negative where unheard (never on the diagonal)."""
        if hear is None:
            return None
        flat = hear.reshape(-1, *hear.shape[-2:])
        mask = (~flat).to(torch.float32) * -1e9
        return mask.repeat_interleave(self.attn.num_heads, dim=0)


def make_comm(mode: str, n_agents: int, hidden: int, message_dim: int) -> NoComm | ConcatComm | AttentionComm:
    """The communication module called ``mode`` (one of COMM_MODES)."""
    if mode == "none":
        return NoComm(hidden)
    if mode == "concat":
        return ConcatComm(n_agents, hidden, message_dim)
    if mode == "attention":
        return AttentionComm(hidden, message_dim)
    raise TeamGailError(f"unknown comm mode {mode!r}; choose one of {', '.join(COMM_MODES)}.")
