"""The Predator-Prey expert (ENVS.md §6.1): a centralised team controller with a shared map, from observations only."""

from __future__ import annotations

import numpy as np

from teamgail.envs.base import Obs
from teamgail.envs.grid import STAY
from teamgail.errors import TeamGailError
from teamgail.experts import search
from teamgail.experts.base import TeamController
from teamgail.spaces import TeamSpec


class PredatorPreyExpert(TeamController):
    """Chase the nearest known prey with the greedy axis rule, else explore together (ENVS.md §6.1).

    Team memory per copy: ``observed`` and ``prey_seen``, bool [E, N²] over flat cells ``y * N + x``,
    filled from the predators' decoded positions and vision windows only.
    """

    name = "pp-heuristic"

    def __init__(self, spec: TeamSpec, num_envs: int, rng: np.random.Generator) -> None:
        super().__init__(spec, num_envs, rng)
        predator = spec.cls("predator")
        if predator.vision is None or "prey" not in predator.channels:
            raise TeamGailError(f"{type(self).__name__} needs sighted predators with a prey channel ({spec.env_id}).")
        self.size = spec.grid_size
        self.vision = predator.vision
        self._prey_channel = predator.channels.index("prey")
        self._pred = spec.class_slices["predator"]
        cells = self.size * self.size
        self.observed = np.zeros((num_envs, cells), dtype=bool)
        self.prey_seen = np.zeros((num_envs, cells), dtype=bool)

    def reset(self, idx: np.ndarray) -> None:
        """Forget the map of copies ``idx`` (int [D])."""
        self.observed[idx] = False
        self.prey_seen[idx] = False

    def _check(self, obs: Obs, name: str) -> np.ndarray:
        """The observations of class ``name``, checked to cover every copy: [E, N_c, O_c]."""
        o = obs[name]
        c = self.spec.cls(name)
        if o.shape != (self.num_envs, c.count, c.obs_dim):
            raise TeamGailError(
                f"expected {name} observations of shape {(self.num_envs, c.count, c.obs_dim)}, got {o.shape}."
            )
        return o

    def _see(self, pred_obs: np.ndarray) -> np.ndarray:
        """Decode predator positions and mark every in-bounds window cell observed (and prey where seen).

        pred_obs: float [E, P, 2 + C·W²] -> positions int [E, P, 2] (x, y).
        """
        pos = search.decode_pos(pred_obs[..., :2], self.size)
        w2 = (2 * self.vision + 1) ** 2
        start = 2 + self._prey_channel * w2
        prey_win = pred_obs[..., start : start + w2] > 0.5  # [E, P, W²], row-major (dy, dx) like window_cells
        cell, valid = search.window_cells(pos, self.size, self.vision)
        search.mark_cells(self.observed, cell, valid)
        search.mark_cells(self.prey_seen, cell, valid & prey_win)
        return pos

    def _chase(self, pos: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Greedy-axis steps of agents pos [K_e, A, 2] toward their nearest known prey in copies ``known``."""
        target = search.nearest_cell(pos, self.prey_seen[known], self.size)
        return search.greedy_axis(pos, target)

    def _grid(self, mask: np.ndarray) -> np.ndarray:
        """Flat maps bool [B, N²] as grids bool [B, N, N] (row y, column x)."""
        return mask.reshape(-1, self.size, self.size)

    def act(self, obs: Obs) -> np.ndarray:
        """Joint actions int64 [E, P] for observations ``{"predator": [E, P, O]}``."""
        pos = self._see(self._check(obs, "predator"))
        actions = np.full((self.num_envs, self.spec.n_agents), STAY, dtype=np.int64)
        known = np.any(self.prey_seen, axis=-1)
        if known.any():
            actions[known, self._pred] = self._chase(pos[known], known)
        if not known.all():
            unk = ~known
            actions[unk, self._pred] = search.explore(pos[unk], self._grid(self.observed[unk]), self.vision, self.rng)
        return actions
