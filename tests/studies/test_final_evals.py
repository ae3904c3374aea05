"""studies/final_evals.py: finished sweep runs re-evaluated on many episodes, cached, tabulated against targets."""

from __future__ import annotations

import json
from pathlib import Path

from teamgail.experiment.replay import FINAL_EVAL_SEED, evaluate_run, final_eval
from teamgail.experiment.spec import load_spec
from teamgail.experiment.sweep import run_sweep

SPEC = """seeds = [0, 1]
[base]
env = "pcp-5x5"
method = "ours"
iterations = 1
num_envs = 16
eval_every = 1
eval_episodes = 5
ppo.rollout_steps = 256
ppo.epochs = 1
imitation.demo_steps = 200

[[variants]]
name = "ours"
"""


def test_final_evals_caches_each_run_and_tabulates_the_seed_mean(tmp_path: Path, study_script) -> None:
    final_evals = study_script("final_evals")

    (tmp_path / "tiny.toml").write_text(SPEC)
    res = tmp_path / "results"
    assert run_sweep(load_spec(tmp_path / "tiny.toml", results=res), workers=1, progress=False)["counts"] == {
        "finished": 2
    }
    runs = sorted(res.glob("tiny/*/*/seed*"))
    assert len(runs) == 2

    text = final_evals.table(res, None, 12)
    records = [json.loads((r / "final-eval-12.json").read_text()) for r in runs]
    assert [r["episodes"] for r in records] == [12, 12]
    # The cached figure is the run's checkpoint evaluated with the fixed evaluation seed.
    assert records[0]["mean_steps"] == evaluate_run(runs[0], 12, FINAL_EVAL_SEED).mean
    mean = (records[0]["mean_steps"] + records[1]["mean_steps"]) / 2
    (row,) = [line for line in text.splitlines() if line.startswith("| tiny |")]
    assert f"| {mean:.2f} ± " in row and "(n=2)" in row and "≤ 11.6" in row
    assert row.endswith("| yes |") == (mean <= 1.2 * 9.677)

    for r in runs:  # without the checkpoints, the cached figures still give the same table
        (r / "checkpoint.pt").unlink()
    assert final_evals.table(res, None, 12) == text
    assert final_evals.table(res, ["other"], 12).count("\n") == 1  # header only
    # Asked for the cache only, a run without one is None rather than evaluated.
    assert final_eval(runs[0], 13, compute=False) is None and not (runs[0] / "final-eval-13.json").exists()
