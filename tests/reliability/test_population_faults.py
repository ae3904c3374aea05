"""Populations under faults: a NaN member stops alone keeping its checkpoint; a kill at the start; leftover temporaries.

One member of a two-member ``train --seeds`` population gets NaN rewards in iteration 2 (they reach
its losses and, through the batched PPO step, its parameters). That member must stop with its
iteration-1 checkpoint byte for byte, the other must finish exactly as in an uninterrupted
population (the NaN does not cross members inside the batched step), and resuming the population
once the fault is gone must finish the stopped member exactly as the uninterrupted one. A population
killed while writing its members' configs (nothing trained yet) starts again with the same command,
and its resume deletes the temporaries of killed writes, as a single run's does.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import pytest
import torch
from reliability_helpers import TINY, TINY_FLAGS, assert_one_line_error, metric_values, run_cli

from teamgail.cli import main
from teamgail.experiment import population as pop
from teamgail.experiment import recorder as recorder_mod
from teamgail.experiment.health import NumericalError

FAULT_AT = 2
MEMBERS = [dataclasses.replace(TINY, seed=s) for s in (0, 1)]


def test_a_nan_member_stops_alone_and_its_checkpoint_survives(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.set_num_threads(1)
    pop.train_population(MEMBERS, tmp_path / "reference")
    saved: dict[tuple[str, int], str] = {}
    real_save, real_hooks = recorder_mod.save_checkpoint, pop._hooks

    def recording_save(path: Path, state: dict[str, Any]) -> None:
        real_save(path, state)
        if path.name == "checkpoint.pt":
            saved[(path.parent.name, int(state["iteration"]))] = hashlib.sha256(path.read_bytes()).hexdigest()

    def hooks(recorder: pop.RunRecorder) -> Any:
        found = real_hooks(recorder)
        if recorder.run_dir.name != "seed-1":
            return found
        learner = recorder.learner

        class FaultAt(dict):  # NaN rewards at iteration 2 of seed-1 only; its other iterations are untouched
            def get(self, key: str, default: Any = None) -> Any:
                if key == "reward_fn" and learner.iteration + 1 == FAULT_AT:
                    return lambda buf: buf.rewards * float("nan")
                return super().get(key, default)

        return FaultAt(found)

    monkeypatch.setattr(recorder_mod, "save_checkpoint", recording_save)
    monkeypatch.setattr(pop, "_hooks", hooks)
    out = tmp_path / "pop"
    with pytest.raises(
        NumericalError, match=r"1 of 2 members stopped \(iteration 2: .*last checkpoint \(iteration 1\)"
    ):
        pop.train_population(MEMBERS, out)
    assert [it for name, it in saved if name == "seed-1"] == [1]
    assert hashlib.sha256((out / "seed-1" / "checkpoint.pt").read_bytes()).hexdigest() == saved[("seed-1", 1)]
    assert not (out / "seed-1" / "summary.json").exists() and len(metric_values(out / "seed-1")) == FAULT_AT
    assert (out / "seed-0" / "summary.json").exists()  # the other member finished its budget
    assert metric_values(out / "seed-0") == metric_values(tmp_path / "reference" / "seed-0")

    monkeypatch.undo()  # the fault is gone: the resumed population finishes the stopped member exactly
    main(["train", "--resume", str(out), "--no-progress"])
    for name in ("seed-0", "seed-1"):
        assert metric_values(out / name) == metric_values(tmp_path / "reference" / name), name
        torch.load(out / name / "checkpoint.pt", weights_only=True)
    assert not list(out.rglob(".*.tmp"))


class _Killed(BaseException):
    """Stands for a SIGKILL: nothing after it runs, no handler sees it."""


def test_a_population_killed_as_it_starts_starts_again_and_a_resume_leaves_no_temporaries(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_write = pop.write_text

    def write_text(path: Path, text: str) -> None:
        if path.parent.name == "seed-1" and path.name == "config.json":
            raise _Killed
        real_write(path, text)

    monkeypatch.setattr(pop, "write_text", write_text)
    out = tmp_path / "pop"
    flags = [*TINY_FLAGS, "--seeds", "0,1", "--out", out]
    killed = run_cli("train", *flags)
    assert killed.rc == "EXC" and "_Killed" in killed.stderr
    monkeypatch.undo()
    assert (out / pop.INDEX).exists() and (out / "seed-0" / "config.json").exists()
    # Neither resume nor a restart could go on before: each pointed at the other.
    assert_one_line_error(run_cli("train", "--resume", out, "--no-progress"), "killed as it started", "--seeds")
    assert run_cli("train", *flags).rc == 0
    assert [len(metric_values(out / name)) for name in ("seed-0", "seed-1")] == [TINY.iterations] * 2
    assert not list(out.rglob(".*.tmp"))
    # Once a member has trained, the same command refuses as before: the population is resumed, not replaced.
    assert_one_line_error(run_cli("train", *flags), "already holds a run")
    # A resume deletes what killed writes left, also of files it does not write again (best.pt is kept as it is).
    (out / "seed-0" / ".best.pt.k1l13d0a.tmp").write_bytes(b"half a checkpoint")
    assert run_cli("train", "--resume", out, "--no-progress").rc == 0
    assert not list(out.rglob(".*.tmp"))
