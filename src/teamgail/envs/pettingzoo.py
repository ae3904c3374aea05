"""The PettingZoo ParallelEnv face of one copy of a registered batched env, with dict observations."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from teamgail.envs.base import GridFrame, Obs
from teamgail.envs.registry import make_env
from teamgail.envs.render import render_ansi, render_rgb
from teamgail.errors import TeamGailError
from teamgail.spaces import AgentClass

RENDER_MODES = ["ansi", "rgb_array"]


class TeamParallelEnv(ParallelEnv):
    """One copy of ``env_id`` as a PettingZoo ParallelEnv.

    Agents are ``spec.agent_ids`` in canonical order. A sighted agent observes
    ``{"pos": float32 [2], "vision": float32 [C, 2v+1, 2v+1]}``, a blind one ``{"pos": ...}``
    (the keys sorted, as gymnasium's Dict orders them, so ``gymnasium.spaces.flatten`` gives
    exactly the flat encoding of ``teamgail.spaces``). The whole team ends together: on the last
    step every agent is terminated (task done) or truncated (time limit), the observation is the
    final one (not the auto-reset one), infos carry ``episode_length`` and ``success``, and
    ``agents`` becomes empty until ``reset``.
    """

    def __init__(self, env_id: str, render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise TeamGailError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}.")
        self.env_id = env_id
        self.render_mode = render_mode
        self.batched = make_env(env_id, num_envs=1, **overrides)
        # The final state of an episode is only drawable if the env keeps it before auto-resetting.
        self.batched.keep_final_frames = True
        self.spec = self.batched.spec
        self.metadata: dict[str, Any] = {"name": f"teamgail_{env_id}", "render_modes": RENDER_MODES, "render_fps": 4}
        self.possible_agents: list[str] = list(self.spec.agent_ids)
        self.agents: list[str] = []
        # agent id -> (its class, its index within the class), to read the per-class flat arrays.
        self._where: dict[str, tuple[AgentClass, int]] = {}
        for c in self.spec.classes:
            for k, a in enumerate(c.agent_ids()):
                self._where[a] = (c, k)
        # Spaces are built once: PettingZoo requires the same object on every call (so seeding them sticks).
        self._obs_spaces = {a: _obs_space(c) for a, (c, _) in self._where.items()}
        self._act_spaces = {a: spaces.Discrete(c.n_actions) for a, (c, _) in self._where.items()}
        self._flat: Obs = {}
        self._final_frame: GridFrame | None = None

    # --- spaces ----------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Dict:
        """The agent's Dict observation space (the same object on every call)."""
        self._check_agent(agent)
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """The agent's Discrete action space (the same object on every call)."""
        self._check_agent(agent)
        return self._act_spaces[agent]

    def _check_agent(self, agent: str) -> None:
        if agent not in self._where:
            raise TeamGailError(
                f"unknown agent {agent!r} for {self.env_id}; agents: {', '.join(self.possible_agents)}."
            )

    # --- dict <-> flat encoding ------------------------------------------------------------
    def from_flat(self, agent: str, vec: np.ndarray) -> dict[str, np.ndarray]:
        """Dict observation of ``agent`` from its flat vector [O_c]: pos = vec[:2], vision = the rest reshaped."""
        self._check_agent(agent)
        c = self._where[agent][0]
        vec = np.asarray(vec, dtype=np.float32)
        if vec.shape != (c.obs_dim,):
            raise TeamGailError(f"flat observation of {agent} must have shape ({c.obs_dim},), got {vec.shape}.")
        out = {"pos": vec[:2].copy()}
        if not c.blind:
            out["vision"] = vec[2:].reshape(len(c.channels), c.window, c.window).copy()
        return out

    def to_flat(self, agent: str, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Flat vector float32 [O_c] of ``agent``'s dict observation: pos, then vision channel-major."""
        self._check_agent(agent)
        c = self._where[agent][0]
        want = {"pos": (2,)} if c.blind else {"pos": (2,), "vision": (len(c.channels), c.window, c.window)}
        got = {k: np.shape(v) for k, v in obs.items()}
        if got != want:
            raise TeamGailError(f"observation of {agent} must have keys and shapes {want}, got {got}.")
        parts = [np.asarray(obs[k], dtype=np.float32).reshape(-1) for k in want]
        return np.concatenate(parts)

    def flat_obs(self) -> dict[str, np.ndarray]:
        """The latest observation of every agent in the flat encoding: ``{agent: float32 [O_c]}``."""
        return {a: self._flat[c.name][0, k].copy() for a, (c, k) in self._where.items()} if self._flat else {}

    def team_obs(self) -> Obs:
        """The latest observation as the batched env gives it, ``{class: float32 [1, N_c, O_c]}`` (for controllers)."""
        return {k: v.copy() for k, v in self._flat.items()}

    def to_action_dict(self, joint: np.ndarray) -> dict[str, int]:
        """Actions keyed by agent from a joint action [N] or [1, N] in canonical order (a controller's output)."""
        joint = np.asarray(joint).reshape(-1)
        if joint.shape != (len(self.possible_agents),):
            raise TeamGailError(f"joint action must have {len(self.possible_agents)} entries, got {joint.size}.")
        return {a: int(u) for a, u in zip(self.possible_agents, joint)}

    def _dict_obs(self) -> dict[str, dict[str, np.ndarray]]:
        return {a: self.from_flat(a, self._flat[c.name][0, k]) for a, (c, k) in self._where.items()}

    # --- the ParallelEnv API ---------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` makes it (and the rest of the run, under the same actions) reproducible."""
        self._flat = self.batched.reset(seed)
        self._final_frame = None
        self.agents = list(self.possible_agents)
        return self._dict_obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Step with one action per live agent; returns (obs, rewards, terminations, truncations, infos)."""
        if not self.agents:
            raise TeamGailError("step() was called with no live agents; call reset() to start an episode.")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self._where]
        if missing or extra:
            raise TeamGailError(f"actions must have one entry per live agent; missing {missing}, unknown {extra}.")
        joint = np.array([[int(actions[a]) for a in self.possible_agents]], dtype=np.int64)
        res = self.batched.step(joint)
        done = res.done_idx.size > 0
        self._flat = res.final_obs if done else res.obs
        obs = self._dict_obs()
        rewards = {a: float(res.reward[0, i]) for i, a in enumerate(self.possible_agents)}
        terminations = dict.fromkeys(self.possible_agents, bool(res.terminated[0]))
        truncations = dict.fromkeys(self.possible_agents, bool(res.truncated[0]))
        if done:
            stats = {"episode_length": int(res.episode_length[0]), "success": bool(res.success[0])}
            infos = {a: dict(stats) for a in self.possible_agents}
            self._final_frame = self.batched.final_frames[0]
            self.agents = []
        else:
            infos = {a: {} for a in self.possible_agents}
        return obs, rewards, terminations, truncations, infos

    def frame(self) -> GridFrame:
        """Drawable state: the current one, or the final one once the episode has ended."""
        if self._final_frame is not None:
            return self._final_frame
        if not self._flat:
            raise TeamGailError("the env has no state yet; call reset() first.")
        return self.batched.frame(0)

    def render(self) -> str | np.ndarray | None:
        """``ansi``: the grid as text; ``rgb_array``: uint8 [H, W, 3]; None (with a warning) without a mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='ansi' or 'rgb_array'.")
            return None
        if self.render_mode == "ansi":
            return render_ansi(self.frame())
        return render_rgb(self.frame())

    def close(self) -> None:
        """Nothing to release (no window, no subprocess)."""


def _obs_space(c: AgentClass) -> spaces.Dict:
    """Dict space of one class: ``pos`` in [-1, 1]², plus the binary vision window for sighted classes."""
    parts: dict[str, spaces.Space] = {"pos": spaces.Box(-1.0, 1.0, (2,), np.float32)}
    if not c.blind:
        parts["vision"] = spaces.Box(0.0, 1.0, (len(c.channels), c.window, c.window), np.float32)
    return spaces.Dict(parts)


def parallel_env(env_id: str, **kw: Any) -> TeamParallelEnv:
    """PettingZoo-style factory: ``parallel_env("pcp-5x5", render_mode="ansi", max_steps=40)``."""
    return TeamParallelEnv(env_id, **kw)
