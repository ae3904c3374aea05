"""Crash safety and determinism across processes: SIGKILLed `train` and `demos` leave only loadable files.

Three processes run together: an uninterrupted `teamgail train` in a fresh interpreter (the
reference; this test process then repeats the run, so determinism is checked across two
processes), and two children forked from this process (no 2-3 s interpreter start) that run the
CLI in process: a `train` SIGKILLed at a random moment after its k-th iteration and a `demos`
SIGKILLed while it writes its file (held open mid-write, so the kill lands there however fast the
machine writes). studies/crash_soak.py repeats the kills 20 times each, on
fresh interpreters, at random moments of the whole process lifetime.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from reliability_helpers import TINY_FLAGS, assert_one_line_error, check_run_files, metric_values, run_cli

from teamgail.data import dataset as dataset_mod
from teamgail.data.dataset import load_demonstrations
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import load_config

# The last value wins. 8 iterations leave 6 after the kill's k-th row (k ≤ 2): on a fast idle machine 2
# iterations took less than the kill's delay (≤ 0.2 s), so a 4-iteration run could finish before the kill.
FLAGS = [*TINY_FLAGS, "--iterations", "8"]
DEMO_STEPS = 3000


def _spawn(root: Path, name: str, *args: str) -> subprocess.Popen[bytes]:
    """``teamgail ARGS`` in a fresh interpreter, output to files (a full pipe would block the child)."""
    out = open(root / f"{name}.out", "wb")  # noqa: SIM115 - closed by the fixture
    return subprocess.Popen([sys.executable, "-m", "teamgail.cli", *args], stdout=out, stderr=subprocess.STDOUT)


def _fork_cli(log: Path, *argv: str, setup: Callable[[], None] | None = None) -> int:
    """Fork a child that runs ``teamgail ARGV`` in process (torch already imported) and exits; returns its pid.

    ``setup`` runs in the child first (a patch there leaves this process untouched).
    """
    pid = os.fork()
    if pid == 0:  # child: never return into pytest
        code = 1
        try:
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            if setup is not None:
                setup()
            code = 0 if run_cli(*argv).rc == 0 else 1
        finally:
            os._exit(code)
    return pid


class _Child:
    """A forked child with Popen's ``poll``/``wait`` (exit code, or -signal like Popen)."""

    def __init__(self, pid: int) -> None:
        self.pid, self.returncode = pid, None

    def _status(self, flags: int) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, flags)
            if pid:
                self.returncode = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        return self.returncode

    def poll(self) -> int | None:
        return self._status(os.WNOHANG)

    def wait(self, timeout: float) -> int | None:
        deadline = time.monotonic() + timeout
        while self.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.returncode


def _stall_demo_writes() -> None:
    """Hold the HDF5 temp file open, its datasets written but the file not closed, for 120 s.

    Without it the kill races the write: on an idle fast machine the 3000-step file was written and
    renamed before the 1 ms poll saw its temp file (exit 0, killed_running False).
    """
    write = dataset_mod._write

    def stalled(f: Any, d: Any) -> None:
        write(f, d)
        time.sleep(120)

    dataset_mod._write = stalled


def _kill_when(proc: _Child, ready: Any, delay: float, log: dict[str, Any]) -> None:
    """SIGKILL ``proc`` ``delay`` seconds after ``ready()`` first holds (unless it exits before)."""
    while proc.poll() is None and not ready():
        time.sleep(0.001)
    time.sleep(delay)
    log["killed_running"] = proc.poll() is None
    if log["killed_running"]:
        os.kill(proc.pid, signal.SIGKILL)


def _rows(path: Path) -> int:
    try:
        return max(path.read_text().count("\n") - 1, 0)
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def crashed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("crash")
    rng = random.Random(7)
    k, delay = rng.choice([1, 2]), rng.uniform(0.0, 0.2)
    torch.set_num_threads(1)
    procs: dict[str, Any] = {
        "a": _spawn(root, "a", "train", *FLAGS, "--out", str(root / "a")),
    }
    procs["killed"] = _Child(_fork_cli(root / "killed.out", "train", *FLAGS, "--out", str(root / "killed")))
    demos = ("demos", "pp-5x5", "--out", str(root / "d.h5"), "--steps", str(DEMO_STEPS))
    procs["demos"] = _Child(_fork_cli(root / "demos.out", *demos, setup=_stall_demo_writes))
    logs: dict[str, dict[str, Any]] = {"killed": {"k": k, "delay": delay}, "demos": {}}
    killers = [
        threading.Thread(
            target=_kill_when,
            args=(procs["killed"], lambda: _rows(root / "killed" / "metrics.csv") >= k, delay, logs["killed"]),
        ),
        # the moment the atomic temp file appears: the child is then writing or holding open the HDF5 file
        threading.Thread(
            target=_kill_when, args=(procs["demos"], lambda: any(root.glob(".d.h5.*.tmp")), 0.0, logs["demos"])
        ),
    ]
    for t in killers:
        t.start()
    for t in killers:
        t.join(timeout=120)
    codes = {name: p.wait(timeout=120) for name, p in procs.items()}
    return {"root": root, "codes": codes, "logs": logs}


def test_same_config_and_seed_give_identical_metrics_in_separate_processes(crashed: dict[str, Any]) -> None:
    root, codes = crashed["root"], crashed["codes"]
    assert codes["a"] == 0, (root / "a.out").read_text()
    a = metric_values(root / "a")
    assert len(a) == 8 and all(r["eval_mean_steps"] for r in a[1::2])
    # the same run in this process (which has run other tests before), from the saved config
    run_mod.train(load_config(root / "a" / "config.json"), run_dir=root / "here")
    assert metric_values(root / "here") == a


def test_sigkilled_train_leaves_loadable_files_and_resumes_to_identical_metrics(crashed: dict[str, Any]) -> None:
    root, log = crashed["root"], crashed["logs"]["killed"]
    assert log["killed_running"] and crashed["codes"]["killed"] == -signal.SIGKILL, (log, crashed["codes"])
    found = check_run_files(root / "killed")
    assert found["summary"] is False and found["rows"] >= log["k"], found
    assert run_cli("train", "--resume", root / "killed", "--no-progress").rc == 0
    assert metric_values(root / "killed") == metric_values(root / "a")
    assert check_run_files(root / "killed")["summary"] is True
    assert not list((root / "killed").glob(".*.tmp")), "resume removes the temp files of interrupted writes"


def test_sigkilled_demos_leaves_no_partial_file(crashed: dict[str, Any]) -> None:
    root, log = crashed["root"], crashed["logs"]["demos"]
    assert log["killed_running"] and crashed["codes"]["demos"] == -signal.SIGKILL, (root / "demos.out").read_text()
    out = root / "d.h5"
    assert not out.exists(), "killed while writing: the target is never created half-written"
    assert list(root.glob(".d.h5.*.tmp")), "the kill landed while the temp file was being written"
    # the command simply runs again; a temp file from the killed process is no obstacle
    assert run_cli("demos", "pp-5x5", "--out", out, "--steps", str(DEMO_STEPS)).rc == 0
    assert load_demonstrations(out).num_steps >= DEMO_STEPS
    assert_one_line_error(run_cli("demos", "pp-5x5", "--out", out, "--steps", "10"), "--force")
