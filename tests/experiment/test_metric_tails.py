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


def test_values_at_reads_the_rows_of_those_iterations(tmp_path: Path, experiment_script) -> None:
    mod = experiment_script("metric_tails")
    (tmp_path / "metrics.csv").write_text("iteration,a\n1.0,\n2.0,7.5\n3.0,4\n")
    got = mod.values_at(tmp_path, ["a"], [2, 3, 1, 9])
    assert got["a@2"] == 7.5 and got["a@3"] == 4.0 and math.isnan(got["a@1"]) and math.isnan(got["a@9"])


def test_window_means_average_the_rows_inside_the_inclusive_range(tmp_path: Path, experiment_script) -> None:
    mod = experiment_script("metric_tails")
    (tmp_path / "metrics.csv").write_text("iteration,a\n1.0,100\n2.0,1\n3.0,\n4.0,3\n5.0,200\n")
    assert mod.window_means(tmp_path, ["a"], 2, 4)["a"] == 2.0
    assert math.isnan(mod.window_means(tmp_path, ["a"], 6, 9)["a"])
