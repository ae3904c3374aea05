"""experiments/metric_tails.py: means of logged metrics over a run's last N iterations, unlogged columns NaN."""

from __future__ import annotations

import math
from pathlib import Path


def test_tail_means_average_the_last_rows_and_skip_blanks(tmp_path: Path, experiment_script) -> None:
    mod = experiment_script("metric_tails")
    (tmp_path / "metrics.csv").write_text("iteration,a,b\n1,10,\n2,1,nan\n3,2,\n4,3,5\n")
    means = mod.tail_means(tmp_path, ["a", "b", "c"], last=3)
    assert means["a"] == 2.0 and means["b"] == 5.0 and math.isnan(means["c"])
    assert mod.tail_means(tmp_path, ["a"], last=100)["a"] == 4.0
