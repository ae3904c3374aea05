"""Discriminator variants: shapes, registry, input dependence (local / central / mixed), per-class parameters."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from disc_helpers import random_actions, random_obs

from teamgail.discriminators import DISCRIMINATOR_KINDS, make_discriminator, mixed_features
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


def _agent_obs(spec: TeamSpec, obs: dict[str, torch.Tensor], i: int) -> torch.Tensor:
    """Observation [B, O] of canonical agent i."""
    name = spec.agent_class[i]
    return obs[name][:, i - spec.class_slices[name].start]


@pytest.mark.parametrize("kind", DISCRIMINATOR_KINDS)
@pytest.mark.parametrize("env_id", ["pp-5x5", "pcp-5x5", "hetero"])
def test_shapes_any_lead_dims(kind: str, env_id: str, hetero: TeamSpec) -> None:
    spec = hetero if env_id == "hetero" else make_env(env_id, 1, 0).spec
    gen = torch.Generator().manual_seed(0)
    disc = make_discriminator(kind, spec, hidden=16, generator=gen)
    assert disc.logits_expert_is_high
    for lead in [(7,), (3, 5)]:
        logits = disc(random_obs(spec, lead, gen), random_actions(spec, lead, gen))
        assert logits.shape == (*lead, spec.n_agents)
        assert torch.isfinite(logits).all()


def test_unknown_kind_lists_the_kinds(hetero: TeamSpec) -> None:
    with pytest.raises(TeamGailError, match="local, central, mixed, control"):
        make_discriminator("gail", hetero)


def test_generator_makes_init_deterministic(hetero: TeamSpec) -> None:
    a = make_discriminator("mixed", hetero, generator=torch.Generator().manual_seed(3))
    b = make_discriminator("mixed", hetero, generator=torch.Generator().manual_seed(3))
    c = make_discriminator("mixed", hetero, generator=torch.Generator().manual_seed(4))
    pa, pb, pc = (torch.cat([p.flatten() for p in d.parameters()]) for d in (a, b, c))
    assert torch.equal(pa, pb) and not torch.equal(pa, pc)


def test_central_logit_is_shared_and_sees_every_agent(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(1)
    disc = make_discriminator("central", hetero, generator=gen)
    obs, a = random_obs(hetero, (9,), gen), random_actions(hetero, (9,), gen)
    logits = disc(obs, a)
    assert torch.equal(logits, logits[:, :1].expand_as(logits))
    b = a.clone()
    b[:, 3] = (b[:, 3] + 1) % 6  # only the blind agent's action changes
    assert (disc(obs, b) - logits).abs().min() > 0  # ... and every agent's logit moves


def test_local_logit_depends_only_on_own_obs_and_action(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(2)
    disc = make_discriminator("local", hetero, generator=gen)
    obs = {k: v.requires_grad_() for k, v in random_obs(hetero, (6,), gen).items()}
    a = random_actions(hetero, (6,), gen)
    base = disc(obs, a)
    for i in range(hetero.n_agents):
        grads = torch.autograd.grad(base[:, i].sum(), list(obs.values()), retain_graph=True)
        by_class = dict(zip(obs, grads))
        for j in range(hetero.n_agents):
            name = hetero.agent_class[j]
            g = by_class[name][:, j - hetero.class_slices[name].start]
            assert (g.abs().max() > 0) == (i == j), (i, j)
        for j in range(hetero.n_agents):
            b = a.clone()
            b[:, j] = (b[:, j] + 1) % int(hetero.n_actions[j])
            moved = (disc(obs, b)[:, i] - base[:, i]).abs().max() > 0
            assert bool(moved) == (i == j), (i, j)


def test_mixed_features_layout_is_own_then_others_then_own_action(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(3)
    obs, a = random_obs(hetero, (4,), gen), random_actions(hetero, (4,), gen)
    feats = mixed_features(hetero, obs, a)
    for i in range(hetero.n_agents):
        name = hetero.agent_class[i]
        others = [_agent_obs(hetero, obs, j) for j in range(hetero.n_agents) if j != i]
        naive = torch.cat([_agent_obs(hetero, obs, i), *others, F.one_hot(a[:, i], int(hetero.n_actions[i]))], -1)
        got = feats[name][:, i - hetero.class_slices[name].start]
        torch.testing.assert_close(got, naive.float(), atol=0, rtol=0)


def test_mixed_is_equivariant_to_swapping_two_agents_of_a_class(hetero: TeamSpec) -> None:
    """Swapping predators 0 and 1 (obs and action) swaps their logits — true only if the own obs comes first.

    Agent 0's input after the swap is ``[o_1, o_0, o_2, o_3, a_1]``, which is agent 1's input before it
    when (and only when) each agent sees itself first; with a fixed canonical layout it would differ.
    """
    gen = torch.Generator().manual_seed(4)
    disc = make_discriminator("mixed", hetero, generator=gen)
    obs, a = random_obs(hetero, (8,), gen), random_actions(hetero, (8,), gen)
    base = disc(obs, a)
    swapped_obs = {**obs, "predator": obs["predator"][:, [1, 0, 2]]}
    swapped_a = a[:, [1, 0, 2, 3]]
    out = disc(swapped_obs, swapped_a)
    torch.testing.assert_close(out[:, 0], base[:, 1])
    torch.testing.assert_close(out[:, 1], base[:, 0])
    assert (out[:, 2] - base[:, 2]).abs().max() > 1e-6  # agent 2 sees its others in a new order


def test_mixed_sees_all_observations_but_only_own_action(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(5)
    disc = make_discriminator("mixed", hetero, generator=gen)
    obs, a = random_obs(hetero, (6,), gen), random_actions(hetero, (6,), gen)
    base = disc(obs, a)
    moved_obs = {**obs, "capture": obs["capture"] + 1.0}  # the blind agent's observation
    assert (disc(moved_obs, a) - base).abs().min(dim=0).values.min() > 0  # every agent's logit moves
    for j in range(hetero.n_agents):
        b = a.clone()
        b[:, j] = (b[:, j] + 1) % int(hetero.n_actions[j])
        diff = (disc(obs, b) - base).abs().max(dim=0).values
        assert diff[j] > 0 and all(diff[i] == 0 for i in range(hetero.n_agents) if i != j)


@pytest.mark.parametrize("kind", ["local", "mixed"])
def test_each_class_has_its_own_network(kind: str, hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(6)
    disc = make_discriminator(kind, hetero, generator=gen)
    nets = disc.mlps
    assert set(nets) == {"predator", "capture"}
    ids = {name: {id(p) for p in net.parameters()} for name, net in nets.items()}
    assert not ids["predator"] & ids["capture"]
    obs, a = random_obs(hetero, (5,), gen), random_actions(hetero, (5,), gen)
    base = disc(obs, a)
    with torch.no_grad():
        nets["capture"][-1].bias.add_(1.0)
    out = disc(obs, a)
    torch.testing.assert_close(out[:, :3], base[:, :3], atol=0, rtol=0)  # predators untouched
    torch.testing.assert_close(out[:, 3], base[:, 3] + 1.0)
