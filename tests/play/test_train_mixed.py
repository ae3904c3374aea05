"""Training from human demonstrations: `--demos` takes a human file, or several files mixed, with sources kept."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import tyro
from play_helpers import play_random

from teamgail.algos.ppo import PPOConfig
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import DatasetError, save_demonstrations
from teamgail.data.merge import concat_demonstrations, load_demo_files
from teamgail.envs.registry import make_env
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import ImitationConfig, TrainConfig, from_dict, load_config, to_dict

TINY = TrainConfig(
    env="pcp-5x5",
    method="ours",
    iterations=1,
    num_envs=16,
    eval_every=1,
    eval_episodes=4,
    checkpoint_every=1,
    ppo=PPOConfig(rollout_steps=256, epochs=1),
    imitation=ImitationConfig(disc_lr=1e-3),
)


@pytest.fixture
def files(session_factory, tmp_path: Path) -> tuple[Path, Path]:
    human = tmp_path / "human.h5"
    play_random(session_factory(agent="capture_0", seed=1), 3, np.random.default_rng(0))
    heuristic = tmp_path / "heuristic.h5"
    save_demonstrations(heuristic, collect_demonstrations("pcp-5x5", 100, 0))
    return human, heuristic


def test_cli_takes_one_or_several_demo_files() -> None:
    assert tyro.cli(TrainConfig, args=["--demos", "a.h5"]).demos == "a.h5"
    assert tyro.cli(TrainConfig, args=["--demos", "a.h5", "b.h5"]).demos == ("a.h5", "b.h5")
    # a config.json round trip keeps both shapes (older configs hold one string)
    for demos in ("a.h5", ("a.h5", "b.h5"), None):
        cfg = dataclasses.replace(TINY, demos=demos)
        assert from_dict(TrainConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg


def test_mixed_files_train_and_keep_each_episodes_source(files: tuple[Path, Path], tmp_path: Path) -> None:
    human, heuristic = files
    spec = make_env("pcp-5x5").spec
    mixed = load_demo_files([str(human), str(heuristic)], spec)
    one, two = load_demo_files(str(human), spec), load_demo_files(str(heuristic), spec)
    assert mixed.num_episodes == one.num_episodes + two.num_episodes
    assert np.array_equal(mixed.joint_actions(), np.concatenate([one.joint_actions(), two.joint_actions()]))
    assert mixed.sources is not None and [r["source"] for r in mixed.sources.records] == ["human", "heuristic"]
    assert mixed.meta.expert == "human+pcp-heuristic"
    cfg = dataclasses.replace(TINY, demos=(str(human), str(heuristic)))
    summary = run_mod.train(cfg, run_dir=tmp_path / "run")
    assert summary["iterations"] == 1
    saved = load_config(tmp_path / "run" / "config.json")
    assert saved.demos == (str(human.resolve()), str(heuristic.resolve()))


def test_files_of_different_teams_are_not_mixed(files: tuple[Path, Path], tmp_path: Path) -> None:
    human, _ = files
    other = collect_demonstrations("pcp-5x5", 60, 0, max_steps=30)  # same team, another horizon
    with pytest.raises(DatasetError, match="env_config"):
        concat_demonstrations([load_demo_files(str(human), make_env("pcp-5x5").spec), other])
