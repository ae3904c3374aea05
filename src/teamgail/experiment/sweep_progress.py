"""Sweep progress: one bar of PPO iterations over all trials (polled from their metrics.csv), trials as postfix.

Trials run in other processes (or in Ray workers), so the driver cannot hook their training loops;
it counts the rows of each run's ``metrics.csv`` every few seconds instead (one row per finished
iteration, including rows of an interrupted run that is being resumed).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from types import TracebackType
from typing import Any

from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig, resolve
from teamgail.experiment.shared import data_dir
from teamgail.experiment.spec import Trial
from teamgail.progress import progress_bar


def iterations_done(trials: Sequence[Trial]) -> int:
    """PPO iterations finished so far over ``trials`` (the data rows of their metrics.csv)."""
    n = 0
    for t in trials:
        try:
            with open(data_dir(t.run_dir) / "metrics.csv", "rb") as f:
                n += max(f.read().count(b"\n") - 1, 0)  # minus the header
        except (OSError, TeamGailError):  # not started yet, or a broken shared.json (the trial reports it)
            pass
    return n


def planned_iterations(trial: Trial) -> int:
    """The PPO iterations ``trial`` will run: its preset's when the spec leaves them unset (expert trials: 0)."""
    if not isinstance(trial.config, TrainConfig):
        return 0
    return resolve(trial.config).iterations or 0


class SweepProgress:
    """``with SweepProgress(trials) as p: ... p.trial_done(result)``: a tqdm bar polled every ``poll_s`` seconds."""

    def __init__(self, trials: Sequence[Trial], enabled: bool = True, desc: str = "sweep", poll_s: float = 5.0) -> None:
        self.trials = list(trials)
        self.total = sum(planned_iterations(t) for t in self.trials)
        self.done = self.failed = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._poll_s = poll_s
        start = iterations_done(self.trials) if self.total else 0
        unit = "it" if self.total else "run"
        self.bar = progress_bar(self.total or len(self.trials), desc, unit, initial=start, enabled=enabled)
        self._thread = threading.Thread(target=self._poll, daemon=True) if enabled and self.total else None
        self.refresh()

    def __getstate__(self) -> dict[str, Any]:
        # Ray Tune pickles its callbacks, and so this bar, into its experiment state: keep only the counts.
        return {"trials": self.trials, "done": self.done, "failed": self.failed}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["trials"], enabled=False)  # type: ignore[misc]  # a silent copy
        self.done, self.failed = state["done"], state["failed"]

    def __enter__(self) -> SweepProgress:
        if self._thread is not None:
            self._thread.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.refresh()
        self.bar.close()

    def trial_done(self, result: dict[str, Any]) -> None:
        """Count a finished (or failed) trial; a failure is printed above the bar."""
        with self._lock:
            self.done += 1
            if result["status"] == "failed":
                self.failed += 1
                self.bar.write(f"failed: {result['trial']}: {result['error']}")
            elif result["status"] == "busy":
                self.bar.write(f"busy, left alone: {result['trial']} (another process is training it)")
        self.refresh()

    def refresh(self) -> None:
        """Redraw with the iterations counted now."""
        n = iterations_done(self.trials) if self.total else self.done
        with self._lock:
            self.bar.n = min(n, self.bar.total)
            failed = f", {self.failed} failed" if self.failed else ""
            self.bar.set_postfix_str(f"trials {self.done}/{len(self.trials)} done{failed}", refresh=False)
            self.bar.refresh()

    def _poll(self) -> None:
        while not self._stop.wait(self._poll_s):
            self.refresh()
