"""Communication-reconstruction (reverse) models g_i(logits_1..n, m_{-i}) -> m̂_i and the loss L_R (thesis §4.3, Eq. 3).

Agent i's own message is never an input: the MLP variant never gathers it, and the attention
variant masks agent i's message token out of agent i's attention (the reference implementation's
attention reverse model fed it the very message it predicts, making L_R trivial).

The action logits enter as ``log_softmax`` over each agent's valid actions, padded actions set to
0: the normalised log-probabilities are what the logits *do* (the action distribution); raw
logits carry an arbitrary per-agent offset that changes no action, through which the policy could
otherwise smuggle its message to the reverse model without any behavioural effect. Zeroing the
padded entries (which hold the finite ``MASK_FILL``) keeps the inputs small and the gradients finite.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teamgail.errors import TeamGailError
from teamgail.nn.attention import attend
from teamgail.nn.policy import init_parameters
from teamgail.spaces import TeamSpec


def _valid_actions(spec: TeamSpec) -> Tensor:
    """bool [N, A_max]: action a exists for agent j."""
    n_act = torch.as_tensor(spec.n_actions)
    return torch.arange(int(n_act.max()))[None, :] < n_act[:, None]


def action_features(logits: Tensor, valid: Tensor) -> Tensor:
    """logits [..., N, A_max] (padded with MASK_FILL) -> log π [..., N, A_max] with padded entries exactly 0."""
    logp = F.log_softmax(logits, dim=-1)
    return torch.where(valid, logp, torch.zeros_like(logp))


class ReverseMLP(nn.Module):
    """For ``concat`` comm: per class an MLP over ``[log π_1..log π_n, m_j for j ≠ i in canonical order]`` -> m̂_i."""

    valid: Tensor
    others: Tensor

    def __init__(
        self, spec: TeamSpec, message_dim: int, hidden: int = 64, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        n = spec.n_agents
        self.spec = spec
        self.message_dim = message_dim
        self.register_buffer("valid", _valid_actions(spec), persistent=False)
        # others[i] = canonical indices j ≠ i: a fixed table, so m_i can never be gathered for agent i.
        table = [[j for j in range(n) if j != i] for i in range(n)]
        self.register_buffer("others", torch.tensor(table, dtype=torch.long).reshape(n, n - 1), persistent=False)
        in_dim = n * self.valid.shape[1] + (n - 1) * message_dim
        self.mlps = nn.ModuleDict(
            {
                c.name: nn.Sequential(
                    nn.Linear(in_dim, hidden),
                    nn.ReLU(),
                    nn.Linear(hidden, hidden),
                    nn.ReLU(),
                    nn.Linear(hidden, message_dim),
                )
                for c in spec.classes
            }
        )
        if generator is not None:
            init_parameters(self, generator)

    def forward(self, logits: Tensor, messages: Tensor) -> Tensor:
        """logits [..., N, A_max], messages [..., N, M] -> predicted messages [..., N, M]."""
        n = self.spec.n_agents
        joint = action_features(logits, self.valid).flatten(-2)  # [..., N·A_max], the same for every agent
        received = messages[..., self.others, :].flatten(-2)  # [..., N, (N-1)·M], row i lacks m_i
        x = torch.cat([joint.unsqueeze(-2).expand(*joint.shape[:-1], n, joint.shape[-1]), received], dim=-1)
        out = [self.mlps[c.name](x[..., self.spec.class_slices[c.name], :]) for c in self.spec.classes]
        return torch.cat(out, dim=-2).float()  # float32 under a bfloat16 step's autocast, as the messages


class ReverseAttention(nn.Module):
    """For ``attention`` comm: agent i attends over the N action tokens and the N-1 message tokens m_j, j ≠ i.

    Tokens: ``e_j = W_a log π_j + p_j`` (action of agent j) and ``u_j = W_m m_j + p_j + t`` (message of
    agent j), with ``p_j`` a learned embedding of the canonical position (so the receiver knows who
    did and said what) and ``t`` a learned message-type embedding. Agent i's query is its own action
    token; ``z_i = LayerNorm(e_i + ReLU(MHA(e_i, tokens, tokens)))`` with key ``u_i`` masked for query i
    (every query keeps the N action tokens, so no attention row is empty); m̂_i = per-class MLP(z_i).
    """

    valid: Tensor
    mask: Tensor

    def __init__(
        self,
        spec: TeamSpec,
        message_dim: int,
        hidden: int = 64,
        heads: int = 2,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        n = spec.n_agents
        self.spec = spec
        self.message_dim = message_dim
        self.register_buffer("valid", _valid_actions(spec), persistent=False)
        # mask[i, k] True = query i may not attend key k; keys are [e_1..e_n, u_1..u_n].
        mask = torch.zeros(n, 2 * n, dtype=torch.bool)
        mask[torch.arange(n), n + torch.arange(n)] = True
        self.register_buffer("mask", mask, persistent=False)
        self.action_embed = nn.Linear(self.valid.shape[1], hidden)
        self.message_embed = nn.Linear(message_dim, hidden)
        self.position = nn.Linear(n, hidden, bias=False)  # p_j = W_p onehot(j): a Linear so init_parameters draws it
        self.message_type = nn.Linear(1, hidden, bias=False)
        self.attn = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.norm = nn.LayerNorm(hidden)
        self.heads = nn.ModuleDict(
            {
                c.name: nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, message_dim))
                for c in spec.classes
            }
        )
        if generator is not None:
            init_parameters(self, generator)

    def forward(self, logits: Tensor, messages: Tensor) -> Tensor:
        """logits [..., N, A_max], messages [..., N, M] -> predicted messages [..., N, M]."""
        n, lead = self.spec.n_agents, logits.shape[:-2]
        eye = torch.eye(n, dtype=messages.dtype, device=messages.device)
        pos = self.position(eye)  # [N, D]
        msg_type = self.message_type(torch.ones(1, 1, dtype=messages.dtype, device=messages.device))  # [1, D]
        e = self.action_embed(action_features(logits, self.valid)) + pos  # [..., N, D]
        u = self.message_embed(messages) + pos + msg_type  # [..., N, D]
        e2 = e.reshape(-1, n, e.shape[-1])
        tokens = torch.cat([e2, u.reshape(-1, n, u.shape[-1])], dim=1)  # [B', 2N, D]
        a, _ = attend(self.attn, e2, tokens, tokens, self.mask)
        z = self.norm(e2 + torch.relu(a)).reshape(*lead, n, -1)
        out = [self.heads[c.name](z[..., self.spec.class_slices[c.name], :]) for c in self.spec.classes]
        return torch.cat(out, dim=-2).float()  # float32 under a bfloat16 step's autocast, as the messages


def make_reverse(
    comm: str, spec: TeamSpec, message_dim: int, hidden: int = 64, generator: torch.Generator | None = None
) -> nn.Module:
    """The reverse model of a comm mode: ``concat`` -> ReverseMLP, ``attention`` -> ReverseAttention."""
    if spec.n_agents < 2:
        raise TeamGailError("communication reconstruction needs a team of at least 2 agents.")
    if comm == "concat":
        return ReverseMLP(spec, message_dim, hidden, generator)
    if comm == "attention":
        return ReverseAttention(spec, message_dim, hidden, generator=generator)
    raise TeamGailError(f"no reverse model for comm mode {comm!r}; reconstruction needs 'concat' or 'attention'.")


def reconstruction_loss(
    model: nn.Module, logits: Tensor, messages: Tensor, detach_targets: bool = False, reduction: str = "mean"
) -> Tensor:
    """L_R = mean_i ||g_i(logits, m_{-i}) - m_i||² / M over all leading dims: logits [..., N, A], messages [..., N, M].

    ``reduction`` "mean" divides the squared norm by M (the reference code's ``.pow(2).mean()``); "sum" keeps
    Eq. 3's squared norm, M times larger for the same λ1.

    Trained end to end (thesis §4.3: "the policy and reverse model are trained together in an
    end-to-end fashion"): by default the targets m_i are NOT detached, so the policy gets gradient
    through the logits input, through the other agents' messages m_{-i} and through its own
    message target m_i (pulling messages towards what their effects can predict). ``detach_targets``
    stops the last path, for ablation.
    """
    target = messages.detach() if detach_targets else messages
    squared = (model(logits, messages) - target).pow(2)
    if reduction == "sum":
        return squared.sum(-1).mean()
    if reduction != "mean":
        raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
    return squared.mean()
