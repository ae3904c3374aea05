"""FireCommander expert (ENVS.md §6.3): a team fire belief, leashed entropy-seeking scouts and matched firefighters.

The controller reads only observations: every agent's ``pos`` (decoded to a cell) and the
perception agents' fire channel. Its team memory per copy is the belief ``p [E, N, N]`` =
P(cell burning), indexed ``[e, y, x]``, and the set of cells any window ever showed.
All arrays below are indexed (x, y) with x the column and y the row (ENVS.md §1).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.optimize import linear_sum_assignment

from teamgail.envs.base import Obs
from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.spaces import TeamSpec

PRIOR = 0.1
"""Initial P(burning) of every cell (ENVS.md §6.3)."""
SIGMA = 0.5
"""Std (cells) of the Gaussian that models spread to neighbours (ENVS.md §6.3 step 2)."""
FLOOR = 1e-4
"""Lower clamp of never-observed cells, so they keep some entropy (ENVS.md §6.3 step 3)."""
DECIMALS = 5
"""Never-observed cells are rounded to this many decimals (ENVS.md §6.3 step 3)."""
TIE_WEIGHT = 1e-6
"""Weight of the 'end near high entropy' tie-break term of the scouts' score (ENVS.md §6.3)."""
N_SAMPLES = 100
"""Joint scout actions are enumerated up to this many, else this many are sampled (ENVS.md §6.3)."""
EXTINGUISH = 5
STAY = 4
MOVES = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], dtype=np.int64)
"""(dx, dy) of the cardinal actions 0 up, 1 right, 2 down, 3 left (ENVS.md §1)."""


def decode_cells(pos: np.ndarray, size: int) -> np.ndarray:
    """Integer cells (x, y) from normalised positions ``p = c/(N-1)*2-1``: [..., 2] -> int64 [..., 2]."""
    # Rounding, not truncation: float32 positions such as 2.9999998 must decode to 3.
    return np.rint((pos.astype(np.float64) + 1.0) * 0.5 * (size - 1)).astype(np.int64)


def binary_entropy(p: np.ndarray) -> np.ndarray:
    """Entropy in nats of Bernoulli(p), elementwise, with 0·log 0 = 0 (scipy.stats.entropy([p, 1-p]))."""
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log(p), 0.0) + np.where(q > 0, q * np.log(q), 0.0))
    return h


def observe_cells(belief: np.ndarray, observed: np.ndarray, scouts: np.ndarray, fire: np.ndarray) -> None:
    """Write the scouts' fire bits into the belief in place (ENVS.md §6.3 step 1).

    belief: float [E, N, N] ([e, y, x]); observed: bool [E, N, N]; scouts: int [E, P, 2] cells (x, y);
    fire: [E, P, W, W] the fire channel of each window (row = dy, col = dx, from -v to +v).
    """
    e_count, w = fire.shape[0], fire.shape[2]
    size = belief.shape[-1]
    v = (w - 1) // 2
    d = np.arange(-v, v + 1)
    xs = scouts[:, :, None, None, 0] + d[None, None, None, :]  # [E, P, 1, W] -> columns
    ys = scouts[:, :, None, None, 1] + d[None, None, :, None]  # [E, P, W, 1] -> rows
    xs, ys = np.broadcast_arrays(xs, ys)
    inside = (xs >= 0) & (xs < size) & (ys >= 0) & (ys < size)
    e_idx = np.broadcast_to(np.arange(e_count)[:, None, None, None], xs.shape)
    # Off-grid window cells carry no information about the grid; overlapping windows agree on the bit.
    belief[e_idx[inside], ys[inside], xs[inside]] = fire[inside]
    observed[e_idx[inside], ys[inside], xs[inside]] = True


def diffuse(belief: np.ndarray) -> np.ndarray:
    """p ← max(p, G_σ * p) per copy (ENVS.md §6.3 step 2): [E, N, N] -> [E, N, N], never lower than p.

    Boundary mode 'reflect' (scipy's default, which the reference heuristic used): the grid is mirrored
    at its edge, so a fire on the border spreads as much belief to its on-grid neighbours as an
    interior one; zero padding would instead leak belief mass off the grid.
    """
    # sigma 0 on the copy axis: scipy skips that axis, so copies never mix.
    smooth = gaussian_filter(belief, sigma=(0.0, SIGMA, SIGMA), mode="reflect")
    return np.maximum(belief, smooth)


def clamp_unobserved(belief: np.ndarray, observed: np.ndarray) -> None:
    """Never-observed cells: p ← round(max(p, 1e-4), 5), in place (ENVS.md §6.3 step 3)."""
    clamped = np.round(np.maximum(belief, FLOOR), DECIMALS)
    np.copyto(belief, clamped, where=~observed)


def greedy_step(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Greedy axis rule: move along the larger |Δ| axis, ties to x; stay on the goal. int [..., 2] x2 -> [...]."""
    dx = goal[..., 0] - start[..., 0]
    dy = goal[..., 1] - start[..., 1]
    along_x = np.abs(dx) >= np.abs(dy)
    x_move = np.where(dx > 0, 1, np.where(dx < 0, 3, STAY))
    y_move = np.where(dy > 0, 2, 0)
    return np.where(along_x, x_move, y_move).astype(np.int64)


class FireCommanderExpert(TeamController):
    """The FireCommander heuristic behind Table 2 (ENVS.md §6.3), batched over E copies.

    ``swap_tiebreak_xy`` (default True) keeps the reference code's tie-break quirk: the cell in
    the 'end near high entropy' term is built with x and y swapped (ENVS.md §6.3 step 3).
    """

    name = "fire_commander_heuristic"

    def __init__(
        self, spec: TeamSpec, num_envs: int, rng: np.random.Generator, *, swap_tiebreak_xy: bool = True
    ) -> None:
        super().__init__(spec, num_envs, rng)
        try:
            perception, action = spec.cls("perception"), spec.cls("action")
        except KeyError as err:
            raise TeamGailError(f"FireCommanderExpert needs 'perception' and 'action' classes, not {err}.") from err
        if perception.vision is None or "fire" not in perception.channels:
            raise TeamGailError("FireCommanderExpert needs sighted perception agents with a 'fire' channel.")
        self.size = spec.grid_size
        self.vision = perception.vision
        self.n_scouts, self.n_fighters = perception.count, action.count
        self.fire_channel = perception.channels.index("fire")
        self.n_channels = len(perception.channels)
        self.swap_tiebreak_xy = swap_tiebreak_xy
        n, v = self.size, self.vision
        self.belief = np.full((num_envs, n, n), PRIOR)
        self.observed = np.zeros((num_envs, n, n), dtype=bool)
        cells = np.arange(n * n)
        self.cell_xy = np.stack([cells % n, cells // n], axis=-1)  # [N², 2] (x, y) of flat cell y·N + x
        # closeness[a, b] = 1 / (10 + Manhattan(a, b)): the tie-break kernel, so its term is one matmul.
        manhattan = np.abs(self.cell_xy[:, None, :] - self.cell_xy[None, :, :]).sum(-1)
        self.closeness = 1.0 / (10.0 + manhattan)
        # strip[d, k]: offset of the k-th newly revealed cell when moving in direction d: v+1 ahead, ±v across.
        across = np.stack([-MOVES[:, 1], MOVES[:, 0]], axis=-1)  # 90° rotation of each move
        k = np.arange(-v, v + 1)
        self.strip = (v + 1) * MOVES[:, None, :] + k[None, :, None] * across[:, None, :]  # [4, W, 2]
        ring = np.arange(-1, 2)
        self.near = np.stack(np.meshgrid(ring, ring, indexing="xy"), axis=-1).reshape(-1, 2)  # [9, 2]

    # --- the contract ----------------------------------------------------------------------
    def reset(self, idx: np.ndarray) -> None:
        """Forget the belief of copies ``idx``: every cell back to the 0.1 prior, nothing observed."""
        idx = np.asarray(idx, dtype=np.int64)
        self.belief[idx] = PRIOR
        self.observed[idx] = False

    def act(self, obs: Obs) -> np.ndarray:
        """Joint actions int64 [E, N]: perception moves (0-3), then action moves or 5 (extinguish)."""
        n, w = self.size, 2 * self.vision + 1
        scout_obs, fighter_obs = obs["perception"], obs["action"]
        scouts = decode_cells(scout_obs[..., :2], n)  # [E, P, 2]
        fighters = decode_cells(fighter_obs[..., :2], n)  # [E, A, 2]
        vision = scout_obs[..., 2:].reshape(self.num_envs, self.n_scouts, self.n_channels, w, w)
        entropy, known = self.update_belief(scouts, vision[:, :, self.fire_channel])
        scout_actions = self.scout_actions(scouts, fighters, entropy)
        fighter_actions = self.fighter_actions(scouts, fighters, known)
        return np.concatenate([scout_actions, fighter_actions], axis=1)

    # --- team belief -----------------------------------------------------------------------
    def update_belief(self, scouts: np.ndarray, fire: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steps 1-4 of ENVS.md §6.3; returns (entropy [E, N, N], known fires bool [E, N, N]).

        As in the reference, entropy and the known fires (p == 1) are read after the diffusion and
        before the never-observed clamp, which only shapes the next step's belief.
        """
        observe_cells(self.belief, self.observed, scouts, fire)
        self.belief = diffuse(self.belief)
        entropy = binary_entropy(self.belief)
        known = self.belief == 1.0
        clamp_unobserved(self.belief, self.observed)
        return entropy, known

    # --- perception agents -----------------------------------------------------------------
    def scout_candidates(self, scouts: np.ndarray, fighters: np.ndarray) -> np.ndarray:
        """Leashed candidate moves bool [E, P, 4] (ENVS.md §6.3 perception step 1).

        In-bounds cardinal moves ending within Manhattan v+2 of the nearest action agent; when
        none does, the in-bounds moves that minimise that distance.
        """
        n = self.size
        end = scouts[:, :, None, :] + MOVES[None, None]  # [E, P, 4, 2]
        inside = ((end >= 0) & (end < n)).all(-1)
        dist = np.abs(end[:, :, :, None, :] - fighters[:, None, None, :, :]).sum(-1).min(-1)  # [E, P, 4]
        leashed = inside & (dist <= self.vision + 2)
        best = np.where(inside, dist, np.iinfo(np.int64).max).min(-1, keepdims=True)
        closest = inside & (dist == best)
        return np.where(leashed.any(-1, keepdims=True), leashed, closest)

    def joint_candidates(self, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint scout actions int [E, J, P] (J = 100) and their validity bool [E, J].

        Copies with at most 100 joint candidates enumerate them in itertools.product order (last
        agent fastest, moves in action order); others draw 100 uniform samples from self.rng.
        """
        e_count, p_count = candidates.shape[:2]
        counts = candidates.sum(-1)  # [E, P], each >= 1 (a cell always has an in-bounds neighbour)
        order = np.argsort(~candidates, axis=-1, kind="stable")  # candidate moves first, in action order
        total = counts.prod(-1)  # [E]
        j = np.arange(N_SAMPLES)
        stride = np.flip(np.cumprod(np.flip(counts, -1), -1), -1)
        stride = np.concatenate([stride[:, 1:], np.ones((e_count, 1), dtype=stride.dtype)], axis=1)  # [E, P]
        digits = (j[None, :, None] // stride[:, None, :]) % counts[:, None, :]  # [E, J, P]
        valid = j[None, :] < total[:, None]
        sample = np.flatnonzero(total > N_SAMPLES)
        if sample.size:
            u = self.rng.random((sample.size, N_SAMPLES, p_count))
            digits[sample] = (u * counts[sample, None, :]).astype(np.int64)
            valid[sample] = True
        e_idx = np.arange(e_count)[:, None, None]
        p_idx = np.arange(p_count)[None, None, :]
        return order[e_idx, p_idx, digits], valid

    def scout_actions(self, scouts: np.ndarray, fighters: np.ndarray, entropy: np.ndarray) -> np.ndarray:
        """Best joint move int64 [E, P] by revealed entropy plus the tie-break (ENVS.md §6.3 perception 2-4)."""
        n = self.size
        e_count, p_count = scouts.shape[:2]
        joint, valid = self.joint_candidates(self.scout_candidates(scouts, fighters))  # [E, J, P]
        e_idx = np.arange(e_count)
        flat_h = entropy.reshape(e_count, -1)
        # Cells within Chebyshev 1 of any scout's current position reveal nothing new; zero their entropy.
        near = scouts[:, :, None, :] + self.near[None, None]  # [E, P, 9, 2]
        near_ok = ((near >= 0) & (near < n)).all(-1)
        near_cell = np.where(near_ok, near[..., 1] * n + near[..., 0], n * n)
        gain = np.concatenate([flat_h, np.zeros((e_count, 1))], axis=1)  # sentinel N² for off-grid cells
        gain[e_idx[:, None, None], near_cell] = 0.0
        # Revealed strip of each (scout, move): [E, P, 4, W] flat cells, off-grid -> sentinel.
        strip = scouts[:, :, None, None, :] + self.strip[None, None]
        strip_ok = ((strip >= 0) & (strip < n)).all(-1)
        strip_cell = np.where(strip_ok, strip[..., 1] * n + strip[..., 0], n * n)
        cells = strip_cell[e_idx[:, None, None], np.arange(p_count)[None, None, :], joint]  # [E, J, P, W]
        cells = np.sort(cells.reshape(e_count, N_SAMPLES, -1), axis=-1)
        # The revealed cells are a set: a cell in two scouts' strips counts once.
        values = gain[e_idx[:, None, None], cells]
        values[..., 1:][cells[..., 1:] == cells[..., :-1]] = 0.0
        score = values.sum(-1)  # [E, J]
        # Tie-break: sum over scouts and cells of H(cell) / (10 + Manhattan(end, cell)), weighted 1e-6.
        # Computed per (scout, move) from the kernel rows of the 4 end cells (an einsum, not a BLAS call:
        # BLAS threads only contend on small matrices), then summed along each joint action.
        tie_h = entropy.transpose(0, 2, 1) if self.swap_tiebreak_xy else entropy
        end = np.clip(scouts[:, :, None, :] + MOVES[None, None], 0, n - 1)  # [E, P, 4, 2]; walls never chosen
        pull = np.einsum("epdc,ec->epd", self.closeness[end[..., 1] * n + end[..., 0]], tie_h.reshape(e_count, -1))
        tie = pull[e_idx[:, None, None], np.arange(p_count)[None, None, :], joint].sum(-1)  # [E, J]
        score = score + TIE_WEIGHT * tie
        best = np.where(valid, score, -np.inf).argmax(-1)  # first best, as the reference's strict '>'
        return joint[e_idx, best].astype(np.int64)

    # --- action agents ---------------------------------------------------------------------
    def fighter_targets(self, scouts: np.ndarray, fighters: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Target cell int [E, A, 2] of each action agent (ENVS.md §6.3 action step 2).

        Known fires are matched to action agents by a minimum-total-Manhattan assignment
        (rectangular: the smaller side is fully matched); an unmatched agent targets the
        nearest perception agent (the lowest index on ties), so it shadows the scouts.
        """
        to_scout = np.abs(fighters[:, :, None, :] - scouts[:, None, :, :]).sum(-1)  # [E, A, P]
        nearest = to_scout.argmin(-1)
        targets = np.take_along_axis(scouts, nearest[..., None], axis=1)
        for e in np.flatnonzero(known.reshape(known.shape[0], -1).any(-1)):
            rows, cols = np.nonzero(known[e])
            fires = np.stack([cols, rows], axis=-1)  # (x, y), row-major order as the reference's fire list
            cost = np.abs(fires[:, None, :] - fighters[e][None, :, :]).sum(-1)  # [F, A]
            f_idx, a_idx = linear_sum_assignment(cost)
            targets[e, a_idx] = fires[f_idx]
        return targets

    def fighter_actions(self, scouts: np.ndarray, fighters: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Action-agent actions int64 [E, A]: extinguish on a believed fire, else a greedy step (ENVS.md §6.3)."""
        n = self.size
        e_count, a_count = fighters.shape[:2]
        e_idx = np.arange(e_count)[:, None]
        own = fighters[..., 1] * n + fighters[..., 0]  # [E, A]
        flat_p = self.belief.reshape(e_count, -1)
        # Agents act in index order and the first one on a believed fire sets p = 0 there, so a later
        # agent on the same cell no longer believes it burns and moves instead.
        same = own[:, :, None] == own[:, None, :]
        earlier = np.tril(np.ones((a_count, a_count), dtype=bool), k=-1)[None]
        douse = (flat_p[e_idx, own] == 1.0) & ~(same & earlier).any(-1)
        targets = self.fighter_targets(scouts, fighters, known)
        # A known fire no action agent stands on draws every mover: go to the one closest to its own target.
        # (The reference's filter 'chebyshev(fire)' is true for any fire at distance > 0; ENVS.md §6.3.)
        free = known.reshape(e_count, -1).copy()
        free[e_idx, own] = False  # [E, N²]
        to_target = np.abs(self.cell_xy[None, None, :, :] - targets[:, :, None, :]).sum(-1)  # [E, A, N²]
        choice = np.where(free[:, None, :], to_target, np.iinfo(np.int64).max).argmin(-1)  # lowest cell on ties
        goal = np.where(np.any(free, axis=-1)[:, None, None], self.cell_xy[choice], targets)
        e_d, a_d = np.nonzero(douse)
        self.belief[e_d, fighters[e_d, a_d, 1], fighters[e_d, a_d, 0]] = 0.0
        return np.where(douse, EXTINGUISH, greedy_step(fighters, goal)).astype(np.int64)
