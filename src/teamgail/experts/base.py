"""The team-controller contract: one controller acts for the whole team of E copies from observations only.

Thesis experts (ENVS.md §6) are centralised controllers that read the joint observation of the
team and keep a shared team memory per copy; they never read simulator internals. The loop is::

    obs = env.reset(seed)
    ctrl.reset(np.arange(E))
    while ...:
        actions = ctrl.act(obs)          # [E, N] int64, canonical agent order
        res = env.step(actions)
        ctrl.reset(res.done_idx)         # those copies start a new episode in res.obs
        obs = res.obs
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from teamgail.envs.base import Obs
from teamgail.spaces import TeamSpec


class TeamController(ABC):
    """A policy for the whole team of E copies that sees only the agents' observations."""

    name: str = "controller"
    """Short name recorded in dataset metadata."""

    def __init__(self, spec: TeamSpec, num_envs: int, rng: np.random.Generator) -> None:
        self.spec = spec
        self.num_envs = num_envs
        self.rng = rng

    @abstractmethod
    def reset(self, idx: np.ndarray) -> None:
        """Forget the team memory of copies ``idx`` (int [D]): they start a new episode."""

    @abstractmethod
    def act(self, obs: Obs) -> np.ndarray:
        """Joint actions int64 [E, N] (canonical order) for observations ``{class: [E, N_c, O_c]}``."""


class RandomController(TeamController):
    """Uniformly random actions for every agent (the 'random team' reference)."""

    name = "random"

    def reset(self, idx: np.ndarray) -> None:
        """Random play keeps no memory."""

    def act(self, obs: Obs) -> np.ndarray:
        """Each agent draws uniformly from its own action count."""
        u = self.rng.random((self.num_envs, self.spec.n_agents))
        return (u * self.spec.n_actions[None, :]).astype(np.int64)
