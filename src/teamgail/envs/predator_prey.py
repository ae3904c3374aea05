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
    """E copies of Predator-Prey; state: ``pred [E, P, 2]``, ``prey [E, 2]``, ``t [E]``."""

    def __init__(self, config: PredatorPreyConfig, num_envs: int = 1, seed: int | None = None, env_id: str = "pp"):
        super().__init__(num_envs, seed)
        self.config = config
        predator = AgentClass("predator", config.n_predators, 5, config.vision, CHANNELS)
        self.spec = TeamSpec(env_id, (predator,), config.size, config.max_steps)
        self._offsets = grid.window_offsets(config.size, config.vision)

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        cells = grid.distinct_cells(self.rng, n, self.config.size, self.config.n_predators + 1)
        return {"pred": cells[:, :-1].copy(), "prey": cells[:, -1].copy(), "t": np.zeros(n, dtype=np.int64)}

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.state
        # A predator already on the prey is frozen; reward 0 on the prey, -0.05 elsewhere (ENVS.md §2.1).
        frozen = (s["pred"] == s["prey"][:, None]).all(-1)
        s["pred"] = grid.move(s["pred"], actions, self.config.size, frozen)
        on_prey = (s["pred"] == s["prey"][:, None]).all(-1)
        reward = np.where(on_prey, np.float32(0.0), STEP_PENALTY).astype(np.float32)
        return reward, on_prey.all(-1)

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        s = self.state if idx is None else {k: v[idx] for k, v in self.state.items()}
        size, v = self.config.size, self.config.vision
        planes = grid.padded_planes(len(s["t"]), len(CHANNELS), size, v, oob_channel=2)
        pred_idx = grid.planes_index(s["pred"], size, v)
        grid.mark(planes, 0, pred_idx)
        grid.mark(planes, 1, grid.planes_index(s["prey"][:, None], size, v))
        vision = grid.windows(planes, pred_idx, self._offsets)
        return {"predator": np.concatenate([grid.norm_pos(s["pred"], size), vision], axis=-1)}

    def frame(self, e: int = 0) -> GridFrame:
        s = self.state
        agents = [("predator", int(x), int(y)) for x, y in s["pred"][e]]
        return GridFrame(self.config.size, agents, {"prey": [tuple(int(c) for c in s["prey"][e])]}, int(s["t"][e]))
