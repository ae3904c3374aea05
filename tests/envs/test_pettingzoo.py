"""The PettingZoo adapter: conformance tests for every env id, dict/flat encoding, episode ends, rendering."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from teamgail.envs.pettingzoo import TeamParallelEnv, parallel_env
from teamgail.envs.registry import env_ids, make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import RandomController

ALL = env_ids()
STAY = 4


def _random_episode(env: TeamParallelEnv, seed: int) -> list[tuple]:
    """Every step's (obs, rewards, terminations, truncations, infos) of one seeded random episode."""
    env.reset(seed=seed)
    for i, a in enumerate(env.possible_agents):
        env.action_space(a).seed(seed + i)
    out = []
    while env.agents:
        out.append(env.step({a: env.action_space(a).sample() for a in env.agents}))
    return out


def _greedy_to_prey(env: TeamParallelEnv) -> dict[str, int]:
    """Move every agent one step toward the prey, read from the drawable state (a test-only oracle)."""
    f = env.frame()
    px, py = f.targets["prey"][0]
    acts = {}
    for a, (_, x, y) in zip(env.possible_agents, f.agents):
        acts[a] = 1 if x < px else 3 if x > px else 2 if y < py else 0 if y > py else STAY
    return acts


@pytest.mark.parametrize("env_id", ALL)
def test_parallel_api(env_id: str) -> None:
    env = parallel_env(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=100)  # > every horizon, so whole episodes are checked
    assert not [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", ALL)
def test_parallel_seed(env_id: str) -> None:
    parallel_seed_test(lambda: parallel_env(env_id))


@pytest.mark.parametrize("env_id", ALL)
def test_same_seed_same_episode_other_seed_differs(env_id: str) -> None:
    a = _random_episode(parallel_env(env_id), seed=7)
    b = _random_episode(parallel_env(env_id), seed=7)
    assert len(a) == len(b)
    for sa, sb in zip(a, b):
        assert gymnasium.utils.env_checker.data_equivalence(sa, sb)
    env = parallel_env(env_id)
    firsts = {env.to_flat(a, o).tobytes() for s in range(4) for a, o in env.reset(seed=s)[0].items()}
    assert len(firsts) > len(env.possible_agents)  # other seeds, other initial states


@pytest.mark.parametrize("env_id", ALL)
def test_spaces_and_obs_contained(env_id: str) -> None:
    env = parallel_env(env_id)
    spec = env.spec
    for a, cls in zip(spec.agent_ids, spec.agent_class):
        c = spec.cls(cls)
        space = env.observation_space(a)
        assert space is env.observation_space(a) and env.action_space(a) is env.action_space(a)
        assert env.action_space(a).n == c.n_actions
        assert list(space.spaces) == (["pos"] if c.blind else ["pos", "vision"])
        if not c.blind:
            assert space["vision"].shape == (len(c.channels), c.window, c.window)
    obs, _ = env.reset(seed=3)
    steps = [(obs, None, None, None, None), *_random_episode(env, seed=3)]
    for obs, rew, *_ in steps:
        assert set(obs) == set(env.possible_agents)
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), (a, o)
        if rew is not None:
            assert all(isinstance(r, float) for r in rew.values())


@pytest.mark.parametrize("env_id", ALL)
def test_dict_flat_round_trip(env_id: str) -> None:
    env = parallel_env(env_id)
    obs, _ = env.reset(seed=5)
    obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    flat = env.flat_obs()
    team = env.team_obs()
    for a in env.possible_agents:
        vec = env.to_flat(a, obs[a])
        np.testing.assert_array_equal(vec, flat[a])
        # The documented encoding is exactly gymnasium's flattening of the sorted-key Dict.
        np.testing.assert_array_equal(vec, gymnasium.spaces.flatten(env.observation_space(a), obs[a]))
        back = env.from_flat(a, vec)
        assert back.keys() == obs[a].keys()
        for k in back:
            np.testing.assert_array_equal(back[k], obs[a][k])
    for name, sl in env.spec.class_slices.items():
        got = np.stack([flat[a] for a in env.possible_agents[sl]])
        np.testing.assert_array_equal(team[name][0], got)
    agent = env.possible_agents[0]
    with pytest.raises(TeamGailError):
        env.from_flat(agent, np.zeros(flat[agent].size + 1))
    with pytest.raises(TeamGailError):
        env.to_flat(agent, {"pos": np.zeros(3)})


@pytest.mark.parametrize("env_id", ALL)
def test_truncation_returns_final_obs(env_id: str) -> None:
    env = parallel_env(env_id, max_steps=3)
    first, _ = env.reset(seed=11)
    for k in range(3):
        obs, _, term, trunc, info = env.step(dict.fromkeys(env.agents, STAY))
        if k < 2:
            assert env.agents == env.possible_agents and not any(trunc.values()) and info[env.possible_agents[0]] == {}
    assert env.agents == []
    assert all(trunc.values()) and not any(term.values())
    assert all(i == {"episode_length": 3, "success": False} for i in info.values())
    assert env.frame().t == 3  # the drawable state is the final one, not the auto-reset one
    # Staying put: the final positions are the initial ones, while the batched env has already reset.
    for a in env.possible_agents:
        np.testing.assert_array_equal(obs[a]["pos"], first[a]["pos"])
    assert env.batched.state["t"][0] == 0
    with pytest.raises(TeamGailError):
        env.step(dict.fromkeys(env.possible_agents, STAY))
    obs, _ = env.reset()
    assert env.agents == env.possible_agents


def test_termination_success_final_obs_on_prey() -> None:
    env = parallel_env("pp-5x5", render_mode="ansi")
    env.reset(seed=2)
    steps = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step(_greedy_to_prey(env))
        steps += 1
    assert all(term.values()) and not any(trunc.values())
    assert all(i == {"episode_length": steps, "success": True} for i in info.values())
    assert all(r == 0.0 for r in rew.values())  # everyone stands on the prey
    f = env.frame()
    prey = f.targets["prey"][0]
    assert all((x, y) == prey for _, x, y in f.agents)
    n = env.spec.grid_size
    for a in env.possible_agents:
        np.testing.assert_allclose(obs[a]["pos"], np.array(prey) / (n - 1) * 2 - 1, atol=1e-6)
    assert f"P{len(env.possible_agents)}" in env.render()


def test_controller_drives_adapter_exactly_as_the_batched_env() -> None:
    """A controller playing through the PettingZoo face sees the observations, rewards and episode end that
    the same controller gets from the batched env it wraps, step for step."""
    env = parallel_env("pcp-5x5")
    direct = make_env("pcp-5x5", num_envs=1)
    ctrl = RandomController(env.spec, 1, np.random.default_rng(0))
    twin = RandomController(env.spec, 1, np.random.default_rng(0))
    env.reset(seed=3)
    obs = direct.reset(3)
    n = 0
    while env.agents:
        assert all(np.array_equal(v, obs[k]) for k, v in env.team_obs().items())
        joint = ctrl.act(env.team_obs())
        assert np.array_equal(joint, twin.act(obs))
        _, rewards, terms, truncs, infos = env.step(env.to_action_dict(joint))
        res = direct.step(joint)
        n += 1
        assert [rewards[a] for a in env.possible_agents] == pytest.approx(res.reward[0].tolist())
        assert all(t == bool(res.terminated[0]) for t in terms.values())
        assert all(t == bool(res.truncated[0]) for t in truncs.values())
        assert (not env.agents) == (res.done_idx.size > 0)
        obs = res.obs
    assert infos[env.possible_agents[0]]["episode_length"] == n == int(res.episode_length[0])


@pytest.mark.parametrize("env_id", ["pp-10x10", "pcp-5x5", "fc-5x5"])
def test_render_modes(env_id: str) -> None:
    text_env = parallel_env(env_id, render_mode="ansi")
    rgb_env = parallel_env(env_id, render_mode="rgb_array")
    text_env.reset(seed=4)
    rgb_env.reset(seed=4)
    t0, i0 = text_env.render(), rgb_env.render()
    assert isinstance(t0, str) and len(t0.splitlines()) == text_env.spec.grid_size + 2
    assert i0.dtype == np.uint8 and i0.ndim == 3 and i0.shape[2] == 3
    # Everyone moves right (or, at the wall, left): some agent's cell changes, so both renderings change.
    acts = {a: 1 for a in text_env.agents}
    text_env.step(acts)
    rgb_env.step(acts)
    t1, i1 = text_env.render(), rgb_env.render()
    assert t1 != t0 and i1.shape == i0.shape and not np.array_equal(i1, i0)


def test_bad_inputs() -> None:
    with pytest.raises(TeamGailError):
        parallel_env("pp-5x5", render_mode="human")
    with pytest.raises(TeamGailError):
        parallel_env("nope-3x3")
    env = parallel_env("pcp-5x5")
    with pytest.raises(TeamGailError):
        env.frame()
    env.reset(seed=0)
    with pytest.raises(TeamGailError):
        env.observation_space("ghost_0")
    with pytest.raises(TeamGailError):
        env.step({env.agents[0]: 0})  # the other agents' actions are missing
    with pytest.raises(TeamGailError):
        env.step(dict.fromkeys(env.agents, 5))  # predators have no sixth action
    with pytest.warns(UserWarning):
        assert env.render() is None


def test_metadata_and_batched_copy() -> None:
    env = parallel_env("fc-10x10")
    assert env.metadata["name"] == "teamgail_fc-10x10"
    assert env.metadata["render_modes"] == ["ansi", "rgb_array"]
    assert env.possible_agents == list(make_env("fc-10x10").spec.agent_ids)
    assert env.batched.num_envs == 1
