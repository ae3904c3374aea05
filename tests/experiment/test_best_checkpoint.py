"""best.pt: the policy at the run's best logged evaluation, kept across resumes and loadable by eval/render."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.experiment import recorder as recorder_mod
from teamgail.experiment import run as run_mod
from teamgail.experiment.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.replay import evaluate_run, load_run_policy

TINY = TrainConfig(
    env="pcp-5x5", iterations=2, num_envs=16, eval_every=1, eval_episodes=4, ppo=PPOConfig(rollout_steps=256, epochs=1)
)

EVALS = [30.0, 12.5, 18.0, 12.5, 9.0, 20.0]
"""Scripted evaluations, one per iteration: the best is 9.0 at iteration 5; 12.5 ties at 2 and 4."""


@pytest.fixture
def scripted_evals(monkeypatch: pytest.MonkeyPatch) -> dict[int, torch.Tensor]:
    """Every iteration evaluates to ``EVALS[it - 1]``; returns {iteration: a copy of a policy weight then}."""
    weights: dict[int, torch.Tensor] = {}

    def fake_evaluate(cfg: Any, learner: Any, it: int) -> dict[str, float]:
        weights[it] = next(learner.policy.parameters()).detach().clone()
        return {"eval_mean_steps": EVALS[it - 1], "eval_std_steps": 0.0, "eval_success_rate": 1.0}

    monkeypatch.setattr(recorder_mod, "evaluate", fake_evaluate)
    return weights


CFG = dataclasses.replace(TINY, iterations=len(EVALS), eval_every=1, checkpoint_every=2)


def _best(run_dir: Path) -> dict[str, Any]:
    return load_checkpoint(run_dir / "best.pt")


def test_best_pt_holds_the_policy_of_the_lowest_evaluation(tmp_path: Path, scripted_evals: dict) -> None:
    summary = run_mod.train(CFG, run_dir=tmp_path / "r")
    best = _best(tmp_path / "r")
    assert best["kind"] == "best" and best["iteration"] == 5 and best["eval_mean_steps"] == 9.0
    assert best["env_steps"] == 5 * CFG.ppo.rollout_steps
    keys = {"format", "version", "kind", "iteration", "env_steps", "eval_mean_steps", "eval_mean_return", "policy"}
    assert set(best) == keys
    first = next(iter(best["policy"].values()))
    assert torch.equal(first, scripted_evals[5]) and not torch.equal(first, scripted_evals[6])
    assert summary["best_eval_mean_steps"] == 9.0 and summary["best_eval_iteration"] == 5
    # The latest checkpoint is the last iteration's policy, not the best one.
    policy, _ = load_run_policy(tmp_path / "r", "latest")
    assert torch.equal(next(policy.parameters()).detach(), scripted_evals[6])
    policy, _ = load_run_policy(tmp_path / "r", "best")
    assert torch.equal(next(policy.parameters()).detach(), scripted_evals[5])


def test_ties_keep_the_earliest_evaluation(tmp_path: Path, scripted_evals: dict) -> None:
    cfg = dataclasses.replace(CFG, iterations=4)  # evaluations 30, 12.5, 18, 12.5
    summary = run_mod.train(cfg, run_dir=tmp_path / "r")
    assert _best(tmp_path / "r")["iteration"] == 2 and summary["best_eval_iteration"] == 2


def test_a_resumed_run_keeps_the_best_of_the_iterations_before_the_crash(
    tmp_path: Path, scripted_evals: dict, killed_at: Callable[[int], Any]
) -> None:
    # Killed during iteration 6: checkpoint at 4, best.pt written at 5 (9.0), metrics rows 1..5. The resume
    # drops row 5 and repeats iteration 5 (a resumed run is exact), so best.pt ends at 5 again, never at 6.
    with killed_at(6):
        run_mod.train(CFG, run_dir=tmp_path / "r")
    assert _best(tmp_path / "r")["iteration"] == 5
    run_mod.resume(tmp_path / "r")
    assert _best(tmp_path / "r")["iteration"] == 5
    # Killed during iteration 5: the best so far (12.5 at 2) survives the resume and is then beaten at 5.
    with killed_at(5):
        run_mod.train(CFG, run_dir=tmp_path / "s")
    assert _best(tmp_path / "s")["iteration"] == 2
    run_mod.resume(tmp_path / "s")
    assert _best(tmp_path / "s")["iteration"] == 5
    assert torch.equal(next(iter(_best(tmp_path / "s")["policy"].values())), scripted_evals[5])


def test_best_eval_on_fresh_episodes_loads_the_best_policy(tmp_path: Path) -> None:
    run_mod.train(TINY, run_dir=tmp_path / "r")
    stats = evaluate_run(tmp_path / "r", episodes=4, seed=3, checkpoint="best")
    assert stats.episodes == 4 and math.isfinite(stats.mean)


def test_a_run_without_best_pt_says_so(tmp_path: Path) -> None:
    run_mod.train(TINY, run_dir=tmp_path / "r")
    (tmp_path / "r" / "best.pt").unlink()
    with pytest.raises(CheckpointError, match=r"has no best\.pt"):
        load_run_policy(tmp_path / "r", "best")


def test_a_resume_that_does_not_repeat_the_dropped_best_restores_the_kept_one(
    tmp_path: Path, scripted_evals: dict, killed_at: Callable[[int], Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Killed during iteration 6: checkpoint at 4, best.pt written at 5 (9.0) by iterations the resume drops.
    with killed_at(6):
        run_mod.train(CFG, run_dir=tmp_path / "r")
    assert _best(tmp_path / "r")["iteration"] == 5
    kept = scripted_evals[2].clone()  # the policy of the best kept evaluation, 12.5 at iteration 2
    # A user env restarts its episodes on resume, so the repeated iterations differ: here 5 scores 20.0.
    monkeypatch.setitem(globals(), "EVALS", [30.0, 12.5, 18.0, 12.5, 20.0, 20.0])
    summary = run_mod.resume(tmp_path / "r")
    best = _best(tmp_path / "r")
    assert best["iteration"] == 2 and best["eval_mean_steps"] == 12.5
    assert torch.equal(next(iter(best["policy"].values())), kept)
    assert summary["best_eval_iteration"] == 2  # summary.json and best.pt tell the same story


def test_a_resume_rewrites_a_deleted_best_pt_from_the_checkpoint(
    tmp_path: Path, scripted_evals: dict, killed_at: Callable[[int], Any]
) -> None:
    with killed_at(4):  # checkpoint at 2 holds the best so far (12.5 at 2); the resume then beats it at 5
        run_mod.train(CFG, run_dir=tmp_path / "r")
    (tmp_path / "r" / "best.pt").unlink()
    saved = load_checkpoint(tmp_path / "r" / "checkpoint.pt")["best"]
    assert saved["iteration"] == 2 and saved["eval_mean_steps"] == 12.5
    with killed_at(1):  # the resume dies in its first iteration: best.pt is back before any training
        run_mod.resume(tmp_path / "r")
    assert _best(tmp_path / "r")["iteration"] == 2
    save_checkpoint(tmp_path / "r" / "best.pt", {"format": "teamgail-checkpoint", "version": 1})  # no record in it
    with killed_at(1):
        run_mod.resume(tmp_path / "r")
    assert _best(tmp_path / "r")["iteration"] == 2


def test_a_checkpoint_whose_best_policy_does_not_fit_is_refused(
    tmp_path: Path, killed_at: Callable[[int], Any]
) -> None:
    cfg = dataclasses.replace(CFG, iterations=4)
    with killed_at(4):
        run_mod.train(cfg, run_dir=tmp_path / "r")
    path = tmp_path / "r" / "checkpoint.pt"
    state = load_checkpoint(path)
    state["best"]["policy"] = {"not.a.weight": torch.zeros(3)}
    save_checkpoint(path, state)
    with pytest.raises(CheckpointError, match="best policy does not match"):
        run_mod.resume(tmp_path / "r")


RETURNS = [-5.0, -1.0, -3.0, 2.0, -4.0, 0.0]
"""Scripted team returns beside EVALS: the highest, 2.0, is at iteration 4 (fewest steps: 9.0 at 5)."""


def test_best_metric_return_keeps_the_highest_team_return(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def fake_evaluate(cfg: Any, learner: Any, it: int) -> dict[str, float]:
        steps = {"eval_mean_steps": EVALS[it - 1], "eval_std_steps": 0.0, "eval_success_rate": 1.0}
        return {**steps, "eval_mean_return": RETURNS[it - 1]}

    monkeypatch.setattr(recorder_mod, "evaluate", fake_evaluate)
    summary = run_mod.train(dataclasses.replace(CFG, best_metric="return"), run_dir=tmp_path / "r")
    best = _best(tmp_path / "r")
    assert best["iteration"] == 4 and best["eval_mean_return"] == 2.0 and best["eval_mean_steps"] == 12.5
    assert summary["best_metric"] == "return" and summary["best_eval_iteration"] == 4
    assert summary["best_eval_mean_return"] == 2.0 and summary["final_eval_mean_return"] == 0.0
    summary = run_mod.train(CFG, run_dir=tmp_path / "s")  # the thesis envs' default: fewest steps
    assert summary["best_metric"] == "steps" and _best(tmp_path / "s")["iteration"] == 5


def test_best_metric_auto_is_steps_on_thesis_envs_and_return_on_user_envs() -> None:
    from teamgail.experiment.config import resolve

    assert resolve(TrainConfig(env="pp-5x5")).best_metric == "steps"
    assert resolve(TrainConfig(env="examples.speaker_listener:make_env")).best_metric == "return"
    assert resolve(TrainConfig(env="examples.speaker_listener:make_env", best_metric="steps")).best_metric == "steps"


def test_real_evaluations_log_the_team_return(tmp_path: Path) -> None:
    run_mod.train(TINY, run_dir=tmp_path / "r")
    rows = run_mod.MetricsFile.read(tmp_path / "r" / "metrics.csv")
    assert all(math.isfinite(float(r["eval_mean_return"])) for r in rows)  # eval_every 1: every row evaluated
