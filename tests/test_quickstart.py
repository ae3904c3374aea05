"""The quickstart (`make run`) end to end on a tiny budget: report, curve, GIFs; a rerun resumes."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from teamgail.experiment.replay import evaluate_run
from teamgail.experts.registry import table2_verdict
from teamgail.showcase import QUICKSTART_ENV, run_quickstart


def test_quickstart_writes_the_report_its_figures_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "qs"
    report = run_quickstart(out, iterations=1, episodes=12, steps=300, compile=False)
    first = capsys.readouterr().out
    assert "already done" not in first
    text = report.read_text()
    expert = json.loads((out / "quickstart.json").read_text())["stages"]["expert"]["result"]["expert"]
    lengths = np.array(expert["lengths"])
    verdict = table2_verdict(QUICKSTART_ENV, lengths.mean(), lengths.std())  # the expert's verdict is said
    assert verdict in first and verdict in text and "Table 2" in verdict
    for row in ("| learned team (ours) |", "| expert heuristic |", "| random team |", "| thesis Table 2 expert |"):
        assert row in text
    # Each row is its team's recorded evaluation, and the learned team's record is what evaluating the
    # saved run again on the same episodes gives.
    stages = json.loads((out / "quickstart.json").read_text())["stages"]
    records = {
        "learned team (ours)": stages["learned"]["result"],
        "expert heuristic": stages["expert"]["result"]["expert"],
        "random team": stages["expert"]["result"]["random"],
    }
    for name, record in records.items():
        n, success = np.array(record["lengths"]), np.mean(record["success"])
        assert n.size == 12
        assert f"| {name} | {n.mean():.2f} ± {n.std():.2f} | {success:.1%} | 12 |" in text, name
    again = evaluate_run(out / "run-ours", 12, 3)  # the quickstart evaluates with seed + 3
    assert again.lengths.tolist() == records["learned team (ours)"]["lengths"]
    for name in ("learning-curve.png", f"learned-{QUICKSTART_ENV}.gif", f"expert-{QUICKSTART_ENV}.gif"):
        assert f"({name})" in text and (out / name).stat().st_size > 0
    frames = iio.imread(out / f"learned-{QUICKSTART_ENV}.gif", index=None)
    assert frames.ndim == 4 and frames.shape[0] >= 2  # an episode: the start and at least one step
    assert iio.imread(out / "learning-curve.png").ndim == 3
    summary = json.loads((out / "run-ours" / "summary.json").read_text())
    assert summary["iterations"] == 1

    mtime = (out / "run-ours" / "checkpoint.pt").stat().st_mtime_ns
    run_quickstart(out, iterations=1, episodes=12, steps=300, compile=False)  # rerunning resumes: nothing is retrained
    assert (out / "run-ours" / "checkpoint.pt").stat().st_mtime_ns == mtime
    again = capsys.readouterr().out
    assert again.count("already done") == 5 and verdict in again  # every stage says it is done, not redone
    assert report.read_text() == text  # the first run's wall time stays

    # a larger budget trains on from the finished run
    run_quickstart(out, iterations=2, episodes=12, steps=300, compile=False)
    assert "[3/5] training" in capsys.readouterr().out
    assert json.loads((out / "run-ours" / "summary.json").read_text())["iterations"] == 2
    assert "Budget: 2 PPO iterations" in report.read_text()
