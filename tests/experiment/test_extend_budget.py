"""``train --resume RUN --iterations N``: a finished or killed run continues to a larger budget, exactly."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from teamgail.algos.ppo import PPOConfig
from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import TrainConfig, load_config

TINY = TrainConfig(
    env="pcp-5x5",
    iterations=4,
    num_envs=16,
    eval_every=2,
    eval_episodes=10,
    checkpoint_every=2,
    ppo=PPOConfig(rollout_steps=256, epochs=1),
)


def _values(run_dir: Path) -> list[dict[str, str]]:
    rows = run_mod.MetricsFile.read(run_dir / "metrics.csv")
    return [{k: v for k, v in r.items() if not k.startswith(run_mod.TIMING_PREFIX)} for r in rows]


def test_a_finished_run_extended_equals_one_run_with_the_larger_budget(tmp_path: Path) -> None:
    run_mod.train(TINY, run_dir=tmp_path / "full")
    run_mod.train(dataclasses.replace(TINY, iterations=2), run_dir=tmp_path / "short")
    summary = run_mod.resume(tmp_path / "short", iterations=4)
    assert summary["iterations"] == 4
    assert load_config(tmp_path / "short" / "config.json").iterations == 4  # a later plain resume keeps it
    assert _values(tmp_path / "short") == _values(tmp_path / "full")
    assert json.loads((tmp_path / "short" / "summary.json").read_text())["iterations"] == 4


def test_a_killed_run_takes_a_larger_budget_too(tmp_path: Path, killed_at: Callable[[int], Any]) -> None:
    with killed_at(2):
        run_mod.train(dataclasses.replace(TINY, iterations=2), run_dir=tmp_path / "r")
    assert run_mod.resume(tmp_path / "r", iterations=4)["iterations"] == 4


def test_a_budget_below_the_iterations_run_is_refused_and_nothing_changes(tmp_path: Path) -> None:
    run_mod.train(TINY, run_dir=tmp_path / "r")
    before = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir() if p.is_file()}
    for bad, words in ((3, "below the 4 iterations"), (0, "positive")):
        with pytest.raises(TeamGailError, match=words):
            run_mod.resume(tmp_path / "r", iterations=bad)
    assert {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir() if p.is_file()} == before
