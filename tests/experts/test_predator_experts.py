"""PP and PCP experts (ENVS.md §6.1, §6.2): observation-only control, the search rules, memory, and Table 2."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

from teamgail.envs.registry import env_ids, make_env
from teamgail.errors import TeamGailError
from teamgail.experts import search
from teamgail.experts.evaluate import evaluate_expert
from teamgail.experts.predator_capture import PredatorCaptureExpert
from teamgail.experts.predator_prey import PredatorPreyExpert
from teamgail.experts.registry import THESIS_TABLE2, expert_names, make_expert

IDS = ("pp-5x5", "pp-10x10", "pp-20x20", "pcp-5x5", "pcp-10x10", "pcp-20x20")


def _rollout(env_id: str, steps: int, seed: int, num_envs: int = 4) -> list[np.ndarray]:
    env = make_env(env_id, num_envs, seed)
    ctrl = make_expert(env_id, num_envs, np.random.default_rng(seed), spec=env.spec)
    obs = env.reset(seed)
    ctrl.reset(np.arange(num_envs))
    out = []
    for _ in range(steps):
        act = ctrl.act(obs)
        out.append(act)
        res = env.step(act)
        ctrl.reset(res.done_idx)
        obs = res.obs
    return out


@pytest.mark.parametrize("env_id", IDS)
def test_actions_valid(env_id: str) -> None:
    env = make_env(env_id, 1)
    n_act = env.spec.n_actions
    for act in _rollout(env_id, 30, seed=3):
        assert act.shape == (4, env.spec.n_agents) and act.dtype == np.int64
        assert ((act >= 0) & (act < n_act)).all()


@pytest.mark.parametrize("env_id", ["pp-10x10", "pcp-10x10", "pcp-5x5"])
def test_hidden_prey_does_not_change_actions(env_id: str) -> None:
    # Moving the prey to another cell that no window shows leaves the obs, hence the actions, unchanged.
    env_a, env_b = make_env(env_id, 8, 0), make_env(env_id, 8, 0)
    obs = env_a.reset(0)
    state = env_a.get_state()  # flat cells y * N + x
    size, v = env_a.spec.grid_size, env_a.spec.cls("predator").vision
    moved = 0
    for e in range(8):
        occupied = set(np.concatenate([state[k][e] for k in ("pred", "cap") if k in state]).tolist())
        pred_xy = np.stack([state["pred"][e] % size, state["pred"][e] // size], -1)
        hidden = [
            c
            for c in range(size * size)
            if (np.abs(np.array([c % size, c // size]) - pred_xy).max(-1) > v).all() and c not in occupied
        ]
        if state["prey"][e] in hidden and len(hidden) > 1:
            state["prey"][e] = next(c for c in hidden if c != state["prey"][e])
            moved += 1
    assert moved > 0
    env_b.reset(0)
    env_b.set_state(state)
    obs_b = env_b._observe()
    for k in obs:
        np.testing.assert_array_equal(obs[k], obs_b[k])
    act_a = make_expert(env_id, 8, np.random.default_rng(5)).act(obs)
    act_b = make_expert(env_id, 8, np.random.default_rng(5)).act(obs_b)
    np.testing.assert_array_equal(act_a, act_b)


def test_greedy_axis_rule() -> None:
    pos = np.array([[2, 2]] * 6)
    target = np.array([[4, 0], [0, 4], [2, 5], [2, 0], [1, 2], [2, 2]])
    # ties (|dx| = |dy|) go to x; otherwise the larger |Δ| wins; at the target: stay.
    np.testing.assert_array_equal(search.greedy_axis(pos, target), [1, 3, 2, 0, 3, 4])


def test_decode_pos_roundtrip() -> None:
    for size in (5, 10, 20):
        cells = np.stack(np.meshgrid(np.arange(size), np.arange(size)), -1).reshape(-1, 2)
        p = (cells.astype(np.float32) * np.float32(2.0 / (size - 1)) - 1.0).astype(np.float32)
        np.testing.assert_array_equal(search.decode_pos(p, size), cells)


def test_value_map_matches_naive_loop(rng: np.random.Generator) -> None:
    for size, v in ((5, 0), (7, 1), (9, 2)):
        observed = rng.random((3, size, size)) < 0.5
        got = search.value_map(observed, v).reshape(3, size, size)
        for b, y, x in itertools.product(range(3), range(size), range(size)):
            win = ~observed[b, max(0, y - v) : y + v + 1, max(0, x - v) : x + v + 1]
            nbrs = sum(
                not observed[b, y + dy, x + dx]
                for dx, dy in ((0, -1), (1, 0), (0, 1), (-1, 0))
                if 0 <= x + dx < size and 0 <= y + dy < size
            )
            assert got[b, y, x] == 10 * win.sum() - nbrs


def test_explore_moves_in_bounds_and_never_stay(rng: np.random.Generator) -> None:
    for size, v, k in ((5, 0, 3), (10, 1, 6), (20, 2, 10)):
        pos = rng.integers(0, size, (16, k, 2))
        observed = rng.random((16, size, size)) < 0.3
        act = search.explore(pos, observed, v, rng)
        assert act.shape == (16, k) and ((act >= 0) & (act < 4)).all()
        end = pos + search.MOVES[act]
        assert ((end >= 0) & (end < size)).all()


def test_low_level_moves_claim_cells() -> None:
    # One unseen cell between two scanners: exactly one steps onto it, the other heads for its target.
    observed = np.ones((1, 5, 5), dtype=bool)
    observed[0, 2, 2] = False
    pos = np.array([[[2, 1], [2, 3]]])
    targets = np.array([[[2, 2], [4, 4]]])
    for seed in range(5):
        act = search.low_level_moves(pos, targets, observed, 0, np.random.default_rng(seed))
        end = pos[0] + search.MOVES[act[0]]
        on_unseen = (end == [2, 2]).all(-1)
        assert on_unseen.sum() == 1
        assert on_unseen[0] or np.abs(end[1] - [4, 4]).sum() < np.abs(pos[0, 1] - [4, 4]).sum()


def test_pick_targets_avoid_overlap(rng: np.random.Generator) -> None:
    observed = np.zeros((4, 10, 10), dtype=bool)
    targets = search.pick_targets(search.value_map(observed, 1), 6, 10, 1, rng)
    for b in range(4):
        cheb = np.abs(targets[b, :, None] - targets[b, None]).max(-1)
        assert (cheb[~np.eye(6, dtype=bool)] > 0).all()


def test_chase_visible_prey() -> None:
    env = make_env("pp-10x10", 1, 0)
    env.reset(0)
    s = env.get_state()
    xy = np.array([[0, 0], [9, 9], [5, 2], [1, 8], [8, 1], [3, 3]])
    s["pred"][0] = xy[:, 1] * 10 + xy[:, 0]
    s["prey"][0] = 3 * 10 + 4  # (4, 3), visible to the predator at (3, 3)
    env.set_state(s)
    ctrl = PredatorPreyExpert(env.spec, 1, np.random.default_rng(0))
    act = ctrl.act(env._observe())
    np.testing.assert_array_equal(act[0], search.greedy_axis(xy, np.array([4, 3])))
    assert ctrl.prey_seen[0].sum() == 1 and ctrl.prey_seen[0, 3 * 10 + 4]


def test_memory_reset_only_given_copies() -> None:
    env = make_env("pp-10x10", 3, 1)
    ctrl = PredatorPreyExpert(env.spec, 3, np.random.default_rng(0))
    obs = env.reset(1)
    ctrl.reset(np.arange(3))
    for _ in range(3):
        obs = env.step(ctrl.act(obs)).obs
    before = ctrl.observed.sum(-1)
    assert (before > 0).all()
    ctrl.reset(np.array([1]))
    after = ctrl.observed.sum(-1)
    assert after[1] == 0 and not ctrl.prey_seen[1].any()
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])


def test_freeze_inference_marks_prey_and_captures() -> None:
    env = make_env("pcp-5x5", 1, 0)
    env.reset(0)
    s = env.get_state()
    s["pred"][0] = [0, 24]  # cells (0, 0) and (4, 4)
    s["cap"][0] = [12]
    s["prey"][0] = 12  # (2, 2): the blind capture agent stands on the prey; no predator sees it (vision 0)
    env.set_state(s)
    ctrl = PredatorCaptureExpert(env.spec, 1, np.random.default_rng(0))
    ctrl.reset(np.array([0]))
    act = ctrl.act(env._observe())
    assert not ctrl.prey_seen.any() and act[0, 2] < 4  # still exploring: a real move, ignored (frozen)
    res = env.step(act)
    act = ctrl.act(res.obs)
    assert ctrl.prey_seen[0, 2 * 5 + 2] and ctrl.prey_seen.sum() == 1
    assert act[0, 2] == 5  # capture on the known prey
    pred = search.decode_pos(res.obs["predator"][0, :, :2], 5)
    np.testing.assert_array_equal(act[0, :2], search.greedy_axis(pred, np.array([2, 2])))


def test_freeze_inference_marks_left_cells_observed() -> None:
    env = make_env("pcp-5x5", 1, 4)
    ctrl = PredatorCaptureExpert(env.spec, 1, np.random.default_rng(0))
    obs = env.reset(4)
    ctrl.reset(np.array([0]))
    start = search.decode_pos(obs["capture"][0, 0], 5)
    res = env.step(ctrl.act(obs))
    if not ctrl.prey_seen.any():
        ctrl.act(res.obs)
        assert ctrl.observed[0, start[1] * 5 + start[0]]


@pytest.mark.parametrize("env_id", ["pp-10x10", "pcp-10x10"])
def test_deterministic_for_fixed_seed(env_id: str) -> None:
    a, b = _rollout(env_id, 25, seed=7), _rollout(env_id, 25, seed=7)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = _rollout(env_id, 25, seed=8)
    assert any((x != y).any() for x, y in zip(a, c))


def test_registry() -> None:
    assert set(THESIS_TABLE2) == set(env_ids())
    assert set(IDS) <= set(expert_names())
    assert isinstance(make_expert("pp-5x5", 2, np.random.default_rng(0)), PredatorPreyExpert)
    assert isinstance(make_expert("pcp-20x20", 2, np.random.default_rng(0)), PredatorCaptureExpert)
    for bad in ("xx-5x5", "pp-7x7"):
        with pytest.raises(TeamGailError):
            make_expert(bad, 1, np.random.default_rng(0))


def test_registry_imports_fire_commander_lazily() -> None:
    code = "import sys, teamgail.experts.registry; sys.exit('teamgail.experts.fire_commander' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["pp-5x5", "pp-10x10", "pcp-5x5", "pcp-10x10"])
def test_episode_length_matches_table2(env_id: str) -> None:
    stats = evaluate_expert(env_id, 300, seed=11, num_envs=60)
    mean, std = THESIS_TABLE2[env_id]
    assert abs(stats.mean - mean) < 0.05 * mean + 3 * stats.sem
    assert abs(stats.std - std) < 0.25 * std
