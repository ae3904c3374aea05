"""Shared fixture of the run tests: a training run killed part-way, to resume."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from teamgail.experiment import run as run_mod
from teamgail.experiment.config import TrainConfig

Crash = Callable[[TrainConfig, Path], None]


@pytest.fixture
def crash(monkeypatch: pytest.MonkeyPatch) -> Crash:
    """``crash(cfg, run_dir)``: train ``cfg`` there and die at the 4th iteration (after checkpoint 2 and one row)."""

    def run_and_die(cfg: TrainConfig, run_dir: Path, at: int = 4) -> None:
        real = run_mod.train_iteration
        calls = {"n": 0}

        def dying(learner, *a, **kw):  # type: ignore[no-untyped-def]
            calls["n"] += 1
            if calls["n"] == at:
                raise KeyboardInterrupt("killed")
            return real(learner, *a, **kw)

        monkeypatch.setattr(run_mod, "train_iteration", dying)
        with pytest.raises(KeyboardInterrupt):
            run_mod.train(cfg, run_dir=run_dir)
        monkeypatch.setattr(run_mod, "train_iteration", real)

    return run_and_die
