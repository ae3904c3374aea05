"""Predator-Capture-Prey (ENVS.md §3.1): sighted predators find a static prey; blind capture agents must capture it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teamgail.envs import grid
from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.spaces import AgentClass, TeamSpec

STEP_PENALTY = np.float32(-0.05)
CAPTURE_REWARD = np.float32(0.0)
CAPTURE = grid.SPECIAL
CHANNELS = ("predator", "capture", "prey", "out_of_bounds")


@dataclass(frozen=True)
class PredatorCaptureConfig:
    """One Predator-Capture-Prey setting (thesis sizes in the registry)."""

    size: int = 5
    """Grid side N."""
    n_predators: int = 2
    """Number of sighted predators (Discrete(5): moves and stay)."""
    n_capture: int = 1
    """Number of blind capture agents (Discrete(6): moves, stay and 5 = capture)."""
    vision: int = 0
    """Predator vision radius v (window 2v+1); capture agents observe their position only."""
    max_steps: int = 40
    """Episode horizon (truncation)."""


class PredatorCapture(BatchedEnv):
    """E copies of PCP; state: ``pred [E, P, 2]``, ``cap [E, C, 2]``, ``captured [E, C]``, ``prey [E, 2]``, ``t [E]``."""

    def __init__(
        self, config: PredatorCaptureConfig, num_envs: int = 1, seed: int | None = None, env_id: str = "pcp"
    ) -> None:
        super().__init__(num_envs, seed)
        self.config = config
        predator = AgentClass("predator", config.n_predators, 5, config.vision, CHANNELS)
        capture = AgentClass("capture", config.n_capture, 6, None)
        self.spec = TeamSpec(env_id, (predator, capture), config.size, config.max_steps)
        self._offsets = grid.window_offsets(config.size, config.vision)

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        p, c = self.config.n_predators, self.config.n_capture
        # Every agent and the prey start on distinct cells (ENVS.md §1, initialisation).
        cells = grid.distinct_cells(self.rng, n, self.config.size, p + c + 1)
        return {
            "pred": cells[:, :p].copy(),
            "cap": cells[:, p : p + c].copy(),
            "captured": np.zeros((n, c), dtype=bool),
            "prey": cells[:, -1].copy(),
            "t": np.zeros(n, dtype=np.int64),
        }

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, size, p = self.state, self.config.size, self.config.n_predators
        prey = s["prey"][:, None]
        pred_act, cap_act = actions[:, :p], actions[:, p:]

        # Predators follow the PP rule: frozen once on the prey, 0 reward there, -0.05 elsewhere (ENVS.md §3.1 step 2).
        pred_frozen = (s["pred"] == prey).all(-1)
        s["pred"] = grid.move(s["pred"], pred_act, size, pred_frozen)
        pred_on = (s["pred"] == prey).all(-1)
        pred_reward = np.where(pred_on, np.float32(0.0), STEP_PENALTY)

        # Capture agents (step 3): one on the prey is frozen whatever it does; pressing 5 there captures.
        # Capture (action 5) elsewhere moves nowhere, so it is a no-op; arriving gives no reward change.
        cap_on = (s["cap"] == prey).all(-1)
        newly = cap_on & ~s["captured"] & (cap_act == CAPTURE)
        was_captured = s["captured"].copy()
        s["captured"] = s["captured"] | newly
        s["cap"] = grid.move(s["cap"], cap_act, size, cap_on)
        cap_reward = np.where(was_captured & cap_on, np.float32(0.0), STEP_PENALTY)
        cap_reward = np.where(newly, CAPTURE_REWARD, cap_reward)

        reward = np.concatenate([pred_reward, cap_reward], axis=1).astype(np.float32)
        # Done when every capture agent has captured and every predator stands on the prey.
        terminated = s["captured"].all(-1) & pred_on.all(-1)
        return reward, terminated

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        s = self.state if idx is None else {k: v[idx] for k, v in self.state.items()}
        size, v = self.config.size, self.config.vision
        planes = grid.padded_planes(len(s["t"]), len(CHANNELS), size, v, oob_channel=3)
        pred_idx = grid.planes_index(s["pred"], size, v)
        grid.mark(planes, 0, pred_idx)
        grid.mark(planes, 1, grid.planes_index(s["cap"], size, v))
        grid.mark(planes, 2, grid.planes_index(s["prey"][:, None], size, v))
        vision = grid.windows(planes, pred_idx, self._offsets)
        return {
            "predator": np.concatenate([grid.norm_pos(s["pred"], size), vision], axis=-1),
            # Blind capture agents observe only their own normalised position (ENVS.md §3.1).
            "capture": grid.norm_pos(s["cap"], size),
        }

    def frame(self, e: int = 0) -> GridFrame:
        s = self.state
        agents = [("predator", int(x), int(y)) for x, y in s["pred"][e]]
        agents += [("capture", int(x), int(y)) for x, y in s["cap"][e]]
        captured = [(int(x), int(y)) for (x, y), done in zip(s["cap"][e], s["captured"][e]) if done]
        targets = {"prey": [tuple(int(c) for c in s["prey"][e])], "captured": captured}
        return GridFrame(self.config.size, agents, targets, int(s["t"][e]))
