"""experiments/channel_content.py: prey cells recorded where the team stood, decoders telling information from noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.data.collect import collect_demonstrations
from teamgail.envs.comm import VOCAB
from teamgail.experiment.build import build_env, build_policy, demo_spec
from teamgail.experiment.config import TrainConfig, resolve

torch.set_num_threads(1)


def synthetic(mod, informative: bool, episodes: int = 300, steps: int = 8, size: int = 10):  # type: ignore[no-untyped-def]
    """Episodes with random prey cells; features either the prey's one-hot x and y or noise."""
    rng = np.random.default_rng(0)
    cells = rng.integers(0, size * size, episodes)
    label = np.repeat(cells, steps)
    episode = np.repeat(np.arange(episodes), steps)
    if informative:
        feats = np.concatenate([mod.one_hot(label[:, None] % size, size), mod.one_hot(label[:, None] // size, size)], 1)
    else:
        feats = rng.normal(size=(label.size, 2 * size)).astype(np.float32)
    seen = np.tile(np.arange(steps) >= steps // 2, episodes)
    pos = rng.normal(size=(label.size, 2)).astype(np.float32)
    return mod.Record(feats, label, episode, seen, pos, size * size)


def test_a_decoder_finds_the_prey_in_informative_features_and_not_in_noise(experiment_script) -> None:
    mod = experiment_script("channel_content")
    rec = synthetic(mod, informative=True)
    good = mod.decode(rec, rec.features)
    assert good["r2"] > 0.95 and good["exact_seen"] > 0.9 and good["error_seen"] < 0.3
    assert good["test_episodes"] == 90 and good["seen"] == 0.5
    rec = synthetic(mod, informative=False)
    bad = mod.decode(rec, rec.features)
    assert bad["r2"] < 0.05 and bad["exact_seen"] < 0.05
    assert bad["error"] == pytest.approx(bad["chance_error"], rel=0.1)


def own_cells(obs_pos: np.ndarray, size: int) -> np.ndarray:
    """Flat cells y·N + x of normalised positions [..., 2]."""
    xy = np.rint((obs_pos + 1) / 2 * (size - 1)).astype(np.int64)
    return xy[..., 1] * size + xy[..., 0]


@pytest.mark.parametrize("method", ["ours", "comm-lfd"])
def test_rollouts_record_each_episode_with_its_own_prey_cell(experiment_script, method: str) -> None:
    mod = experiment_script("channel_content")
    cfg = resolve(TrainConfig(env="pcp-5x5", method=method))
    env = build_env(cfg, 1, 0)
    policy = build_policy(cfg, env, torch.Generator().manual_seed(0))
    rec = mod.rollout_record(policy, cfg, episodes=12, seed=3, copies=5)
    k = env.spec.cls("predator").count
    assert len(np.unique(rec.episode)) == 12
    width = k * VOCAB if method == "comm-lfd" else k * policy.message_dim
    assert rec.features.shape == (rec.label.size, width) and rec.positions.shape == (rec.label.size, 2 * k)
    if method == "comm-lfd":  # one symbol per speaker
        assert np.array_equal(rec.features.sum(1), np.full(rec.label.size, k))
    starts = np.flatnonzero(np.r_[True, rec.episode[1:] != rec.episode[:-1]])
    assert len(starts) == 12  # each episode's steps contiguous
    for e in np.unique(rec.episode):
        rows = rec.episode == e
        assert len(np.unique(rec.label[rows])) == 1  # the prey is static within an episode
        assert np.all(np.diff(rec.seen[rows].astype(int)) >= 0)  # once seen, seen for the rest of it
    # Vision 0: a predator sees the prey only standing on it, so where the record says "first seen",
    # some predator's own cell is the recorded prey cell (a label from the wrong step would miss).
    cells = own_cells(rec.positions.reshape(-1, k, 2), 5)
    first = rec.seen & ~np.concatenate([[False], rec.seen[:-1] & (rec.episode[1:] == rec.episode[:-1])])
    assert first.any()
    assert np.all((cells[first] == rec.label[first, None]).any(1))


def test_the_kmeans_record_reads_the_prey_cell_from_the_demos(experiment_script) -> None:
    mod = experiment_script("channel_content")
    cfg = resolve(TrainConfig(env="pcp-5x5", method="comm-lfd"))
    demos = collect_demonstrations("pcp-5x5", 300, 0)
    rec = mod.kmeans_record(demos, demo_spec(cfg))
    k = demo_spec(cfg).cls("predator").count
    assert rec.features.shape == (rec.label.size, k * VOCAB) and 0 < rec.label.size <= demos.num_steps
    cells = own_cells(rec.positions.reshape(-1, k, 2), 5)
    sees = np.stack([mod.sees_prey(demo_spec(cfg), demos.obs[f"predator_{i}"]) for i in range(k)], 1)
    # Kept steps only (terminated episodes): a predator that sees the prey stands on the recorded cell.
    kept = np.flatnonzero(np.isin(np.repeat(np.arange(len(demos.episode_starts)), demos.episode_lengths), rec.episode))
    on = sees[kept]
    assert on.any() and np.all(cells[on] == np.broadcast_to(rec.label[:, None], cells.shape)[on])


def test_an_env_without_prey_is_refused_in_one_sentence(experiment_script) -> None:
    from teamgail.errors import TeamGailError

    mod = experiment_script("channel_content")
    spec = build_env(resolve(TrainConfig(env="fc-5x5", method="ours")), 1, 0).spec
    with pytest.raises(TeamGailError, match="see a prey"):
        mod.sees_prey(spec, np.zeros((1, spec.classes[0].obs_dim), np.float32))


def test_history_stacks_earlier_steps_of_the_same_episode_only(experiment_script) -> None:
    mod = experiment_script("channel_content")
    feats = np.arange(5, dtype=np.float32)[:, None] + 1  # steps 1..5
    episode = np.array([0, 0, 0, 1, 1])
    out = mod.with_history(feats, episode, 3)
    assert out.tolist() == [[1, 0, 0], [2, 1, 0], [3, 2, 1], [4, 0, 0], [5, 4, 0]]
    assert np.array_equal(mod.with_history(feats, episode, 1), feats)
