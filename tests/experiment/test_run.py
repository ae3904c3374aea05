"""Runs: the run directory, exact resume after a crash, config round trips, eval/render of a run."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from teamgail.algos.ppo import PPOConfig
from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment.checkpoint import load_checkpoint
from teamgail.experiment.config import TrainConfig, from_dict, load_config, resolve, to_dict
from teamgail.experiment.lock import RunBusyError, run_lock
from teamgail.experiment.replay import evaluate_run, render_run

TINY = TrainConfig(
    env="pcp-5x5",
    iterations=4,
    num_envs=16,
    eval_every=2,
    eval_episodes=10,
    checkpoint_every=2,
    ppo=PPOConfig(rollout_steps=256, epochs=1),
)


def _values(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """Rows without the timing columns (the only ones allowed to differ between runs)."""
    return [{k: v for k, v in r.items() if not k.startswith(run_mod.TIMING_PREFIX)} for r in rows]


def test_run_directory_contents(tmp_path: Path) -> None:
    summary = run_mod.train(TINY, run_dir=tmp_path / "r")
    d = tmp_path / "r"
    for name in ("config.json", "metrics.csv", "checkpoint.pt", "summary.json"):
        assert (d / name).is_file(), name
    assert any((d / "tb").iterdir())
    rows = run_mod.MetricsFile.read(d / "metrics.csv")
    assert [int(float(r["iteration"])) for r in rows] == [1, 2, 3, 4]
    assert [r["eval_mean_steps"] != "" for r in rows] == [False, True, False, True]
    assert summary["iterations"] == 4 and summary["env_steps"] == 4 * 256
    # The final evaluation is the last evaluated row's, and re-evaluating the saved policy on the same
    # episodes (the run's evaluation seed of iteration 4) gives the same steps per episode.
    assert summary["final_eval_mean_steps"] == float(rows[-1]["eval_mean_steps"])
    again = evaluate_run(d, episodes=TINY.eval_episodes, seed=1_000_003 * (TINY.seed + 1) + 4, greedy=TINY.eval_greedy)
    assert again.episodes == TINY.eval_episodes
    assert again.mean == pytest.approx(summary["final_eval_mean_steps"], rel=1e-9)
    # The saved config is resolved and re-runnable as is.
    saved = load_config(d / "config.json")
    assert saved == resolve(TINY)
    with pytest.raises(TeamGailError, match="already holds a run"):
        run_mod.train(TINY, run_dir=d)


def test_resume_after_crash_equals_uninterrupted(tmp_path: Path, killed_at: Callable[[int], Any]) -> None:
    full = run_mod.train(TINY, run_dir=tmp_path / "full")
    with killed_at(4):  # after the checkpoint at iteration 2 and one more row
        run_mod.train(TINY, run_dir=tmp_path / "crash")
    assert len(run_mod.MetricsFile.read(tmp_path / "crash" / "metrics.csv")) == 3
    resumed = run_mod.resume(tmp_path / "crash")
    a = _values(run_mod.MetricsFile.read(tmp_path / "full" / "metrics.csv"))
    b = _values(run_mod.MetricsFile.read(tmp_path / "crash" / "metrics.csv"))
    assert a == b
    assert resumed["final_eval_mean_steps"] == full["final_eval_mean_steps"]


def test_config_round_trip_and_bad_values() -> None:
    cfg = resolve(TINY)
    assert from_dict(TrainConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg
    with pytest.raises(TeamGailError, match="unknown field"):
        from_dict(TrainConfig, {"envv": "pp-5x5"})
    with pytest.raises(TeamGailError, match="must be an integer"):
        from_dict(TrainConfig, {"num_envs": "64"})
    with pytest.raises(TeamGailError, match="must be one of"):
        from_dict(TrainConfig, {"method": "magic"})
    with pytest.raises(TeamGailError, match="unknown env id"):
        resolve(TrainConfig(env="pp-3x3"))
    with pytest.raises(TeamGailError, match="positive"):
        resolve(TrainConfig(num_envs=0))
    with pytest.raises(TeamGailError, match="multiple of segment_length"):
        resolve(TrainConfig(num_envs=3))


def test_presets_follow_difficulty() -> None:
    easy, medium = resolve(TrainConfig(env="pp-5x5")), resolve(TrainConfig(env="fc-10x10"))
    assert (easy.model.hidden, easy.model.comm, easy.ppo.segments_per_minibatch, easy.iterations) == (
        64,
        "concat",
        8,
        500,
    )
    assert (medium.model.hidden, medium.model.comm, medium.ppo.segments_per_minibatch, medium.iterations) == (
        256,
        "attention",
        32,
        200,
    )
    # An explicit B is kept, even the easy preset's 8 on a medium env (it used to read as "unset").
    assert resolve(TrainConfig(env="fc-10x10", ppo=PPOConfig(segments_per_minibatch=8))).ppo.segments_per_minibatch == 8
    assert resolve(TrainConfig(env="pp-5x5", ppo=PPOConfig(segments_per_minibatch=32))).ppo.segments_per_minibatch == 32


def test_discrete_channel_run_and_replay(tmp_path: Path) -> None:
    import dataclasses

    cfg = dataclasses.replace(TINY, comm_channel="discrete", iterations=2)
    run_mod.train(cfg, run_dir=tmp_path / "d")
    stats = evaluate_run(tmp_path / "d", episodes=5, seed=1)
    assert stats.episodes == 5
    n = render_run(tmp_path / "d", tmp_path / "ep.gif", seed=0)
    assert n >= 2 and (tmp_path / "ep.gif").stat().st_size > 0


def test_default_run_dir_has_no_colon_for_user_env_ids() -> None:
    from teamgail.experiment.run import default_run_dir

    cfg = TrainConfig(env="my_pkg.envs:make_team", method="rl", seed=3)
    assert default_run_dir(cfg) == Path("runs") / "my_pkg.envs_make_team-rl-seed3"
    assert default_run_dir(TrainConfig(env="pp-5x5", seed=1)) == Path("runs") / "pp-5x5-rl-seed1"


def test_a_run_on_a_user_env_resumes_with_fresh_episodes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], killed_at: Callable[[int], Any]
) -> None:
    """A foreign simulator cannot be checkpointed: resume restarts its episodes but keeps everything else."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2]))
    cfg = dataclasses.replace(TINY, env="examples.speaker_listener:make_env", num_envs=4, eval_every=1)
    with killed_at(4):  # after the checkpoint at iteration 2 and one more row
        run_mod.train(cfg, run_dir=tmp_path / "crash")
    shutil.copytree(tmp_path / "crash", tmp_path / "copy")
    summary = run_mod.resume(tmp_path / "crash")
    assert "restarts the episodes" in capsys.readouterr().err
    rows = run_mod.MetricsFile.read(tmp_path / "crash" / "metrics.csv")
    assert [int(float(r["iteration"])) for r in rows] == [1, 2, 3, 4]
    assert summary["iterations"] == 4 and summary["env_steps"] == 4 * 256
    # best.pt is the best of the rows this run kept, whatever the lost iteration 3 had written
    best = load_checkpoint(tmp_path / "crash" / "best.pt")
    assert (best["iteration"], best["eval_mean_steps"]) == (
        summary["best_eval_iteration"],
        summary["best_eval_mean_steps"],
    )
    # Repeatable: the fresh episodes are seeded from the checkpoint, so resuming the same crash agrees.
    again = run_mod.resume(tmp_path / "copy")
    assert _values(run_mod.MetricsFile.read(tmp_path / "copy" / "metrics.csv")) == _values(rows)
    assert again["final_eval_mean_steps"] == summary["final_eval_mean_steps"]


def _hold_lock(run_dir: Path) -> subprocess.Popen:
    """Another process holding the run directory's lock (as a live training run does)."""
    code = "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDONLY); fcntl.flock(fd, fcntl.LOCK_EX); "
    code += "print('locked', flush=True); time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code, str(run_dir)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def test_a_run_directory_in_use_is_refused_and_free_again_when_its_process_dies(
    tmp_path: Path, killed_at: Callable[[int], Any]
) -> None:
    pytest.importorskip("fcntl")
    with killed_at(4):  # after the checkpoint at iteration 2 and one more row
        run_mod.train(TINY, run_dir=tmp_path / "crash")
    before = {p: p.read_bytes() for p in (tmp_path / "crash").rglob("*") if p.is_file()}
    proc = _hold_lock(tmp_path / "crash")
    try:
        with pytest.raises(RunBusyError, match="in use by another teamgail process"):
            run_mod.resume(tmp_path / "crash")
        (tmp_path / "fresh").mkdir()
        holder = _hold_lock(tmp_path / "fresh")
        with pytest.raises(RunBusyError):
            run_mod.train(TINY, run_dir=tmp_path / "fresh")
        holder.kill()
        holder.wait()
        assert not any((tmp_path / "fresh").iterdir())  # refused before anything was written
    finally:
        proc.kill()
        proc.wait()
    assert {p: p.read_bytes() for p in (tmp_path / "crash").rglob("*") if p.is_file()} == before
    # A second holder is refused even within one process (flock is per open file).
    with run_lock(tmp_path / "crash"), pytest.raises(RunBusyError), run_lock(tmp_path / "crash"):
        pass
    assert run_mod.resume(tmp_path / "crash")["iterations"] == TINY.iterations  # the dead holder's lock is gone
