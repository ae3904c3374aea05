"""teamgail report: arms read from run files, claim verdicts from their CIs, generated blocks, and the checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teamgail.analysis import claims as claims_mod
from teamgail.analysis.claims import Arm, make_arm, verdict
from teamgail.analysis.report import Sources, render_page, report
from teamgail.cli import main
from teamgail.errors import TeamGailError


def _arm(low: float, high: float, name: str = "a") -> Arm:
    run = claims_mod.RunValue(Path(name), 0, (low + high) / 2, 1000, "before provenance", Path(name))
    return Arm(name, (run,), (low + high) / 2, low, high)


def test_lower_is_held_only_when_the_first_interval_lies_below_every_other() -> None:
    assert verdict([_arm(1, 2), _arm(3, 4), _arm(2.5, 5)], "lower") == "held"
    assert verdict([_arm(1, 3), _arm(2, 4)], "lower") == "inconclusive"
    assert verdict([_arm(5, 6), _arm(1, 2), _arm(7, 8)], "lower") == "not held"  # one other arm is below it
    assert verdict([_arm(1, 2), Arm("empty", (), float("nan"), float("nan"), float("nan"))], "lower") == "not run"


def test_similar_can_be_refuted_but_never_shown_by_overlap() -> None:
    assert verdict([_arm(1, 3), _arm(2, 4), _arm(2.5, 3.5)], "similar") == "inconclusive"
    assert verdict([_arm(1, 2), _arm(1.5, 4), _arm(3, 5)], "similar") == "not held"
    with pytest.raises(TeamGailError, match="unknown expectation"):
        verdict([_arm(1, 2), _arm(3, 4)], "higher")


def _run(
    root: Path, rel: str, seed: int, evals: list[float], final: float | None = None, done: bool = True, success=1.0
) -> Path:
    """A run directory with the files the report reads: config, metrics (evaluations), summary, final eval."""
    d = root / rel
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"env": "pp-5x5", "seed": seed, "eval_episodes": 100}))
    rows = ["iteration,env_steps,eval_mean_steps"]
    for i, v in enumerate(evals):
        rows += [f"{2 * i + 1},{100 * (2 * i + 1)},", f"{2 * i + 2},{100 * (2 * i + 2)},{v}"]
    (d / "metrics.csv").write_text("\n".join(rows) + "\n")
    if done:
        (d / "summary.json").write_text(json.dumps({"final_eval_mean_steps": evals[-1], "env_steps": 400}))
    if final is not None:
        record = {"mean_steps": final, "episodes": 1000, "success_rate": success}
        (d / "final-eval-1000.json").write_text(json.dumps(record))
    return d


def _results(tmp_path: Path) -> Path:
    res = tmp_path / "results"
    _run(res, "spec/a/env=pp-5x5/seed0", 0, [20.0, 12.0], final=11.0)
    _run(res, "spec/a/env=pp-5x5/seed1", 1, [18.0, 13.0])  # no cached final: its last logged evaluation
    _run(res, "spec/a/env=pp-5x5/seed2", 2, [19.0], done=False)  # unfinished: left out
    _run(res, "spec/b/env=pp-5x5/seed0", 0, [30.0, 25.0], final=24.0, success=0.9)
    _run(res, "spec/b/env=pp-5x5/seed1", 1, [31.0, 26.0], final=26.0, success=0.95)
    (res / "spec/b/env=pp-5x5/seed0/provenance.json").write_text(json.dumps({"git_commit": "0123456789abcdef"}))
    shared = res / "other/a/env=pp-5x5/seed0"
    shared.mkdir(parents=True)
    (shared / "shared.json").write_text(json.dumps({"same_as": "../../../../spec/a/env=pp-5x5/seed0"}))
    return res


def test_an_arm_reads_each_finished_runs_metric(tmp_path: Path) -> None:
    res = _results(tmp_path)
    arm = make_arm(res, "a", "spec/a/env=pp-5x5/seed*")
    assert [(r.seed, r.value, r.episodes) for r in arm.runs] == [(0, 11.0, 1000), (1, 13.0, 100)]
    assert arm.mean == 12.0 and 11.0 <= arm.low <= arm.high <= 13.0
    assert [r.value for r in make_arm(res, "a", "spec/a/env=pp-5x5/seed*", "first_eval").runs] == [20.0, 18.0]
    assert [r.value for r in make_arm(res, "a", "spec/a/env=pp-5x5/seed*", "eval_mean").runs] == [16.0, 15.5]
    # eval_at_N: the evaluation logged at iteration N (iterations 2 and 4 hold them); a run without one is left out
    assert [r.value for r in make_arm(res, "a", "spec/a/env=pp-5x5/seed*", "eval_at_2").runs] == [20.0, 18.0]
    assert [r.value for r in make_arm(res, "b", "spec/b/env=pp-5x5/seed*", "eval_at_4").runs] == [25.0, 26.0]
    assert not make_arm(res, "a", "spec/a/env=pp-5x5/seed*", "eval_at_3").runs
    # final_unfinished: the per cent of the 1,000 final episodes cut by the time limit; only re-evaluated runs
    unfinished = make_arm(res, "b", "spec/b/env=pp-5x5/seed*", "final_unfinished").runs
    assert [r.value for r in unfinished] == pytest.approx([10.0, 5.0]) and unfinished[0].episodes == 1000
    assert [r.seed for r in make_arm(res, "a", "spec/a/env=pp-5x5/seed*", "final_unfinished").runs] == [0]
    assert make_arm(res, "s", "other/a/env=pp-5x5/seed*").runs[0].value == 11.0  # through shared.json
    codes = [r.code for r in make_arm(res, "b", "spec/b/env=pp-5x5/seed*").runs]
    assert codes == ["0123456789ab", "before provenance"]
    assert not make_arm(res, "none", "spec/c/*/seed*").runs
    with pytest.raises(TeamGailError, match="unknown metric"):
        make_arm(res, "a", "spec/a/*/seed*", "best")
    with pytest.raises(TeamGailError, match="unknown metric"):
        make_arm(res, "a", "spec/a/*/seed*", "eval_at_x")


CLAIMS = """
[[claim]]
thesis = "§9"
figure = "fig9"
text = "a ends below b"
arms = [{ name = "a", runs = "spec/a/env=pp-5x5/seed*" }, { name = "b", runs = "spec/b/env=pp-5x5/seed*" }]
"""
SPEC = """
[[table]]
name = "t"
kind = "arms"
rows = [{ label = "a", runs = "spec/a/env=pp-5x5/seed*" }, { label = "b", runs = "spec/b/env=pp-5x5/seed*" }]
"""
PAGE = "# R\n\n<!-- report:claims -->\nold\n<!-- /report:claims -->\n\n<!-- report:t -->\n<!-- /report:t -->\nend\n"


def _sources(tmp_path: Path) -> Sources:
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "claims.toml").write_text(CLAIMS)
    (tmp_path / "studies" / "report.toml").write_text(SPEC)
    return Sources(_results(tmp_path), tmp_path / "studies" / "report.toml", tmp_path / "studies" / "claims.toml")


def test_render_fills_the_claims_and_tables_from_the_runs(tmp_path: Path) -> None:
    src = _sources(tmp_path)
    page = render_page(PAGE, src)
    assert page.startswith("# R\n\n<!-- report:claims -->\n") and page.endswith("<!-- /report:t -->\nend\n")
    (claim,) = [line for line in page.splitlines() if line.startswith("| [§9](#fig9)")]
    assert "a 12.00 [" in claim and claim.endswith("| 2 | **held** |")
    assert "1 claims: 1 held." in page
    assert "| a | 11.00, 13.00 | 12.00 [" in page
    assert "Final values: 1 on 100 episodes, 3 on 1,000 episodes" in page
    assert "before provenance (3 runs)" in page and "0123456789ab (1 run)" in page
    assert render_page(page, src) == page  # filling is idempotent
    with pytest.raises(TeamGailError, match="no table 'nope'"):
        render_page("<!-- report:nope -->\n<!-- /report:nope -->\n", src)


def test_check_fails_on_a_stale_page_and_passes_once_regenerated(tmp_path: Path, capsys) -> None:
    src = _sources(tmp_path)
    docs, readme = tmp_path / "docs", tmp_path / "README.md"
    docs.mkdir()
    (docs / "results.md").write_text(PAGE)
    readme.write_text("# readme\n")
    args = [str(src.results), "--out", str(docs)]
    with pytest.raises(SystemExit) as stop:
        main(["report", *args, "--check"])
    assert stop.value.code == 2 and "make results" in capsys.readouterr().err
    main(["report", *args, "--no-figures"])
    main(["report", *args, "--check"])
    assert "up to date" in capsys.readouterr().out
    assert report(src, docs, readme, check=True) == []


def test_probe_tables_read_the_scripts_json(tmp_path: Path) -> None:
    from teamgail.analysis.probes import action_table, channel_table

    decoded = {"r2": 0.5, "r2_seen": 0.75, "error_seen": 2.0, "chance_error_seen": 5.0}
    rows = [{"source": "run A", "messages": decoded, "positions": {**decoded, "r2": 0.25}}]
    (tmp_path / "c.json").write_text(json.dumps({"env": "pcp-10x10", "rows": rows}))
    channel = channel_table(tmp_path, {"files": ["c.json"]})
    assert "| run A | 0.50 / 0.25 | 0.75 / 0.75 | 2.00 / 2.00 (5.00) |" in channel
    team = {"team": "t", "mean_steps": 40.0, "success": 0.5, "special": 0.1, "on_target": 0.25}
    team |= {"presses_on_target_per_episode": 3.0, "on_target_at_end_predator": 1.0, "on_target_at_end_capture": 0.5}
    (tmp_path / "a.json").write_text(json.dumps({"rows": [team]}))
    table = action_table(tmp_path, {"files": ["a.json"], "classes": ["predator", "capture"]})
    assert "| t | 40.00 | 50.0 % | 10.0 % | 25.0 % | 3.00 | 1.00 | 0.50 |" in table
    with pytest.raises(TeamGailError, match="does not exist"):
        channel_table(tmp_path, {"files": ["missing.json"]})
