"""Predator-Prey (ENVS.md §2.1): sighted predators search a grid for a static prey and must all stand on it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teamgail.envs import grid
from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.spaces import AgentClass, TeamSpec

STEP_PENALTY = np.float32(-0.05)
CHANNELS = ("predator", "prey", "out_of_bounds")


@dataclass(frozen=True)
class PredatorPreyConfig:
    """One Predator-Prey setting (thesis sizes in the registry)."""

    size: int = 5
    """Grid side N."""
    n_predators: int = 3
    """Number of predators."""
    vision: int = 0
    """Predator vision radius v (window 2v+1)."""
    max_steps: int = 20
    """Episode horizon (truncation)."""


class PredatorPrey(BatchedEnv):
    """E copies of Predator-Prey; state: flat cells ``pred [E, P]`` and ``prey [E]`` (c = y·N + x), ``t [E]``."""

    def __init__(
        self, config: PredatorPreyConfig, num_envs: int = 1, seed: int | None = None, env_id: str = "pp"
    ) -> None:
        super().__init__(num_envs, seed)
        self.config = config
        predator = AgentClass("predator", config.n_predators, 5, config.vision, CHANNELS)
        self.spec = TeamSpec(env_id, (predator,), config.size, config.max_steps)
        self.tables = grid.GridTables(config.size, config.vision, len(CHANNELS))

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        # Agents and prey on distinct uniform cells (ENVS.md §1, initialisation).
        cells = np.argsort(self.rng.random((n, self.config.size**2)), axis=1)[:, : self.config.n_predators + 1]
        return {"pred": cells[:, :-1].copy(), "prey": cells[:, -1].copy(), "t": np.zeros(n, dtype=np.int64)}

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.state
        prey = s["prey"][:, None]
        # A predator already on the prey is frozen (its action ignored); reward 0 on the prey, -0.05 elsewhere.
        moved = self.tables.move(s["pred"], actions)
        s["pred"] = np.where(s["pred"] == prey, s["pred"], moved)
        on_prey = s["pred"] == prey
        reward = np.where(on_prey, np.float32(0.0), STEP_PENALTY)
        return reward, on_prey.all(-1)

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        pred = self.state["pred"] if idx is None else self.state["pred"][idx]
        prey = self.state["prey"] if idx is None else self.state["prey"][idx]
        return {"predator": self.tables.observe(pred, {0: pred, 1: prey[:, None]}, oob_channel=2)}

    def frame(self, e: int = 0) -> GridFrame:
        xy = self.tables.xy
        agents = [("predator", int(xy[c, 0]), int(xy[c, 1])) for c in self.state["pred"][e]]
        prey = xy[self.state["prey"][e]]
        return GridFrame(self.config.size, agents, {"prey": [(int(prey[0]), int(prey[1]))]}, int(self.state["t"][e]))
