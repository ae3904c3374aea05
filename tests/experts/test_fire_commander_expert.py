"""FireCommander expert (ENVS.md §6.3): obs-only control, valid actions, belief maths, memory and Table 2 lengths."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs import make_env
from teamgail.envs.base import Obs
from teamgail.experts.evaluate import run_episodes
from teamgail.experts.fire_commander import (
    EXTINGUISH,
    PRIOR,
    FireCommanderExpert,
    clamp_unobserved,
    decode_cells,
    diffuse,
    greedy_step,
    observe_cells,
)
from teamgail.spaces import TeamSpec

FC = ("fc-5x5", "fc-10x10", "fc-20x20")


def expert(spec: TeamSpec, num_envs: int, seed: int = 0) -> FireCommanderExpert:
    return FireCommanderExpert(spec, num_envs, np.random.default_rng(seed))


def synthetic_obs(spec: TeamSpec, scouts: list[tuple[int, int]], fighters: list[tuple[int, int]], fires: set) -> Obs:
    """One copy's observations built by hand from cells (x, y): pos, then [perception, action, fire, oob] windows."""
    n, v = spec.grid_size, spec.cls("perception").vision
    w = 2 * v + 1

    def pos(c: tuple[int, int]) -> np.ndarray:
        return np.array(c, dtype=np.float32) / (n - 1) * 2 - 1

    scout_rows = []
    for sx, sy in scouts:
        vis = np.zeros((4, w, w), dtype=np.float32)
        for r, dy in enumerate(range(-v, v + 1)):
            for col, dx in enumerate(range(-v, v + 1)):
                x, y = sx + dx, sy + dy
                if not (0 <= x < n and 0 <= y < n):
                    vis[3, r, col] = 1.0
                    continue
                vis[0, r, col] = float((x, y) in scouts)
                vis[1, r, col] = float((x, y) in fighters)
                vis[2, r, col] = float((x, y) in fires)
        scout_rows.append(np.concatenate([pos((sx, sy)), vis.reshape(-1)]))
    return {
        "perception": np.stack(scout_rows)[None],
        "action": np.stack([pos(c) for c in fighters])[None],
    }


def test_decode_cells_round_trips_float32_positions() -> None:
    for n in (5, 10, 20):
        c = np.arange(n)
        p = (c.astype(np.float32) / np.float32(n - 1) * np.float32(2) - np.float32(1)).astype(np.float32)
        np.testing.assert_array_equal(decode_cells(np.stack([p, p[::-1]], -1), n), np.stack([c, c[::-1]], -1))


@pytest.mark.parametrize("env_id", FC)
def test_actions_valid_shape_dtype_range(env_id: str) -> None:
    env = make_env(env_id, 8, seed=1)
    ctrl = expert(env.spec, 8)
    obs = env.reset(1)
    ctrl.reset(np.arange(8))
    p = env.spec.cls("perception").count
    for _ in range(25):
        a = ctrl.act(obs)
        assert a.shape == (8, env.spec.n_agents) and a.dtype == np.int64
        assert ((a >= 0) & (a < env.spec.n_actions[None])).all()
        # Scouts always move (the candidates are cardinal moves) and never walk into a wall.
        assert (a[:, :p] < 4).all()
        cells = decode_cells(obs["perception"][..., :2], env.spec.grid_size)
        end = cells + np.array([[0, -1], [1, 0], [0, 1], [-1, 0]])[a[:, :p]]
        assert ((end >= 0) & (end < env.spec.grid_size)).all()
        res = env.step(a)
        ctrl.reset(res.done_idx)
        obs = res.obs


def test_uses_only_observations() -> None:
    # Replaying the recorded observations into a fresh controller (no env at all) gives the same actions,
    # so act() depends on the observations and the controller's own memory only.
    env = make_env("fc-10x10", 4, seed=5)
    live = expert(env.spec, 4, seed=9)
    obs = env.reset(5)
    live.reset(np.arange(4))
    record: list[tuple[Obs, np.ndarray, np.ndarray]] = []
    for _ in range(40):
        a = live.act(obs)
        res = env.step(a)
        record.append(({k: v.copy() for k, v in obs.items()}, a, res.done_idx))
        live.reset(res.done_idx)
        obs = res.obs
    replay = expert(env.spec, 4, seed=9)
    replay.reset(np.arange(4))
    for o, a, done in record:
        np.testing.assert_array_equal(replay.act(o), a)
        replay.reset(done)


def test_extinguishes_when_standing_on_a_believed_fire() -> None:
    spec = make_env("fc-5x5", 1).spec
    ctrl = expert(spec, 1)
    ctrl.reset(np.arange(1))
    # The scout at (0, 0) sees the fire at (1, 1), where the action agent stands.
    a = ctrl.act(synthetic_obs(spec, [(0, 0), (4, 4)], [(1, 1)], {(1, 1)}))
    assert a[0, 2] == EXTINGUISH
    assert ctrl.belief[0, 1, 1] == 0.0  # the team assumes the drop worked
    # With the fire one cell to the right and out of reach, the agent walks onto it instead.
    ctrl.reset(np.arange(1))
    a = ctrl.act(synthetic_obs(spec, [(1, 0), (4, 4)], [(1, 1)], {(2, 1)}))
    assert a[0, 2] == 1


def test_only_the_first_agent_on_a_fire_extinguishes() -> None:
    spec = make_env("fc-10x10", 1).spec
    ctrl = expert(spec, 1)
    ctrl.reset(np.arange(1))
    a = ctrl.act(synthetic_obs(spec, [(2, 2), (8, 8), (8, 0)], [(3, 3), (3, 3), (0, 9)], {(3, 3), (1, 3)}))
    assert a[0, 3] == EXTINGUISH and a[0, 4] != EXTINGUISH
    assert a[0, 4] == 3  # the second agent heads for the other known fire, to its left


def test_reset_forgets_only_the_given_copies() -> None:
    env = make_env("fc-5x5", 3, seed=2)
    ctrl = expert(env.spec, 3)
    obs = env.reset(2)
    ctrl.reset(np.arange(3))
    for _ in range(3):
        res = env.step(ctrl.act(obs))
        ctrl.reset(res.done_idx)
        obs = res.obs
    kept_belief, kept_observed = ctrl.belief[[0, 2]].copy(), ctrl.observed[[0, 2]].copy()
    assert ctrl.observed[1].any() and (ctrl.belief[1] != PRIOR).any()
    ctrl.reset(np.array([1]))
    assert (ctrl.belief[1] == PRIOR).all() and not ctrl.observed[1].any()
    np.testing.assert_array_equal(ctrl.belief[[0, 2]], kept_belief)
    np.testing.assert_array_equal(ctrl.observed[[0, 2]], kept_observed)


def test_deterministic_for_a_fixed_rng() -> None:
    # fc-20x20 has six scouts, so joint moves are often sampled from the rng rather than enumerated.
    def run(seed: int) -> np.ndarray:
        env = make_env("fc-20x20", 6, seed=4)
        ctrl = expert(env.spec, 6, seed=seed)
        obs = env.reset(4)
        ctrl.reset(np.arange(6))
        out = []
        for _ in range(30):
            a = ctrl.act(obs)
            out.append(a)
            res = env.step(a)
            ctrl.reset(res.done_idx)
            obs = res.obs
        return np.stack(out)

    first = run(3)
    np.testing.assert_array_equal(first, run(3))
    assert (first != run(4)).any()


def test_observed_cells_are_set_exactly(rng: np.random.Generator) -> None:
    belief = rng.random((2, 6, 6))
    observed = np.zeros((2, 6, 6), dtype=bool)
    scouts = np.array([[[0, 0]], [[3, 4]]])
    fire = (rng.random((2, 1, 3, 3)) < 0.5).astype(np.float32)
    before = belief.copy()
    observe_cells(belief, observed, scouts, fire)
    # Copy 0 sits in the corner: only its window's 2x2 on-grid part (rows/cols 1..2 of the window) is seen.
    np.testing.assert_array_equal(belief[0, 0:2, 0:2], fire[0, 0, 1:3, 1:3])
    np.testing.assert_array_equal(belief[1, 3:6, 2:5], fire[1, 0])
    assert observed[0].sum() == 4 and observed[1].sum() == 9
    np.testing.assert_array_equal(belief[~observed], before[~observed])


def test_diffusion_never_lowers_and_spreads_to_neighbours(rng: np.random.Generator) -> None:
    p = rng.random((3, 7, 7)) * (rng.random((3, 7, 7)) < 0.3)
    q = diffuse(p)
    assert (q >= p).all() and (q <= 1.0).all()
    one = np.zeros((1, 7, 7))
    one[0, 3, 3] = 1.0
    q = diffuse(one)
    assert q[0, 3, 3] == 1.0
    assert q[0, 3, 4] > q[0, 4, 4] > q[0, 3, 5] > 0.0  # spread decays with distance
    np.testing.assert_allclose(q[0], q[0].T)  # isotropic
    # Copies never mix: a fire in copy 0 leaves copy 1 untouched.
    two = np.concatenate([one, np.zeros((1, 7, 7))])
    assert (diffuse(two)[1] == 0.0).all()


def test_clamp_touches_only_never_observed_cells() -> None:
    belief = np.array([[[0.0, 0.123456789], [0.0, 0.5]]])
    observed = np.array([[[True, False], [False, True]]])
    clamp_unobserved(belief, observed)
    np.testing.assert_array_equal(belief, [[[0.0, 0.12346], [1e-4, 0.5]]])


def test_greedy_step_prefers_the_longer_axis_then_x() -> None:
    start = np.array([[2, 2]] * 6)
    goal = np.array([[5, 3], [2, 0], [0, 0], [2, 4], [3, 1], [2, 2]])
    np.testing.assert_array_equal(greedy_step(start, goal), [1, 0, 3, 2, 1, 4])


def test_scouts_stay_leashed_to_the_action_agents() -> None:
    spec = make_env("fc-10x10", 1).spec
    ctrl = expert(spec, 1)
    scouts = np.array([[[1, 1], [5, 5], [9, 0]]])
    fighters = np.array([[[5, 4], [0, 9], [9, 9]]])
    cand = ctrl.scout_candidates(scouts, fighters)
    # (1, 1) is 7+ from every fighter: only the moves that reduce the distance (right to (2,1), down to (1,2)).
    np.testing.assert_array_equal(cand[0, 0], [False, True, True, False])
    # (5, 5) is next to (5, 4): every in-bounds move stays within v + 2 = 3.
    np.testing.assert_array_equal(cand[0, 1], [True, True, True, True])
    # (9, 0) is 8 from the nearest, (5, 4), and no move gets within 3: left and down both give 7.
    np.testing.assert_array_equal(cand[0, 2], [False, False, True, True])


def test_episode_length_matches_table2_fc5x5() -> None:
    # Thesis Table 2: 14.439 ± 8.712. Table 2 itself averages ~690 episodes (10,000 demo steps), so the
    # tolerance combines both standard errors; 3.5 combined s.e. is about 2.1 steps.
    env = make_env("fc-5x5", 50, seed=11)
    stats = run_episodes(env, expert(env.spec, 50, seed=12), 300, seed=11)
    combined_se = np.sqrt(stats.sem**2 + 8.712**2 / (10_000 / 14.439))
    assert abs(stats.mean - 14.439) < 3.5 * combined_se, str(stats)
    assert 0.7 * 8.712 < stats.std < 1.3 * 8.712, str(stats)
