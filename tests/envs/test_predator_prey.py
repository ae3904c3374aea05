"""Rule tests for Predator-Prey (ENVS.md §2.1): scripted scenarios built with set_state, plus a naive reference."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs import make_env
from teamgail.envs.predator_prey import PredatorPrey, PredatorPreyConfig
from teamgail.errors import TeamGailError

UP, RIGHT, DOWN, LEFT, STAY = 0, 1, 2, 3, 4


def scenario(
    pred: list[tuple[int, int]], prey: tuple[int, int], size: int = 5, vision: int = 0, max_steps: int = 20, t: int = 0
) -> PredatorPrey:
    """A one-copy env put into the given state (positions are (x, y))."""
    env = PredatorPrey(PredatorPreyConfig(size, len(pred), vision, max_steps), num_envs=1, seed=0)
    env.reset()
    env.set_state({"pred": cells([pred], size), "prey": cells([prey], size)[:, 0], "t": np.array([t], dtype=np.int64)})
    return env


def cells(xy: list, size: int) -> np.ndarray:
    """Flat cells c = y·N + x of (x, y) pairs: [E][K] (x, y) -> int [E, K]."""
    a = np.array(xy, dtype=np.int64).reshape(len(xy), -1, 2)
    return a[..., 1] * size + a[..., 0]


def xy_of(flat: np.ndarray, size: int) -> list:
    """(x, y) pairs of flat cells, as nested lists."""
    return np.stack([flat % size, flat // size], axis=-1).tolist()


def act(*a: int) -> np.ndarray:
    return np.array([a], dtype=np.int64)


def test_each_action_moves_by_its_displacement() -> None:
    env = scenario([(2, 2)] * 5, prey=(0, 4))
    env.step(act(UP, RIGHT, DOWN, LEFT, STAY))
    assert xy_of(env.state["pred"][0], 5) == [[2, 1], [3, 2], [2, 3], [1, 2], [2, 2]]


def test_walls_are_no_ops_without_extra_penalty() -> None:
    env = scenario([(0, 0), (0, 0), (4, 4), (4, 4)], prey=(2, 2))
    res = env.step(act(UP, LEFT, DOWN, RIGHT))
    assert xy_of(env.state["pred"][0], 5) == [[0, 0], [0, 0], [4, 4], [4, 4]]
    np.testing.assert_allclose(res.reward, -0.05)


def test_agents_do_not_block_each_other() -> None:
    # Predator 0 moves into predator 1's cell while predator 1 stays; both end up there.
    env = scenario([(1, 1), (2, 1), (3, 3)], prey=(4, 4))
    env.step(act(RIGHT, STAY, LEFT))
    assert xy_of(env.state["pred"][0], 5) == [[2, 1], [2, 1], [2, 3]]


def test_predator_on_prey_is_frozen_and_gets_zero() -> None:
    env = scenario([(2, 2), (0, 0)], prey=(2, 2))
    for a in (UP, RIGHT, DOWN, LEFT):
        res = env.step(act(a, STAY))
        assert xy_of(env.state["pred"][0, 0], 5) == [2, 2]
        assert res.reward[0, 0] == 0.0
        assert res.reward[0, 1] == np.float32(-0.05)


def test_landing_on_prey_gives_zero_that_step_and_others_pay() -> None:
    env = scenario([(2, 3), (0, 0), (4, 0)], prey=(2, 2))
    res = env.step(act(UP, RIGHT, STAY))
    assert res.reward.dtype == np.float32
    np.testing.assert_array_equal(res.reward[0], np.array([0.0, -0.05, -0.05], dtype=np.float32))


def test_termination_only_when_every_predator_is_on_prey() -> None:
    env = scenario([(2, 2), (2, 3), (2, 4)], prey=(2, 2))
    res = env.step(act(STAY, UP, UP))  # two of three on the prey: not done
    assert not res.terminated[0] and not res.truncated[0] and res.done_idx.size == 0
    res = env.step(act(DOWN, LEFT, UP))  # the frozen two cannot leave; the third arrives
    assert res.terminated[0] and not res.truncated[0]
    assert res.done_idx.tolist() == [0] and res.episode_length.tolist() == [2] and res.success.tolist() == [True]
    np.testing.assert_allclose(res.final_obs["predator"][0, :, :2], 0.0)
    assert env.state["t"][0] == 0  # auto-reset


def test_truncation_at_max_steps_not_before() -> None:
    env = scenario([(0, 0), (4, 4)], prey=(2, 2), max_steps=3)
    for _ in range(2):
        res = env.step(act(STAY, STAY))
        assert not res.truncated[0] and not res.terminated[0]
    res = env.step(act(STAY, STAY))
    assert res.truncated[0] and not res.terminated[0]
    assert res.episode_length.tolist() == [3] and res.success.tolist() == [False]
    np.testing.assert_allclose(res.final_obs["predator"][0, :, :2], [[-1.0, -1.0], [1.0, 1.0]])


def test_finishing_on_the_last_step_is_terminated_not_truncated() -> None:
    env = scenario([(2, 2), (2, 3)], prey=(2, 2), max_steps=5, t=4)
    res = env.step(act(STAY, UP))
    assert res.terminated[0] and not res.truncated[0] and res.success.tolist() == [True]


def test_pos_is_normalised_to_minus_one_one() -> None:
    env = scenario([(0, 0), (4, 2), (1, 4)], prey=(3, 3))
    obs = env.step(act(STAY, STAY, STAY)).obs["predator"][0]
    np.testing.assert_allclose(obs[:, :2], [[-1.0, -1.0], [1.0, 0.0], [-0.5, 1.0]])


def test_vision_channels_order_and_out_of_bounds() -> None:
    # Predator 0 at the corner (0, 0) with v = 1: window rows are dy = -1..1, columns dx = -1..1.
    env = scenario([(0, 0), (1, 0), (1, 0)], prey=(0, 1), vision=1)
    obs = env.step(act(STAY, STAY, STAY)).obs["predator"][0]
    assert obs.shape == (3, 2 + 3 * 9)
    win = obs[0, 2:].reshape(3, 3, 3)  # [channel, dy, dx]
    predator, prey, oob = win
    expected_pred = np.zeros((3, 3))
    expected_pred[1, 1] = 1.0  # own cell is marked
    expected_pred[1, 2] = 1.0  # two predators at (1, 0): binary, not a count
    np.testing.assert_array_equal(predator, expected_pred)
    expected_prey = np.zeros((3, 3))
    expected_prey[2, 1] = 1.0
    np.testing.assert_array_equal(prey, expected_prey)
    expected_oob = np.array([[1, 1, 1], [1, 0, 0], [1, 0, 0]], dtype=np.float32)
    np.testing.assert_array_equal(oob, expected_oob)
    assert set(np.unique(obs[:, 2:]).tolist()) <= {0.0, 1.0}


def test_vision_zero_sees_own_cell_only() -> None:
    env = scenario([(2, 2), (2, 3), (2, 2)], prey=(2, 3))
    obs = env.step(act(STAY, STAY, STAY)).obs["predator"][0]  # predator 1 starts on the prey
    assert obs.shape == (3, 5)
    np.testing.assert_array_equal(obs[:, 2:], [[1, 0, 0], [1, 1, 0], [1, 0, 0]])


@pytest.mark.parametrize(("env_id", "dim"), [("pp-5x5", 5), ("pp-10x10", 29), ("pp-20x20", 77)])
def test_flat_sizes(env_id: str, dim: int) -> None:
    env = make_env(env_id, num_envs=2, seed=0)
    assert env.spec.cls("predator").obs_dim == dim
    assert env.reset()["predator"].shape == (2, env.spec.n_agents, dim)


@pytest.mark.parametrize("env_id", ["pp-5x5", "pp-10x10"])
def test_initial_cells_distinct(env_id: str) -> None:
    env = make_env(env_id, num_envs=500, seed=1)
    env.reset()
    flat = np.concatenate([env.state["pred"], env.state["prey"][:, None]], axis=1)
    assert all(len(set(row.tolist())) == row.size for row in flat)
    assert (flat >= 0).all() and (flat < env.spec.grid_size**2).all()


def test_action_five_is_rejected() -> None:
    env = scenario([(0, 0), (1, 1)], prey=(2, 2))
    with pytest.raises(TeamGailError):
        env.step(act(5, STAY))


# --- a naive per-copy reference of the rules, to check the vectorised env against -------------------------------


def naive_step(pred: list[list[int]], prey: list[int], actions: list[int], size: int) -> tuple[list[float], bool]:
    """One PP step written as plain loops (ENVS.md §2.1); mutates ``pred``."""
    deltas = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0), 4: (0, 0)}
    rewards = []
    for p, a in zip(pred, actions):
        if p != prey:
            x, y = p[0] + deltas[a][0], p[1] + deltas[a][1]
            if 0 <= x < size and 0 <= y < size:
                p[0], p[1] = x, y
        rewards.append(0.0 if p == prey else -0.05)
    return rewards, all(p == prey for p in pred)


def naive_obs(pred: list[list[int]], prey: list[int], size: int, v: int) -> np.ndarray:
    """Flat observations [P, 2 + 3(2v+1)²] built cell by cell."""
    rows = []
    for x, y in pred:
        planes = np.zeros((3, 2 * v + 1, 2 * v + 1))
        for dy in range(-v, v + 1):
            for dx in range(-v, v + 1):
                cx, cy = x + dx, y + dy
                if not (0 <= cx < size and 0 <= cy < size):
                    planes[2, dy + v, dx + v] = 1.0
                    continue
                planes[0, dy + v, dx + v] = float(any(q == [cx, cy] for q in pred))
                planes[1, dy + v, dx + v] = float(prey == [cx, cy])
        rows.append(np.concatenate([[x / (size - 1) * 2 - 1, y / (size - 1) * 2 - 1], planes.reshape(-1)]))
    return np.array(rows, dtype=np.float32)


def biased_actions(rng: np.random.Generator, pos: np.ndarray, prey: np.ndarray) -> np.ndarray:
    """Half random, half a step toward the prey (x first), so that terminations happen too: int [E, K]."""
    d = prey[:, None] - pos
    toward = np.where(d[..., 0] > 0, RIGHT, np.where(d[..., 0] < 0, LEFT, np.where(d[..., 1] > 0, DOWN, UP)))
    toward = np.where((d == 0).all(-1), STAY, toward)
    return np.where(rng.random(toward.shape) < 0.5, toward, rng.integers(0, 5, size=toward.shape)).astype(np.int64)


@pytest.mark.parametrize("env_id", ["pp-5x5", "pp-10x10", "pp-20x20"])
def test_matches_naive_reference(env_id: str) -> None:
    env = make_env(env_id, num_envs=8, seed=3)
    obs = env.reset()
    cfg = env.config
    rng = np.random.default_rng(0)
    n_done = 0
    for _ in range(40):
        pred = xy_of(env.state["pred"], cfg.size)
        prey = xy_of(env.state["prey"], cfg.size)
        for e in range(env.num_envs):
            np.testing.assert_allclose(obs["predator"][e], naive_obs(pred[e], prey[e], cfg.size, cfg.vision), atol=1e-6)
        actions = biased_actions(rng, np.array(pred), np.array(prey))
        res = env.step(actions)
        for e in range(env.num_envs):
            rewards, done = naive_step(pred[e], prey[e], actions[e].tolist(), cfg.size)
            np.testing.assert_allclose(res.reward[e], rewards, atol=1e-7)
            assert bool(res.terminated[e]) == done
            if not (res.terminated[e] or res.truncated[e]):
                assert xy_of(env.state["pred"][e], cfg.size) == pred[e]
        n_done += int(res.terminated.sum())
        obs = res.obs
    assert n_done > 0  # the scenario exercised termination
