"""Start a ``teamgail`` command in a fresh interpreter, time its events, or SIGKILL it a given time after one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path


def teamgail(*args: str | Path) -> list[str]:
    """The argv of ``teamgail ARGS`` in a fresh interpreter (the one running the soak)."""
    return [sys.executable, "-m", "teamgail.cli", *map(str, args)]


def _start(cmd: list[str], log: Path, group: bool = False) -> subprocess.Popen[bytes]:
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh, start_new_session=group)


def _wait_for(proc: subprocess.Popen[bytes], ready: Callable[[], bool]) -> None:
    while proc.poll() is None and not ready():
        time.sleep(0.002)


def event_times(cmd: list[str], events: dict[str, Callable[[], bool]], log: Path) -> dict[str, float]:
    """Run ``cmd`` to completion (it must succeed); when it started, each event happened (in order) and it exited."""
    t0 = time.perf_counter()
    proc, seen = _start(cmd, log), {"start": t0}
    for name, ready in events.items():
        _wait_for(proc, ready)
        seen[name] = time.perf_counter()
    if proc.wait() != 0:
        raise SystemExit(f"reference run failed: {log.read_text()[-2000:]}")
    return {**seen, "exit": time.perf_counter()}


def kill_after(
    cmd: list[str], ready: Callable[[], bool], delay: float, log: Path, group: bool = False
) -> tuple[bool, float]:
    """Start ``cmd``, SIGKILL it (``group``: its whole process group) ``delay`` s after ``ready()``.

    Whether it was still running (a real kill), and the seconds from ``ready()`` to the kill or to its exit."""
    proc = _start(cmd, log, group)
    _wait_for(proc, ready)
    t0 = time.perf_counter()
    try:
        proc.wait(timeout=delay)
        return False, time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        if group:  # the driver and its pool workers at once, as an OOM kill of the session would
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        return True, time.perf_counter() - t0


def rerun(cmd: list[str]) -> None:
    """Run ``cmd`` to completion; CalledProcessError (with its stderr) when it fails."""
    subprocess.run(cmd, check=True, capture_output=True, text=True)
