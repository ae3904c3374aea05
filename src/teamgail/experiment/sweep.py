"""Sweeps: the driver over specs and the local process pool (the trials themselves: experiment.trials).

The same ``run_group`` serves every backend (``sweep_ray`` for Ray Tune). A sweep writes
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
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from teamgail.atomic import write_text
from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.device import Device, check_device
from teamgail.experiment.shared import data_dir
from teamgail.experiment.spec import SweepSpec, Trial, load_spec, select_each
from teamgail.experiment.sweep_progress import SweepProgress
from teamgail.experiment.trials import ResultFn, pack, result_row, reusable_run, run_group, run_trial

__all__ = [
    "ResultFn",
    "load_spec",
    "pack",
    "run_group",
    "run_local",
    "run_sweep",
    "run_sweeps",
    "run_trial",
    "sweep_command",
]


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
                    results = [result_row(t, "failed", time.perf_counter(), error=died) for t in futures[fut]]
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


def _where(trial: Trial) -> str:
    """The trial's run dir, and the run it stands on (or would, once run) when that is another spec's."""
    shared = data_dir(trial.run_dir)
    if shared == trial.run_dir and trial.status() == "new":
        shared = reusable_run(trial) or shared
    return f"{trial.run_dir}" + (f" = {shared}" if shared != trial.run_dir else "")


def _dry_row(trial: Trial) -> str:
    """One ``--dry-run`` line: status, label and where it runs; a broken shared.json is listed, not raised."""
    try:
        return f"{trial.status():11s} {trial.label}  ->  {_where(trial)}"
    except TeamGailError as err:  # the other trials are still worth listing
        return f"{'broken':11s} {trial.label}  ->  {trial.run_dir}: {err}"


def with_runtime(spec: SweepSpec, compile: bool, device: Device | None) -> SweepSpec:
    """The spec with ``compile`` on (if asked) and ``device`` (if given) for every train trial: how the runs execute,
    so run identities are unchanged."""

    def runtime(cfg: TrainConfig) -> TrainConfig:
        return dataclasses.replace(cfg, compile=cfg.compile or compile, device=device or cfg.device)

    trials = tuple(
        dataclasses.replace(t, config=runtime(t.config)) if isinstance(t.config, TrainConfig) else t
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
    device: Device | None = None,
) -> str:
    """``teamgail sweep``: load the specs, list them (dry run) or run them in one pool; the text to print."""
    if not paths:
        raise TeamGailError("give at least one experiment spec, e.g. teamgail sweep studies/fig2.toml.")
    specs = [load_spec(p, results=results, iterations_override=iterations_override) for p in paths]
    if device is not None and not dry_run:
        check_device(device)  # --device cuda without an accelerator: refused before any trial starts
    if compile or device is not None:
        specs = [with_runtime(spec, compile, device) for spec in specs]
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
