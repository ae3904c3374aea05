"""Which logged evaluation is a run's best: the score of ``best_metric`` (fewest steps or highest team return)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from teamgail.errors import TeamGailError
from teamgail.experiment.checkpoint import load_checkpoint, save_checkpoint

METRIC_KEYS = {"steps": "eval_mean_steps", "return": "eval_mean_return"}
"""The metrics.csv (and best record) column each ``best_metric`` reads."""


def score(values: Mapping[str, Any], metric: str) -> float:
    """Lower is better: the mean steps per episode, or minus the mean team return; NaN when it was not logged."""
    raw = values.get(METRIC_KEYS[metric])
    value = float(raw) if raw not in (None, "") else math.nan
    return value if metric == "steps" else -value


def best_eval_row(rows: list[dict[str, str]], metric: str) -> dict[str, str]:
    """The row of the best logged evaluation by ``metric`` (the first of equal ones; NaN skipped; {} if none)."""
    scored = [(score(r, metric), i) for i, r in enumerate(rows) if r.get("eval_mean_steps") not in (None, "")]
    finite = [(s, i) for s, i in scored if not math.isnan(s)]
    return rows[min(finite)[1]] if finite else {}


def restore_best_file(path: Path, best_record: dict[str, Any]) -> None:
    """Rewrite ``best.pt`` from the checkpoint's record unless it already holds that iteration's policy.

    On the built-in envs a resume repeats the dropped iterations exactly, so a best.pt they wrote would
    come back anyway; a user env restarts its episodes (docs/custom_env.md), and without this the
    dropped trajectory's best.pt would outlive a resumed run that never reaches it again.
    """
    try:
        if int(load_checkpoint(path)["iteration"]) == best_record["iteration"]:
            return
    except (TeamGailError, KeyError, TypeError, ValueError):  # missing, damaged or not a best.pt: write it again
        pass
    save_checkpoint(path, best_record)
