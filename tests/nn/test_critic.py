"""CentralCritic: shapes, V_i ignores a_i but sees a_j, and its input equals a naive construction."""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from teamgail.nn import CentralCritic
from teamgail.nn.critic import _gather_table
from teamgail.spaces import TeamSpec

ObsFn = Callable[[TeamSpec, tuple[int, ...], torch.Generator], dict[str, torch.Tensor]]


def _actions(spec: TeamSpec, lead: tuple[int, ...], gen: torch.Generator) -> torch.Tensor:
    return (torch.rand(*lead, spec.n_agents, generator=gen) * torch.as_tensor(spec.n_actions)).long()


def test_shape(spec: TeamSpec, random_obs: ObsFn) -> None:
    gen = torch.Generator().manual_seed(0)
    critic = CentralCritic(spec, 32, generator=gen)
    assert critic(random_obs(spec, (5, 3), gen), _actions(spec, (5, 3), gen)).shape == (5, 3, spec.n_agents)


def test_value_ignores_own_action_and_sees_the_others(hetero: TeamSpec, random_obs: ObsFn) -> None:
    gen = torch.Generator().manual_seed(1)
    critic = CentralCritic(hetero, 32, generator=gen)
    obs = random_obs(hetero, (7,), gen)
    a = _actions(hetero, (7,), gen)
    base = critic(obs, a)
    for i in range(hetero.n_agents):
        b = a.clone()
        b[:, i] = (b[:, i] + 1) % int(hetero.n_actions[i])
        v = critic(obs, b)
        torch.testing.assert_close(v[:, i], base[:, i], atol=0, rtol=0)
        others = [j for j in range(hetero.n_agents) if j != i]
        assert (v[:, others] - base[:, others]).abs().max() > 1e-6


def test_input_matches_naive_construction(hetero: TeamSpec, random_obs: ObsFn) -> None:
    gen = torch.Generator().manual_seed(2)
    obs = random_obs(hetero, (4,), gen)
    a = _actions(hetero, (4,), gen)
    per_agent_obs = [obs[name][:, k] for c in hetero.classes for name, k in [(c.name, k) for k in range(c.count)]]
    onehots = [F.one_hot(a[:, j], int(hetero.n_actions[j])).float() for j in range(hetero.n_agents)]
    blocks = torch.cat([torch.cat([o, h], -1) for o, h in zip(per_agent_obs, onehots)], -1)
    tables = _gather_table(hetero)
    for c in hetero.classes:
        for k, i in enumerate(range(hetero.class_slices[c.name].start, hetero.class_slices[c.name].stop)):
            naive = [per_agent_obs[i]]
            for j in range(hetero.n_agents):
                if j != i:
                    naive += [per_agent_obs[j], onehots[j]]
            torch.testing.assert_close(blocks[:, tables[c.name][k]], torch.cat(naive, -1), atol=0, rtol=0)
