"""Shared pieces of the reliability tests: a tiny run, the in-process CLI, file snapshots and run-directory checks."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import traceback
from dataclasses import dataclass
from pathlib import Path

from teamgail.algos.ppo import PPOConfig
from teamgail.experiment.checkpoint import load_checkpoint
from teamgail.experiment.config import TrainConfig, load_config
from teamgail.experiment.run import TIMING_PREFIX, MetricsFile

TINY = TrainConfig(
    env="pp-5x5",
    iterations=3,
    num_envs=16,
    eval_every=2,
    eval_episodes=5,
    checkpoint_every=1,
    ppo=PPOConfig(rollout_steps=256, epochs=1),
)
"""About 0.4 s in process on one core: 3 iterations, a checkpoint after each, evaluations at 2 and 3."""

TINY_FLAGS = [
    "--env", "pp-5x5", "--iterations", "3", "--num-envs", "16", "--eval-every", "2", "--eval-episodes", "5",
    "--checkpoint-every", "1", "--ppo.rollout-steps", "256", "--ppo.epochs", "1", "--no-progress",
]  # fmt: skip
"""``teamgail train`` flags of the same run as ``TINY``."""


@dataclass
class CliResult:
    """Exit status and captured output of one in-process ``teamgail`` call."""

    rc: int | str
    stdout: str
    stderr: str

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]


def run_cli(*argv: str | Path) -> CliResult:
    """``teamgail ARGV`` in this process (no 2 s interpreter start); an escaped exception is rc 'EXC'."""
    from teamgail import cli

    out, err = io.StringIO(), io.StringIO()
    rc: int | str = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            cli.main([str(a) for a in argv])
    except SystemExit as exit_:
        rc = exit_.code if isinstance(exit_.code, int) else 1
    except BaseException:
        rc = "EXC"
        err.write(traceback.format_exc())
    return CliResult(rc, out.getvalue(), err.getvalue())


def assert_one_line_error(result: CliResult, *needles: str) -> str:
    """Exit 2, no traceback, exactly one stderr line 'teamgail: error: ...' containing every needle."""
    assert result.rc == 2, f"rc {result.rc}: {result.stderr}"
    assert "Traceback" not in result.stderr, result.stderr
    assert len(result.lines) == 1 and result.lines[0].startswith("teamgail: error: "), result.stderr
    for needle in needles:
        assert needle in result.lines[0], result.lines[0]
    return result.lines[0]


def snapshot(root: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under ``root`` (directories as 'dir')."""
    out = {}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def metric_values(run_dir: Path) -> list[dict[str, str]]:
    """metrics.csv rows without the timing columns (the only ones allowed to differ between runs)."""
    rows = MetricsFile.read(run_dir / "metrics.csv")
    return [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIX)} for r in rows]


def check_run_files(run_dir: Path) -> dict[str, object]:
    """Every file of a (possibly killed) run directory loads or is absent; returns what was found.

    The checkpoint loads (CRC-checked, weights only), metrics.csv parses into complete rows numbered
    1..k with one fixed header, summary.json and config.json parse. Raises AssertionError otherwise.
    """
    found: dict[str, object] = {"checkpoint": None, "rows": 0, "summary": False}
    if (run_dir / "config.json").exists():
        load_config(run_dir / "config.json")
    if (run_dir / "checkpoint.pt").exists():
        found["checkpoint"] = int(load_checkpoint(run_dir / "checkpoint.pt")["iteration"])
    if (run_dir / "best.pt").exists():
        found["best"] = int(load_checkpoint(run_dir / "best.pt")["iteration"])
    metrics = run_dir / "metrics.csv"
    if metrics.exists():
        rows = MetricsFile.read(metrics)
        assert [int(float(r["iteration"])) for r in rows] == list(range(1, len(rows) + 1)), rows
        text = metrics.read_text()
        # every complete line after the header is a row; only text after the last line end may be torn
        assert len(rows) == max(text.count("\n") - 1, 0), text
        found["rows"] = len(rows)
        if found["checkpoint"] is not None:  # a row is appended before its iteration's checkpoint is saved
            assert len(rows) >= found["checkpoint"], (rows, found)
    if (run_dir / "summary.json").exists():
        json.loads((run_dir / "summary.json").read_text())
        found["summary"] = True
    return found
