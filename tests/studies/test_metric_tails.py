"""studies/metric_tails.py: means of logged metrics over a run's last N iterations, unlogged columns NaN."""

from __future__ import annotations

import math
from pathlib import Path


def test_tail_means_average_the_last_rows_and_skip_blanks(tmp_path: Path, study_script) -> None:
    mod = study_script("metric_tails")
    (tmp_path / "metrics.csv").write_text("iteration,a,b\n1,10,\n2,1,nan\n3,2,\n4,3,5\n")
    means = mod.tail_means(tmp_path, ["a", "b", "c"], last=3)
    assert means["a"] == 2.0 and means["b"] == 5.0 and math.isnan(means["c"])
    assert mod.tail_means(tmp_path, ["a"], last=100)["a"] == 4.0


def test_values_at_reads_the_rows_of_those_iterations(tmp_path: Path, study_script) -> None:
    mod = study_script("metric_tails")
    (tmp_path / "metrics.csv").write_text("iteration,a\n1.0,\n2.0,7.5\n3.0,4\n")
    got = mod.values_at(tmp_path, ["a"], [2, 3, 1, 9])
    assert got["a@2"] == 7.5 and got["a@3"] == 4.0 and math.isnan(got["a@1"]) and math.isnan(got["a@9"])


def test_window_means_average_the_rows_inside_the_inclusive_range(tmp_path: Path, study_script) -> None:
    mod = study_script("metric_tails")
    (tmp_path / "metrics.csv").write_text("iteration,a\n1.0,100\n2.0,1\n3.0,\n4.0,3\n5.0,200\n")
    assert mod.window_means(tmp_path, ["a"], 2, 4)["a"] == 2.0
    assert math.isnan(mod.window_means(tmp_path, ["a"], 6, 9)["a"])


def test_weighted_means_count_training_episodes_not_iterations(tmp_path: Path, study_script) -> None:
    mod = study_script("metric_tails")
    # Iteration 1: the one episode that finished was a success; iteration 2: 1 of 99.
    (tmp_path / "metrics.csv").write_text("iteration,episodes,success_rate,entropy\n1,1,1.0,3\n2,99,0.0101010101,1\n")
    plain = mod.window_means(tmp_path, ["success_rate", "entropy"], 1, 2)
    weighted = mod.window_means(tmp_path, ["success_rate", "entropy"], 1, 2, weighted=True)
    assert abs(plain["success_rate"] - 0.50505) < 1e-4 and abs(weighted["success_rate"] - 0.02) < 1e-6
    assert plain["entropy"] == weighted["entropy"] == 2.0  # not a per-episode column: never weighted
    assert mod.tail_means(tmp_path, ["success_rate"], 2, weighted=True) == {"success_rate": weighted["success_rate"]}
