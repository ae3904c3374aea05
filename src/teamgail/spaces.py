"""TeamSpec: agent ids in canonical order, agent classes, per-class spaces and the flat observation encoding.

Flat observation encoding (the one the networks and datasets use, after MixTURE's sorted-key
flattening, ENVS.md §1): ``[pos_x, pos_y]`` followed, for sighted classes, by the vision window
flattened channel-major, i.e. ``vision[c, row, col]`` with ``row`` the y offset and ``col`` the
x offset from ``-v`` to ``+v``. ``pos = (x / (N-1) * 2 - 1, y / (N-1) * 2 - 1)``. Blind classes
observe ``pos`` only. Wrappers may append ``extra_obs`` features (e.g. received comm symbols).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class AgentClass:
    """One class of identical agents (shared sensors, actions and, by default, parameters)."""

    name: str
    """Class name, e.g. ``predator``, ``capture``, ``perception``, ``action``."""
    count: int
    """Number of agents of this class in the team."""
    n_actions: int
    """Size of the Discrete action space (5 moves+stay, 6 with capture/extinguish)."""
    vision: int | None
    """Vision radius v (window 2v+1); None for blind agents, which observe ``pos`` only."""
    channels: tuple[str, ...] = ()
    """Names of the binary vision channels in encoding order (empty for blind agents)."""
    extra_obs: int = 0
    """Features appended after pos and vision (e.g. the one-hot symbols heard on a discrete comm channel)."""

    @property
    def blind(self) -> bool:
        """True when the class observes its own position only."""
        return self.vision is None

    @property
    def window(self) -> int:
        """Side 2v+1 of the vision window (0 for blind agents)."""
        return 0 if self.vision is None else 2 * self.vision + 1

    @property
    def obs_dim(self) -> int:
        """Length of the flat observation: 2 (pos) + C·(2v+1)² (vision) + extra features."""
        return 2 + len(self.channels) * self.window**2 + self.extra_obs

    def agent_ids(self) -> tuple[str, ...]:
        """Ids ``{name}_{k}`` of this class's agents in canonical order."""
        return tuple(f"{self.name}_{k}" for k in range(self.count))


@dataclass(frozen=True)
class TeamSpec:
    """The team of an environment: classes in canonical order, agents in canonical order within a class."""

    env_id: str
    """Registered environment id, e.g. ``pcp-5x5``."""
    classes: tuple[AgentClass, ...]
    """Agent classes; the canonical agent order is class by class, then by index."""
    grid_size: int
    """Side N of the square grid (0 for non-grid environments)."""
    max_steps: int
    """Episode horizon: an episode still running at this step count is truncated."""

    @cached_property
    def agent_ids(self) -> tuple[str, ...]:
        """All agent ids in canonical order."""
        return tuple(a for c in self.classes for a in c.agent_ids())

    @property
    def n_agents(self) -> int:
        """Team size N."""
        return sum(c.count for c in self.classes)

    @cached_property
    def class_slices(self) -> dict[str, slice]:
        """Slice of the canonical agent axis that holds each class."""
        out: dict[str, slice] = {}
        start = 0
        for c in self.classes:
            out[c.name] = slice(start, start + c.count)
            start += c.count
        return out

    @cached_property
    def agent_class(self) -> tuple[str, ...]:
        """Class name of each agent in canonical order."""
        return tuple(c.name for c in self.classes for _ in range(c.count))

    @cached_property
    def n_actions(self) -> np.ndarray:
        """Action count of each agent in canonical order, shape [N]."""
        return np.array([c.n_actions for c in self.classes for _ in range(c.count)], dtype=np.int64)

    def cls(self, name: str) -> AgentClass:
        """The agent class called ``name``."""
        for c in self.classes:
            if c.name == name:
                return c
        raise KeyError(name)
