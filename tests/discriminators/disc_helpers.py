"""Shared helpers of the discriminator tests: a heterogeneous team spec and random transition batches."""

from __future__ import annotations

import torch

from teamgail.spaces import AgentClass, TeamSpec

torch.set_num_threads(1)

TRAINED_KINDS = ("local", "central", "mixed")


def hetero_spec() -> TeamSpec:
    """3 sighted predators (v=1, 2 channels → O = 20, 5 actions) + 1 blind capture agent (O = 2, Discrete(6))."""
    sighted = AgentClass("predator", 3, 5, 1, ("predator", "prey"))
    blind = AgentClass("capture", 1, 6, None)
    return TeamSpec("hetero", (sighted, blind), 5, 20)


def random_obs(spec: TeamSpec, lead: tuple[int, ...], gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Random observations {class: [*lead, N_c, O_c]}."""
    return {c.name: torch.randn(*lead, c.count, c.obs_dim, generator=gen) for c in spec.classes}


def random_actions(spec: TeamSpec, lead: tuple[int, ...], gen: torch.Generator) -> torch.Tensor:
    """Uniform valid actions long [*lead, N]."""
    return (torch.rand(*lead, spec.n_agents, generator=gen) * torch.as_tensor(spec.n_actions)).long()
