"""Predator-Capture-Prey (ENVS.md §3.1): sighted predators find a static prey; blind capture agents must capture it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teamgail.envs import grid
from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.errors import TeamGailError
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
    """E copies of PCP; state: flat cells ``pred [E, P]``, ``cap [E, C]``, ``prey [E]`` (c = y·N + x),
    ``captured [E, C]`` bool, ``t [E]``."""

    def __init__(
        self, config: PredatorCaptureConfig, num_envs: int = 1, seed: int | None = None, env_id: str = "pcp"
    ) -> None:
        _validate(config)
        super().__init__(num_envs, seed)
        self.config = config
        predator = AgentClass("predator", config.n_predators, 5, config.vision, CHANNELS)
        capture = AgentClass("capture", config.n_capture, 6, None)
        self.spec = TeamSpec(env_id, (predator, capture), config.size, config.max_steps)
        self.tables = grid.GridTables(config.size, config.vision, len(CHANNELS))

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        p, c = self.config.n_predators, self.config.n_capture
        # Every agent and the prey start on distinct uniform cells (ENVS.md §1, initialisation).
        cells = np.argsort(self.rng.random((n, self.config.size**2)), axis=1)[:, : p + c + 1]
        return {
            "pred": cells[:, :p].copy(),
            "cap": cells[:, p : p + c].copy(),
            "captured": np.zeros((n, c), dtype=bool),
            "prey": cells[:, -1].copy(),
            "t": np.zeros(n, dtype=np.int64),
        }

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, p = self.state, self.config.n_predators
        prey = s["prey"][:, None]
        pred_act, cap_act = actions[:, :p], actions[:, p:]

        reward = np.full(actions.shape, STEP_PENALTY, dtype=np.float32)
        # Predators follow the PP rule: frozen once on the prey, 0 there, -0.05 elsewhere (ENVS.md §3.1 step 2).
        pred = s["pred"]
        pred = s["pred"] = np.where(pred == prey, pred, self.tables.move(pred, pred_act))
        pred_on = pred == prey
        reward[:, :p][pred_on] = 0.0

        # Capture agents (step 3): one on the prey is frozen whatever it does, and pressing 5 there captures.
        # Action 5 elsewhere moves nowhere (a no-op); arriving on the prey changes no reward.
        cap, captured = s["cap"], s["captured"]
        cap_on = cap == prey
        newly = cap_on & (cap_act == CAPTURE) & ~captured
        cap_reward = reward[:, p:]
        cap_reward[cap_on & captured] = 0.0
        cap_reward[newly] = CAPTURE_REWARD
        captured |= newly
        s["cap"] = np.where(cap_on, cap, self.tables.move(cap, cap_act))

        # Done when every capture agent has captured and every predator stands on the prey.
        terminated = captured.all(-1) & pred_on.all(-1)
        return reward, terminated

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        pick = (lambda a: a) if idx is None else (lambda a: a[idx])
        pred, cap, prey = pick(self.state["pred"]), pick(self.state["cap"]), pick(self.state["prey"])
        entities = {0: pred, 1: cap, 2: prey[:, None]}
        return {
            "predator": self.tables.observe(pred, entities, oob_channel=3),
            # Blind capture agents observe only their own normalised position (ENVS.md §3.1).
            "capture": self.tables.positions(cap),
        }

    def frame(self, e: int = 0) -> GridFrame:
        xy, s = self.tables.xy, self.state
        agents = [("predator", int(xy[c, 0]), int(xy[c, 1])) for c in s["pred"][e]]
        agents += [("capture", int(xy[c, 0]), int(xy[c, 1])) for c in s["cap"][e]]
        captured = [(int(xy[c, 0]), int(xy[c, 1])) for c, done in zip(s["cap"][e], s["captured"][e]) if done]
        prey = xy[s["prey"][e]]
        targets = {"prey": [(int(prey[0]), int(prey[1]))], "captured": captured}
        return GridFrame(self.config.size, agents, targets, int(s["t"][e]))


def _validate(cfg: PredatorCaptureConfig) -> None:
    """Raise a TeamGailError for a setting the rules cannot start."""
    if cfg.size < 2:
        raise TeamGailError(f"size must be at least 2, got {cfg.size}.")
    if cfg.n_predators < 1 or cfg.n_capture < 0 or cfg.vision < 0:
        raise TeamGailError(
            f"PCP needs n_predators >= 1, n_capture >= 0 and vision >= 0, got {cfg.n_predators}, "
            f"{cfg.n_capture} and {cfg.vision}."
        )
    if cfg.n_predators + cfg.n_capture + 1 > cfg.size**2:
        raise TeamGailError(
            f"{cfg.n_predators + cfg.n_capture} agents and a prey need distinct cells but the grid has {cfg.size**2}."
        )
