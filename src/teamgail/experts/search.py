"""Team memory and coordinated exploration shared by the PP and PCP experts (ENVS.md §6.1), batched over copies.

Cells are flat indices ``y * N + x`` into an N×N grid; positions are int ``(x, y)`` pairs. Scores
that the reference heuristic keeps in tenths (the 0.1 neighbour penalty) are kept here as exact
integers in units of 0.1, so that ties compare equal exactly and the lexicographic rules of
ENVS.md §6.1 behave as specified.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from teamgail.envs.grid import DELTA, STAY

MOVES = DELTA[:4]
"""Displacements (dx, dy) of the four cardinal actions 0 up, 1 right, 2 down, 3 left, int [4, 2]."""
ORDERINGS = 10
"""Random agent orderings tried by the low-level move choice (ENVS.md §6.1 step 4)."""
TENTH = 10
"""One unobserved cell is worth TENTH units; each unobserved 4-neighbour costs 1 unit (0.1)."""


def decode_pos(pos: np.ndarray, size: int) -> np.ndarray:
    """Grid cells from normalised positions: float [..., 2] in [-1, 1] -> int64 [..., 2] (x, y)."""
    return np.rint((pos.astype(np.float64) + 1.0) * 0.5 * (size - 1)).astype(np.int64)


def window_cells(pos: np.ndarray, size: int, vision: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat cells of each (2v+1)² window, row-major (dy outer, dx inner): pos [..., 2] -> (cell, valid) [..., W²].

    ``valid`` is False for window cells outside the grid; their ``cell`` is clipped and must be masked.
    """
    d = np.arange(-vision, vision + 1)
    dx = np.tile(d, d.size)
    dy = np.repeat(d, d.size)
    x = pos[..., 0:1] + dx
    y = pos[..., 1:2] + dy
    valid = (x >= 0) & (x < size) & (y >= 0) & (y < size)
    cell = np.clip(y, 0, size - 1) * size + np.clip(x, 0, size - 1)
    return cell, valid


def mark_cells(grid: np.ndarray, cell: np.ndarray, where: np.ndarray) -> None:
    """Set ``grid[e, cell[e, ...]] = True`` where ``where``: grid bool [E, N²], cell/where [E, ...]."""
    e = np.broadcast_to(np.arange(grid.shape[0]).reshape((-1,) + (1,) * (cell.ndim - 1)), cell.shape)
    grid[e[where], cell[where]] = True


def greedy_axis(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """One step toward ``target`` along the axis with the larger |Δ|, ties to x; stay when there (ENVS.md §6.1).

    pos, target: int [..., 2] (x, y) -> actions int64 [...] (0 up, 1 right, 2 down, 3 left, 4 stay).
    """
    dx = target[..., 0] - pos[..., 0]
    dy = target[..., 1] - pos[..., 1]
    along_x = np.abs(dx) >= np.abs(dy)
    act_x = np.where(dx > 0, 1, np.where(dx < 0, 3, STAY))
    act_y = np.where(dy > 0, 2, 0)
    return np.where(along_x, act_x, act_y).astype(np.int64)


def nearest_cell(pos: np.ndarray, cells: np.ndarray, size: int) -> np.ndarray:
    """Nearest (Manhattan) marked cell per agent, first in row-major order on ties.

    pos int [B, K, 2], cells bool [B, N²] (each row has at least one True) -> int [B, K, 2] (x, y).
    """
    flat = np.arange(size * size)
    cx, cy = flat % size, flat // size
    dist = np.abs(cx - pos[..., 0:1]) + np.abs(cy - pos[..., 1:2])  # [B, K, N²]
    dist = np.where(cells[:, None, :], dist, np.iinfo(np.int64).max)
    best = dist.argmin(-1)
    return np.stack([best % size, best // size], axis=-1)


def _box_count(mask: np.ndarray, vision: int) -> np.ndarray:
    """Number of True cells in the (2v+1)² window around each cell (clipped to the grid): bool [B, N, N] -> int."""
    b, n, _ = mask.shape
    pad = np.zeros((b, n + 2 * vision + 1, n + 2 * vision + 1), dtype=np.int64)
    pad[:, vision + 1 : vision + 1 + n, vision + 1 : vision + 1 + n] = mask
    integral = pad.cumsum(1).cumsum(2)
    w = 2 * vision + 1
    return integral[:, w:, w:] - integral[:, :-w, w:] - integral[:, w:, :-w] + integral[:, :-w, :-w]


def _unobserved_neighbours(unobs: np.ndarray) -> np.ndarray:
    """Count of unobserved 4-neighbours of each cell: bool [B, N, N] -> int [B, N, N]."""
    u = unobs.astype(np.int64)
    out = np.zeros_like(u)
    out[:, 1:] += u[:, :-1]
    out[:, :-1] += u[:, 1:]
    out[:, :, 1:] += u[:, :, :-1]
    out[:, :, :-1] += u[:, :, 1:]
    return out


def value_map(observed: np.ndarray, vision: int) -> np.ndarray:
    """Target value of every cell in tenths (ENVS.md §6.1 step 1): bool [B, N, N] -> int [B, N²].

    10 per unobserved cell in the window centred there, minus 1 per unobserved 4-neighbour.
    """
    unobs = ~observed
    v = TENTH * _box_count(unobs, vision) - _unobserved_neighbours(unobs)
    return v.reshape(v.shape[0], -1)


def pick_targets(value: np.ndarray, k: int, size: int, vision: int, rng: np.random.Generator) -> np.ndarray:
    """Greedy non-overlapping targets (ENVS.md §6.1 step 2): value int [B, N²] -> int [B, k, 2] (x, y).

    k times: take an argmax (uniform among ties), then subtract one cell's worth over its window.
    """
    v = value.astype(np.float64)
    flat = np.arange(size * size)
    cx, cy = flat % size, flat // size
    out = np.empty((v.shape[0], k, 2), dtype=np.int64)
    for j in range(k):
        # Values are integers, so adding noise in [0, 0.5) breaks ties uniformly without reordering.
        best = (v + 0.5 * rng.random(v.shape)).argmax(-1)
        tx, ty = cx[best], cy[best]
        out[:, j, 0], out[:, j, 1] = tx, ty
        inside = (np.abs(cx - tx[:, None]) <= vision) & (np.abs(cy - ty[:, None]) <= vision)
        v -= TENTH * inside
    return out


def assign_targets(pos: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Hungarian matching of targets to agents on Manhattan cost (ENVS.md §6.1 step 3): [B, K, 2] x2 -> [B, K, 2]."""
    cost = np.abs(pos[:, :, None, :] - targets[:, None, :, :]).sum(-1)  # [B, K agents, K targets]
    out = np.empty_like(targets)
    for b in range(pos.shape[0]):
        rows, cols = linear_sum_assignment(cost[b])
        out[b, rows] = targets[b, cols]
    return out


def _lex_best(keys: list[np.ndarray], rand: np.ndarray) -> np.ndarray:
    """Index of the lexicographic maximum of (keys..., rand) along the last axis: arrays [..., M] -> int [...]."""
    cand = np.ones(rand.shape, dtype=bool)
    for key in keys:
        masked = np.where(cand, key, np.iinfo(np.int64).min)
        cand &= masked == masked.max(-1, keepdims=True)
    return np.where(cand, rand, -1.0).argmax(-1)


def low_level_moves(
    pos: np.ndarray,
    targets: np.ndarray,
    observed: np.ndarray,
    vision: int,
    rng: np.random.Generator,
    iters: int = ORDERINGS,
) -> np.ndarray:
    """Cardinal moves that reveal the most, then approach targets (ENVS.md §6.1 step 4): -> int64 actions [B, K].

    pos, targets: int [B, K, 2]; observed: bool [B, N, N]. All ``iters`` orderings of every copy are
    scored together on a [B, R] batch; within an ordering agents choose one after another.
    """
    b, k, _ = pos.shape
    size = observed.shape[-1]
    unobs = ~observed
    # Per-cell reveal weight w = unobserved·10 - unobserved neighbours, clipped at 0 (units of 0.1).
    w = np.maximum(TENTH * unobs - _unobserved_neighbours(unobs), 0).reshape(b, -1)
    order = np.argsort(rng.random((b, iters, k)), axis=-1)  # a uniform random ordering per (copy, try)
    claimed = np.zeros((b, iters, size * size), dtype=bool)
    bi = np.arange(b)[:, None]
    bi3 = bi[:, :, None, None]
    ri3 = np.arange(iters)[None, :, None, None]
    chosen = np.empty((b, iters, k), dtype=np.int64)  # chosen action per (copy, try, agent)
    totals = np.zeros((4, b, iters))  # summed (in_bounds, revealed, closeness, random)
    for step in range(k):
        agent = order[:, :, step]  # [B, R]
        p = pos[bi, agent]  # [B, R, 2]
        end = p[:, :, None, :] + MOVES  # [B, R, 4, 2]
        in_bounds = ((end >= 0) & (end < size)).all(-1)
        cell, valid = window_cells(end, size, vision)  # [B, R, 4, W²]
        fresh = valid & ~claimed[bi3, ri3, cell]
        revealed = (fresh * w[bi3, cell]).sum(-1)  # [B, R, 4]
        closeness = -np.abs(end - targets[bi, agent][:, :, None, :]).sum(-1)
        rand = rng.random(in_bounds.shape)
        best = _lex_best([in_bounds.astype(np.int64), revealed, closeness], rand)  # [B, R]
        chosen[bi, np.arange(iters)[None, :], agent] = best
        pick = best[..., None]
        for j, score in enumerate((in_bounds, revealed, closeness, rand)):
            totals[j] += np.take_along_axis(score, pick, -1)[..., 0]
        # Claim the chosen move's window so later agents in this ordering value only what is still unclaimed.
        c_cell = np.take_along_axis(cell, pick[..., None], 2)[:, :, 0]  # [B, R, W²]
        c_valid = np.take_along_axis(valid, pick[..., None], 2)[:, :, 0]
        bb, rr, _ = np.nonzero(c_valid)
        claimed[bb, rr, c_cell[c_valid]] = True
    # Keep the ordering whose summed score tuple is lexicographically largest.
    keys = [np.rint(t).astype(np.int64) for t in totals[:3]]
    best_r = _lex_best(keys, totals[3])
    return chosen[np.arange(b), best_r]


def explore(pos: np.ndarray, observed: np.ndarray, vision: int, rng: np.random.Generator) -> np.ndarray:
    """Coordinated exploration moves (ENVS.md §6.1 ``get_explore_actions``): pos int [B, K, 2], observed bool [B, N, N].

    Returns int64 [B, K] cardinal actions (never stay).
    """
    size = observed.shape[-1]
    targets = pick_targets(value_map(observed, vision), pos.shape[1], size, vision, rng)
    targets = assign_targets(pos, targets)
    return low_level_moves(pos, targets, observed, vision, rng)
