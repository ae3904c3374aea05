"""Sweeps: the one trial function (run, resume or skip; failures recorded), the driver, the local process pool.

The same ``run_trial`` serves every backend (``sweep_ray`` for Ray Tune). A sweep writes
``<results>/<name>/sweep.json`` after every trial: each trial's status (finished, skipped, failed,
pending, or busy: another process holds its run directory), wall seconds, final evaluation and
error, and ``same_as`` for a trial standing on another spec's identical run (``reuse``,
experiment.shared). A failed trial's traceback is in its ``error.txt``; rerunning the sweep
retries it (an interrupted one resumes from its checkpoint).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from teamgail.atomic import write_text
from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.lock import RunBusyError
from teamgail.experiment.shared import SHARED_FILE, data_dir, find_shared, link, same_config
from teamgail.experiment.spec import ExpertTrialConfig, SweepSpec, Trial, load_spec, select_each
from teamgail.experiment.sweep_progress import SweepProgress

__all__ = ["ResultFn", "load_spec", "run_local", "run_sweep", "run_sweeps", "run_trial", "sweep_command"]

ResultFn = Callable[[dict[str, Any]], None]
"""Called in the driver with each trial's result row as it arrives."""


def run_trial(trial: Trial) -> dict[str, Any]:
    """Run, resume or skip one trial; never raises for a failing run (recorded in error.txt and the result)."""
    t0 = time.perf_counter()
    d = trial.run_dir
    try:
        status = trial.status()
        source = _reusable(trial) if status == "new" else None
        if source is not None:  # the same run exists in a reused spec: stand on it, finished or not
            link(d, source)
            _write_trial_info(trial)  # its own label in the figures, even if the run is done
            status = trial.status()
        if status != "new" and trial.kind == "train":
            _check_saved_config(trial)
        if status == "done":
            return _result(trial, "skipped", t0, json.loads((data_dir(d) / "summary.json").read_text()))
        _write_trial_info(trial)
        summary = _execute(trial, status)
    except RunBusyError as err:  # another sweep (or train --resume) is running it: leave it alone
        return _result(trial, "busy", t0, error=str(err))
    except Exception as err:  # a failing trial is recorded and the sweep goes on (KeyboardInterrupt is not caught)
        d.mkdir(parents=True, exist_ok=True)
        write_text(d / "error.txt", traceback.format_exc())
        return _result(trial, "failed", t0, error=f"{type(err).__name__}: {err}")
    (d / "error.txt").unlink(missing_ok=True)
    return _result(trial, "finished", t0, summary)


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
        packable = isinstance(t.config, TrainConfig) and _is_new(t) and _reusable(t) is None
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
        return [_result(t, "busy", t0, error=str(err)) for t in trials]
    except Exception as err:  # the population failed: each member's row says so, and a rerun resumes them alone
        for t in trials:
            t.run_dir.mkdir(parents=True, exist_ok=True)
            write_text(t.run_dir / "error.txt", traceback.format_exc())
        return [_result(t, "failed", t0, error=f"{type(err).__name__}: {err}") for t in trials]
    for t in trials:
        (t.run_dir / "error.txt").unlink(missing_ok=True)
    return [_result(t, "finished", t0, summary) for t, summary in zip(trials, summaries)]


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
        return run.resume(data_dir(trial.run_dir), compile=trial.config.compile)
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


def _result(trial: Trial, status: str, t0: float, summary: dict[str, Any] | None = None, error: str = "") -> dict:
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


# --- sweep driver and the local backend ---------------------------------------------------------


def run_sweep(
    spec: SweepSpec,
    backend: Literal["local", "ray"] = "local",
    workers: int | None = None,
    address: str | None = None,
    max_trials: int | None = None,
    progress: bool = True,
    only: Sequence[str] = (),
    population_size: int = 1,
) -> dict[str, Any]:
    """Run every unfinished trial (those matching ``only``, at most ``max_trials``) on ``backend``.

    Writes and returns ``sweep.json``; the trials left out stay ``pending`` there. Compatible trials
    train as populations of up to ``population_size`` members (``pack``).
    """
    return run_sweeps([spec], backend, workers, address, max_trials, progress, only, population_size)[0]


def run_sweeps(
    specs: Sequence[SweepSpec],
    backend: Literal["local", "ray"] = "local",
    workers: int | None = None,
    address: str | None = None,
    max_trials: int | None = None,
    progress: bool = True,
    only: Sequence[str] = (),
    population_size: int = 1,
) -> list[dict[str, Any]]:
    """``run_sweep`` over several specs in one pool: their unfinished trials queued in the order given.

    Each spec keeps its own ``sweep.json``; ``max_trials`` counts over all of them. Returns the reports.
    """
    if workers is not None and workers < 1:
        raise TeamGailError(f"--workers must be a positive integer, got {workers}.")
    if max_trials is not None and max_trials < 0:
        raise TeamGailError(f"--max-trials must be ≥ 0, got {max_trials}.")
    roots = [spec.root for spec in specs]
    for i, spec in enumerate(specs):
        if spec.root in roots[:i]:  # the same results dir twice would run its trials twice at once
            raise TeamGailError(f"spec {spec.name!r} is given twice; give each spec once.")
    chosen = select_each(list(specs), tuple(only))
    results: list[dict[str, dict[str, Any]]] = [{} for _ in specs]
    owner: dict[str, int] = {}  # run dir -> index of its spec (labels may repeat across specs, run dirs do not)
    todo: list[Trial] = []
    for i, (spec, picked) in enumerate(zip(specs, chosen)):
        for t in spec.trials:
            owner[str(t.run_dir)] = i
            if _is_done(t):
                results[i][t.label] = run_trial(t)  # cheap: checks the saved config, reads the summary
            elif t.label in picked and (max_trials is None or len(todo) < max_trials):
                todo.append(t)
            else:
                results[i][t.label] = {"trial": t.label, "run_dir": str(t.run_dir), "status": "pending", "error": ""}
        spec.root.mkdir(parents=True, exist_ok=True)
        _write_report(spec, results[i])

    def record(result: dict[str, Any]) -> None:
        i = owner[result["run_dir"]]
        results[i][result["trial"]] = result
        _write_report(specs[i], results[i])

    if todo:
        if backend == "local":
            run_local(todo, workers or os.cpu_count() or 1, record, progress, population_size)
        elif backend == "ray":
            from teamgail.experiment.sweep_ray import run_ray

            storage = specs[0].root / "_ray" if len(specs) == 1 else specs[0].root.parent / "_ray"
            run_ray(todo, workers, address, storage, record, progress, population_size)
        else:
            raise TeamGailError(f"unknown backend {backend!r}; use local or ray.")
    return [_write_report(spec, r) for spec, r in zip(specs, results)]


def _is_done(trial: Trial) -> bool:
    try:
        return trial.status() == "done"
    except TeamGailError:  # a broken shared.json: running the trial records the error in its row
        return False


def run_local(
    trials: Sequence[Trial], workers: int, on_result: ResultFn, progress: bool = True, population_size: int = 1
) -> None:
    """Run ``trials`` in a pool of ``workers`` processes (one torch thread each); 1 = in this process.

    Compatible trials are packed into populations of up to ``population_size`` (one pool task each).
    """
    groups = pack(trials, population_size)
    with SweepProgress(trials, enabled=progress) as bar:
        if workers == 1:
            for g in groups:
                for result in run_group(g):
                    _report(bar, on_result, result)
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.setdefault(var, "1")  # inherited by the workers: one core each (torch_threads does torch's)
        # spawn, not fork: the driver may hold threads (tqdm, torch) that a forked child would inherit half-locked.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(groups)), mp_context=ctx) as pool:
            futures = {pool.submit(run_group, g): g for g in groups}
            for fut in as_completed(futures):
                try:
                    results = fut.result()
                except BrokenProcessPool as err:  # a worker was killed (e.g. out of memory): rerun to resume
                    died = f"worker died: {err}"
                    results = [_result(t, "failed", time.perf_counter(), error=died) for t in futures[fut]]
                for result in results:
                    _report(bar, on_result, result)


def _report(bar: SweepProgress, on_result: ResultFn, result: dict[str, Any]) -> None:
    on_result(result)
    bar.trial_done(result)


def _write_report(spec: SweepSpec, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    order = [t.label for t in spec.trials]
    rows = [results[k] for k in order if k in results]
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    report = {"spec": spec.name, "kind": spec.kind, "trials": len(order), "counts": counts, "results": rows}
    write_text(spec.root / "sweep.json", json.dumps(report, indent=2) + "\n")
    return report


def _reusable(trial: Trial) -> Path | None:
    """The run of a ``reuse``d spec with ``trial``'s config, if any (for a trial not started yet)."""
    if not trial.reuse or not isinstance(trial.config, TrainConfig):
        return None
    return find_shared(trial.config, trial.reuse)


def _where(trial: Trial) -> str:
    """The trial's run dir, and the run it stands on (or would, once run) when that is another spec's."""
    shared = data_dir(trial.run_dir)
    if shared == trial.run_dir and trial.status() == "new":
        shared = _reusable(trial) or shared
    return f"{trial.run_dir}" + (f" = {shared}" if shared != trial.run_dir else "")


def _dry_row(trial: Trial) -> str:
    """One ``--dry-run`` line: status, label and where it runs; a broken shared.json is listed, not raised."""
    try:
        return f"{trial.status():11s} {trial.label}  ->  {_where(trial)}"
    except TeamGailError as err:  # the other trials are still worth listing
        return f"{'broken':11s} {trial.label}  ->  {trial.run_dir}: {err}"


def with_compile(spec: SweepSpec) -> SweepSpec:
    """The spec with ``compile`` on for every train trial (a runtime switch: run identities are unchanged)."""
    trials = tuple(
        dataclasses.replace(t, config=dataclasses.replace(t.config, compile=True))
        if isinstance(t.config, TrainConfig)
        else t
        for t in spec.trials
    )
    return dataclasses.replace(spec, trials=trials)


def sweep_command(
    paths: Sequence[Path],
    backend: Literal["local", "ray"],
    workers: int | None,
    address: str | None,
    results: Path,
    max_trials: int | None,
    iterations_override: int | None,
    dry_run: bool,
    progress: bool,
    only: Sequence[str] = (),
    compile: bool = False,
    population_size: int = 1,
) -> str:
    """``teamgail sweep``: load the specs, list them (dry run) or run them in one pool; the text to print."""
    if not paths:
        raise TeamGailError("give at least one experiment spec, e.g. teamgail sweep experiments/fig2.toml.")
    specs = [load_spec(p, results=results, iterations_override=iterations_override) for p in paths]
    if compile:
        specs = [with_compile(spec) for spec in specs]
    if dry_run:
        lines = []
        for spec, chosen in zip(specs, select_each(specs, tuple(only))):
            rows = [_dry_row(t) for t in spec.trials if t.label in chosen]
            lines += [*rows, f"{len(rows)} of {len(spec.trials)} trials of {spec.name}"]
        return "\n".join(lines)
    if address is not None and backend != "ray":
        raise TeamGailError("--address is for the ray backend; add --backend ray.")
    reports = run_sweeps(specs, backend, workers, address, max_trials, progress, only, population_size)
    lines = []
    for spec, report in zip(specs, reports):
        lines.append(f"{spec.name}: {report['counts']} -> {spec.root / 'sweep.json'}")
        lines += [
            f"failed: {r['trial']}: {r['error']} (see {r['run_dir']}/error.txt)"
            for r in report["results"]
            if r["status"] == "failed"
        ]
    return "\n".join(lines)
