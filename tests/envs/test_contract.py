"""The BatchedEnv contract, checked for every registered env id: shapes, done bookkeeping, seeding, batching."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs import GridFrame, make_env
from teamgail.envs.base import BatchedEnv, StepResult
from teamgail.envs.registry import env_ids
from teamgail.errors import TeamGailError

ALL = env_ids()


def random_actions(rng: np.random.Generator, env: BatchedEnv) -> np.ndarray:
    """Uniform joint actions int [E, N] within each agent's action space."""
    return rng.integers(0, env.spec.n_actions, size=(env.num_envs, env.spec.n_agents)).astype(np.int64)


def assert_obs_valid(env: BatchedEnv, obs: dict[str, np.ndarray], n: int) -> None:
    """Obs per class: float32 [n, N_c, O_c], pos in [-1, 1], binary vision channels."""
    assert tuple(obs) == tuple(c.name for c in env.spec.classes)
    for c in env.spec.classes:
        o = obs[c.name]
        assert o.shape == (n, c.count, c.obs_dim) and o.dtype == np.float32
        assert np.isfinite(o).all()
        assert (np.abs(o[..., :2]) <= 1.0 + 1e-6).all()
        assert set(np.unique(o[..., 2:]).tolist()) <= {0.0, 1.0}  # presence channels are binary (ENVS.md §1)


def assert_same_state(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        if a[k].dtype.kind == "f":
            np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=0, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def assert_same_result(a: StepResult, b: StepResult) -> None:
    for field in ("reward", "terminated", "truncated", "done_idx", "episode_length", "success"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    for key in a.obs:
        np.testing.assert_array_equal(a.obs[key], b.obs[key])
        np.testing.assert_array_equal(a.final_obs[key], b.final_obs[key])


@pytest.mark.parametrize("env_id", ALL)
def test_spec_and_reset_shapes(env_id: str) -> None:
    env = make_env(env_id, num_envs=6, seed=0)
    spec = env.spec
    assert spec.env_id == env_id and spec.grid_size >= 2 and spec.max_steps >= 1
    assert len(spec.agent_ids) == spec.n_agents == sum(c.count for c in spec.classes)
    for c in spec.classes:
        # Perceiving agents have Discrete(5); blind ones Discrete(6) and observe pos only (ENVS.md §1).
        assert (c.n_actions, c.obs_dim) == ((6, 2) if c.blind else (5, 2 + len(c.channels) * c.window**2))
    obs = env.reset()
    assert_obs_valid(env, obs, 6)
    assert (env.state["t"] == 0).all()
    assert all(v.shape[0] == 6 for v in env.state.values())


@pytest.mark.parametrize("env_id", ALL)
def test_step_before_reset_and_bad_actions_raise(env_id: str) -> None:
    env = make_env(env_id, num_envs=2, seed=0)
    zeros = np.zeros((2, env.spec.n_agents), dtype=np.int64)
    with pytest.raises(TeamGailError):
        env.step(zeros)
    env.reset()
    for i, n in enumerate(env.spec.n_actions):
        bad = zeros.copy()
        bad[1, i] = n
        with pytest.raises(TeamGailError):
            env.step(bad)
    with pytest.raises(TeamGailError):
        env.step(zeros[:1])
    with pytest.raises(TeamGailError):
        env.step(zeros.astype(np.float32))


@pytest.mark.parametrize("env_id", ALL)
def test_done_bookkeeping_and_auto_reset(env_id: str) -> None:
    horizon = 6
    env = make_env(env_id, num_envs=32, seed=1, max_steps=horizon)
    env.reset()
    rng = np.random.default_rng(0)
    steps = np.zeros(32, dtype=np.int64)
    n_trunc = 0
    for _ in range(20):
        res = env.step(random_actions(rng, env))
        steps += 1
        assert res.reward.shape == (32, env.spec.n_agents) and res.reward.dtype == np.float32
        assert res.terminated.dtype == bool and res.truncated.dtype == bool
        assert res.terminated.shape == res.truncated.shape == (32,)
        assert not (res.terminated & res.truncated).any()
        np.testing.assert_array_equal(res.done_idx, np.flatnonzero(res.terminated | res.truncated))
        np.testing.assert_array_equal(res.truncated, (steps >= horizon) & ~res.terminated)
        np.testing.assert_array_equal(res.episode_length, steps[res.done_idx])
        np.testing.assert_array_equal(res.success, res.terminated[res.done_idx])
        assert_obs_valid(env, res.obs, 32)
        assert_obs_valid(env, res.final_obs, res.done_idx.size)
        # Finished copies restart: t = 0 and their obs are the new episode's first obs.
        np.testing.assert_array_equal(env.state["t"], np.where(res.terminated | res.truncated, 0, steps))
        if res.done_idx.size:
            fresh = env._observe(res.done_idx)
            for k in res.obs:
                np.testing.assert_array_equal(res.obs[k][res.done_idx], fresh[k])
        n_trunc += int(res.truncated.sum())
        steps[res.done_idx] = 0
    assert n_trunc > 0


@pytest.mark.parametrize("env_id", ALL)
def test_same_seed_same_trajectory_different_seed_differs(env_id: str) -> None:
    runs = []
    for seed in (7, 7, 8):
        env = make_env(env_id, num_envs=8, seed=seed, max_steps=10)
        obs = env.reset()
        rng = np.random.default_rng(0)
        runs.append((env, obs, [env.step(random_actions(rng, env)) for _ in range(25)]))
    (a, obs_a, res_a), (b, obs_b, res_b), (_, obs_c, _) = runs
    for k in obs_a:
        np.testing.assert_array_equal(obs_a[k], obs_b[k])
    for ra, rb in zip(res_a, res_b):
        assert_same_result(ra, rb)
    assert_same_state(a.state, b.state)
    assert any(not np.array_equal(obs_a[k], obs_c[k]) for k in obs_a)
    # reset(seed) re-seeds the env's own generator.
    first = a.reset(seed=3)
    again = a.reset(seed=3)
    fresh = make_env(env_id, num_envs=8, seed=3, max_steps=10).reset()
    for k in first:
        np.testing.assert_array_equal(first[k], again[k])
        np.testing.assert_array_equal(first[k], fresh[k])


@pytest.mark.parametrize("env_id", ALL)
def test_batched_matches_single_copies(env_id: str) -> None:
    n = 16
    batched = make_env(env_id, num_envs=n, seed=2, max_steps=7)
    batched.reset()
    singles = [make_env(env_id, num_envs=1, seed=100 + e, max_steps=7) for e in range(n)]
    for e, s in enumerate(singles):
        s.reset()
        s.set_state(batched.get_state(e))
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(30):
        actions = random_actions(rng, batched)
        res = batched.step(actions)
        for e, s in enumerate(singles):
            one = s.step(actions[e : e + 1])
            np.testing.assert_array_equal(one.reward[0], res.reward[e])
            assert one.terminated[0] == res.terminated[e] and one.truncated[0] == res.truncated[e]
            done = np.flatnonzero(res.done_idx == e)
            if done.size:
                j = int(done[0])
                assert one.episode_length[0] == res.episode_length[j] and one.success[0] == res.success[j]
                for k in res.final_obs:
                    np.testing.assert_array_equal(one.final_obs[k][0], res.final_obs[k][j])
                s.set_state(batched.get_state(e))  # fresh episodes are drawn from different generators
            else:
                for k in res.obs:
                    np.testing.assert_array_equal(one.obs[k][0], res.obs[k][e])
                assert_same_state(s.state, batched.get_state(e))
                compared += 1
    assert compared > 0


@pytest.mark.parametrize("env_id", ALL)
def test_no_global_rng(env_id: str) -> None:
    results = []
    for global_seed in (0, 1):
        np.random.seed(global_seed)
        before = np.random.get_state()[1].copy()
        env = make_env(env_id, num_envs=4, seed=5, max_steps=8)
        obs = env.reset()
        rng = np.random.default_rng(0)
        steps = [env.step(random_actions(rng, env)) for _ in range(20)]
        # Nothing drew from numpy's global generator: its state is untouched.
        np.testing.assert_array_equal(np.random.get_state()[1], before)
        results.append((obs, steps, env.state))
    (obs_a, steps_a, state_a), (obs_b, steps_b, state_b) = results
    for k in obs_a:
        np.testing.assert_array_equal(obs_a[k], obs_b[k])
    for ra, rb in zip(steps_a, steps_b):
        assert_same_result(ra, rb)
    assert_same_state(state_a, state_b)


@pytest.mark.parametrize("env_id", ALL)
def test_frame_and_state_round_trip(env_id: str) -> None:
    env = make_env(env_id, num_envs=3, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(random_actions(rng, env))
    frame = env.frame(2)
    assert isinstance(frame, GridFrame) and frame.size == env.spec.grid_size and frame.t == env.state["t"][2]
    assert [c for c, _, _ in frame.agents] == list(env.spec.agent_class)
    cells = [(x, y) for _, x, y in frame.agents] + [c for cs in frame.targets.values() for c in cs]
    assert all(0 <= x < frame.size and 0 <= y < frame.size for x, y in cells)
    snap = env.get_state()
    env.step(random_actions(rng, env))
    env.set_state(snap)
    assert_same_state(env.state, snap)
    with pytest.raises(TeamGailError):
        env.set_state(env.get_state(0))


# --- random play against the exact expectation ----------------------------------------------------------------


def walk_matrix(size: int, n_actions: int) -> np.ndarray:
    """Transition matrix [N², N²] of one agent taking uniform actions; actions 0-3 move (walls stay), the rest stay."""
    n = size * size
    m = np.zeros((n, n))
    for c in range(n):
        x, y = c % size, c // size
        for dx, dy in ((0, -1), (1, 0), (0, 1), (-1, 0)):
            tx, ty = x + dx, y + dy
            m[c, ty * size + tx if 0 <= tx < size and 0 <= ty < size else c] += 1.0 / n_actions
        m[c, c] += (n_actions - 4) / n_actions
    return m


def exact_random_length(size: int, n_pred: int, n_cap: int, horizon: int) -> float:
    """E[min(T, H)] under uniform random actions, from the rules alone.

    Given the prey cell, agents never interact, so each is an independent chain: a predator is absorbed on
    the prey; a capture agent, once on it, captures with probability 1/6 per step (ENVS.md §3.1). So
    P(T <= t) is the product of per-agent absorption CDFs, averaged over distinct start cells (ENVS.md §1).
    """
    n = size * size
    k = n_pred + n_cap
    total, count = 0.0, 0
    for prey in range(n):
        pm = walk_matrix(size, 5)
        pm[prey] = 0.0
        pm[prey, prey] = 1.0
        cm = np.zeros((n + 1, n + 1))  # state n = captured
        cm[:n, :n] = walk_matrix(size, 6)
        cm[prey] = 0.0
        cm[prey, prey], cm[prey, n], cm[n, n] = 5 / 6, 1 / 6, 1.0
        cdfs = []
        for mat, absorbing in ((pm, prey), (cm, n)):
            dist, cdf = np.eye(mat.shape[0])[:n], []
            for _ in range(horizon):
                cdf.append(dist[:, absorbing])
                dist = dist @ mat
            cdfs.append(np.stack(cdf, axis=1))  # [N², H]: P(absorbed after t steps), t = 0..H-1
        others = np.array([c for c in range(n) if c != prey])
        prod = np.ones((1,) * k + (horizon,))
        for i in range(k):
            shape = [1] * k + [horizon]
            shape[i] = others.size
            prod = prod * cdfs[0 if i < n_pred else 1][others].reshape(shape)
        grids = np.indices((others.size,) * k).reshape(k, -1)
        distinct = np.ones(grids.shape[1], dtype=bool)
        for i in range(k):
            for j in range(i + 1, k):
                distinct &= grids[i] != grids[j]
        survive = (1.0 - prod.reshape(-1, horizon)[distinct]).sum(-1)  # sum_t P(T > t) per start
        total += survive.sum()
        count += int(distinct.sum())
    return total / count


def first_episode_lengths(env: BatchedEnv, rng: np.random.Generator) -> np.ndarray:
    """Length of each copy's first episode under uniform random actions: int [E]."""
    lengths = np.zeros(env.num_envs, dtype=np.int64)
    env.reset()
    for _ in range(env.spec.max_steps):
        res = env.step(random_actions(rng, env))
        first = lengths[res.done_idx] == 0
        lengths[res.done_idx[first]] = res.episode_length[first]
    assert (lengths > 0).all()
    return lengths


@pytest.mark.parametrize(("env_id", "n_pred", "n_cap"), [("pp-5x5", 3, 0), ("pcp-5x5", 2, 1)])
def test_random_play_episode_length(env_id: str, n_pred: int, n_cap: int) -> None:
    env = make_env(env_id, num_envs=4000, seed=11)
    lengths = first_episode_lengths(env, np.random.default_rng(11))
    exact = exact_random_length(5, n_pred, n_cap, env.spec.max_steps)
    se = lengths.std(ddof=1) / np.sqrt(lengths.size)
    # 4 standard errors: a correct env fails this with probability ~6e-5 (pp-5x5: exact 19.84, se ~0.02).
    assert abs(lengths.mean() - exact) < 4 * se, (lengths.mean(), exact, se)
