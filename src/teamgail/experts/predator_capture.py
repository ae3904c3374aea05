"""The Predator-Capture-Prey expert (ENVS.md §6.2): the PP expert plus freeze inference and blind capture scanners."""

from __future__ import annotations

import numpy as np

from teamgail.envs.base import Obs
from teamgail.envs.grid import DELTA, SPECIAL, STAY
from teamgail.experts import search
from teamgail.experts.predator_prey import PredatorPreyExpert
from teamgail.spaces import TeamSpec


class PredatorCaptureExpert(PredatorPreyExpert):
    """PP expert for the predators; blind capture agents read the freeze signal and sweep what predators won't see.

    Extra memory per copy: each capture agent's last decoded position ``last_cap`` int [E, C, 2]
    (valid where ``has_last`` [E]), from which the freeze inference of ENVS.md §6.2 is drawn.
    """

    name = "pcp-heuristic"

    def __init__(self, spec: TeamSpec, num_envs: int, rng: np.random.Generator) -> None:
        super().__init__(spec, num_envs, rng)
        self._cap = spec.class_slices["capture"]
        self.last_cap = np.zeros((num_envs, spec.cls("capture").count, 2), dtype=np.int64)
        self.has_last = np.zeros(num_envs, dtype=bool)

    def reset(self, idx: np.ndarray) -> None:
        """Forget the map and the capture agents' last positions of copies ``idx`` (int [D])."""
        super().reset(idx)
        self.has_last[idx] = False

    def _infer_freeze(self, cap: np.ndarray) -> None:
        """Freeze inference (ENVS.md §6.2): a capture agent that did not move stands on the prey; one that moved
        reveals that the cell it left holds none. Sound because search moves are always in bounds."""
        if not self.has_last.any():
            return
        same = (cap == self.last_cap).all(-1)  # [E, C]
        here = cap[..., 1] * self.size + cap[..., 0]
        left = self.last_cap[..., 1] * self.size + self.last_cap[..., 0]
        hist = self.has_last[:, None]
        search.mark_cells(self.prey_seen, here, same & hist)
        search.mark_cells(self.observed, left, ~same & hist)

    def act(self, obs: Obs) -> np.ndarray:
        """Joint actions int64 [E, P + C] for ``{"predator": [E, P, O], "capture": [E, C, 2]}``."""
        cap = search.decode_pos(self._check(obs, "capture"), self.size)
        self._infer_freeze(cap)
        pos = self._see(self._check(obs, "predator"))
        actions = np.full((self.num_envs, self.spec.n_agents), STAY, dtype=np.int64)
        known = np.any(self.prey_seen, axis=-1)
        if known.any():
            actions[known, self._pred] = self._chase(pos[known], known)
            cap_act = self._chase(cap[known], known)
            # A capture agent already on the prey presses capture instead of staying (ENVS.md §6.2).
            actions[known, self._cap] = np.where(cap_act == STAY, SPECIAL, cap_act)
        if not known.all():
            unk = ~known
            observed = self._grid(self.observed[unk])
            pred_act = search.explore(pos[unk], observed, self.vision, self.rng)
            actions[unk, self._pred] = pred_act
            # Predicted map: what the predators will also have seen after these moves; capture agents then scan
            # the rest as 1×1 sensors (vision 0) through the freeze signal.
            predicted = self.observed[unk].copy()
            cell, valid = search.window_cells(pos[unk] + DELTA[pred_act], self.size, self.vision)
            search.mark_cells(predicted, cell, valid)
            actions[unk, self._cap] = search.explore(cap[unk], self._grid(predicted), 0, self.rng)
        self.last_cap[:] = cap
        self.has_last[:] = True
        return actions
