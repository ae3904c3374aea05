"""The batched environment contract: E copies stepped together as numpy arrays, with auto-reset written once.

A subclass keeps its whole state in ``self.state``, a dict of arrays whose leading axis is the
copy axis E (``t`` included), and supplies four hooks: ``_init_state`` (fresh copies),
``_transition`` (one step of the rules, in place), ``_observe`` (flat observations) and
``frame`` (what to draw). Because the state is plain arrays, any copy can be read out with
``get_state`` and written into another env with ``set_state`` — the batched-versus-single
equivalence tests rely on it. All per-episode randomness is drawn in ``_init_state`` or from
``self.rng``; there is no global RNG.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np

from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

Obs = dict[str, np.ndarray]
"""Observations per agent class: ``{class: float32 [E, N_c, O_c]}`` in the flat encoding."""


class StepResult(NamedTuple):
    """What ``BatchedEnv.step`` returns; copies that finished are already reset in ``obs``."""

    obs: Obs
    """Next observations ``{class: [E, N_c, O_c]}`` (the new episode's first obs where ``done``)."""
    reward: np.ndarray
    """Ground-truth per-agent rewards, float32 [E, N], canonical agent order."""
    terminated: np.ndarray
    """bool [E]: the episode reached a terminal state (the task was completed)."""
    truncated: np.ndarray
    """bool [E]: the episode hit the time limit without terminating (bootstrap from the critic)."""
    done_idx: np.ndarray
    """int [D]: indices of the copies that finished this step (terminated or truncated)."""
    final_obs: Obs
    """Last observations of the finished copies ``{class: [D, N_c, O_c]}``, before the reset."""
    episode_length: np.ndarray
    """int [D]: length in steps of each finished episode (the thesis' steps-per-episode metric)."""
    success: np.ndarray
    """bool [D]: whether each finished episode terminated (rather than being truncated)."""


@dataclass
class GridFrame:
    """One copy's state in drawable form, for ``ansi`` and ``rgb_array`` rendering."""

    size: int
    """Grid side N."""
    agents: list[tuple[str, int, int]]
    """(class name, x, y) per agent in canonical order."""
    targets: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    """Named sets of cells, e.g. ``{"prey": [...]}`` or ``{"fire": [...], "front": [...]}``."""
    t: int = 0
    """Steps taken so far in the episode."""


class BatchedEnv(ABC):
    """E copies of one environment, stepped together; finished copies reset automatically."""

    spec: TeamSpec
    restorable: bool = True
    """``set_state`` can write a saved state back, so a resumed run continues bit-identically."""

    def __init__(self, num_envs: int, seed: int | None = None) -> None:
        if int(num_envs) < 1:
            raise TeamGailError(f"num_envs must be at least 1, got {num_envs}.")
        self.num_envs = int(num_envs)
        self.rng = np.random.default_rng(seed)
        self.state: dict[str, np.ndarray] = {}
        self.keep_final_frames = False
        """When True, ``step`` draws each finished copy's last state into ``final_frames`` before the auto-reset."""
        self.final_frames: dict[int, GridFrame] = {}
        """Copy index -> frame of its final state, for the copies that finished in the last ``step``."""

    @cached_property
    def _n_actions_u(self) -> np.ndarray:
        """Action counts [N] as uint64 (spec is fixed once built, so computed once)."""
        return self.spec.n_actions.astype(np.uint64)

    # --- hooks -----------------------------------------------------------------------------
    @abstractmethod
    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        """Fresh state for n copies (every array with leading axis n, ``t`` = 0), drawn from ``self.rng``."""

    @abstractmethod
    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply actions [E, N] to ``self.state`` in place; return (reward [E, N] float32, terminated [E] bool)."""

    @abstractmethod
    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        """Flat observations of the copies ``idx`` (all when None): ``{class: float32 [len(idx), N_c, O_c]}``."""

    @abstractmethod
    def frame(self, e: int = 0) -> GridFrame:
        """Drawable state of copy e."""

    # --- the contract ----------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> Obs:
        """Start a new episode in every copy; ``seed`` re-seeds the env's own generator."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.state = self._init_state(self.num_envs)
        return self._observe()

    def step(self, actions: np.ndarray) -> StepResult:
        """Step every copy with joint actions [E, N] (canonical agent order); auto-reset finished copies."""
        actions = self._checked(actions)
        self.state["t"] += 1
        reward, terminated = self._transition(actions)
        truncated = (self.state["t"] >= self.spec.max_steps) & ~terminated
        obs = self._observe()
        done_idx = np.flatnonzero(terminated | truncated)
        final_obs = {k: v[done_idx] for k, v in obs.items()}
        episode_length = self.state["t"][done_idx].copy()
        success = terminated[done_idx]
        if self.keep_final_frames:
            # Renderers need an episode's last state, which the auto-reset below overwrites (off in training).
            self.final_frames = {int(e): self.frame(int(e)) for e in done_idx}
        if done_idx.size:
            fresh = self._init_state(done_idx.size)
            for k, v in fresh.items():
                self.state[k][done_idx] = v
            for k, v in self._observe(done_idx).items():
                obs[k][done_idx] = v
        return StepResult(obs, reward, terminated, truncated, done_idx, final_obs, episode_length, success)

    def _checked(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` as an integer array [E, N] within every agent's range (after a reset), else TeamGailError."""
        if not self.state:
            raise TeamGailError("step() was called before reset(); call reset(seed) first.")
        actions = np.asarray(actions)
        expected = (self.num_envs, self.spec.n_agents)
        if actions.shape != expected:
            raise TeamGailError(f"actions must have shape {expected}, got {actions.shape}.")
        if actions.dtype.kind not in "iu":
            raise TeamGailError(f"actions must be integers, got dtype {actions.dtype}.")
        # One comparison catches both ends: negatives wrap to huge unsigned values.
        if (actions.astype(np.uint64, copy=False) >= self._n_actions_u).any():
            raise TeamGailError(
                f"actions out of range: each agent's action must lie in [0, n_actions) with "
                f"n_actions {self.spec.n_actions.tolist()}."
            )
        return actions

    def get_state(self, idx: int | np.ndarray | slice = slice(None)) -> dict[str, np.ndarray]:
        """Copy of the state of the copies ``idx`` (leading axis kept)."""
        if isinstance(idx, (int, np.integer)):
            idx = slice(int(idx), int(idx) + 1)
        return {k: v[idx].copy() for k, v in self.state.items()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Replace the whole state (leading axis must equal num_envs)."""
        n = {v.shape[0] for v in state.values()}
        if n != {self.num_envs}:
            raise TeamGailError(f"state must have leading axis {self.num_envs}, got {sorted(n)}.")
        self.state = {k: v.copy() for k, v in state.items()}
