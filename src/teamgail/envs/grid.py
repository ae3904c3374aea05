"""Shared grid mechanics (ENVS.md §1): moves with walls, distinct initial cells, positions, vision windows.

Coordinates are (x, y) with x the column and y the row; actions 0 up (y-1), 1 right (x+1),
2 down (y+1), 3 left (x-1), 4 stay; 5 (capture / extinguish) moves nowhere.
"""

from __future__ import annotations

import numpy as np

# Displacement (dx, dy) of each action; row 5 is the class-specific sixth action, which never moves.
DELTA = np.array([[0, -1], [1, 0], [0, 1], [-1, 0], [0, 0], [0, 0]], dtype=np.int64)
STAY = 4
SPECIAL = 5


def norm_pos(pos: np.ndarray, size: int) -> np.ndarray:
    """Positions mapped to [-1, 1]: ``p / (N-1) * 2 - 1``, float32 [..., 2]."""
    return (pos.astype(np.float32) * np.float32(2.0 / (size - 1)) - 1.0).astype(np.float32)


class GridTables:
    """Per-cell lookup tables for one (size, vision) so a step is a few gathers (the fast path).

    Cells are flat indices ``c = y * N + x``. Observations are written straight into the output
    (no padded planes): unit presence through a pairwise cell -> window-position table, whole
    planes (fires) through a window-cell table with the sentinel cell ``N²`` for outside cells.
    """

    def __init__(self, size: int, vision: int | None, n_channels: int = 0) -> None:
        self.size = size
        self.vision = vision
        self.n_channels = n_channels
        n_cells = size * size
        cells = np.arange(n_cells)
        xy = np.stack([cells % size, cells // size], axis=-1)
        target = xy[:, None, :] + DELTA[None, :, :]  # [N², 6, 2]
        inside = ((target >= 0) & (target < size)).all(-1)
        # next_cell[c, a]: the cell reached from c by action a; walls make the move a no-op.
        self.next_cell = np.where(inside, target[..., 1] * size + target[..., 0], cells[:, None])
        self._next_flat = np.ascontiguousarray(self.next_cell).reshape(-1)
        self.xy = xy
        self.pos = norm_pos(xy, size)  # [N², 2] float32
        self._bases: dict[tuple[int, int, int], np.ndarray] = {}
        self.w2 = 0 if vision is None else (2 * vision + 1) ** 2
        if vision is not None:
            d = np.arange(-vision, vision + 1)
            wx = xy[:, None, None, 0] + d[None, None, :]
            wy = xy[:, None, None, 1] + d[None, :, None]
            ok = ((wx >= 0) & (wx < size) & (wy >= 0) & (wy < size)).reshape(n_cells, -1)
            # window_cells[c]: cells of c's window row-major (dy outer, dx inner); the sentinel N² marks
            # outside cells. oob_pattern[c]: 1.0 where c's window leaves the grid.
            self.window_cells = np.where(ok, (wy * size + wx).reshape(n_cells, -1), n_cells)
            self.oob_pattern = (~ok).astype(np.float32)
            self._window_clamped = np.where(ok, self.window_cells, 0)
            self._window_inside = ok
            # rel_index[a, b]: position of cell b inside the window of an agent at cell a, or -1.
            rel = np.full((n_cells, n_cells + 1), -1, dtype=np.int64)
            w = np.broadcast_to(np.arange(ok.shape[1]), ok.shape)
            rows = np.broadcast_to(cells[:, None], ok.shape)
            rel[rows[ok], self.window_cells[ok]] = w[ok]
            self.rel_index = rel[:, :n_cells]
            self._rel_flat = np.ascontiguousarray(self.rel_index).reshape(-1)

    def move(self, cells: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Cells after actions (walls are no-ops): cells, actions int [...] -> int [...] (one flat gather)."""
        return self._next_flat.take(cells * len(DELTA) + actions)

    def positions(self, cells: np.ndarray) -> np.ndarray:
        """Normalised positions float32 [..., 2] of cells [...] (the blind agents' whole observation)."""
        return np.take(self.pos, cells, axis=0)

    def observe(
        self,
        cells: np.ndarray,
        entities: dict[int, np.ndarray] | None = None,
        grids: dict[int, np.ndarray] | None = None,
        oob_channel: int | None = None,
    ) -> np.ndarray:
        """Flat observations float32 [n, K, 2 + C·W²] of agents at ``cells`` [n, K]: pos, then vision channel-major.

        ``entities[ch]`` int [n, M]: cells of units marked in channel ch (negative = absent);
        ``grids[ch]`` bool [n, N²]: a whole plane for channel ch (e.g. burning cells);
        ``oob_channel``: the channel that is 1 on window cells outside the grid. Presence is binary.
        """
        n, k = cells.shape
        if self.vision is None:
            return np.take(self.pos, cells, axis=0)
        w2, n_cells = self.w2, self.size * self.size
        width = 2 + self.n_channels * w2
        out = np.zeros((n, k, width), dtype=np.float32)
        out[:, :, :2] = np.take(self.pos, cells, axis=0)
        if oob_channel is not None and self.vision > 0:
            out[:, :, 2 + oob_channel * w2 : 2 + (oob_channel + 1) * w2] = np.take(self.oob_pattern, cells, axis=0)
        flat = out.reshape(-1)
        # Pair tables are computed copy-axis-last ([K, M, n]) so numpy's inner loops run over the long
        # copy axis (several times faster than broadcasting over tiny agent axes).
        cells_t = np.ascontiguousarray(cells.T)
        if w2 == 1:
            # Vision 0: the window is the own cell, so a channel is "some unit stands here" (no pair table).
            for ch, ent in (entities or {}).items():
                here = (cells_t[:, None, :] == np.ascontiguousarray(ent.T)[None, :, :]).any(1)  # [K, n]
                out[:, :, 2 + ch] = here.T
            entities = None
        base = self._pair_base(n, k, width)
        for ch, ent in (entities or {}).items():
            ent_t = np.ascontiguousarray(ent.T)  # [M, n]
            # Window index of every (agent, unit) pair, -1 when the unit is outside the agent's window.
            rel = self._rel_flat.take(cells_t[:, None, :] * n_cells + ent_t[None, :, :])  # [K, M, n]
            if (ent_t < 0).any():
                rel = np.where(ent_t[None] >= 0, rel, -1)
            hit = rel >= 0
            flat[(base + (ch * w2) + rel)[hit]] = 1.0
        if grids:
            win = np.take(self._window_clamped, cells, axis=0)  # [n, K, W²] in-grid cells (outside: clamped)
            inside = np.take(self._window_inside, cells, axis=0)
            win += (np.arange(n) * n_cells)[:, None, None]
            for ch, plane in grids.items():
                vals = plane.reshape(-1).take(win) & inside
                out[:, :, 2 + ch * w2 : 2 + (ch + 1) * w2] = vals
        return out

    def _pair_base(self, n: int, k: int, width: int) -> np.ndarray:
        """Flat offset of the vision block of agent k in copy e of an [n, K, width] array, laid out [K, 1, n]."""
        key = (n, k, width)
        cached = self._bases.get(key)
        if cached is None:
            cached = (np.arange(n)[None, None, :] * k + np.arange(k)[:, None, None]) * width + 2
            self._bases = {key: cached}  # keep one: the common case is a fixed batch size
        return cached
