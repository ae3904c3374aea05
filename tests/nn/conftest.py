"""Team specs for the network tests: registered settings and hand-built heterogeneous teams."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from teamgail.envs.registry import make_env
from teamgail.spaces import AgentClass, TeamSpec

torch.set_num_threads(1)


def hetero_spec() -> TeamSpec:
    """2 sighted predators (v=1, 3 channels, 5 actions) + 1 blind capture agent with Discrete(6)."""
    sighted = AgentClass("predator", 2, 5, 1, ("predator", "prey", "out_of_bounds"))
    blind = AgentClass("capture", 1, 6, None)
    return TeamSpec("hetero", (sighted, blind), 5, 20)


def specs() -> dict[str, TeamSpec]:
    """Every spec the shape tests run on."""
    out = {env_id: make_env(env_id, 1, 0).spec for env_id in ("pp-5x5", "pp-10x10")}
    out["hetero"] = hetero_spec()
    return out


@pytest.fixture(params=["pp-5x5", "pp-10x10", "hetero"])
def spec(request: pytest.FixtureRequest) -> TeamSpec:
    """One of the test specs."""
    return specs()[request.param]


def _random_obs(spec: TeamSpec, lead: tuple[int, ...], gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Random observations {class: [*lead, N_c, O_c]}."""
    return {c.name: torch.randn(*lead, c.count, c.obs_dim, generator=gen) for c in spec.classes}


@pytest.fixture
def hetero() -> TeamSpec:
    """The hand-built heterogeneous team (2 sighted + 1 blind with Discrete(6))."""
    return hetero_spec()


@pytest.fixture
def random_obs() -> Callable[[TeamSpec, tuple[int, ...], torch.Generator], dict[str, torch.Tensor]]:
    """``random_obs(spec, lead, generator)`` -> {class: [*lead, N_c, O_c]}."""
    return _random_obs
