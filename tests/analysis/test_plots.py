"""Figures and results tables from run directories: grouping, alignment, the numbers in the table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from teamgail.analysis.plots import expert_levels, find_runs, group_lines, plot_results
from teamgail.analysis.stats import bootstrap_ci
from teamgail.errors import TeamGailError
from teamgail.experts.registry import THESIS_TABLE2


def _run(root: Path, env: str, variant: str, seed: int, curve: list[float], every: int = 4096, **point: str) -> Path:
    """A fake run dir as the sweep writes it: config.json, trial.json, metrics.csv (evals every row)."""
    d = root / variant / ",".join([f"env={env}", *(f"{k}={v}" for k, v in point.items())]) / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"env": env, "seed": seed, "method": "ours"}))
    info = {"spec": "t", "variant": variant, "point": {"env": env, **point}, "seed": seed}
    (d / "trial.json").write_text(json.dumps(info))
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "env_steps", "loss", "eval_mean_steps"])
        for i, v in enumerate(curve, start=1):
            w.writerow([i, i * every, 0.1, v])
            w.writerow([i + 0.5, i * every + 1, 0.1, ""])  # a non-eval row is ignored
    return d


def test_table_holds_the_across_seed_mean_and_bootstrap_ci(tmp_path: Path) -> None:
    res = tmp_path / "fig"
    curves = {0: [30.0, 20.0, 12.0], 1: [28.0, 18.0, 10.0], 2: [35.0, 25.0, 14.0, 9.0]}  # seed 2 ran further
    for seed, c in curves.items():
        _run(res, "pp-5x5", "ours", seed, c)
        _run(res, "pp-5x5", "rl", seed, [40.0, 39.0, 38.0])
    _run(res, "fc-5x5", "ours", 0, [50.0, 45.0])
    paths = plot_results(res, tmp_path / "out", n_boot=2000, seed=5)
    assert [p.name for p in paths] == ["curves.png", "results.md", "results.csv"]
    assert (tmp_path / "out" / "curves.png").stat().st_size > 10_000
    with open(tmp_path / "out" / "results.csv", newline="") as f:
        rows = {(r["env"], r["label"]): r for r in csv.DictReader(f)}
    assert set(rows) == {("pp-5x5", "ours"), ("pp-5x5", "rl"), ("fc-5x5", "ours")}
    ours = rows[("pp-5x5", "ours")]
    finals = np.array([12.0, 10.0, 14.0])  # the last evaluation all seeds reached (iteration 3)
    assert float(ours["final_mean"]) == pytest.approx(finals.mean())
    assert int(ours["env_steps"]) == 3 * 4096 and int(ours["seeds"]) == 3
    assert float(ours["expert"]) == pytest.approx(THESIS_TABLE2["pp-5x5"][0])
    # The same CI recomputed from the three final values alone: the fc-5x5 line (one seed) draws nothing,
    # so pp-5x5 ours gets the generator's first [n_boot, 3] resample indices.
    direct = bootstrap_ci(finals, np.random.default_rng(5), n_boot=2000)
    assert float(ours["ci_low"]) == pytest.approx(float(direct.low))
    assert float(ours["ci_high"]) == pytest.approx(float(direct.high))
    assert float(ours["ci_high"]) > float(ours["ci_low"])
    assert float(ours["ci_low"]) <= finals.mean() <= float(ours["ci_high"])
    md = (tmp_path / "out" / "results.md").read_text()
    assert "| pp-5x5 | ours | 12.00 |" in md


def test_labels_from_grid_points_and_methods(tmp_path: Path) -> None:
    res = tmp_path / "grid"
    _run(res, "pp-5x5", "ours", 0, [9.0], **{"ppo.lr": "0.001"})
    _run(res, "pp-5x5", "ours", 0, [9.5], **{"ppo.lr": "0.0001"})
    plain = tmp_path / "grid" / "plain" / "seed0"  # `teamgail train` output: no trial.json
    plain.mkdir(parents=True)
    (plain / "config.json").write_text(
        json.dumps({"env": "pp-5x5", "seed": 0, "method": "rl", "comm_channel": "discrete"})
    )
    (plain / "metrics.csv").write_text("iteration,env_steps,eval_mean_steps\n1,4096,11.0\n")
    labels = sorted(r.label for r in find_runs(res))
    assert labels == ["ours ppo.lr=0.0001", "ours ppo.lr=0.001", "rl (discrete)"]


def test_seeds_evaluated_at_different_steps_are_refused(tmp_path: Path) -> None:
    res = tmp_path / "bad"
    _run(res, "pp-5x5", "ours", 0, [10.0, 9.0], every=4096)
    _run(res, "pp-5x5", "ours", 1, [10.0, 9.0], every=2048)
    with pytest.raises(TeamGailError, match="different env steps"):
        group_lines(find_runs(res), np.random.default_rng(0))


def test_expert_table_and_measured_levels(tmp_path: Path) -> None:
    res = tmp_path / "table2"
    for env, mean in (("pp-5x5", 8.6), ("fc-5x5", 14.9)):
        d = res / "base" / f"env={env}" / "seed0"
        d.mkdir(parents=True)
        summary = {"env": env, "method": "expert", "seed": 0, "episodes": 2000, "mean_steps": mean, "std_steps": 2.0,
                   "sem_steps": 0.05, "success_rate": 1.0, "thesis_mean_steps": THESIS_TABLE2[env][0],
                   "thesis_std_steps": THESIS_TABLE2[env][1]}  # fmt: skip
        (d / "summary.json").write_text(json.dumps(summary))
    paths = plot_results(res, tmp_path / "out")
    md = paths[0].read_text()
    assert "| pp-5x5 | 8.600 ± 2.000 | 2000 | 8.573 ± 2.175 |" in md
    assert md.index("pp-5x5") < md.index("fc-5x5")
    assert expert_levels(res) == {"pp-5x5": 8.6, "fc-5x5": 14.9}
    with pytest.raises(TeamGailError, match="no evaluated runs"):
        plot_results(tmp_path / "out", tmp_path / "out2")


def test_cli_plot_and_sweep_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from teamgail.cli import main

    _run(tmp_path / "r", "pcp-5x5", "ours", 0, [20.0, 15.0])
    main(["plot", str(tmp_path / "r"), "--out", str(tmp_path / "o"), "--n-boot", "100"])
    assert (tmp_path / "o" / "curves.png").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text("[base]\nimitation.nope = 1\n")
    with pytest.raises(SystemExit) as exit_info:
        main(["sweep", str(bad), "--dry-run"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown field(s) nope" in err
    with pytest.raises(SystemExit):
        main(["plot", str(tmp_path / "missing")])
    assert "does not exist" in capsys.readouterr().err


def test_several_results_dirs_draw_together_and_envs_filter(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from teamgail.cli import main

    _run(tmp_path / "fig2", "pcp-5x5", "ours", 0, [20.0, 15.0])
    _run(tmp_path / "fig2", "pp-5x5", "ours", 0, [18.0, 12.0])
    _run(tmp_path / "lr", "pcp-5x5", "disc-lr-1e-3", 0, [19.0, 13.0])
    plot_results([tmp_path / "fig2", tmp_path / "lr"], tmp_path / "o", n_boot=100, envs=["pcp-5x5"])
    with open(tmp_path / "o" / "results.csv", newline="") as f:
        rows = {(r["env"], r["label"]): float(r["final_mean"]) for r in csv.DictReader(f)}
    assert rows == {("pcp-5x5", "ours"): 15.0, ("pcp-5x5", "disc-lr-1e-3"): 13.0}
    assert (tmp_path / "o" / "results.md").read_text().startswith("# fig2 + lr")
    with pytest.raises(TeamGailError, match="no evaluated runs of fc-5x5"):
        plot_results(tmp_path / "fig2", tmp_path / "o", envs=["fc-5x5"])
    with pytest.raises(SystemExit):
        main(["plot", str(tmp_path / "fig2"), str(tmp_path / "lr")])
    assert "need --out" in capsys.readouterr().err
    # --lines keeps only some legend entries
    _run(tmp_path / "fig2", "pcp-5x5", "rl", 0, [30.0, 25.0])
    out = str(tmp_path / "l")
    main(["plot", str(tmp_path / "fig2"), str(tmp_path / "lr"), "--out", out, "--lines", "ours", "disc-lr-1e-3"])
    with open(tmp_path / "l" / "results.csv", newline="") as f:
        assert {r["label"] for r in csv.DictReader(f)} == {"ours", "disc-lr-1e-3"}
    with pytest.raises(TeamGailError, match="no evaluated runs labelled nope"):
        plot_results(tmp_path / "fig2", tmp_path / "o", lines=["nope"])
