"""provenance.json: written when a run or a population member is created; git's absence is recorded, not fatal."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy
import pytest
import torch

from teamgail import __version__
from teamgail.algos.ppo import PPOConfig
from teamgail.experiment import provenance
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.population import train_population
from teamgail.experiment.run import train

ONE = TrainConfig(
    env="pp-5x5",
    iterations=1,
    num_envs=8,
    eval_every=1,
    eval_episodes=2,
    checkpoint_every=1,
    ppo=PPOConfig(rollout_steps=64, epochs=1),
)
KEYS = {"teamgail_version", "git_commit", "git_dirty", "python", "torch", "numpy", "device", "compile", "cpu"}


def _git_head() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def test_a_run_records_its_code_libraries_and_machine(tmp_path: Path) -> None:
    train(ONE, run_dir=tmp_path / "r")
    record = json.loads((tmp_path / "r" / provenance.PROVENANCE_FILE).read_text())
    assert set(record) >= KEYS
    assert record["teamgail_version"] == __version__
    assert record["torch"] == torch.__version__ and record["numpy"] == numpy.__version__
    assert record["device"] == "cpu" and record["compile"] is False
    assert record["cpu"]
    head = _git_head()
    assert record["git_commit"] == head
    assert (record["git_dirty"] is None) == (head is None)


def test_every_population_member_records_provenance(tmp_path: Path) -> None:
    configs = [dataclasses.replace(ONE, seed=s) for s in (0, 1)]
    train_population(configs, tmp_path / "pop")
    for s in (0, 1):
        record = json.loads((tmp_path / "pop" / f"seed-{s}" / provenance.PROVENANCE_FILE).read_text())
        assert set(record) >= KEYS


def test_without_git_the_commit_is_null_and_nothing_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_git(*args: object, **kwargs: object) -> None:
        raise FileNotFoundError("git")

    monkeypatch.setattr(provenance.subprocess, "run", no_git)
    record = provenance.collect("cpu", True)
    assert record["git_commit"] is None and record["git_dirty"] is None
    assert record["compile"] is True
