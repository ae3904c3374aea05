"""One process per run directory: an advisory lock held while a run trains (released on exit, also on a crash)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from teamgail.errors import TeamGailError


class RunBusyError(TeamGailError):
    """Another process is training in this run directory (a second writer would corrupt it)."""


@contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the directory itself (no lock file: nothing is written, nothing goes stale).

    Two sweeps over one spec, or ``--resume`` of a run that is still going, would otherwise both
    append to its metrics and overwrite its checkpoint. The kernel drops the lock when the process
    ends however it ends, so a killed run can be resumed at once. Where ``fcntl`` does not exist
    (Windows), runs are not locked.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    try:
        fd = os.open(run_dir, os.O_RDONLY)
    except OSError:  # unreadable directory: the run's own reads and writes will say what is wrong
        fd = None
    if fd is None:
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunBusyError(
                f"run directory {run_dir} is in use by another teamgail process; wait for it to finish or stop it."
            ) from None
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock
