"""Speaker–listener: a tiny heterogeneous PettingZoo env and its expert, for the tutorial in docs/custom_env.md.

A blind ``listener`` walks on a ``size × size`` grid towards a goal cell that only the ``speaker``
sees. The speaker cannot move (its one action does nothing): whatever it knows must reach the
listener through the team's learned communication channel. An episode terminates when the
listener stands on the goal and is truncated after ``max_cycles`` steps.

* speaker_0 observes ``Dict(goal=Box[2], listener=Box[2])``: both cells scaled to [0, 1];
  flattened by teamgail (sorted keys) as ``[goal_x, goal_y, listener_x, listener_y]``.
* listener_0 observes ``Box[2]``: its own cell scaled to [0, 1].
* Actions: speaker ``Discrete(1)``; listener ``Discrete(5)`` = stay, right, left, down, up.
* Rewards (both agents): -0.1 per step, +1 on reaching the goal.

This file is written as a user would write it: the env depends on PettingZoo and numpy only;
the expert (the demonstrator teamgail imitates) uses teamgail's ``TeamController`` API.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from teamgail.experts.base import TeamController

MOVES = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]])
"""Listener moves (dx, dy): stay, right, left, down, up (y grows downwards, as on screen)."""


class SpeakerListenerEnv(ParallelEnv):
    """One speaker that sees the goal, one blind listener that must reach it."""

    metadata: ClassVar[dict[str, Any]] = {"name": "speaker_listener_v0", "render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, size: int = 5, max_cycles: int = 16, render_mode: str | None = None) -> None:
        if size < 2 or max_cycles < 1:
            raise ValueError(f"need size >= 2 and max_cycles >= 1, got {size} and {max_cycles}.")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}.")
        self.size, self.max_cycles, self.render_mode = size, max_cycles, render_mode
        self.possible_agents = ["speaker_0", "listener_0"]
        self.agents: list[str] = []
        cell = spaces.Box(0.0, 1.0, (2,), np.float32)
        # The same space objects on every call (PettingZoo's API test checks it).
        self._obs_spaces = {"speaker_0": spaces.Dict({"goal": cell, "listener": cell}), "listener_0": cell}
        self._act_spaces = {"speaker_0": spaces.Discrete(1), "listener_0": spaces.Discrete(len(MOVES))}
        self._rng = np.random.default_rng()
        self.goal = np.zeros(2, dtype=np.int64)
        self.pos = np.zeros(2, dtype=np.int64)
        self.t = 0

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_spaces[agent]

    def _obs(self) -> dict[str, Any]:
        scale = np.float32(self.size - 1)
        goal, pos = (self.goal / scale).astype(np.float32), (self.pos / scale).astype(np.float32)
        return {"speaker_0": {"goal": goal, "listener": pos.copy()}, "listener_0": pos}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        cells = self._rng.choice(self.size * self.size, size=2, replace=False)  # goal and start differ
        self.goal = np.array(divmod(int(cells[0]), self.size))[::-1]
        self.pos = np.array(divmod(int(cells[1]), self.size))[::-1]
        self.t = 0
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        dx, dy = MOVES[int(actions["listener_0"])]
        self.pos = np.array(
            [min(max(self.pos[0] + dx, 0), self.size - 1), min(max(self.pos[1] + dy, 0), self.size - 1)]
        )
        self.t += 1
        reached = bool((self.pos == self.goal).all())
        timeout = self.t >= self.max_cycles and not reached
        reward = 1.0 if reached else -0.1
        obs = self._obs()
        agents = self.agents
        if reached or timeout:
            self.agents = []
        return (
            obs,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, reached),
            dict.fromkeys(agents, timeout),
            {a: {} for a in agents},
        )

    def render(self) -> np.ndarray | None:
        """uint8 [H, W, 3]: a header strip whose bar grows with t, the grid, the goal (green), the listener (blue)."""
        if self.render_mode != "rgb_array":
            return None
        cell, head = 32, 8
        side = self.size * cell + 1
        img = np.full((head + side, side, 3), 245, dtype=np.uint8)
        img[: head - 2, : max(1, side * self.t // self.max_cycles)] = (120, 120, 120)
        grid = img[head:]
        grid[::cell, :] = 190
        grid[:, ::cell] = 190
        for (x, y), colour, inset in ((self.goal, (90, 200, 90), 2), (self.pos, (40, 90, 220), 8)):
            grid[y * cell + inset : (y + 1) * cell + 1 - inset, x * cell + inset : (x + 1) * cell + 1 - inset] = colour
        return img

    def close(self) -> None:
        pass


def make_env() -> SpeakerListenerEnv:
    """The tutorial's env factory: ``--env examples.speaker_listener:make_env`` (rgb_array so GIFs can be drawn)."""
    return SpeakerListenerEnv(render_mode="rgb_array")


def expert_actions(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The expert as a plain team function: teamgail's flat obs ``{class: [E, N_c, O_c]}`` -> actions int64 [E, 2].

    The speaker's flat observation is ``[goal_x, goal_y, listener_x, listener_y]``; the listener
    walks along x first, then along y. Canonical agent order: speaker_0, listener_0.
    """
    speaker = obs["speaker"][:, 0]
    dx, dy = speaker[:, 0] - speaker[:, 2], speaker[:, 1] - speaker[:, 3]
    eps = 1e-6  # scaled cells differ by at least 1 / (size - 1)
    move = np.select([dx > eps, dx < -eps, dy > eps, dy < -eps], [1, 2, 3, 4], default=0)
    return np.stack([np.zeros_like(move), move], axis=1).astype(np.int64)


class SpeakerListenerExpert(TeamController):
    """The same expert as a TeamController (the form to use when the expert keeps memory across steps)."""

    name = "speaker_listener_expert"

    def reset(self, idx: np.ndarray) -> None:
        """The expert is memoryless."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Joint actions [E, 2]: speaker 0, listener towards the goal."""
        return expert_actions(obs)
