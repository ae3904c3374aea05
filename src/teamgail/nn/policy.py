"""The recurrent team policy: per-class encoder → GRU → communication → per-class head, whole team per step (§4.1).

Agent i of class c: ``x_i = ReLU(W_enc^c o_i)``, ``h_i = GRU^c(x_i, h_i)``, message ``m_i = h_i``
(or ``P^c h_i`` with ``message_dim`` set), ``z = comm(h, m)`` (see ``teamgail.nn.comm``), logits
``= W_head^c z_i``. Agents are always in the canonical order of the TeamSpec (never shuffled).

A constrained channel (``channel``, a ``ChannelConfig``; ``teamgail.nn.channel``) changes what the
comm module receives; its per-step random draws come in as tensors (``ChannelDraws``), never drawn
here, so the forward stays vmap-safe and a rollout's draws replay exactly in PPO.

Logits format: one padded tensor ``[..., N, A_max]``. Entries ``a >= n_actions`` of an agent's
class hold ``MASK_FILL`` (a large *finite* negative), so they get probability exactly 0 while
``log_softmax`` and ``p · log p`` stay finite (0 · -1e9 = 0, whereas 0 · -inf is NaN).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from typing import NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teamgail.nn.channel import ChannelConfig, ChannelDraws, delayed, transmit
from teamgail.nn.comm import make_comm
from teamgail.spaces import TeamSpec

MASK_FILL = -1e9
"""Logit of the actions an agent's class does not have."""


class StepOut(NamedTuple):
    """Output of ``TeamPolicy.step`` for one whole-team time step."""

    logits: Tensor
    """[B, N, A_max], padded with MASK_FILL."""
    h: Tensor
    """[B, N, H] new GRU states."""
    messages: Tensor
    """[B, N, M] messages sent in this step (on the perfect channel also the ones consumed)."""


class UnrollOut(NamedTuple):
    """Output of ``TeamPolicy.unroll`` over a segment of L whole-team steps."""

    logits: Tensor
    """[L, B, N, A_max], padded with MASK_FILL."""
    messages: Tensor
    """[L, B, N, M]."""
    h_last: Tensor
    """[B, N, H] GRU states after the last step."""


def init_parameters(module: nn.Module, generator: torch.Generator) -> None:
    """Re-draw every parameter of ``module`` from ``generator`` (PyTorch's default schemes, no global RNG)."""
    for sub in module.modules():
        if isinstance(sub, nn.Linear):
            bound = 1.0 / math.sqrt(sub.in_features)
            nn.init.uniform_(sub.weight, -bound, bound, generator=generator)
            if sub.bias is not None:
                nn.init.uniform_(sub.bias, -bound, bound, generator=generator)
        elif isinstance(sub, nn.GRUCell):
            bound = 1.0 / math.sqrt(sub.hidden_size)
            for p in sub.parameters():
                nn.init.uniform_(p, -bound, bound, generator=generator)
        elif isinstance(sub, nn.MultiheadAttention):
            for name, p in sub.named_parameters(recurse=False):
                if name.endswith("weight"):
                    nn.init.xavier_uniform_(p, generator=generator)
                else:
                    nn.init.zeros_(p)
        elif isinstance(sub, nn.LayerNorm):
            nn.init.ones_(sub.weight)
            nn.init.zeros_(sub.bias)
        elif any(True for _ in sub.parameters(recurse=False)):
            raise TypeError(f"init_parameters does not know how to initialise {type(sub).__name__}.")


def sample_actions(logits: Tensor, generator: torch.Generator) -> Tensor:
    """Actions drawn from Categorical(logits) by Gumbel-max with an explicit generator: [..., A] -> long [...]."""
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype).clamp_(min=1e-20)
    return (logits - torch.log(-torch.log(u))).argmax(dim=-1)


def log_probs(logits: Tensor, actions: Tensor) -> Tensor:
    """log π(a): logits [..., A], actions long [...] -> [...]."""
    return F.log_softmax(logits, dim=-1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)


def entropy(logits: Tensor) -> Tensor:
    """Entropy of Categorical(logits): [..., A] -> [...] (padded actions contribute exactly 0)."""
    logp = F.log_softmax(logits, dim=-1)
    return -(logp.exp() * logp).sum(-1)


class _ClassNet(nn.Module):
    """One parameter set: encoder, GRU cell, optional message projection and action head."""

    def __init__(self, obs_dim: int, hidden: int, message_dim: int | None, head_in: int, n_actions: int) -> None:
        super().__init__()
        self.enc = nn.Linear(obs_dim, hidden)
        self.gru = nn.GRUCell(hidden, hidden)
        self.proj = None if message_dim is None else nn.Linear(hidden, message_dim)
        self.head = nn.Linear(head_in, n_actions)


def _encode(net: _ClassNet, o: Tensor) -> Tensor:
    return torch.relu(net.enc(o))


def _gates_in(net: _ClassNet, x: Tensor) -> Tensor:
    """The GRU's input projection ``W_ih x + b_ih`` [..., 3H]: one matmul for all steps of a segment at once."""
    return F.linear(x, net.gru.weight_ih, net.gru.bias_ih)


def _recur_gates(net: _ClassNet, gi: Tensor, h: Tensor) -> Tensor:
    """One ``nn.GRUCell`` step from its input projection ``gi`` [..., 3H] and state h [..., H] (gates r, z, n).

    Written out (rather than calling the cell) so the input projection of a whole segment is one
    matmul, and so the step has no 2-D-only kernel: it batches under ``torch.func.vmap`` (populations).
    """
    gh = F.linear(h, net.gru.weight_hh, net.gru.bias_hh)
    i_r, i_z, i_n = gi.chunk(3, dim=-1)
    h_r, h_z, h_n = gh.chunk(3, dim=-1)
    r, z = torch.sigmoid(i_r + h_r), torch.sigmoid(i_z + h_z)
    n = torch.tanh(i_n + r * h_n)
    return n + z * (h - n)  # = (1 - z) n + z h


def _recur(net: _ClassNet, x: Tensor, h: Tensor) -> Tensor:
    return _recur_gates(net, _gates_in(net, x), h)


def _message(net: _ClassNet, h: Tensor) -> Tensor:
    return h if net.proj is None else net.proj(h)


def _head(net: _ClassNet, z: Tensor) -> Tensor:
    return net.head(z)


class _ClassGroup(nn.Module):
    """The networks of one agent class: one shared parameter set, or one per agent (``share=False``)."""

    def __init__(self, count: int, share: bool, make: Callable[[], _ClassNet]) -> None:
        super().__init__()
        self.sets = nn.ModuleList([make() for _ in range(1 if share else count)])

    def map(self, fn: Callable[..., Tensor], *xs: Tensor) -> Tensor:
        """Apply ``fn(net, *xs)`` to tensors [..., N_c, D]: one call for the class when shared, else per agent."""
        if len(self.sets) == 1:
            return fn(self.sets[0], *xs)
        return torch.stack([fn(net, *(x[..., k, :] for x in xs)) for k, net in enumerate(self.sets)], dim=-2)


class TeamPolicy(nn.Module):
    """Decentralised recurrent policies of a heterogeneous team with a differentiable comm channel."""

    def __init__(
        self,
        spec: TeamSpec,
        hidden: int = 64,
        comm: str = "concat",
        message_dim: int | None = None,
        share_within_class: bool = True,
        generator: torch.Generator | None = None,
        channel: ChannelConfig | None = None,
    ) -> None:
        """``comm``: none | concat | attention; ``message_dim`` None sends ``m_i = h_i`` (M = H);
        ``generator`` re-draws the initial parameters from it (deterministic runs without the global RNG);
        ``channel``: the constraints of the channel (None: the perfect one; swap it with ``use_channel``)."""
        super().__init__()
        self.spec = spec
        self.channel = channel or ChannelConfig()
        self.hidden = hidden
        self.comm_mode = comm
        self.message_dim = hidden if message_dim is None else message_dim
        self.n_actions_max = int(max(c.n_actions for c in spec.classes))
        self.comm = make_comm(comm, spec.n_agents, hidden, self.message_dim)
        head_in = self.comm.out_dim
        self.groups = nn.ModuleDict(
            {
                c.name: _ClassGroup(
                    c.count,
                    share_within_class,
                    partial(_ClassNet, c.obs_dim, hidden, message_dim, head_in, c.n_actions),
                )
                for c in spec.classes
            }
        )
        self._slices = [spec.class_slices[c.name] for c in spec.classes]
        self._names = [c.name for c in spec.classes]
        if generator is not None:
            init_parameters(self, generator)

    @property
    def channel(self) -> ChannelConfig:
        """The constraints of the channel the forward applies (the perfect one by default)."""
        return self._channel

    @channel.setter
    def channel(self, cfg: ChannelConfig) -> None:
        self._channel, self._perfect = cfg, cfg.perfect  # one plain bool for the hot path (and torch.compile)

    def _groups(self) -> list[_ClassGroup]:
        """The class groups in ``spec.classes`` order (ModuleDict's values are typed as plain Modules)."""
        return [cast(_ClassGroup, self.groups[name]) for name in self._names]

    def initial_state(self, batch: int) -> Tensor:
        """Zero GRU states h [B, N, H]."""
        return torch.zeros(batch, self.spec.n_agents, self.hidden)

    def sent(self, h: Tensor) -> Tensor:
        """The messages m [..., N, M] of whole-team states h [..., N, H]."""
        return torch.cat([g.map(_message, h[..., sl, :]) for g, sl in zip(self._groups(), self._slices)], dim=-2)

    def received(self, m: Tensor, draws: ChannelDraws | None, delivered: Tensor | None) -> Tensor:
        """What the channel delivers of the sent messages m [..., N, M] (``delivered``: the delayed ones, delay 1)."""
        if self._perfect or draws is None:
            return m
        return transmit(self.channel, m if delivered is None else delivered, draws.noise)

    def _readout(
        self, h: Tensor, groups: list[_ClassGroup], draws: ChannelDraws | None = None, delivered: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Messages, comm and heads of whole-team states h [..., N, H] -> (logits [..., N, A_max], m [..., N, M])."""
        m = torch.cat([g.map(_message, h[..., sl, :]) for g, sl in zip(groups, self._slices)], dim=-2)
        if self._perfect or draws is None:
            z = self.comm(h, m)  # the thesis' channel: exactly the computation of a policy without channel options
        else:
            z = self.comm(h, self.received(m, draws, delivered), draws.hear)
        logits = []
        for g, sl, c in zip(groups, self._slices, self.spec.classes):
            lc = g.map(_head, z[..., sl, :])
            if c.n_actions < self.n_actions_max:
                lc = F.pad(lc, (0, self.n_actions_max - c.n_actions), value=MASK_FILL)
            logits.append(lc)
        # float32 whatever the matmuls ran in (a bfloat16 step's autocast): log π and the PPO ratio need its precision.
        return torch.cat(logits, dim=-2).float(), m.float()

    def step(self, obs: dict[str, Tensor], h: Tensor, reset: Tensor, draws: ChannelDraws | None = None) -> StepOut:
        """One whole-team step: obs {class: [B, N_c, O_c]}, h [B, N, H], reset bool [B] (h zeroed first).

        ``draws``: this step's channel draws (None: the perfect channel, whatever ``channel`` says, e.g.
        for BC on demonstrations, which carry none); with delay 1 ``prev`` holds the messages of the
        step before (zeroed here where ``reset``).
        """
        keep = (~reset).to(h.dtype)[:, None, None]
        h = h * keep
        groups = self._groups()
        new = [
            g.map(_recur, g.map(_encode, obs[name]), h[:, sl]) for name, g, sl in zip(self._names, groups, self._slices)
        ]
        h_new = torch.cat(new, dim=1)
        delivered = None
        if self.channel.delay and draws is not None:
            assert draws.prev is not None, "delay 1 needs the previous messages (draws.prev)"
            delivered = draws.prev * keep
        logits, m = self._readout(h_new, groups, draws, delivered)
        return StepOut(logits, h_new, m)

    def unroll(
        self, obs_seq: dict[str, Tensor], h0: Tensor, starts: Tensor, draws: ChannelDraws | None = None
    ) -> UnrollOut:
        """L steps from h0 [B, N, H]: obs_seq {class: [L, B, N_c, O_c]}, starts bool [L, B] (h zeroed there).

        Equal to L calls of ``step``; the encoders and the readout run once over all L steps
        because only the GRU is sequential. ``draws``: the segment's channel draws ([L, B, ...];
        ``prev`` [B, N, M] the message sent before its first step, carried like h0).
        """
        groups = self._groups()
        gis = [g.map(_gates_in, g.map(_encode, obs_seq[name])) for name, g in zip(self._names, groups)]
        hs = [h0[:, sl] for sl in self._slices]
        # No data-dependent branch on ``starts`` (the compiled step fuses the multiply; vmap needs no branch).
        keep = (~starts).to(h0.dtype)[:, :, None, None]
        outs: list[list[Tensor]] = [[] for _ in groups]
        for t in range(starts.shape[0]):
            for k, g in enumerate(groups):
                hs[k] = g.map(_recur_gates, gis[k][t], hs[k] * keep[t])
                outs[k].append(hs[k])
        h_seq = torch.cat([torch.stack(o) for o in outs], dim=2)  # [L, B, N, H]
        if not self.channel.delay or draws is None:
            logits, m = self._readout(h_seq, groups, draws)
            return UnrollOut(logits, m, torch.cat(hs, dim=1))
        assert draws.prev is not None, "delay 1 needs the previous messages (draws.prev)"
        m = self.sent(h_seq)  # the step t+1 receives m[t], in the graph within the segment (as h is)
        logits, _ = self._readout(h_seq, groups, draws, delayed(draws.prev, m, keep[:, :, 0, 0]))
        return UnrollOut(logits, m, torch.cat(hs, dim=1))


@contextmanager
def use_channel(policy: TeamPolicy, channel: ChannelConfig) -> Iterator[TeamPolicy]:
    """The policy with ``channel`` in place of its own while the block runs (e.g. evaluating a clean-trained team
    under noise); its parameters are untouched."""
    before = policy.channel
    policy.channel = channel
    try:
        yield policy
    finally:
        policy.channel = before
