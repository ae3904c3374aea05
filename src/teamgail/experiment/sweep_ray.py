"""The Ray Tune sweep backend: the same ``run_group`` as the local pool, with Tune as the orchestrator.

Tune schedules one trial per ``{"cpu": torch_threads}`` bundle, on a local Ray instance (``workers``
CPUs) or on a cluster (``address`` or ``RAY_ADDRESS``); on a cluster the results directory must be
on a file system every node sees, since trials write their run directories themselves. Resuming,
skipping and error recording are ``run_trial``'s, so Tune's own fault tolerance is switched off
(``max_failures=0``) and its experiment state (under ``<results>/<name>/_ray``) is disposable.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.spec import Trial
from teamgail.experiment.trials import ResultFn, pack, run_group

RESULT_KEYS = ("trial", "run_dir", "same_as", "status", "seconds", "final_eval_mean_steps", "env_steps", "error")
"""The fields of ``run_trial``'s result row (Tune adds its own bookkeeping keys to each report);
``same_as`` only in the rows of shared trials."""


def _import_ray() -> tuple[Any, Any]:
    try:
        import ray
        from ray import tune
    except ImportError:
        raise TeamGailError(
            "the ray backend needs Ray Tune: pip install 'teamgail[ray]' (or use --backend local)."
        ) from None
    return ray, tune


def _tune_trial(config: dict[str, Any], groups: Sequence[Sequence[Trial]]) -> None:
    """A Tune function trainable: run one ``pack`` group (a trial, or a population) and report its rows once."""
    from ray import tune

    tune.report({"status": "done", "rows": json.dumps(run_group(groups[config["index"]]))})


def run_ray(
    trials: Sequence[Trial],
    workers: int | None,
    address: str | None,
    storage: Path,
    on_result: ResultFn,
    progress: bool = True,
    population_size: int = 1,
) -> None:
    """Run ``trials`` as a Tune grid over their ``pack`` groups (a population is one Tune trial asking for the
    CPUs of one run, and one GPU when its steps run on one); ``on_result`` gets each result row as it arrives."""
    groups = pack(trials, population_size)
    ray, tune = _import_ray()
    from teamgail.experiment.sweep_progress import SweepProgress

    cpus = max(1, max(t.config.torch_threads if isinstance(t.config, TrainConfig) else 1 for t in trials))
    # A trial (a population) on the accelerator asks for one GPU, so Ray places it on a machine that has one.
    gpus = 1 if any(isinstance(t.config, TrainConfig) and t.config.device != "cpu" for t in trials) else 0
    resources = {"cpu": cpus, "gpu": gpus} if gpus else {"cpu": cpus}
    cluster = address or os.environ.get("RAY_ADDRESS")
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if cluster:
            kwargs["address"] = cluster
        else:
            kwargs["num_cpus"] = (workers or os.cpu_count() or 1) * cpus
        ray.init(**kwargs)
    seen: set[int] = set()
    bar = SweepProgress(trials, enabled=progress, desc="sweep (ray)")

    callback_base: Any = tune.Callback  # Ray's lazily imported names are opaque to type checkers

    class _Progress(callback_base):  # runs in the driver: the local bar and sweep.json as results arrive
        def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
            index = trial.config["index"]
            if index not in seen and "rows" in result:
                seen.add(index)
                for reported in json.loads(result["rows"]):
                    row = {k: reported.get(k) for k in RESULT_KEYS if k in reported or k != "same_as"}
                    on_result(row)
                    bar.trial_done(row)

    try:
        with bar:
            tuner = tune.Tuner(
                tune.with_resources(tune.with_parameters(_tune_trial, groups=groups), resources),
                param_space={"index": tune.grid_search(list(range(len(groups))))},
                tune_config=tune.TuneConfig(max_concurrent_trials=workers),
                run_config=tune.RunConfig(
                    name=f"sweep-{int(time.time())}",
                    storage_path=str(Path(storage).resolve()),
                    failure_config=tune.FailureConfig(max_failures=0),
                    callbacks=[_Progress()],
                    verbose=0,
                ),
            )
            grid = tuner.fit()
            for res in grid:  # a trial Tune itself lost (e.g. its node died) never reported: record it
                index = res.config["index"]
                if index not in seen:
                    error = f"ray trial did not report: {res.error}"
                    for t in groups[index]:
                        row = {"trial": t.label, "run_dir": str(t.run_dir), "status": "failed", "error": error}
                        on_result(row)
                        bar.trial_done(row)
    finally:
        if started:
            ray.shutdown()
