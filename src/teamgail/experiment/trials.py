"""One trial of a sweep: run, resume or skip it (a failure is recorded, never raised), and packing into populations.

``run_trial`` runs one trial; ``pack`` groups new train trials that can share one batched model and
``run_group`` runs such a group as one population. Every backend (the local pool in
experiment.sweep, Ray Tune in experiment.sweep_ray) runs ``run_group``.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from teamgail.atomic import write_text
from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.lock import RunBusyError
from teamgail.experiment.shared import SHARED_FILE, data_dir, find_shared, link, same_config
from teamgail.experiment.spec import ExpertTrialConfig, Trial

ResultFn = Callable[[dict[str, Any]], None]
"""Called in the driver with each trial's result row as it arrives."""


def run_trial(trial: Trial) -> dict[str, Any]:
    """Run, resume or skip one trial; never raises for a failing run (recorded in error.txt and the result)."""
    t0 = time.perf_counter()
    d = trial.run_dir
    try:
        status = trial.status()
        source = reusable_run(trial) if status == "new" else None
        if source is not None:  # the same run exists in a reused spec: stand on it, finished or not
            link(d, source)
            _write_trial_info(trial)  # its own label in the figures, even if the run is done
            status = trial.status()
        if status != "new" and trial.kind == "train":
            _check_saved_config(trial)
        if status == "done":
            return result_row(trial, "skipped", t0, json.loads((data_dir(d) / "summary.json").read_text()))
        _write_trial_info(trial)
        summary = _execute(trial, status)
    except RunBusyError as err:  # another sweep (or train --resume) is running it: leave it alone
        return result_row(trial, "busy", t0, error=str(err))
    except Exception as err:  # a failing trial is recorded and the sweep goes on (KeyboardInterrupt is not caught)
        d.mkdir(parents=True, exist_ok=True)
        write_text(d / "error.txt", traceback.format_exc())
        return result_row(trial, "failed", t0, error=f"{type(err).__name__}: {err}")
    (d / "error.txt").unlink(missing_ok=True)
    return result_row(trial, "finished", t0, summary)


def pack(trials: Sequence[Trial], size: int) -> list[list[Trial]]:
    """Groups of at most ``size`` new train trials that can share one batched model, in queue order; the rest alone.

    Trials pack when their resolved configs differ only in what a population lets members differ in
    (seed, rates, loss weights; ``population.population_key``). Interrupted, shared or expert trials
    run alone (an interrupted member resumes as its own run, exactly).
    """
    if size < 1:
        raise TeamGailError(f"--population-size must be a positive integer, got {size}.")
    if size == 1:
        return [[t] for t in trials]
    from teamgail.experiment.config import resolve
    from teamgail.experiment.population import population_key

    groups: list[list[Trial]] = []
    open_groups: dict[str, list[Trial]] = {}
    for t in trials:
        packable = isinstance(t.config, TrainConfig) and _is_new(t) and reusable_run(t) is None
        if not packable:
            groups.append([t])
            continue
        assert isinstance(t.config, TrainConfig)
        key = population_key(resolve(t.config))
        group = open_groups.get(key)
        if group is None or len(group) >= size:
            group = open_groups[key] = []
            groups.append(group)
        group.append(t)
    return groups


def _is_new(trial: Trial) -> bool:
    try:
        return trial.status() == "new"
    except TeamGailError:
        return False


def run_group(trials: Sequence[Trial]) -> list[dict[str, Any]]:
    """Run a ``pack`` group: one trial as ``run_trial``, several as one population (all fail together)."""
    # Packed when the sweep started; another process may have taken a trial since: then each goes alone
    # (run_trial finds it busy, interrupted or done).
    if len(trials) == 1 or not all(_is_new(t) for t in trials):
        return [run_trial(t) for t in trials]
    from teamgail.experiment.population import train_population

    t0 = time.perf_counter()
    try:
        for t in trials:
            _write_trial_info(t)
        configs = [t.config for t in trials if isinstance(t.config, TrainConfig)]
        summaries = train_population(configs, None, dirs=[t.run_dir for t in trials])
    except RunBusyError as err:
        return [result_row(t, "busy", t0, error=str(err)) for t in trials]
    except Exception as err:  # the population failed: each member's row says so, and a rerun resumes them alone
        for t in trials:
            t.run_dir.mkdir(parents=True, exist_ok=True)
            write_text(t.run_dir / "error.txt", traceback.format_exc())
        return [result_row(t, "failed", t0, error=f"{type(err).__name__}: {err}") for t in trials]
    for t in trials:
        (t.run_dir / "error.txt").unlink(missing_ok=True)
    return [result_row(t, "finished", t0, summary) for t, summary in zip(trials, summaries)]


def _write_trial_info(trial: Trial) -> None:
    """``trial.json``: what the figures group the run by (variant, grid point, seed)."""
    trial.run_dir.mkdir(parents=True, exist_ok=True)
    info = {"spec": trial.spec, "variant": trial.variant, "point": dict(trial.point), "seed": trial.seed}
    write_text(trial.run_dir / "trial.json", json.dumps(info, indent=2) + "\n")


def _execute(trial: Trial, status: str) -> dict[str, Any]:
    from teamgail.experiment import run  # lazy: a spec loads without torch

    if trial.kind == "expert":
        return _run_expert(trial)
    assert isinstance(trial.config, TrainConfig)
    if status == "interrupted":  # a shared trial resumes the run it stands on, where that run lives
        return run.resume(data_dir(trial.run_dir), compile=trial.config.compile, device=trial.config.device)
    return run.train(trial.config, run_dir=trial.run_dir)


def _run_expert(trial: Trial) -> dict[str, Any]:
    from teamgail.experts.evaluate import evaluate_expert
    from teamgail.experts.registry import THESIS_TABLE2

    cfg = trial.config
    assert isinstance(cfg, ExpertTrialConfig)
    stats = evaluate_expert(cfg.env, cfg.episodes, cfg.seed, num_envs=cfg.num_envs)
    thesis = THESIS_TABLE2.get(cfg.env, (float("nan"), float("nan")))
    summary = {
        "env": cfg.env,
        "method": "expert",
        "seed": cfg.seed,
        "episodes": stats.episodes,
        "mean_steps": stats.mean,
        "std_steps": stats.std,
        "sem_steps": stats.sem,
        "success_rate": stats.success_rate,
        "thesis_mean_steps": thesis[0],
        "thesis_std_steps": thesis[1],
    }
    write_text(trial.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _check_saved_config(trial: Trial) -> None:
    """A run dir from an older version of the spec is not silently resumed or counted as done."""
    assert isinstance(trial.config, TrainConfig)
    d = data_dir(trial.run_dir)
    if same_config(trial.config, d / "config.json"):
        return
    if d != trial.run_dir:  # never suggest deleting the other spec's run
        pointer = trial.run_dir / SHARED_FILE
        raise TeamGailError(f"{pointer} points to {d}, a run of a different config than the spec's; delete {pointer}.")
    raise TeamGailError(f"{d} holds a run of a different config than the spec's; delete it or rename the spec.")


def result_row(trial: Trial, status: str, t0: float, summary: dict[str, Any] | None = None, error: str = "") -> dict:
    """The sweep.json row of a trial: status, seconds, final evaluation, error, and the run it stands on."""
    summary = summary or {}
    try:
        source = data_dir(trial.run_dir) if (trial.run_dir / SHARED_FILE).exists() else None
    except TeamGailError:  # a broken shared.json: the row's error already says so
        source = None
    return {
        "trial": trial.label,
        "run_dir": str(trial.run_dir),
        **({"same_as": str(source)} if source is not None else {}),
        "status": status,
        "seconds": time.perf_counter() - t0,
        "final_eval_mean_steps": summary.get("final_eval_mean_steps", summary.get("mean_steps")),
        "env_steps": summary.get("env_steps"),
        "error": error,
    }


def reusable_run(trial: Trial) -> Path | None:
    """The run of a ``reuse``d spec with ``trial``'s config, if any (for a trial not started yet)."""
    if not trial.reuse or not isinstance(trial.config, TrainConfig):
        return None
    return find_shared(trial.config, trial.reuse)
