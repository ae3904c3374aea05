"""Rule tests for FireCommander (ENVS.md §4.1): scripted scenarios written into the state with set_state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teamgail.envs import make_env
from teamgail.envs.fire_commander import FireCommander, FireCommanderConfig, spread_distance
from teamgail.errors import TeamGailError

UP, RIGHT, DOWN, LEFT, STAY, WATER = 0, 1, 2, 3, 4, 5
# Hand-computed Simplified-FARSITE step for R = 4, U = 1 (ENVS.md §4.1 step 6):
# LB = 0.936·e^0.2566 + 0.461·e^-0.1548 - 0.397 = 1.20769, HB = (LB + 0.67712) / (LB - 0.67712) = 3.55260,
# C = 0.5·(4 - 4 / 3.55260) = 1.43703.
HAND_C = 1.43703


def scripted(
    size: int = 5,
    perc: list[tuple[int, int]] | None = None,
    act: list[tuple[int, int]] | None = None,
    burning: list[tuple[int, int]] = (),
    fronts: list[tuple[float, float]] = (),
    rate: float = 0.0,
    speed: float = 1.0,
    theta: float = 0.0,
    **overrides: int,
) -> FireCommander:
    """A one-copy env whose state is set by hand: (x, y) cells, uniform spread rate and wind.

    The default rate 0 makes fronts stand still (C = 0), so a scenario only moves them when it asks to.
    """
    perc = [(0, 0), (1, 0)] if perc is None else perc
    act = [(4, 4)] if act is None else act
    env = make_env(
        f"fc-{size}x{size}",
        1,
        seed=0,
        n_perception=len(perc),
        n_action=len(act),
        n_fires=max(len(fronts), 1),
        **overrides,
    )
    env.reset()
    s = env.get_state()
    s["perc"] = np.array([[y * size + x for x, y in perc]], dtype=np.int64)
    s["act"] = np.array([[y * size + x for x, y in act]], dtype=np.int64)
    s["burning"] = np.zeros((1, size, size), dtype=bool)
    for x, y in burning:
        s["burning"][0, y, x] = True
    if fronts:
        s["front"] = np.array([fronts], dtype=np.float64)
        s["alive"] = np.ones((1, len(fronts)), dtype=bool)
    else:
        s["alive"] = np.zeros_like(s["alive"])
    s["spread_rate"] = np.full((1, size, size), rate)
    s["wind_speed"] = np.full((1, size), speed)
    s["wind_direction"] = np.full((1, size), theta)
    env.set_state(s)
    return env


def cells(env: FireCommander, key: str) -> list[tuple[int, int]]:
    """(x, y) of the agents in state[key] of copy 0."""
    size = env.config.size
    return [(int(c % size), int(c // size)) for c in env.state[key][0]]


def burning_set(env: FireCommander) -> set[tuple[int, int]]:
    ys, xs = np.nonzero(env.state["burning"][0])
    return {(int(x), int(y)) for x, y in zip(xs, ys)}


def step(env: FireCommander, *actions: int):
    return env.step(np.array([actions], dtype=np.int64))


def test_walls_are_noops() -> None:
    env = scripted(perc=[(0, 0), (4, 0)], act=[(4, 4)], burning=[(2, 2)], fronts=[(2.0, 2.0)])
    step(env, UP, RIGHT, DOWN)
    assert cells(env, "perc") == [(0, 0), (4, 0)] and cells(env, "act") == [(4, 4)]
    step(env, LEFT, DOWN, LEFT)
    assert cells(env, "perc") == [(0, 0), (4, 1)] and cells(env, "act") == [(3, 4)]


@pytest.mark.parametrize(("env_id", "perc_dim"), [("fc-5x5", 38), ("fc-10x10", 38), ("fc-20x20", 102)])
def test_obs_sizes(env_id: str, perc_dim: int) -> None:
    env = make_env(env_id, 3, seed=1)
    obs = env.reset()
    assert env.spec.cls("perception").channels == ("perception", "action", "fire", "out_of_bounds")
    assert env.spec.cls("perception").obs_dim == perc_dim and env.spec.cls("action").obs_dim == 2
    assert obs["perception"].shape == (3, env.config.n_perception, perc_dim)
    assert obs["action"].shape == (3, env.config.n_action, 2)
    assert obs["perception"].dtype == np.float32 and obs["action"].dtype == np.float32


def test_obs_channels_order_and_out_of_bounds() -> None:
    env = scripted(perc=[(1, 1), (0, 0)], act=[(2, 1)], burning=[(1, 2)], fronts=[(1.0, 2.0)])
    obs = env._observe()
    p0 = obs["perception"][0, 0]
    assert np.allclose(p0[:2], [1 / 4 * 2 - 1, 1 / 4 * 2 - 1])
    win = p0[2:].reshape(4, 3, 3)  # [channel, dy, dx]
    expect = np.zeros((4, 3, 3))
    expect[0, 1, 1] = expect[0, 0, 0] = 1  # itself and the other perception agent at (0, 0)
    expect[1, 1, 2] = 1  # action agent one column to the right
    expect[2, 2, 1] = 1  # fire one row below
    assert np.array_equal(win, expect)
    corner = obs["perception"][0, 1, 2:].reshape(4, 3, 3)
    oob = np.zeros((3, 3))
    oob[0, :] = oob[:, 0] = 1  # row above and column left of (0, 0) are outside
    assert np.array_equal(corner[3], oob) and corner[0, 1, 1] == 1 and corner[0, 2, 2] == 1
    assert np.allclose(obs["action"][0, 0], [0.0, -0.5])


def test_reward_counts_fire_before_actions() -> None:
    env = scripted(act=[(3, 3)], burning=[(2, 2), (3, 3), (4, 0)], fronts=[(2.0, 2.0)])
    res = step(env, STAY, STAY, WATER)
    assert burning_set(env) == {(2, 2), (4, 0)}  # the trail cell is out ...
    assert np.allclose(res.reward, -0.3)  # ... but the reward counted the three cells burning before the action


def test_extinguishing_a_front_rewards_the_team_and_stops_it() -> None:
    env = scripted(act=[(2, 2)], burning=[(2, 2), (2, 3)], fronts=[(2.0, 2.0)], rate=4.0, theta=math.pi / 2)
    res = step(env, STAY, STAY, WATER)
    # The +10 adds to the -0.1 per burning cell (ENVS.md §4.1 steps 2, 4, 5), for the actor and every perception agent.
    assert np.allclose(res.reward, [[9.8, 9.8, 9.8]])
    assert not env.state["alive"][0, 0] and burning_set(env) == {(2, 3)} and not res.terminated[0]
    for _ in range(5):  # the dead front no longer spreads, though R and U would move a live one
        res = step(env, STAY, STAY, STAY)
        assert burning_set(env) == {(2, 3)} and np.allclose(res.reward, -0.1)


def test_only_the_first_drop_on_a_front_cell_gets_the_bonus() -> None:
    env = scripted(act=[(2, 2), (2, 2)], burning=[(2, 2), (0, 4)], fronts=[(2.0, 2.0)])
    res = step(env, STAY, STAY, WATER, WATER)
    assert np.allclose(res.reward, [[9.8, 9.8, 9.8, -0.2]])


def test_extinguishing_a_trail_cell_gives_no_bonus() -> None:
    env = scripted(act=[(1, 1)], burning=[(1, 1), (3, 3)], fronts=[(3.0, 3.0)])
    res = step(env, STAY, STAY, WATER)
    assert np.allclose(res.reward, -0.2) and env.state["alive"][0, 0] and burning_set(env) == {(3, 3)}


def test_water_on_a_non_burning_cell_costs_nothing() -> None:
    env = scripted(act=[(1, 1)], burning=[(3, 3)], fronts=[(3.0, 3.0)])
    res = step(env, STAY, STAY, WATER)
    assert np.allclose(res.reward, -0.1) and burning_set(env) == {(3, 3)}


def test_trails_keep_burning() -> None:
    env = make_env("fc-10x10", 50, seed=3)
    env.reset()
    idle = np.full((50, env.spec.n_agents), STAY, dtype=np.int64)
    before = env.state["burning"].copy()
    for _ in range(30):
        res = env.step(idle)
        assert res.done_idx.size == 0
        after = env.state["burning"]
        assert (after | ~before).all()  # no cell ever stops burning on its own
        assert (after.sum((1, 2)) - before.sum((1, 2)) <= 1).all()  # at most one new cell per front per step
        before = after.copy()
    assert env.state["burning"].sum() > 50  # and fronts did spread


def test_termination_exactly_when_no_cell_burns() -> None:
    env = scripted(act=[(2, 2)], burning=[(2, 2)], fronts=[(2.0, 2.0)], rate=4.0, speed=1.0)
    res = step(env, STAY, STAY, WATER)
    assert res.terminated[0] and res.success[0] and res.episode_length[0] == 1


def test_termination_iff_all_fire_covered_by_water_in_random_play() -> None:
    # With three action agents pressing water often, terminations happen; each must be exactly the case where the
    # drops covered every burning cell (and so every live front, whose cell always burns).
    env = make_env("fc-5x5", 256, seed=4, n_action=3)
    env.reset()
    rng = np.random.default_rng(5)
    n_term = 0
    for _ in range(300):
        s = env.get_state()
        burning, act = s["burning"].reshape(256, -1), s["act"]
        size = env.config.size
        front_cell = s["front"][..., 1].astype(int) * size + s["front"][..., 0].astype(int)
        assert burning[np.arange(256)[:, None], front_cell][s["alive"]].all()  # live fronts burn
        actions = rng.integers(0, 5, size=(256, env.spec.n_agents))
        actions[:, 2:] = np.where(rng.random((256, 3)) < 0.7, WATER, actions[:, 2:])
        water = np.zeros_like(burning)
        np.logical_or.at(water, (np.repeat(np.arange(256), 3), act.reshape(-1)), (actions[:, 2:] == WATER).reshape(-1))
        covered = ~(burning & ~water).any(-1)
        res = env.step(actions)
        assert np.array_equal(res.terminated, covered)
        n_term += int(res.terminated.sum())
    assert n_term > 20


def test_front_moves_by_the_formula() -> None:
    # x (column) moves by C·sinΘ, y (row) by C·cosΘ; R is read at the front's cell.
    env = scripted(burning=[(2, 2)], fronts=[(2.0, 2.0)], rate=4.0, speed=1.0, theta=math.pi / 6)
    assert spread_distance(np.array(4.0), np.array(1.0)) == pytest.approx(HAND_C, abs=1e-4)
    step(env, STAY, STAY, STAY)
    assert env.state["front"][0, 0] == pytest.approx([2.0 + HAND_C * 0.5, 2.0 + HAND_C * math.sqrt(3) / 2], abs=1e-4)
    assert burning_set(env) == {(2, 2), (2, 3)}  # (2.72, 3.24) ignites column 2, row 3


def test_spread_rate_is_read_at_the_rounded_front_cell() -> None:
    env = scripted(burning=[(1, 2)], fronts=[(1.4, 2.6)], rate=0.0, theta=math.pi / 2)
    s = env.get_state()
    s["spread_rate"][0, 3, 1] = 4.0  # row round(2.6) = 3, column round(1.4) = 1
    env.set_state(s)
    step(env, STAY, STAY, STAY)
    assert env.state["front"][0, 0] == pytest.approx([1.4 + HAND_C, 2.6], abs=1e-4)


def test_front_is_clipped_at_walls() -> None:
    env = scripted(burning=[(4, 4)], fronts=[(4.0, 4.0)], rate=7.0, speed=3.0, theta=math.pi / 4)
    step(env, STAY, STAY, STAY)
    assert env.state["front"][0, 0].tolist() == [4.0, 4.0] and burning_set(env) == {(4, 4)}
    env = scripted(burning=[(0, 2)], fronts=[(0.5, 2.0)], rate=7.0, speed=3.0, theta=-math.pi / 2)
    step(env, STAY, STAY, STAY)
    assert env.state["front"][0, 0] == pytest.approx([0.0, 2.0], abs=1e-9)


def test_extinguished_cell_is_reignited_by_a_front() -> None:
    # The front at (2, 2) moves one cell right (C = 1.437, Θ = π/2) onto the trail cell the agent puts out this step.
    env = scripted(act=[(3, 2)], burning=[(2, 2), (3, 2)], fronts=[(2.0, 2.0)], rate=4.0, theta=math.pi / 2)
    res = step(env, STAY, STAY, WATER)
    assert np.allclose(res.reward, -0.2)
    assert burning_set(env) == {(2, 2), (3, 2)} and env.state["alive"][0, 0]


def test_batched_copy_replays_in_a_single_env() -> None:
    env = make_env("fc-10x10", 16, seed=7)
    env.reset()
    rng = np.random.default_rng(8)
    single = make_env("fc-10x10", 1, seed=99)
    single.reset()
    single.set_state(env.get_state(5))
    for _ in range(80):
        actions = rng.integers(0, 5, size=(16, env.spec.n_agents))
        actions[:, 3:] = rng.integers(0, 6, size=(16, 3))
        res, one = env.step(actions), single.step(actions[5:6])
        assert np.array_equal(res.reward[5:6], one.reward)
        if 5 in res.done_idx:
            break
        assert all(np.array_equal(res.obs[k][5:6], one.obs[k]) for k in res.obs)


def test_no_global_rng() -> None:
    states = []
    for global_seed in (0, 1):
        np.random.seed(global_seed)
        env = make_env("fc-5x5", 8, seed=11)
        env.reset()
        for _ in range(10):
            env.step(np.full((8, 3), STAY, dtype=np.int64))
        states.append(env.get_state())
    assert all(np.array_equal(states[0][k], states[1][k]) for k in states[0])
    other = make_env("fc-5x5", 8, seed=12)
    other.reset()
    assert not np.array_equal(other.state["wind_direction"], states[0]["wind_direction"])


def test_idle_fire_growth_matches_reference() -> None:
    # ENVS.md §4.1: with all agents idle, mean |fire| after t = 5, 10, 20 is 3.6, 4.8, 6.4 on 5×5 (300 episodes of the
    # reference rules). Both estimates have standard error ≈ std/√300, so allow 4 combined SEs plus rounding.
    env = make_env("fc-5x5", 300, seed=2024)
    env.reset()
    idle = np.full((300, 3), STAY, dtype=np.int64)
    reference = {5: 3.6, 10: 4.8, 20: 6.4}
    for t in range(1, 21):
        env.step(idle)
        if t in reference:
            n = env.state["burning"].sum((1, 2))
            tol = 4 * math.sqrt(2) * n.std() / math.sqrt(n.size) + 0.05
            assert abs(n.mean() - reference[t]) < tol, (t, n.mean(), tol)


def test_frame_targets() -> None:
    env = scripted(perc=[(0, 0), (1, 1)], act=[(2, 3)], burning=[(2, 2), (4, 1)], fronts=[(2.3, 2.9)])
    f = env.frame(0)
    assert f.agents == [("perception", 0, 0), ("perception", 1, 1), ("action", 2, 3)]
    assert sorted(f.targets["fire"]) == [(2, 2), (4, 1)] and f.targets["front"] == [(2, 2)]


@pytest.mark.parametrize(
    "bad", [dict(n_fires=0), dict(size=2, n_perception=2, n_action=2, n_fires=1), dict(size=1), dict(n_action=0)]
)
def test_bad_config_is_a_teamgail_error(bad: dict[str, int]) -> None:
    with pytest.raises(TeamGailError):
        FireCommander(FireCommanderConfig(**bad))
