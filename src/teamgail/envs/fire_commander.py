"""FireCommander, grid version (ENVS.md §4.1): perception agents find spreading fires, action agents put them out.

Coordinates (ENVS.md §1): x is the column, y the row. Agents sit on flat cells ``c = y·N + x``;
grids such as ``burning`` and ``spread_rate`` are indexed ``[e, y, x]`` (row, column). A fire
front is a continuous position ``(x, y)``; its integer cell is ``(int(x), int(y))`` (a floor,
since positions are clipped to ``[0, N-1]``). Propagation moves x (the column) by ``C·sinΘ`` and
y (the row) by ``C·cosΘ``, as in the reference ``wildfire_sim.fire_propagation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teamgail.envs import grid
from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.errors import TeamGailError
from teamgail.spaces import AgentClass, TeamSpec

CHANNELS = ("perception", "action", "fire", "out_of_bounds")
EXTINGUISH = grid.SPECIAL
FIRE_PENALTY = -0.1
"""Per-agent reward per burning cell, counted before the actions (ENVS.md §4.1 step 2)."""
FRONT_BONUS = 10.0
"""Bonus for extinguishing a front (ENVS.md §4.1 steps 4-5)."""
MIN_FUEL, MAX_FUEL = 1e-15, 7.0
"""spread_rate ~ U(1e-15, 7) per cell (ENVS.md §4.1, reset fire model)."""
WIND_STD = 2.0
"""Std of the per-row wind speed and direction around the episode averages."""


@dataclass(frozen=True)
class FireCommanderConfig:
    """One FireCommander setting (thesis sizes in the registry)."""

    size: int = 5
    """Grid side N."""
    n_perception: int = 2
    """Number of sighted perception agents (Discrete(5): moves and stay)."""
    n_action: int = 1
    """Number of blind action agents (Discrete(6): moves, stay and 5 = extinguish the current cell)."""
    vision: int = 1
    """Perception vision radius v (window 2v+1); action agents observe their position only."""
    n_fires: int = 1
    """Initial fire cells, each holding one front; fronts are only ever removed."""
    max_steps: int = 80
    """Episode horizon (truncation)."""


def spread_distance(spread_rate: np.ndarray, wind_speed: np.ndarray) -> np.ndarray:
    """Simplified-FARSITE step length C from R and U (ENVS.md §4.1 step 6), elementwise on any shape."""
    lb = 0.936 * np.exp(0.2566 * wind_speed) + 0.461 * np.exp(-0.1548 * wind_speed) - 0.397
    root = np.sqrt(np.abs(lb * lb - 1.0))
    # LB >= 0.77 for every real U (its minimum, near U = -2.95), so LB - root > 0 and HB is finite and positive.
    hb = (lb + root) / (lb - root)
    return 0.5 * (spread_rate - spread_rate / hb)


class FireCommander(BatchedEnv):
    """E copies of FireCommander.

    State (leading axis E): ``perc [E, P]`` and ``act [E, A]`` flat agent cells; ``burning [E, N, N]``
    bool; ``front [E, F, 2]`` float (x, y) with ``alive [E, F]``; per-episode fields
    ``spread_rate [E, N, N]``, ``wind_speed [E, N]``, ``wind_direction [E, N]``; pre-drawn wind rows
    ``speed_row``/``dir_row`` int [E, T, F] (T = max_steps) read at step t; ``t [E]``.
    """

    def __init__(
        self, config: FireCommanderConfig, num_envs: int = 1, seed: int | None = None, env_id: str = "fc"
    ) -> None:
        _validate(config)
        super().__init__(num_envs, seed)
        self.config = config
        perception = AgentClass("perception", config.n_perception, 5, config.vision, CHANNELS)
        action = AgentClass("action", config.n_action, 6, None)
        self.spec = TeamSpec(env_id, (perception, action), config.size, config.max_steps)
        self.tables = grid.GridTables(config.size, config.vision, len(CHANNELS))

    # --- reset -----------------------------------------------------------------------------
    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        cfg, rng = self.config, self.rng
        size, p, a, f = cfg.size, cfg.n_perception, cfg.n_action, cfg.n_fires
        # Agents and fire cells on distinct uniform cells (ENVS.md §1, initialisation).
        cells = np.argsort(rng.random((n, size * size)), axis=1)[:, : p + a + f]
        fire = cells[:, p + a :]
        burning = np.zeros((n, size * size), dtype=bool)
        burning[np.arange(n)[:, None], fire] = True
        front = np.stack([fire % size, fire // size], axis=-1).astype(np.float64)
        # Fire model (ENVS.md §4.1, reset): drawn from self.rng, not the global np.random of the reference.
        avg_speed = rng.random(n) * size / 5.0
        avg_direction = rng.random(n) * 2.0 * np.pi
        spread_rate = (MAX_FUEL - MIN_FUEL) * rng.random((n, size, size)) + MIN_FUEL
        wind_speed = rng.normal(avg_speed[:, None], WIND_STD, size=(n, size))
        wind_direction = rng.normal(avg_direction[:, None], WIND_STD, size=(n, size))
        # The reference picks a random row of each wind array per front per step; drawing those rows now
        # makes _transition a pure function of self.state (get_state/set_state then replay exactly).
        speed_row = rng.integers(0, size, size=(n, cfg.max_steps, f))
        dir_row = rng.integers(0, size, size=(n, cfg.max_steps, f))
        return {
            "perc": cells[:, :p].copy(),
            "act": cells[:, p : p + a].copy(),
            "burning": burning.reshape(n, size, size),
            "front": front,
            "alive": np.ones((n, f), dtype=bool),
            "spread_rate": spread_rate,
            "wind_speed": wind_speed,
            "wind_direction": wind_direction,
            "speed_row": speed_row,
            "dir_row": dir_row,
            "t": np.zeros(n, dtype=np.int64),
        }

    # --- step ------------------------------------------------------------------------------
    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, p = self.state, self.config.n_perception
        e_count = actions.shape[0]
        burning = s["burning"].reshape(e_count, -1)  # a view: writes go to s["burning"]
        # Step 2: every agent pays -0.1 per burning cell, counted before any action.
        base = FIRE_PENALTY * burning.sum(-1)
        # Step 3: perception agents move; out-of-bounds moves are no-ops (the move table keeps the cell).
        s["perc"] = self.tables.move(s["perc"], actions[:, :p])
        # Step 4: action agents extinguish (action 5 moves nowhere) or move.
        act_actions = actions[:, p:]
        bonus, front_out = self._extinguish(s["act"], act_actions == EXTINGUISH, burning)
        s["act"] = self.tables.move(s["act"], act_actions)
        # Reward reading: the reference adds the bonus to the step-2 penalty (ENVS.md §4.1 steps 2, 4, 5 are
        # applied in sequence, "gets +10"), unlike HetNet, whose COMBINED reward *sets* it to +10 (ENVS.md §4.2).
        # Step 5: every perception agent gets +10 once if any front was put out this step.
        perc_reward = np.repeat((base + FRONT_BONUS * front_out.any(-1))[:, None], p, axis=1)
        act_reward = base[:, None] + FRONT_BONUS * bonus
        self._propagate(burning)
        # Step 7: done when no cell burns after propagation (a live front always re-ignites its cell).
        terminated = ~np.any(burning, axis=-1)
        reward = np.concatenate([perc_reward, act_reward], axis=1).astype(np.float32)
        return reward, terminated

    def _extinguish(self, act: np.ndarray, pressed: np.ndarray, burning: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the water drops in place; return (agent got a front bonus [E, A], front put out [E, F]).

        act: [E, A] cells; pressed: [E, A] bool (action 5); burning: [E, N²] bool view, edited in place.
        """
        s, size = self.state, self.config.size
        e_idx = np.arange(act.shape[0])[:, None]
        on_fire = burning[e_idx, act]
        # Agents act in index order: a later agent dropping water on a cell an earlier one just put out
        # finds it no longer burning (ENVS.md §4.1 step 4), so only the first drop on a cell counts.
        same_cell = act[:, :, None] == act[:, None, :]  # [E, A(k), A(j)]
        earlier = np.tril(np.ones((act.shape[1], act.shape[1]), dtype=bool), k=-1)[None]
        shadowed = (same_cell & earlier & pressed[:, None, :]).any(-1)
        success = pressed & on_fire & ~shadowed
        # A successful drop on a live front's integer cell deletes every front there and earns +10.
        front_cell = s["front"][..., 1].astype(np.int64) * size + s["front"][..., 0].astype(np.int64)
        hit = success[:, :, None] & s["alive"][:, None, :] & (act[:, :, None] == front_cell[:, None, :])
        front_out = hit.any(1)
        e_ok, k_ok = np.nonzero(success)
        burning[e_ok, act[e_ok, k_ok]] = False
        s["alive"] = s["alive"] & ~front_out
        return hit.any(-1), front_out

    def _propagate(self, burning: np.ndarray) -> None:
        """Move every live front by the FARSITE step and ignite its new integer cell (ENVS.md §4.1 step 6).

        burning: [E, N²] bool view of ``state["burning"]``, edited in place.
        """
        s, size = self.state, self.config.size
        e_idx = np.arange(burning.shape[0])[:, None]
        x, y = s["front"][..., 0], s["front"][..., 1]
        # The wind rows for step t (t already counts this step); clamp guards states from a shorter horizon.
        ti = np.minimum(s["t"] - 1, s["speed_row"].shape[1] - 1)
        speed = np.take_along_axis(s["wind_speed"], s["speed_row"][e_idx[:, 0], ti], axis=1)
        theta = np.take_along_axis(s["wind_direction"], s["dir_row"][e_idx[:, 0], ti], axis=1)
        # R at the front's nearest cell; np.rint rounds half to even, as Python's round() in the reference.
        rate = s["spread_rate"][e_idx, np.rint(y).astype(np.int64), np.rint(x).astype(np.int64)]
        c = spread_distance(rate, speed)
        alive = s["alive"]
        new_x = np.where(alive, np.clip(x + c * np.sin(theta), 0.0, size - 1.0), x)
        new_y = np.where(alive, np.clip(y + c * np.cos(theta), 0.0, size - 1.0), y)
        s["front"] = np.stack([new_x, new_y], axis=-1)
        # Only live fronts ignite; the cell may be one an action agent just put out (re-ignition).
        cells = new_y.astype(np.int64) * size + new_x.astype(np.int64)
        e_live, f_live = np.nonzero(alive)
        burning[e_live, cells[e_live, f_live]] = True

    # --- observation and drawing -------------------------------------------------------------
    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        s = self.state if idx is None else {k: self.state[k][idx] for k in ("perc", "act", "burning")}
        n = s["perc"].shape[0]
        # Fire channel: burning cells, fronts and trails alike (the front is not observable, ENVS.md §4.1).
        perception = self.tables.observe(
            s["perc"], entities={0: s["perc"], 1: s["act"]}, grids={2: s["burning"].reshape(n, -1)}, oob_channel=3
        )
        return {
            "perception": perception,
            # Blind action agents observe only their own normalised position (ENVS.md §4.1).
            "action": self.tables.positions(s["act"]),
        }

    def frame(self, e: int = 0) -> GridFrame:
        s, xy = self.state, self.tables.xy
        agents = [("perception", int(xy[c, 0]), int(xy[c, 1])) for c in s["perc"][e]]
        agents += [("action", int(xy[c, 0]), int(xy[c, 1])) for c in s["act"][e]]
        rows, cols = np.nonzero(s["burning"][e])
        fire = [(int(x), int(y)) for y, x in zip(rows, cols)]
        live = s["front"][e][s["alive"][e]].astype(np.int64)
        front = sorted({(int(x), int(y)) for x, y in live})
        return GridFrame(self.config.size, agents, {"fire": fire, "front": front}, int(s["t"][e]))


def _validate(cfg: FireCommanderConfig) -> None:
    """Raise a TeamGailError for a setting the rules cannot start."""
    if cfg.size < 2:
        raise TeamGailError(f"size must be at least 2, got {cfg.size}.")
    if cfg.n_fires < 1 or cfg.n_action < 1 or cfg.n_perception < 0:
        raise TeamGailError(
            f"FireCommander needs n_fires >= 1, n_action >= 1 and n_perception >= 0, got "
            f"{cfg.n_fires}, {cfg.n_action} and {cfg.n_perception}."
        )
    if cfg.n_perception + cfg.n_action + cfg.n_fires > cfg.size**2:
        raise TeamGailError(f"agents plus fires must fit on distinct cells of the {cfg.size}x{cfg.size} grid.")
    if cfg.vision < 0 or cfg.max_steps < 1:
        raise TeamGailError(f"vision must be >= 0 and max_steps >= 1, got {cfg.vision} and {cfg.max_steps}.")
