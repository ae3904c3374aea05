"""Rule tests for Predator-Capture-Prey (ENVS.md §3.1): scripted scenarios via set_state, plus a naive reference."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs import make_env
from teamgail.envs.predator_capture import PredatorCapture, PredatorCaptureConfig
from teamgail.errors import TeamGailError

UP, RIGHT, DOWN, LEFT, STAY, CAPTURE = 0, 1, 2, 3, 4, 5
PEN = np.float32(-0.05)


def cells(xy: list, size: int) -> np.ndarray:
    """Flat cells c = y·N + x of (x, y) pairs: [K] (x, y) -> int [1, K]."""
    a = np.array(xy, dtype=np.int64).reshape(1, -1, 2)
    return a[..., 1] * size + a[..., 0]


def xy_of(flat: np.ndarray, size: int) -> list:
    """(x, y) pairs of flat cells, as nested lists."""
    return np.stack([flat % size, flat // size], axis=-1).tolist()


def scenario(
    pred: list[tuple[int, int]],
    cap: list[tuple[int, int]],
    prey: tuple[int, int],
    captured: list[bool] | None = None,
    size: int = 5,
    vision: int = 0,
    max_steps: int = 40,
    t: int = 0,
) -> PredatorCapture:
    """A one-copy env put into the given state (positions are (x, y))."""
    env = PredatorCapture(PredatorCaptureConfig(size, len(pred), len(cap), vision, max_steps), num_envs=1, seed=0)
    env.reset()
    env.set_state(
        {
            "pred": cells(pred, size),
            "cap": cells(cap, size),
            "captured": np.array([captured or [False] * len(cap)], dtype=bool),
            "prey": cells([prey], size)[:, 0],
            "t": np.array([t], dtype=np.int64),
        }
    )
    return env


def act(*a: int) -> np.ndarray:
    return np.array([a], dtype=np.int64)


def test_walls_are_no_ops_and_agents_share_cells() -> None:
    env = scenario([(0, 0), (0, 0)], [(4, 4), (3, 4)], prey=(2, 2))
    res = env.step(act(UP, LEFT, RIGHT, RIGHT))  # capture agent 1 walks into capture agent 0's cell
    assert xy_of(env.state["pred"][0], 5) == [[0, 0], [0, 0]]
    assert xy_of(env.state["cap"][0], 5) == [[4, 4], [4, 4]]
    np.testing.assert_array_equal(res.reward[0], [PEN] * 4)


def test_capture_agents_move_like_predators() -> None:
    env = scenario([(0, 0)], [(2, 2)] * 5, prey=(4, 0))
    env.step(act(STAY, UP, RIGHT, DOWN, LEFT, STAY))
    assert xy_of(env.state["cap"][0], 5) == [[2, 1], [3, 2], [2, 3], [1, 2], [2, 2]]


def test_predator_on_prey_is_frozen_with_zero_reward() -> None:
    env = scenario([(2, 2), (0, 0)], [(4, 4)], prey=(2, 2))
    for a in (UP, RIGHT, DOWN, LEFT):
        res = env.step(act(a, STAY, STAY))
        assert xy_of(env.state["pred"][0, 0], 5) == [2, 2]
        np.testing.assert_array_equal(res.reward[0], [0.0, PEN, PEN])


def test_predator_landing_on_prey_gets_zero_that_step() -> None:
    env = scenario([(2, 3), (0, 0)], [(4, 4)], prey=(2, 2))
    res = env.step(act(UP, STAY, STAY))
    np.testing.assert_array_equal(res.reward[0], [0.0, PEN, PEN])


def test_capture_off_the_prey_is_a_no_op() -> None:
    env = scenario([(0, 0)], [(3, 3)], prey=(2, 2))
    res = env.step(act(STAY, CAPTURE))
    assert xy_of(env.state["cap"][0], 5) == [[3, 3]]
    assert not env.state["captured"][0, 0]
    assert res.reward[0, 1] == PEN


def test_capture_on_prey_sets_captured_then_frozen_with_zero() -> None:
    env = scenario([(0, 0)], [(2, 2)], prey=(2, 2))
    res = env.step(act(STAY, CAPTURE))
    assert env.state["captured"][0, 0] and res.reward[0, 1] == 0.0
    for a in (UP, RIGHT, CAPTURE, LEFT):
        res = env.step(act(STAY, a))
        assert xy_of(env.state["cap"][0], 5) == [[2, 2]] and env.state["captured"][0, 0]
        assert res.reward[0, 1] == 0.0


def test_capture_agent_on_prey_without_capturing_stays_frozen_and_pays() -> None:
    env = scenario([(0, 0)], [(2, 2)], prey=(2, 2))
    for a in (UP, RIGHT, DOWN, LEFT, STAY):
        res = env.step(act(STAY, a))
        # The freeze is the information leak of ENVS.md §3.1: pos does not change after a move command.
        assert xy_of(env.state["cap"][0], 5) == [[2, 2]]
        np.testing.assert_allclose(res.obs["capture"][0, 0], [0.0, 0.0])
        assert not env.state["captured"][0, 0] and res.reward[0, 1] == PEN


def test_arriving_and_capturing_take_two_steps() -> None:
    env = scenario([(2, 2)], [(2, 3)], prey=(2, 2))
    res = env.step(act(STAY, UP))  # arrives (pressing 5 here would be off the prey)
    assert res.reward[0, 1] == PEN and not env.state["captured"][0, 0]
    assert not res.terminated[0] and res.done_idx.size == 0
    res = env.step(act(STAY, CAPTURE))
    assert res.terminated[0] and not res.truncated[0]
    assert res.episode_length.tolist() == [2] and res.success.tolist() == [True]


def test_capture_from_a_neighbour_cell_does_not_count() -> None:
    env = scenario([(2, 2)], [(2, 3)], prey=(2, 2))
    res = env.step(act(STAY, CAPTURE))
    assert not res.terminated[0] and not env.state["captured"][0, 0]


def test_not_terminated_until_all_captured_and_all_predators_on_prey() -> None:
    # All capture agents captured, one predator still off the prey.
    env = scenario([(2, 2), (2, 4)], [(2, 2), (2, 2)], prey=(2, 2), captured=[True, True])
    res = env.step(act(STAY, UP, STAY, STAY))
    assert not res.terminated[0]
    res = env.step(act(STAY, UP, STAY, STAY))
    assert res.terminated[0] and res.episode_length.tolist() == [2]
    # All predators on the prey, one of two capture agents has not captured.
    env = scenario([(2, 2), (2, 2)], [(2, 2), (2, 2)], prey=(2, 2), captured=[True, False])
    res = env.step(act(STAY, STAY, STAY, STAY))
    assert not res.terminated[0]
    np.testing.assert_array_equal(res.reward[0], [0.0, 0.0, 0.0, PEN])
    res = env.step(act(STAY, STAY, STAY, CAPTURE))
    assert res.terminated[0]
    np.testing.assert_array_equal(res.final_obs["capture"][0], [[0.0, 0.0], [0.0, 0.0]])


def test_truncation_at_max_steps_and_never_both() -> None:
    env = scenario([(0, 0)], [(4, 4)], prey=(2, 2), max_steps=3)
    for _ in range(2):
        res = env.step(act(STAY, STAY))
        assert not res.truncated[0] and not res.terminated[0]
    res = env.step(act(STAY, STAY))
    assert res.truncated[0] and not res.terminated[0] and res.success.tolist() == [False]
    assert res.episode_length.tolist() == [3]
    env = scenario([(2, 2)], [(2, 2)], prey=(2, 2), max_steps=3, t=2)
    res = env.step(act(STAY, CAPTURE))
    assert res.terminated[0] and not res.truncated[0]


def test_observation_encoding() -> None:
    # Predator 0 at the corner (0, 0), v = 1; window rows dy = -1..1, columns dx = -1..1.
    env = scenario([(0, 0), (1, 1)], [(0, 1), (0, 1), (4, 4)], prey=(1, 0), vision=1)
    obs = env.step(act(STAY, STAY, STAY, STAY, STAY)).obs
    assert obs["predator"].shape == (1, 2, 38) and obs["capture"].shape == (1, 3, 2)
    assert obs["predator"].dtype == np.float32 and obs["capture"].dtype == np.float32
    np.testing.assert_allclose(obs["predator"][0, :, :2], [[-1.0, -1.0], [-0.5, -0.5]])
    np.testing.assert_allclose(obs["capture"][0], [[-1.0, -0.5], [-1.0, -0.5], [1.0, 1.0]])
    predator, capture, prey, oob = obs["predator"][0, 0, 2:].reshape(4, 3, 3)
    np.testing.assert_array_equal(predator, [[0, 0, 0], [0, 1, 0], [0, 0, 1]])  # own cell and predator 1
    np.testing.assert_array_equal(capture, [[0, 0, 0], [0, 0, 0], [0, 1, 0]])  # two capture agents: binary
    np.testing.assert_array_equal(prey, [[0, 0, 0], [0, 0, 1], [0, 0, 0]])
    np.testing.assert_array_equal(oob, [[1, 1, 1], [1, 0, 0], [1, 0, 0]])
    # Predator 1 at (1, 1) sees the whole 3x3 around it inside the grid.
    assert obs["predator"][0, 1, 2 + 3 * 9 :].sum() == 0.0


def test_vision_zero_own_cell_channels() -> None:
    env = scenario([(2, 2), (3, 3)], [(3, 3)], prey=(2, 2))
    obs = env.step(act(STAY, STAY, STAY)).obs["predator"][0]
    np.testing.assert_array_equal(obs[:, 2:], [[1, 0, 1, 0], [1, 1, 0, 0]])


@pytest.mark.parametrize(("env_id", "dim"), [("pcp-5x5", 6), ("pcp-10x10", 38), ("pcp-20x20", 102)])
def test_flat_sizes(env_id: str, dim: int) -> None:
    env = make_env(env_id, num_envs=2, seed=0)
    obs = env.reset()
    spec = env.spec
    assert spec.cls("predator").obs_dim == dim and spec.cls("capture").obs_dim == 2
    assert obs["predator"].shape == (2, spec.cls("predator").count, dim)
    assert obs["capture"].shape == (2, spec.cls("capture").count, 2)
    assert spec.n_actions.tolist() == [5] * spec.cls("predator").count + [6] * spec.cls("capture").count


def test_initial_cells_distinct_and_uniform() -> None:
    env = make_env("pcp-5x5", num_envs=5000, seed=1)
    env.reset()
    flat = np.concatenate([env.state["pred"], env.state["cap"], env.state["prey"][:, None]], axis=1)
    assert (np.sort(flat, axis=1)[:, 1:] != np.sort(flat, axis=1)[:, :-1]).all()
    assert not env.state["captured"].any() and (env.state["t"] == 0).all()
    # Prey cell counts over 25 cells: chi-square with 24 dof; 60 is far in the tail (p < 1e-4).
    counts = np.bincount(env.state["prey"], minlength=25)
    expected = 5000 / 25
    assert ((counts - expected) ** 2 / expected).sum() < 60


def test_invalid_actions_are_rejected() -> None:
    env = scenario([(0, 0)], [(1, 1)], prey=(2, 2))
    with pytest.raises(TeamGailError):
        env.step(act(CAPTURE, STAY))  # predators have Discrete(5)
    with pytest.raises(TeamGailError):
        env.step(act(STAY, 6))


@pytest.mark.parametrize("overrides", [{"size": 1}, {"n_predators": 0}, {"vision": -1}, {"size": 2, "n_capture": 3}])
def test_impossible_settings_raise(overrides: dict[str, int]) -> None:
    with pytest.raises(TeamGailError):
        make_env("pcp-5x5", **overrides)


def test_frame_marks_prey_and_captured() -> None:
    env = scenario([(0, 0)], [(2, 2), (4, 1)], prey=(2, 2))
    env.step(act(STAY, CAPTURE, STAY))
    frame = env.frame(0)
    assert frame.agents == [("predator", 0, 0), ("capture", 2, 2), ("capture", 4, 1)]
    assert frame.targets["prey"] == [(2, 2)] and frame.targets["captured"] == [(2, 2)] and frame.t == 1


# --- a naive per-copy reference of the rules, to check the vectorised env against -------------------------------
DELTAS = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0), 4: (0, 0), 5: (0, 0)}


def naive_move(p: list[int], a: int, size: int) -> None:
    x, y = p[0] + DELTAS[a][0], p[1] + DELTAS[a][1]
    if 0 <= x < size and 0 <= y < size:
        p[0], p[1] = x, y


def naive_step(
    pred: list[list[int]], cap: list[list[int]], captured: list[bool], prey: list[int], actions: list[int], size: int
) -> tuple[list[float], bool]:
    """One PCP step as plain loops (ENVS.md §3.1 steps 1-3); mutates pred, cap and captured."""
    rewards = []
    for p, a in zip(pred, actions[: len(pred)]):
        if p != prey:
            naive_move(p, a, size)
        rewards.append(0.0 if p == prey else -0.05)
    for k, (c, a) in enumerate(zip(cap, actions[len(pred) :])):
        if c == prey and captured[k]:
            rewards.append(0.0)
        elif c == prey and a == 5:
            captured[k] = True
            rewards.append(0.0)
        elif c == prey:
            rewards.append(-0.05)
        else:
            naive_move(c, a, size)
            rewards.append(-0.05)
    return rewards, all(captured) and all(p == prey for p in pred)


def naive_obs(pred: list[list[int]], cap: list[list[int]], prey: list[int], size: int, v: int) -> np.ndarray:
    """Predator observations [P, 2 + 4(2v+1)²] built cell by cell."""
    rows = []
    for x, y in pred:
        planes = np.zeros((4, 2 * v + 1, 2 * v + 1))
        for dy in range(-v, v + 1):
            for dx in range(-v, v + 1):
                cell = [x + dx, y + dy]
                if not (0 <= cell[0] < size and 0 <= cell[1] < size):
                    planes[3, dy + v, dx + v] = 1.0
                    continue
                planes[0, dy + v, dx + v] = float(cell in pred)
                planes[1, dy + v, dx + v] = float(cell in cap)
                planes[2, dy + v, dx + v] = float(cell == prey)
        rows.append(np.concatenate([[x / (size - 1) * 2 - 1, y / (size - 1) * 2 - 1], planes.reshape(-1)]))
    return np.array(rows, dtype=np.float32)


def biased_actions(rng: np.random.Generator, pos: np.ndarray, prey: np.ndarray, n_pred: int) -> np.ndarray:
    """Mostly steps toward the prey (capture agents press 5 there), else random, so episodes terminate: [E, N]."""
    d = prey[:, None] - pos
    toward = np.where(d[..., 0] > 0, RIGHT, np.where(d[..., 0] < 0, LEFT, np.where(d[..., 1] > 0, DOWN, UP)))
    on = (d == 0).all(-1)
    toward[:, :n_pred] = np.where(on[:, :n_pred], STAY, toward[:, :n_pred])
    toward[:, n_pred:] = np.where(on[:, n_pred:], CAPTURE, toward[:, n_pred:])
    n_act = np.array([5] * n_pred + [6] * (pos.shape[1] - n_pred))
    noise = (rng.random(toward.shape) * n_act).astype(np.int64)
    return np.where(rng.random(toward.shape) < 0.6, toward, noise).astype(np.int64)


@pytest.mark.parametrize("env_id", ["pcp-5x5", "pcp-10x10", "pcp-20x20"])
def test_matches_naive_reference(env_id: str) -> None:
    env = make_env(env_id, num_envs=8, seed=4)
    obs = env.reset()
    cfg = env.config
    rng = np.random.default_rng(0)
    n_done = 0
    for _ in range(40):
        pred, cap = xy_of(env.state["pred"], cfg.size), xy_of(env.state["cap"], cfg.size)
        prey, captured = xy_of(env.state["prey"], cfg.size), env.state["captured"].tolist()
        for e in range(env.num_envs):
            expected = naive_obs(pred[e], cap[e], prey[e], cfg.size, cfg.vision)
            np.testing.assert_allclose(obs["predator"][e], expected, atol=1e-6)
            np.testing.assert_allclose(obs["capture"][e], np.array(cap[e]) / (cfg.size - 1) * 2 - 1, atol=1e-6)
        team = np.array([p + c for p, c in zip(pred, cap)])  # [E, P + C, 2]
        actions = biased_actions(rng, team, np.array(prey), cfg.n_predators)
        res = env.step(actions)
        for e in range(env.num_envs):
            rewards, done = naive_step(pred[e], cap[e], captured[e], prey[e], actions[e].tolist(), cfg.size)
            np.testing.assert_allclose(res.reward[e], rewards, atol=1e-7)
            assert bool(res.terminated[e]) == done
            if not (res.terminated[e] or res.truncated[e]):
                assert xy_of(env.state["pred"][e], cfg.size) == pred[e]
                assert xy_of(env.state["cap"][e], cfg.size) == cap[e]
                assert env.state["captured"][e].tolist() == captured[e]
        n_done += int(res.terminated.sum())
        obs = res.obs
    assert n_done > 0  # the scenario exercised termination
