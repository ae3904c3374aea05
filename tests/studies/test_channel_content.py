"""studies/channel_content.py: targets recorded where the team stood, decoders telling information from noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.data.collect import collect_demonstrations
from teamgail.envs.comm import VOCAB
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env, build_policy, demo_spec
from teamgail.experiment.config import TrainConfig, resolve
from teamgail.spaces import AgentClass, TeamSpec

torch.set_num_threads(1)


def synthetic(mod, informative: bool, episodes: int = 300, steps: int = 8, size: int = 10):  # type: ignore[no-untyped-def]
    """Episodes with random prey cells; features either the prey's one-hot x and y or noise."""
    rng = np.random.default_rng(0)
    xy = np.repeat(rng.integers(0, size, (episodes, 2)), steps, axis=0)
    episode = np.repeat(np.arange(episodes), steps)
    if informative:
        feats = np.concatenate([mod.one_hot(xy[:, :1], size), mod.one_hot(xy[:, 1:], size)], 1)
    else:
        feats = rng.normal(size=(len(xy), 2 * size)).astype(np.float32)
    seen = np.tile(np.arange(steps) >= steps // 2, episodes)
    pos = rng.normal(size=(len(xy), 2)).astype(np.float32)
    return mod.Record(feats, xy.astype(np.float64), episode, seen, pos)


def test_a_decoder_finds_the_target_in_informative_features_and_not_in_noise(study_script) -> None:
    mod = study_script("channel_content")
    rec = synthetic(mod, informative=True)
    good = mod.decode(rec, rec.features)
    assert good["r2"] > 0.95 and good["exact_seen"] > 0.9 and good["error_seen"] < 0.3
    assert good["test_episodes"] == 90 and good["seen"] == 0.5
    rec = synthetic(mod, informative=False)
    bad = mod.decode(rec, rec.features)
    assert bad["r2"] < 0.05 and bad["exact_seen"] < 0.05
    assert bad["error"] == pytest.approx(bad["chance_error"], rel=0.1)
    # A target that is no cell (a fire's centroid) has no exact-cell figure.
    odd = mod.Record(rec.features, rec.target + 0.5, rec.episode, rec.seen, rec.positions)
    assert np.isnan(mod.decode(odd, odd.features)["exact_seen"])


def grid_xy(obs_pos: np.ndarray, size: int) -> np.ndarray:
    """Cell coordinates (x, y) of normalised positions [..., 2]."""
    return np.rint((obs_pos + 1) / 2 * (size - 1))


def first_seen(rec) -> np.ndarray:  # type: ignore[no-untyped-def]
    """bool [S]: the step at which an episode's target is first seen."""
    same = np.r_[False, rec.episode[1:] == rec.episode[:-1]]
    return rec.seen & ~(np.r_[False, rec.seen[:-1]] & same)


@pytest.mark.parametrize("method", ["ours", "comm-lfd"])
def test_rollouts_record_each_episode_with_its_own_prey_cell(study_script, method: str) -> None:
    mod = study_script("channel_content")
    cfg = resolve(TrainConfig(env="pcp-5x5", method=method))
    env = build_env(cfg, 1, 0)
    policy = build_policy(cfg, env, torch.Generator().manual_seed(0))
    rec = mod.rollout_record(policy, cfg, episodes=12, seed=3, copies=5)
    k = env.spec.cls("predator").count
    assert len(np.unique(rec.episode)) == 12
    assert len(np.flatnonzero(np.r_[True, rec.episode[1:] != rec.episode[:-1]])) == 12  # each episode contiguous
    width = k * VOCAB if method == "comm-lfd" else k * policy.message_dim
    assert rec.features.shape == (len(rec.target), width) and rec.positions.shape == (len(rec.target), 2 * k)
    if method == "comm-lfd":  # one symbol per speaker
        assert np.array_equal(rec.features.sum(1), np.full(len(rec.target), k))
    for e in np.unique(rec.episode):
        rows = rec.episode == e
        assert len(np.unique(rec.target[rows], axis=0)) == 1  # the prey is static within an episode
        assert np.all(np.diff(rec.seen[rows].astype(int)) >= 0)  # once seen, seen for the rest of it
    # Vision 0: a predator sees the prey only standing on it, so where the record says "first seen",
    # some predator's own cell is the recorded prey cell (a target from the wrong step would miss).
    cells = grid_xy(rec.positions.reshape(-1, k, 2), 5)
    first = first_seen(rec)
    assert first.any()
    assert np.all((cells[first] == rec.target[first, None]).all(-1).any(1))


def test_fire_targets_are_the_burning_cells_centroid(study_script) -> None:
    mod = study_script("channel_content")
    burning = np.zeros((2, 4, 4), bool)
    burning[0, 1, 2] = burning[0, 3, 2] = True  # (x=2, y=1) and (x=2, y=3)
    assert np.array_equal(mod.target_xy({"burning": burning}, 4)[0], [2.0, 2.0])
    assert np.isnan(mod.target_xy({"burning": burning}, 4)[1]).all()  # nothing burns
    cfg = resolve(TrainConfig(env="fc-5x5", method="rl"))
    env = build_env(cfg, 1, 0)
    rec = mod.rollout_record(build_policy(cfg, env, torch.Generator().manual_seed(0)), cfg, 10, seed=1, copies=5)
    assert mod.speaker(env.spec) == ("perception", "fire")
    assert len(np.unique(rec.episode)) == 10 and np.isfinite(rec.target).all()
    assert ((rec.target >= 0) & (rec.target <= 4)).all() and rec.features.shape[1] == 2 * VOCAB


def test_the_kmeans_record_reads_the_prey_cell_from_the_demos(study_script) -> None:
    mod = study_script("channel_content")
    spec = demo_spec(resolve(TrainConfig(env="pcp-5x5", method="comm-lfd")))
    demos = collect_demonstrations("pcp-5x5", 300, 0)
    rec = mod.kmeans_record(demos, spec)
    k = spec.cls("predator").count
    assert rec.features.shape == (len(rec.target), k * VOCAB) and 0 < len(rec.target) <= demos.num_steps
    cells = grid_xy(rec.positions.reshape(-1, k, 2), 5)
    # A predator that sees the prey (vision 0) stands on the recorded cell.
    sees = np.stack([mod.sees_target(spec, demos.obs[f"predator_{i}"]) for i in range(k)], 1)
    steps = np.repeat(np.arange(len(demos.episode_starts)), demos.episode_lengths)
    on = sees[np.isin(steps, rec.episode)]
    assert on.any() and np.all((cells == rec.target[:, None]).all(-1)[on])
    with pytest.raises(TeamGailError, match="needs a prey env"):
        mod.kmeans_record(demos, demo_spec(resolve(TrainConfig(env="fc-5x5", method="comm-lfd"))))


def test_an_env_without_a_target_is_refused_in_one_sentence(study_script) -> None:
    mod = study_script("channel_content")
    scout = AgentClass("scout", 1, 5, 1, ("scout", "out_of_bounds"))
    spec = TeamSpec("custom", (scout,), 5, 20)
    with pytest.raises(TeamGailError, match="see a prey or fire"):
        mod.sees_target(spec, np.zeros((1, scout.obs_dim), np.float32))


def test_history_stacks_earlier_steps_of_the_same_episode_only(study_script) -> None:
    mod = study_script("channel_content")
    feats = np.arange(5, dtype=np.float32)[:, None] + 1  # steps 1..5
    episode = np.array([0, 0, 0, 1, 1])
    out = mod.with_history(feats, episode, 3)
    assert out.tolist() == [[1, 0, 0], [2, 1, 0], [3, 2, 1], [4, 0, 0], [5, 4, 0]]
    assert np.array_equal(mod.with_history(feats, episode, 1), feats)
