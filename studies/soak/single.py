"""The soak's single-run parts: a ``teamgail train`` run and a ``teamgail demos`` write, SIGKILLed and recovered."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from soak.checks import after_recovery, metrics, run_files, stray_temporaries
from soak.kill import kill_after, rerun, teamgail
from teamgail.data.dataset import Demonstrations, load_demonstrations

ITERATIONS = 6
TRAIN = ["--env", "pp-5x5", "--iterations", str(ITERATIONS), "--num-envs", "16", "--ppo.rollout-steps", "256"]
TRAIN += ["--ppo.epochs", "1", "--eval-every", "2", "--eval-episodes", "10", "--checkpoint-every", "2", "--no-progress"]
METHODS = {"rl": [], "ours": ["--method", "ours", "--imitation.demo-steps", "1000"]}
"""rl, and ours, which generates its demos inside the run directory, so that write is in the window too."""
DEMOS = ["pp-5x5", "--steps", "20000", "--seed", "3"]


def train_events(run_dir: Path) -> dict[str, Callable[[], bool]]:
    """The kill anchors of a train run: config.json written, first metrics row written; then summary.json."""
    rows = run_dir / "metrics.csv"
    return {
        "config": (run_dir / "config.json").exists,
        "row": lambda: rows.exists() and rows.read_text().count("\n") > 1,
        "summary": (run_dir / "summary.json").exists,
    }


def train_trial(work: Path, i: int, method: str, anchor: str, delay: float, reference: Any) -> dict[str, Any]:
    """Kill ``train`` ``delay`` s after ``anchor``; check its files; resume (or restart before config.json); compare."""
    run_dir = work / f"train-{i}"
    cmd = teamgail("train", *TRAIN, *METHODS[method], "--out", run_dir)
    killed, elapsed = kill_after(cmd, train_events(run_dir)[anchor], delay, work / "log.txt")
    record: dict[str, Any] = {"trial": i, "method": method, "anchor": anchor, "delay": round(delay, 3)}
    record.update(killed=killed, elapsed=round(elapsed, 3))
    try:
        record["landed"] = run_files(run_dir)
        fresh = not (run_dir / "config.json").exists()
        record["recovery"] = "restarted" if fresh else "resumed"
        rerun(cmd if fresh else teamgail("train", "--resume", run_dir, "--no-progress"))
        after_recovery(record, run_dir, {"run": metrics(run_dir)}, {"run": reference})
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    shutil.rmtree(run_dir, ignore_errors=True)
    return record


def demos_trial(work: Path, i: int, delay: float, reference: Demonstrations) -> dict[str, Any]:
    """Kill ``demos`` ``delay`` s after its first output; the output is absent or complete, the rerun the reference."""
    out = work / f"demos-{i}.h5"
    cmd = teamgail("demos", *DEMOS, "--out", out)
    log = work / "log.txt"
    killed, elapsed = kill_after(cmd, lambda: log.stat().st_size > 0, delay, log)
    record: dict[str, Any] = {"trial": i, "delay": round(delay, 3), "killed": killed, "elapsed": round(elapsed, 3)}
    try:
        if out.exists():
            load_demonstrations(out)
            record["landed"] = "after the rename (complete file)"
        else:
            temps = list(work.glob(f".{out.name}.*.tmp"))
            record["landed"] = "while writing the temp file" if temps else "before writing"
            record["recovery"] = "rerun"
            rerun(cmd)
        data = load_demonstrations(out)
        same = dataclasses.replace(data, meta=dataclasses.replace(data.meta, created=reference.meta.created))
        record["compared"] = 1
        record["differences"] = {} if same.equals(reference) else {"dataset": "arrays differ"}
        record["stray"] = [s for s in stray_temporaries(work) if s.startswith(f".{out.name}.")]
        record["loads"] = 0
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    out.unlink(missing_ok=True)
    return record
