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


def distinct_cells(rng: np.random.Generator, n: int, size: int, k: int) -> np.ndarray:
    """k distinct cells per copy, uniform without replacement over the size² cells: int [n, k, 2] (x, y)."""
    # argsort of iid uniforms is a uniform random permutation per row; take its first k entries.
    flat = np.argsort(rng.random((n, size * size)), axis=1)[:, :k]
    return np.stack([flat % size, flat // size], axis=-1)


def move(pos: np.ndarray, actions: np.ndarray, size: int, frozen: np.ndarray | None = None) -> np.ndarray:
    """Positions after moving: pos [E, K, 2], actions [E, K]; out-of-bounds or frozen moves are no-ops."""
    target = pos + DELTA[actions]
    ok = ((target >= 0) & (target < size)).all(axis=-1)
    if frozen is not None:
        ok &= ~frozen
    return np.where(ok[..., None], target, pos)


def norm_pos(pos: np.ndarray, size: int) -> np.ndarray:
    """Positions mapped to [-1, 1]: ``p / (N-1) * 2 - 1``, float32 [..., 2]."""
    return (pos.astype(np.float32) * np.float32(2.0 / (size - 1)) - 1.0).astype(np.float32)


def planes_index(pos: np.ndarray, size: int, vision: int) -> np.ndarray:
    """Flat index into a padded (N+2v)² plane of each agent's cell: pos [E, K, 2] -> int [E, K]."""
    side = size + 2 * vision
    return (pos[..., 1] + vision) * side + (pos[..., 0] + vision)


def window_offsets(size: int, vision: int) -> np.ndarray:
    """Flat offsets of a (2v+1)² window in a padded plane, row-major (dy outer, dx inner): int [W²]."""
    side = size + 2 * vision
    d = np.arange(-vision, vision + 1)
    return (d[:, None] * side + d[None, :]).reshape(-1)


def padded_planes(n: int, n_channels: int, size: int, vision: int, oob_channel: int | None) -> np.ndarray:
    """Zero planes float32 [n, C, (N+2v)²] with the out-of-bounds channel set to 1 on the padding."""
    side = size + 2 * vision
    planes = np.zeros((n, n_channels, side * side), dtype=np.float32)
    if oob_channel is not None and vision > 0:
        border = np.ones((side, side), dtype=np.float32)
        border[vision : vision + size, vision : vision + size] = 0.0
        planes[:, oob_channel] = border.reshape(-1)
    return planes


def mark(planes: np.ndarray, channel: int, cell_idx: np.ndarray, present: np.ndarray | None = None) -> None:
    """Set planes[e, channel, cell_idx[e, k]] = 1 (binary presence) where ``present`` [E, K] (all if None)."""
    e = np.broadcast_to(np.arange(planes.shape[0])[:, None], cell_idx.shape)
    if present is None:
        planes[e, channel, cell_idx] = 1.0
    else:
        planes[e[present], channel, cell_idx[present]] = 1.0


def windows(planes: np.ndarray, cell_idx: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Vision windows flattened channel-major: planes [E, C, P²], cell_idx [E, K] -> float32 [E, K, C·W²]."""
    gather = cell_idx[:, :, None] + offsets[None, None, :]  # [E, K, W²]
    e = np.arange(planes.shape[0])[:, None, None]
    win = planes[e[..., None], np.arange(planes.shape[1])[None, None, None, :], gather[..., None]]
    # win: [E, K, W², C] -> channel-major [E, K, C, W²]
    return np.ascontiguousarray(win.transpose(0, 1, 3, 2)).reshape(cell_idx.shape[0], cell_idx.shape[1], -1)
