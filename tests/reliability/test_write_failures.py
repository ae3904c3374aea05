"""A full disk at any write of a run: one-line RunWriteError, the earlier checkpoint intact, resume is exact.

Every durable write of a run (config.json, provenance.json, each metrics row, each checkpoint, best.pt
at an improving evaluation, summary.json) ends in ``os.fsync``; the fake below makes the N-th one fail with ENOSPC,
for every N of a tiny run.
A real full disk (a size-limited tmpfs, failing inside ``write``) and read-only or unwritable
directories are in test_sandbox.py.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import pytest
import torch
from reliability_helpers import TINY, TINY_FLAGS, assert_one_line_error, check_run_files, metric_values, run_cli

from teamgail.experiment import run as run_mod


class FailingFsync:
    """``os.fsync`` that raises ENOSPC at call number ``fail_at`` (0: never), counts calls and names their files."""

    def __init__(self, fail_at: int) -> None:
        self.fail_at, self.calls, self.real = fail_at, 0, os.fsync
        self.names: list[str] = []

    def __call__(self, fd: int) -> None:
        self.calls += 1
        self.names.append(os.path.basename(os.readlink(f"/proc/self/fd/{fd}")))  # Linux: the fd's file
        if self.calls == self.fail_at:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.real(fd)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The uninterrupted run's metrics and how many fsyncs it makes (so every one of them is tested)."""
    torch.set_num_threads(1)
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    counter = FailingFsync(0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "fsync", counter)
        run_mod.train(TINY, run_dir=run_dir)
    evals = [float(r["eval_mean_steps"]) for r in metric_values(run_dir) if r["eval_mean_steps"] != ""]
    improving = sum(v < min(evals[:i], default=float("inf")) for i, v in enumerate(evals))
    return {"metrics": metric_values(run_dir), "writes": counter.calls, "names": counter.names, "best": improving}


def test_every_write_is_counted(reference: dict[str, Any]) -> None:
    # config.json and provenance.json, then per iteration a metrics row and a checkpoint (and best.pt
    # before them at an evaluation that beats the earlier ones: the first always does), then summary.json
    assert 1 <= reference["best"] <= 2  # evaluations at iterations 2 and 3
    assert reference["writes"] == 2 + 2 * TINY.iterations + reference["best"] + 1
    assert sum(".best.pt." in n for n in reference["names"]) == reference["best"]
    assert sum(".checkpoint.pt." in n for n in reference["names"]) == TINY.iterations


@pytest.mark.parametrize("fail_at", range(1, 1 + 2 + 2 * TINY.iterations + 2 + 1))
def test_disk_full_at_nth_write(
    fail_at: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, reference: dict[str, Any]
) -> None:
    if fail_at > reference["writes"]:
        pytest.skip(f"this torch's reference run makes {reference['writes']} writes")
    run_dir = tmp_path / "run"
    monkeypatch.setattr(os, "fsync", FailingFsync(fail_at))
    result = run_cli("train", *TINY_FLAGS, "--out", run_dir)
    monkeypatch.undo()  # space is free again
    line = assert_one_line_error(result, "No space left on device", "the run stopped")
    found = check_run_files(run_dir)
    expected = sum(".checkpoint.pt." in n for n in reference["names"][: fail_at - 1])  # checkpoints before write N
    assert found["checkpoint"] == (expected or None), (line, found)
    assert (f"last checkpoint (iteration {expected}) is intact" if expected else "no checkpoint") in line
    assert not list(run_dir.glob(".*.tmp")), "a failed atomic write removes its temp file"
    assert found["summary"] is False

    if fail_at == 1:  # config.json was never written: there is nothing to resume, the run starts again
        assert_one_line_error(run_cli("train", "--resume", run_dir), "no config.json")
        assert run_cli("train", *TINY_FLAGS, "--out", run_dir).rc == 0
    else:
        assert run_cli("train", "--resume", run_dir, "--no-progress").rc == 0
    assert metric_values(run_dir) == reference["metrics"]
    assert check_run_files(run_dir)["summary"] is True
