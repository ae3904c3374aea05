"""The PettingZoo → BatchedEnv adapter: team inference, flat encoding, episode ends, seeding, workers, errors, ids."""

from __future__ import annotations

import sys
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test, parallel_seed_test

from teamgail.envs.external import ExternalEnv, class_of
from teamgail.envs.external_copies import flattener
from teamgail.envs.external_team import MAX_OBS_FEATURES
from teamgail.envs.registry import (
    check_env_id,
    env_config,
    env_ids,
    import_object,
    make_env,
    register_env,
    unregister_env,
)
from teamgail.errors import TeamGailError

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # examples/ is importable from the repository root (docs/custom_env.md)
    sys.path.insert(0, str(ROOT))

from examples.speaker_listener import SpeakerListenerEnv, expert_actions  # noqa: E402

SL = "examples.speaker_listener:make_env"


class Toy(ParallelEnv):
    """A scripted test env: obs = (own index, t) per agent; the episode terminates when every agent plays 1.

    Options break the rules on purpose: ``leave_at`` drops the last agent at that step,
    ``join_at`` adds one, ``truncate_at`` makes the env truncate itself, ``raise_at`` raises.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "toy", "render_modes": ["rgb_array"]}

    def __init__(self, names=("a_0", "a_1", "b_0"), act_space=None, max_cycles=10, render_mode=None, **opts) -> None:
        self.possible_agents = list(names)
        self.agents: list[str] = []
        self.max_cycles, self.render_mode, self.opts = max_cycles, render_mode, opts
        self._obs = {a: spaces.Box(-10, 100, (2,), np.float32) for a in names}
        self._act = {a: act_space or spaces.Discrete(2) for a in names}
        self.t, self.noise = 0, 0.0

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def _observe(self):
        return {a: np.array([i + self.noise, self.t], np.float32) for i, a in enumerate(self.possible_agents)}

    def reset(self, seed=None, options=None):
        self.t, self.agents = 0, list(self.possible_agents)
        self.noise = float(np.random.default_rng(seed).random())  # the episode's identity: depends on the seed only
        return self._observe(), {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        if self.t == self.opts.get("raise_at"):
            raise RuntimeError("simulator exploded")
        live = list(self.agents)
        done = all(actions[a] == 1 for a in live)
        trunc = self.t == self.opts.get("truncate_at")
        if self.t == self.opts.get("leave_at"):
            term = {a: a == live[-1] for a in live}
            self.agents = live[:-1]
            return self._observe(), dict.fromkeys(live, 0.0), term, dict.fromkeys(live, False), {}
        if self.t == self.opts.get("join_at"):
            self.agents = [*live, "intruder"]
        if done or trunc:
            self.agents = []
        rew = {a: float(actions[a]) for a in live}
        return self._observe(), rew, dict.fromkeys(live, done), dict.fromkeys(live, trunc and not done), {}

    def render(self):
        return np.full((4, 6, 3), self.t, np.uint8) if self.render_mode == "rgb_array" else None


def make_toy() -> Toy:
    """Module-level factory (worker processes import it by name)."""
    return Toy(raise_at=None)


def make_exploding_toy() -> Toy:
    return Toy(raise_at=2)


def test_team_inferred_from_names_and_spaces() -> None:
    env = ExternalEnv(lambda: Toy(names=("b_10", "a_0", "b_2")), num_envs=2)
    spec = env.spec
    assert [c.name for c in spec.classes] == ["b", "a"]  # order of first appearance
    assert spec.agent_ids == ("b_0", "b_1", "a_0")
    assert env.agent_names == ("b_2", "b_10", "a_0")  # numeric suffix order, not string order
    assert spec.max_steps == 10 and spec.grid_size == 0
    assert [c.obs_dim for c in spec.classes] == [2, 2] and spec.n_actions.tolist() == [2, 2, 2]
    assert class_of("speaker_0") == "speaker" and class_of("adversary") == "adversary" and class_of("x_y") == "x_y"


def test_explicit_classes_and_spaces_must_match() -> None:
    env = ExternalEnv(lambda: Toy(names=("alice", "bob")), classes={"alice": "human", "bob": "human"})
    assert env.spec.agent_ids == ("human_0", "human_1") and env.agent_names == ("alice", "bob")
    bad = Toy(names=("a_0", "a_1"))
    bad._obs["a_1"] = spaces.Box(0, 1, (3,), np.float32)
    with pytest.raises(TeamGailError, match="different spaces"):
        ExternalEnv(lambda: bad)
    with pytest.raises(TeamGailError, match="missing"):
        ExternalEnv(lambda: Toy(names=("alice", "bob")), classes={"alice": "human"})


@pytest.mark.parametrize(
    ("act_space", "match"),
    [(spaces.Box(-1, 1, (2,)), "continuous"), (spaces.MultiDiscrete([2, 3]), "MultiDiscrete")],
)
def test_unsupported_action_spaces_are_named(act_space: spaces.Space, match: str) -> None:
    with pytest.raises(TeamGailError, match=match) as err:
        ExternalEnv(lambda: Toy(act_space=act_space))
    assert "Discrete action spaces" in str(err.value)  # says what is supported


@pytest.mark.parametrize(
    ("obs_space", "match"),
    [
        (spaces.Box(0, 255, (280, 480, 3), np.uint8), "observes an image"),
        (spaces.Box(0, 255, (8, 8), np.uint8), "observes an image"),
        (spaces.Box(-1, 1, (MAX_OBS_FEATURES + 1,), np.float32), "at most 4,096"),
        (spaces.Dict({"a": spaces.Box(-1, 1, (4000,)), "b": spaces.Discrete(100)}), "4,100 floats"),
    ],
)
def test_observations_the_networks_cannot_take_are_refused_at_once(obs_space: spaces.Space, match: str) -> None:
    bad = Toy(names=("a_0",))
    bad._obs["a_0"] = obs_space
    with pytest.raises(TeamGailError, match=match):
        ExternalEnv(lambda: bad)
    ok = Toy(names=("a_0",))
    ok._obs["a_0"] = spaces.Box(-1, 1, (MAX_OBS_FEATURES,), np.float32)  # the limit itself is fine
    assert ExternalEnv(lambda: ok).spec.classes[0].obs_dim == MAX_OBS_FEATURES


def test_missing_horizon_is_asked_for() -> None:
    with pytest.raises(TeamGailError, match="max_cycles"):
        ExternalEnv(lambda: Toy(max_cycles=None))
    assert ExternalEnv(lambda: Toy(max_cycles=None), max_steps=7).spec.max_steps == 7


def test_flattener_matches_gymnasium_flatten(rng: np.random.Generator) -> None:
    space = spaces.Dict(
        {
            "z": spaces.Box(-1, 1, (2, 3), np.float64),
            "a": spaces.Discrete(4, start=2),
            "m": spaces.MultiDiscrete([3, 2]),
            "t": spaces.Tuple((spaces.MultiBinary(3), spaces.Box(0, 5, (1,), np.int64))),
            "n": spaces.Dict(OrderedDict([("y", spaces.Box(0, 1, (1,))), ("x", spaces.Discrete(2))])),
        },
        seed=3,
    )
    f = flattener(space)
    for _ in range(20):
        x = space.sample()
        want = spaces.flatten(space, x).astype(np.float32)
        np.testing.assert_array_equal(f(x), want)
    assert f(space.sample()).shape == (spaces.flatdim(space),)


def test_episode_ends_final_obs_and_auto_reset() -> None:
    env = ExternalEnv(lambda: Toy(truncate_at=4), num_envs=3, seed=0, max_steps=6)
    obs = env.reset(0)
    assert obs["a"].shape == (3, 2, 2) and obs["b"].shape == (3, 1, 2)
    noise0 = obs["a"][:, 0, 0].copy()
    # copy 0 finishes (all play 1) at step 1; copies 1 and 2 keep playing 0 until the env truncates at t=4
    res = env.step(np.array([[1, 1, 1], [0, 0, 0], [0, 1, 0]]))
    assert res.done_idx.tolist() == [0] and res.terminated.tolist() == [True, False, False]
    assert res.success.tolist() == [True] and res.episode_length.tolist() == [1]
    np.testing.assert_allclose(res.final_obs["a"][0, :, 1], 1.0)  # last obs, t = 1 (before the reset)
    assert res.obs["a"][0, 0, 1] == 0.0 and res.obs["a"][0, 0, 0] != noise0[0]  # a new episode
    np.testing.assert_array_equal(res.reward[0], [1, 1, 1])
    for _ in range(3):
        res = env.step(np.zeros((3, 3), np.int64))
    assert res.done_idx.tolist() == [1, 2] and res.truncated.tolist() == [False, True, True]
    assert res.success.tolist() == [False, False] and res.episode_length.tolist() == [4, 4]
    assert env.state["t"].tolist() == [3, 0, 0]


def test_adapter_truncates_at_max_steps() -> None:
    env = ExternalEnv(Toy, num_envs=2, seed=1, max_steps=3)
    env.reset()
    ends = [env.step(np.zeros((2, 3), np.int64)) for _ in range(3)]
    assert [r.done_idx.tolist() for r in ends] == [[], [], [0, 1]]
    assert ends[-1].truncated.all() and not ends[-1].terminated.any()


@pytest.mark.parametrize(("opt", "match"), [("leave_at", "finished while"), ("join_at", "team changed")])
def test_agents_appearing_or_leaving_mid_episode_are_refused(opt: str, match: str) -> None:
    env = ExternalEnv(lambda: Toy(**{opt: 2}), num_envs=1)
    env.reset(0)
    env.step(np.zeros((1, 3), np.int64))
    with pytest.raises(TeamGailError, match=match) as err:
        env.step(np.zeros((1, 3), np.int64))
    assert "fixed team" in str(err.value)


def test_seeding_is_reproducible_and_seed_dependent() -> None:
    def run(seed: int) -> np.ndarray:
        env = ExternalEnv(make_toy, num_envs=3)
        out = [env.reset(seed)["a"]]
        acts = np.random.default_rng(0).integers(0, 2, (12, 3, 3))
        out += [env.step(a).obs["a"] for a in acts]
        return np.stack(out)

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert len(set(a[0, :, 0, 0].tolist())) == 3  # each copy its own episode seed


def test_workers_give_the_same_run_as_in_process() -> None:
    results = []
    for workers in (0, 2):
        env = make_env(SL, 5, seed=3, workers=workers)
        obs, steps = env.reset(), []
        for _ in range(25):
            res = env.step(expert_actions(obs))
            steps.append((res.obs["listener"], res.reward, res.done_idx, res.final_obs["speaker"]))
            obs = res.obs
        results.append(steps)
        assert env.frame(4).shape == (169, 161, 3)
        env.close()
    for x, y in zip(*results):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)


def test_worker_errors_come_back_as_one_sentence() -> None:
    env = ExternalEnv(make_exploding_toy, num_envs=2, workers=2)
    env.reset(0)
    env.step(np.zeros((2, 3), np.int64))
    with pytest.raises(TeamGailError, match="simulator exploded"):
        env.step(np.zeros((2, 3), np.int64))
    with pytest.raises(TeamGailError, match="importable by name"):
        ExternalEnv(lambda: Toy(), num_envs=1, workers=1)


def test_state_cannot_be_restored_and_frames_need_rgb_array() -> None:
    env = ExternalEnv(lambda: Toy(render_mode="rgb_array"), num_envs=2)
    env.reset(0)
    with pytest.raises(TeamGailError, match="cannot restore"):
        env.set_state(env.get_state())
    assert env.frame(1).shape == (4, 6, 3)
    env.keep_final_frames = True
    res = env.step(np.ones((2, 3), np.int64))
    assert sorted(env.final_frames) == res.done_idx.tolist() == [0, 1]
    assert (env.final_frames[0] == 1).all()  # drawn at the final state, t = 1, before the reset
    plain = ExternalEnv(Toy)
    plain.reset(0)
    with pytest.raises(TeamGailError, match="rgb_array"):
        plain.frame(0)


def test_example_env_passes_the_pettingzoo_api_tests() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(SpeakerListenerEnv(), num_cycles=100)
    assert not [str(w.message) for w in caught]
    parallel_seed_test(SpeakerListenerEnv)


def test_import_path_ids_resolve_through_the_registry_and_config() -> None:
    from teamgail.experiment.config import TrainConfig, resolve  # lazy: worker processes import this module

    env = make_env(SL, 4, seed=0)
    assert env.spec.env_id == SL and [c.name for c in env.spec.classes] == ["speaker", "listener"]
    assert [c.obs_dim for c in env.spec.classes] == [4, 2] and env.spec.max_steps == 16
    assert check_env_id(SL).difficulty == "easy" and SL not in env_ids()
    cfg = resolve(TrainConfig(env=SL, method="ours"))
    assert cfg.preset == "easy" and cfg.model.hidden == 64
    assert env_config(SL).factory == "examples.speaker_listener.make_env"
    assert make_env(SL, 1, max_steps=5).spec.max_steps == 5
    with pytest.raises(TeamGailError, match="only the overrides"):
        make_env(SL, 1, size=3)


def test_register_env_names_a_factory_with_options() -> None:
    from teamgail.experiment.config import TrainConfig, resolve

    register_env("toy-medium", make_toy, difficulty="medium", max_steps=4)
    try:
        assert make_env("toy-medium", 2).spec.max_steps == 4
        assert resolve(TrainConfig(env="toy-medium", method="ours")).model.hidden == 256
        with pytest.raises(TeamGailError, match="already registered"):
            register_env("toy-medium", make_toy)
    finally:
        unregister_env("toy-medium")
    with pytest.raises(TeamGailError, match="thesis env id"):
        register_env("pp-5x5", make_toy)
    with pytest.raises(TeamGailError, match="difficulty"):
        register_env("toy-x", make_toy, difficulty="extreme")


@pytest.mark.parametrize(
    ("env_id", "match"),
    [
        ("no_such_pkg.mod:make_env", r"^No module named 'no_such_pkg' \(importing 'no_such_pkg.mod'"),
        ("examples.speaker_listener:nope", "has no attribute 'nope'"),
        ("examples.speaker_listener:MOVES", "not an env factory"),
        ("./my_env.py:make", "must look like"),
        ("pp-55", "package.module:factory"),
    ],
)
def test_bad_env_ids_get_one_clear_sentence(env_id: str, match: str) -> None:
    with pytest.raises(TeamGailError, match=match):
        check_env_id(env_id)


def test_a_missing_dependency_of_a_user_module_is_named_first(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "needs_dep_env.py").write_text("import not_installed_dep_xyz\n\ndef make():\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(TeamGailError, match=r"^No module named 'not_installed_dep_xyz' \(importing 'needs_dep_env'"):
        check_env_id("needs_dep_env:make")


def test_import_object_reaches_dotted_attributes() -> None:
    assert import_object("examples.speaker_listener:SpeakerListenerEnv.metadata")["name"] == "speaker_listener_v0"
