"""Tests of demonstration collection: whole episodes, consistent flags, exact re-simulation, seeding, summary."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from teamgail.data.collect import (
    Episode,
    collect_demonstrations,
    demonstrations_from_episodes,
    derive_seeds,
)
from teamgail.data.dataset import DatasetError, DemoMeta, Demonstrations, validate_demonstrations
from teamgail.data.inspect import summarize
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import RandomController

E = 8
STEPS = 400
SEED = 3


@pytest.fixture(scope="module")
def demos() -> Demonstrations:
    return collect_demonstrations("pp-5x5", STEPS, SEED, controller_factory=RandomController, num_envs=E)


def test_whole_episodes_and_flags(demos: Demonstrations) -> None:
    validate_demonstrations(demos, make_env("pp-5x5").spec)
    lengths = demos.episode_lengths
    # at least the quota, and the last episode is the one that crossed it (minimal prefix, no trimming)
    assert demos.num_steps >= STEPS > demos.num_steps - lengths[-1]
    ends = demos.episode_starts + lengths - 1
    assert np.flatnonzero(demos.dones).tolist() == ends.tolist()
    assert not (demos.terminated & demos.truncated).any()
    # Predator-Prey truncates exactly at the 20-step horizon and terminates only earlier or at it
    assert (lengths[demos.truncated[ends]] == 20).all()
    assert (lengths <= 20).all()
    # a terminated episode ends with every predator on the prey: reward 0 for all at the last step
    assert (demos.joint_rewards()[ends[demos.success]] == 0).all()
    assert demos.meta.expert == "random" and demos.meta.seed == SEED and demos.meta.env_id == "pp-5x5"


def test_first_episodes_match_resimulation(demos: Demonstrations) -> None:
    """Episode e < E is copy e's first episode: replaying its actions from the same reset reproduces it."""
    env_seed, _ = derive_seeds(SEED)
    env = make_env("pp-5x5", E, seed=env_seed)
    obs = env.reset(seed=env_seed)["predator"]
    acts, cls_obs = demos.joint_actions(), demos.class_obs()["predator"]
    rewards, final = demos.joint_rewards(), demos.class_final_obs()["predator"]
    starts, lengths = demos.episode_starts[:E], demos.episode_lengths[:E]
    for t in range(int(lengths.max())):
        live = t < lengths
        rows = starts[live] + t
        np.testing.assert_array_equal(obs[live], cls_obs[rows])
        actions = np.full((E, 3), 4, dtype=np.int64)  # finished copies just stay
        actions[live] = acts[rows]
        res = env.step(actions)
        np.testing.assert_array_equal(res.reward[live], rewards[rows])
        ending = np.flatnonzero(live & (t == lengths - 1))
        assert set(ending.tolist()) <= set(res.done_idx.tolist())
        for e in ending:
            j = res.done_idx.tolist().index(e)
            np.testing.assert_array_equal(res.final_obs["predator"][j], final[e])
            assert bool(res.terminated[e]) == bool(demos.success[e])
        still = live & (t < lengths - 1)
        assert not np.isin(np.flatnonzero(still), res.done_idx).any()
        obs = res.obs["predator"]


def test_same_seed_same_data_other_seed_differs(demos: Demonstrations) -> None:
    again = collect_demonstrations("pp-5x5", STEPS, SEED, controller_factory=RandomController, num_envs=E)
    np.testing.assert_array_equal(again.joint_actions(), demos.joint_actions())
    np.testing.assert_array_equal(again.class_obs()["predator"], demos.class_obs()["predator"])
    other = collect_demonstrations("pp-5x5", STEPS, SEED + 1, controller_factory=RandomController, num_envs=E)
    assert other.num_steps != demos.num_steps or not np.array_equal(other.joint_actions(), demos.joint_actions())


def test_env_overrides_are_recorded() -> None:
    d = collect_demonstrations("pp-5x5", 50, 0, controller_factory=RandomController, num_envs=4, max_steps=6)
    assert d.meta.env_config["max_steps"] == 6 and d.meta.env_config["size"] == 5
    assert (d.episode_lengths <= 6).all() and d.num_steps >= 50


def test_bad_arguments() -> None:
    for steps in (0, -5, 2.5, True):
        with pytest.raises(TeamGailError, match="steps"):
            collect_demonstrations("pp-5x5", steps, 0, controller_factory=RandomController)  # type: ignore[arg-type]
    with pytest.raises(TeamGailError, match="seed"):
        collect_demonstrations("pp-5x5", 10, -1, controller_factory=RandomController)
    with pytest.raises(TeamGailError, match="unknown env id"):
        collect_demonstrations("pp-3x3", 10, 0, controller_factory=RandomController)


def test_missing_expert_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "teamgail.experts.registry", None)  # makes the import fail
    with pytest.raises(TeamGailError, match="no expert heuristics"):
        collect_demonstrations("pp-5x5", 10, 0)


def test_from_episodes_rejects_inconsistent_input() -> None:
    spec = make_env("pp-5x5").spec
    meta = DemoMeta.for_spec(spec, expert="hand", seed=None)
    ok = Episode(
        obs={"predator": np.zeros((2, 3, 5), np.float32)},
        actions=np.zeros((2, 3), np.int64),
        rewards=np.zeros((2, 3), np.float32),
        final_obs={"predator": np.zeros((3, 5), np.float32)},
        terminated=True,
    )
    d = demonstrations_from_episodes([ok, ok], meta)
    assert d.episode_starts.tolist() == [0, 2] and d.terminated.tolist() == [False, True, False, True]
    with pytest.raises(DatasetError, match="no episodes"):
        demonstrations_from_episodes([], meta)
    wrong = Episode(ok.obs, ok.actions.astype(np.float32), ok.rewards, ok.final_obs, False)
    with pytest.raises(DatasetError, match="non-integer actions"):
        demonstrations_from_episodes([wrong], meta)
    narrow = Episode({"predator": np.zeros((2, 3, 4), np.float32)}, ok.actions, ok.rewards, ok.final_obs, False)
    with pytest.raises(DatasetError):
        demonstrations_from_episodes([ok, narrow], meta)
    with pytest.raises(DatasetError, match="lacks classes"):
        demonstrations_from_episodes([Episode({}, ok.actions, ok.rewards, ok.final_obs, True)], meta)


def test_summary_lists_everything(demos: Demonstrations) -> None:
    text = summarize(demos)
    for needle in ("pp-5x5", "random", f"seed:           {SEED}", "schema version: 1", "predator_2", "class predator"):
        assert needle in text
    assert f"episodes:       {demos.num_episodes}" in text and f"steps:          {demos.num_steps}" in text
    mean = demos.episode_lengths.mean()
    assert f"{mean:.2f} ±" in text and f"{demos.success.mean():.3f}" in text
    assert f"{demos.episode_returns().mean(axis=0)[0]:+.3f}" in text
