"""The discriminator's view of the last k steps (beyond the thesis): each agent's observation with its k − 1 before.

The thesis' discriminators judge one step, (o_t, a_t) (§4.2), while its experts act on a team memory
of the whole episode (ENVS.md §6), so a team that explores in a different order than the expert's
can visit the same (o, a) pairs as often and still take longer. With ``--imitation.disc-history k``
each agent's discriminator observation becomes ``[o_t, o_{t-1}, onehot a_{t-1}, ..., o_{t-k+1},
onehot a_{t-k+1}]``, every lag zero where it reaches back past the episode's first step — comm-LFD's
"last k observations" (Appendix B) given to the discriminator. The policy is unchanged. A rollout's
first steps take their past from the rollout before (``HistoryTail``), so nothing depends on where
an iteration cuts the episodes.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from teamgail.data.demonstrations import Demonstrations
from teamgail.data.samplers import demo_tensors
from teamgail.discriminators.base import one_hot_actions
from teamgail.spaces import TeamSpec


class HistoryTail(NamedTuple):
    """The last k − 1 steps of a sequence, which the next one's first steps look back on."""

    obs: dict[str, Tensor]
    """{class: [k - 1, E, N_c, O_c]} observations."""
    actions: Tensor
    """long [k - 1, E, N] actions."""
    starts: Tensor
    """bool [k - 1, E]: the step was the first of an episode."""


def history_spec(spec: TeamSpec, k: int) -> TeamSpec:
    """``spec`` with each class's observation grown by k − 1 past observations and one-hot actions (the
    discriminator's input; the env and the policy keep ``spec``)."""
    classes = tuple(
        dataclasses.replace(c, extra_obs=c.extra_obs + (k - 1) * (c.obs_dim + c.n_actions)) for c in spec.classes
    )
    return dataclasses.replace(spec, classes=classes)


def _empty_tail(spec: TeamSpec, k: int, num_envs: int) -> HistoryTail:
    """Placeholder steps before a sequence with no past (zeros; ``with_history`` masks every lag into them)."""
    obs = {c.name: torch.zeros(k - 1, num_envs, c.count, c.obs_dim) for c in spec.classes}
    actions = torch.zeros(k - 1, num_envs, spec.n_agents, dtype=torch.long)
    return HistoryTail(obs, actions, torch.ones(k - 1, num_envs, dtype=torch.bool))


def with_history(
    spec: TeamSpec, k: int, obs: dict[str, Tensor], actions: Tensor, starts: Tensor, tail: HistoryTail | None = None
) -> tuple[dict[str, Tensor], HistoryTail]:
    """Each step joined by its k − 1 before: obs {class: [T, E, N_c, O_c]}, actions long [T, E, N], starts bool [T, E]
    and ``tail``, the steps before them (None: none, so step 0 counts as an episode's first) -> ({class: [T, E,
    N_c, O_c + (k-1)(O_c + A_c)]}, the tail the next sequence looks back on).

    Lag j of step t is step t − j's observation and one-hot action, kept only when no episode starts in
    (t − j, t]: every one of those steps belongs to t's episode.
    """
    lag, t_len = k - 1, actions.shape[0]
    if tail is None:  # no past: the first step reads as an episode's first, so no lag reaches the placeholders
        tail, starts = _empty_tail(spec, k, actions.shape[1]), starts.clone()
        starts[0] = True
    ext_obs = {name: torch.cat([tail.obs[name], o]) for name, o in obs.items()}  # [lag + T, E, N_c, O_c]
    ext_actions = torch.cat([tail.actions, actions])
    ext_starts = torch.cat([tail.starts, starts])
    dtype = next(iter(obs.values())).dtype
    onehots = one_hot_actions(spec, ext_actions, dtype)  # {class: [lag + T, E, N_c, A_c]}
    # Episode starts up to each step: lag j is in the same episode iff none lies in (t - j, t].
    count = torch.cumsum(ext_starts.long(), dim=0)
    parts: dict[str, list[Tensor]] = {name: [o] for name, o in obs.items()}
    for j in range(1, lag + 1):
        same = (count[lag:] - count[lag - j : lag - j + t_len]) == 0  # [T, E]
        keep = same[..., None, None].to(dtype)
        for c in spec.classes:
            past_obs = ext_obs[c.name][lag - j : lag - j + t_len]
            past_act = onehots[c.name][lag - j : lag - j + t_len]
            parts[c.name] += [past_obs * keep, past_act * keep]
    out = {name: torch.cat(p, dim=-1) for name, p in parts.items()}
    # The last k - 1 steps of the lag + T: indices T onwards.
    new_tail = HistoryTail({n: o[t_len:] for n, o in ext_obs.items()}, ext_actions[t_len:], ext_starts[t_len:])
    return out, new_tail


def demo_history(demos: Demonstrations, spec: TeamSpec, k: int) -> tuple[dict[str, Tensor], Tensor]:
    """The demos as the discriminator sees them: obs {class: [T, N_c, O_c + (k-1)(O_c + A_c)]}, actions long [T, N]."""
    obs, actions = demo_tensors(demos, spec)
    starts = torch.zeros(actions.shape[0], dtype=torch.bool)
    starts[torch.from_numpy(np.asarray(demos.episode_starts))] = True
    seq = {name: o.unsqueeze(1) for name, o in obs.items()}  # one lane: [T, 1, N_c, O_c]
    out, _ = with_history(spec, k, seq, actions.unsqueeze(1), starts.unsqueeze(1))
    return {name: o.squeeze(1) for name, o in out.items()}, actions
