"""A rollout cut into truncated-BPTT segments and dealt into PPO minibatches, one epoch's worth at a time.

A rollout of T steps × E copies becomes S = (T/L)·E segments of L whole-team steps (segment
s = k·E + e holds steps kL..kL+L-1 of copy e). Each epoch shuffles the segments and deals them
into minibatches of B. The whole epoch is gathered with one index per tensor and laid out
minibatch-major, and the K members of a population are stacked once per epoch, so a step's batch
is a set of contiguous views rather than a dozen gathers and stacks per step (docs/performance.md:
on the easy preset those small copies cost as much as a tenth of the update).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor
from torch.utils._pytree import tree_map

from teamgail.algos.rollout import RolloutBuffer
from teamgail.algos.step import stack_members
from teamgail.nn.channel import ChannelDraws
from teamgail.nn.policy import UnrollOut


class Minibatch(NamedTuple):
    """B segments of L whole-team steps, time-major, plus the current policy's forward pass on them."""

    obs: dict[str, Tensor]
    """{class: [L, B, N_c, O_c]}."""
    actions: Tensor
    """long [L, B, N]."""
    old_logp: Tensor
    """[L, B, N] behaviour log-probs."""
    advantages: Tensor
    """[L, B, N] GAE advantages (not yet normalised)."""
    returns: Tensor
    """[L, B, N] value targets."""
    starts: Tensor
    """bool [L, B] episode starts (GRU zeroed there)."""
    h0: Tensor
    """[B, N, H] stored GRU states at the segment starts."""
    segments: Tensor
    """long [B] segment ids s = k·E + e (segment k of copy e) into the rollout."""
    out: UnrollOut | None = None
    """The policy's ``unroll`` on this minibatch with the current parameters (logits, messages)."""
    channel: ChannelDraws | None = None
    """The channel draws the rollout made on these segments ([L, B, ...]; ``prev`` [B, N, M]), replayed exactly."""


def to_segments(x: Tensor, length: int) -> Tensor:
    """[T, E, ...] -> [L, S, ...] with S = (T/L)·E and segment s = k·E + e holding steps kL..kL+L-1 of copy e."""
    t, e = x.shape[:2]
    k = t // length
    return x.reshape(k, length, e, *x.shape[2:]).transpose(0, 1).reshape(length, k * e, *x.shape[2:])


def rollout_segments(buf: RolloutBuffer) -> dict[str, Any]:
    """The rollout's fields cut into segments: obs, actions, old_logp, starts [L, S, ...], h0 [S, N, H], channel."""
    length = buf.segment_length
    d = buf.channel_draws()
    cut = [None if x is None else to_segments(x, length) for x in (d.noise, d.hear)]
    prev = None if d.prev is None else d.prev.reshape(-1, *d.prev.shape[2:])  # [S, N, M], like h0
    return {
        "obs": {k: to_segments(v, length) for k, v in buf.obs.items()},
        "actions": to_segments(buf.actions, length),
        "old_logp": to_segments(buf.logp, length),
        "starts": to_segments(buf.starts, length),
        "h0": buf.h_seg.reshape(-1, *buf.h_seg.shape[2:]),  # [S, N, H], same s = k·E + e order
        "channel": ChannelDraws(cut[0], cut[1], prev),  # every field None on the perfect channel
    }


def minibatch(seg: dict[str, Any], adv: Tensor, ret: Tensor, idx: Tensor) -> Minibatch:
    """Segments ``idx`` (long [B], or [n, B] for n minibatches at once: the index's axes replace S) of a rollout
    cut by ``rollout_segments``, with its advantages and returns [L, S, N]."""
    noise, hear, prev = seg["channel"]
    return Minibatch(
        obs={k: v[:, idx] for k, v in seg["obs"].items()},
        actions=seg["actions"][:, idx],
        old_logp=seg["old_logp"][:, idx],
        advantages=adv[:, idx],
        returns=ret[:, idx],
        starts=seg["starts"][:, idx],
        h0=seg["h0"][idx],
        segments=idx,
        channel=ChannelDraws(
            None if noise is None else noise[:, idx],
            None if hear is None else hear[:, idx],
            None if prev is None else prev[idx],
        ),
    )


def _minibatch_major(mb: Minibatch) -> Minibatch:
    """A ``minibatch`` taken with an [n, B] index, its minibatch axis first and contiguous: [n, L, B, ...]."""

    def front(x: Tensor) -> Tensor:
        return x.movedim(1, 0).contiguous()

    noise, hear, prev = mb.channel if mb.channel is not None else (None, None, None)
    return mb._replace(
        obs={k: front(v) for k, v in mb.obs.items()},
        actions=front(mb.actions),
        old_logp=front(mb.old_logp),
        advantages=front(mb.advantages),
        returns=front(mb.returns),
        starts=front(mb.starts),
        channel=ChannelDraws(None if noise is None else front(noise), None if hear is None else front(hear), prev),
    )


def epoch_minibatches(
    segs: Sequence[dict[str, Any]], cuts: Sequence[tuple[Tensor, Tensor]], perms: Sequence[Tensor], b: int
) -> list[Minibatch]:
    """One epoch's minibatches of K members, each stacked over the members: leaves [K, L, B, ...] (h0 [K, B, N, H]).

    Member k's j-th minibatch holds its segments ``perms[k][jB:(j+1)B]`` (the last one shorter when B
    does not divide S), exactly what ``minibatch`` gives for that slice; ``cuts[k]`` are its
    advantages and returns cut into segments.
    """
    n_seg = int(perms[0].numel())
    full = n_seg // b * b
    out: list[Minibatch] = []
    if full:
        wholes = [
            _minibatch_major(minibatch(sg, adv, ret, perm[:full].reshape(-1, b)))
            for sg, (adv, ret), perm in zip(segs, cuts, perms)
        ]
        # [n, K, ...]: a view for a single run, one stack per tensor and epoch for a population.
        if len(wholes) == 1:
            stacked = tree_map(lambda x: None if x is None else x.unsqueeze(1), wholes[0])
        else:
            stacked = tree_map(lambda *xs: None if xs[0] is None else torch.stack(xs, dim=1), wholes[0], *wholes[1:])
        out = [tree_map(lambda x, j=j: None if x is None else x[j], stacked) for j in range(full // b)]
    if full < n_seg:
        rest = [minibatch(sg, adv, ret, perm[full:]) for sg, (adv, ret), perm in zip(segs, cuts, perms)]
        out.append(stack_members(rest))
    return out
