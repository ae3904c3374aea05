"""``train(config, seed) -> summary``: a run directory with config, metrics, TensorBoard, checkpoints; resume.

Run directory::

    config.json        the resolved config (re-runnable as is: `teamgail train --config config.json`)
    provenance.json    the code, library versions and machine that created the run (provenance.py)
    metrics.csv        one row per iteration; eval_* columns filled at evaluation iterations
    tb/                TensorBoard events
    checkpoint.pt      the latest checkpoint (atomic; loaded with weights_only=True)
    best.pt            the policy at its best logged evaluation so far (by best_metric: steps or team return)
    summary.json       written when the run finishes
    demos-*.h5         imitation methods without --demos: the expert's demonstrations, generated once
    pretrain.json      bc pretrain: the mean BC loss of each offline epoch

A resumed run restores every generator, the env copies and the optimiser from the checkpoint, so
its metrics equal an uninterrupted run's (timing columns aside). A run stops with one TeamGailError
sentence, its last checkpoint intact, when a write fails (disk full, permissions: ``RunWriteError``)
or an iteration is numerically unhealthy (``health.NumericalError``); docs/reliability.md.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

from teamgail.algos.bc import bc_pretrain
from teamgail.algos.imitation import Hooks, Imitation
from teamgail.algos.trainer import Learner, train_iteration
from teamgail.atomic import write_text
from teamgail.data.dataset import Demonstrations, load_demonstrations, save_demonstrations
from teamgail.data.merge import load_demo_files
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_run, demo_spec
from teamgail.experiment.checkpoint import load_checkpoint, restore_run, restored_best
from teamgail.experiment.config import TrainConfig, load_config, resolve, to_dict
from teamgail.experiment.device import Device, check_device
from teamgail.experiment.lock import run_lock
from teamgail.experiment.preflight import check_fresh_run
from teamgail.experiment.provenance import write_provenance
from teamgail.experiment.recorder import TIMING_PREFIX, MetricsFile, RunRecorder, evaluate, summarize_run

# MetricsFile, TIMING_PREFIX, evaluate and summarize_run live in recorder.py; run.py re-exports them.
__all__ = [
    "TIMING_PREFIX",
    "MetricsFile",
    "RunWriteError",
    "default_run_dir",
    "demonstrations",
    "evaluate",
    "make_run_dir",
    "pretrain_lr",
    "resume",
    "setup_run",
    "summarize_run",
    "train",
]


class RunWriteError(TeamGailError):
    """A file of the run directory could not be written (disk full, permissions); the run stopped."""


def default_run_dir(cfg: TrainConfig) -> Path:
    """runs/{env}-{method}-seed{seed}; a user env id ``pkg.mod:factory`` becomes ``pkg.mod_factory``.

    ':' is not allowed in Windows paths and splits PATH-like lists (TensorBoard's --logdir_spec).
    """
    env = cfg.env.replace(":", "_").replace("/", "_")
    return Path("runs") / f"{env}-{cfg.method}-seed{cfg.seed}"


def train(
    config: TrainConfig, seed: int | None = None, run_dir: Path | None = None, progress: bool = False
) -> dict[str, Any]:
    """Train a fresh run of ``config`` (``seed`` overrides config.seed) in ``run_dir``; returns the summary."""
    cfg = resolve(config if seed is None else dataclasses.replace(config, seed=seed))
    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(cfg)
    if (run_dir / "config.json").exists():
        raise TeamGailError(f"run directory {run_dir} already holds a run; resume it with --resume or pick --out.")
    cfg = check_fresh_run(cfg)  # every refusal before the run directory is written
    make_run_dir(run_dir)
    with run_lock(run_dir):
        if (run_dir / "config.json").exists():  # another process started this run meanwhile
            raise TeamGailError(f"run directory {run_dir} already holds a run; resume it with --resume or pick --out.")
        try:
            write_text(run_dir / "config.json", json.dumps(to_dict(cfg), indent=2) + "\n")
            write_provenance(run_dir, check_device(cfg.device), cfg.compile)
        except OSError as err:
            raise _write_error(run_dir, err) from None
        learner, imitation = setup_run(cfg, run_dir)
        return _run(cfg, run_dir, learner, imitation, progress)


def resume(
    run_dir: Path,
    progress: bool = False,
    compile: bool | None = None,
    iterations: int | None = None,
    device: Device | None = None,
) -> dict[str, Any]:
    """Continue a killed (or finished) run from its last checkpoint (or from scratch if it died before the first).

    ``compile`` and ``device`` override the saved config's (how the run executes, not what it computes). ``iterations``
    raises the run's budget (saved in its config.json); it may not fall below the iterations already run.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        what = "is not a directory" if run_dir.exists() else "does not exist"
        raise TeamGailError(f"run directory {run_dir} {what}.")
    with run_lock(run_dir):  # before anything is touched: the temporaries may be a live writer's
        if not (run_dir / "config.json").exists():  # killed between mkdir and the config write: nothing to resume
            raise TeamGailError(
                f"{run_dir} holds no run (no config.json); start it with `teamgail train --out {run_dir}`."
            )
        remove_stale_temporaries(run_dir)
        saved = load_config(run_dir / "config.json")
        cfg = resolve(saved)
        if compile is not None:
            cfg = dataclasses.replace(cfg, compile=compile)
        if device is not None:
            cfg = dataclasses.replace(cfg, device=device)
        checkpoint = run_dir / "checkpoint.pt"
        state = load_checkpoint(checkpoint) if checkpoint.exists() else None
        done = int(state["iteration"]) if state is not None else 0
        if iterations is not None and iterations < 1:
            raise TeamGailError(f"--iterations must be a positive integer, got {iterations}.")
        if iterations is not None and iterations < done:
            raise TeamGailError(f"--iterations {iterations} is below the {done} iterations {run_dir} has already run.")
        learner, imitation = setup_run(cfg, run_dir, state)
        if iterations is not None and iterations != cfg.iterations:  # the new budget, once nothing refused it
            cfg = dataclasses.replace(cfg, iterations=iterations)
            text = json.dumps(to_dict(dataclasses.replace(saved, iterations=iterations)), indent=2) + "\n"
            try:
                write_text(run_dir / "config.json", text)
            except OSError as err:
                raise _write_error(run_dir, err) from None
        if state is not None and not learner.env.restorable:
            print(
                f"note: {cfg.env} cannot save its simulator state, so the resumed run restarts the episodes that "
                "were in progress (networks, optimisers and counters continue; metrics differ from an uninterrupted "
                "run).",
                file=sys.stderr,
            )
        best = restored_best(learner, state) if state is not None else None
        return _run(cfg, run_dir, learner, imitation, progress, best)


def demonstrations(cfg: TrainConfig, run_dir: Path) -> Demonstrations | None:
    """The run's demonstrations: ``cfg.demos`` validated against the env, else the expert's, cached in ``run_dir``.

    The cache file is named by env id, steps and seed and reused when present (a resumed run never
    regenerates them); it is written atomically, so a crash leaves either no file or a whole one.
    """
    if not cfg.uses_demos:
        return None
    spec = demo_spec(cfg)
    if cfg.demos is not None:
        return load_demo_files(cfg.demos, spec)  # several files: concatenated, each episode's source kept
    im = cfg.imitation
    path = run_dir / f"demos-{cfg.env}-{im.demo_steps}-seed{im.demo_seed}.h5"
    if path.exists():
        return load_demonstrations(path, spec)
    from teamgail.data.collect import collect_demonstrations  # lazy: imports the experts

    assert im.demo_seed is not None, "resolve() the config first"
    demos = collect_demonstrations(cfg.env, im.demo_steps, im.demo_seed)
    save_demonstrations(path, demos)
    return demos


def pretrain_lr(cfg: TrainConfig) -> float:
    """BC pretraining's Adam rate: ``imitation.pretrain_lr``, or the online ``ppo.lr`` when unset."""
    return cfg.imitation.pretrain_lr if cfg.imitation.pretrain_lr is not None else cfg.ppo.lr


def setup_run(cfg: TrainConfig, run_dir: Path, state: dict[str, Any] | None = None) -> tuple[Learner, Imitation | None]:
    """Build the learner (and Imitation), then restore ``state`` or, in a fresh run with bc pretrain, pretrain."""
    learner, imitation = build_run(cfg, demonstrations(cfg, run_dir))
    if state is not None:
        restore_run(learner, imitation, state)
    elif imitation is not None and cfg.imitation.bc == "pretrain":
        assert imitation.bc is not None
        # Offline BC epochs before iteration 1 (thesis §4.4). A run that dies before its first checkpoint
        # restarts from scratch and repeats them exactly (same seeds).
        epochs = cfg.imitation.pretrain_epochs
        losses = bc_pretrain(learner.policy, imitation.bc, epochs, pretrain_lr(cfg), cfg.ppo.max_grad_norm)
        write_text(run_dir / "pretrain.json", json.dumps({"bc_loss_per_epoch": losses}, indent=2) + "\n")
    return learner, imitation


def make_run_dir(run_dir: Path) -> None:
    """Create ``run_dir`` (and its parents), or say in one sentence why it cannot be a run directory."""
    if run_dir.exists() and not run_dir.is_dir():
        raise TeamGailError(f"run directory {run_dir} is a file; pick another --out.")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise TeamGailError(f"cannot create run directory {run_dir}: {err.strerror}.") from None
    if not os.access(run_dir, os.W_OK):
        raise TeamGailError(f"run directory {run_dir} is not writable.")


def remove_stale_temporaries(run_dir: Path) -> None:
    """Delete the hidden ``.NAME.*.tmp`` files of atomic writes that a killed process never renamed."""
    for tmp in run_dir.glob(".*.tmp"):
        tmp.unlink(missing_ok=True)


def _write_error(run_dir: Path, err: OSError) -> RunWriteError:
    """One sentence for a failed write that says what survived and how to continue."""
    where = f"to run directory {run_dir}"
    if err.filename:  # name the file being replaced, not the temporary sibling of an atomic write
        path = Path(os.fsdecode(err.filename))
        target = re.fullmatch(r"\.(.+)\.[^.]+\.tmp", path.name)
        where = f"to {path.with_name(target.group(1)) if target else path}"
    checkpoint = run_dir / "checkpoint.pt"
    try:
        kept = f"its last checkpoint (iteration {int(load_checkpoint(checkpoint)['iteration'])}) is intact"
    except TeamGailError:
        kept = "no checkpoint was written yet"
    return RunWriteError(
        f"cannot write {where}: {err.strerror or err}; the run stopped and {kept}; free space or fix "
        f"permissions, then continue with `teamgail train --resume {run_dir}`."
    )


def _run(
    cfg: TrainConfig,
    run_dir: Path,
    learner: Learner,
    imitation: Imitation | None,
    progress: bool,
    best_record: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The loop from ``best_record`` (the checkpoint's ``best_state``); a failed write is one RunWriteError."""
    try:
        return _loop(cfg, run_dir, learner, imitation, progress, best_record)
    except OSError as err:
        raise _write_error(run_dir, err) from None


def _loop(
    cfg: TrainConfig,
    run_dir: Path,
    learner: Learner,
    imitation: Imitation | None,
    progress: bool,
    best_record: dict[str, Any] | None,
) -> dict[str, Any]:
    recorder = RunRecorder(cfg, run_dir, learner, imitation, best_record, progress=progress)
    hooks: Hooks = {} if imitation is None else imitation.hooks()
    try:
        while not recorder.finished:
            recorder.record(train_iteration(learner, **hooks))
    finally:
        recorder.close()
    return recorder.summarize()


def run_config(
    path: Path, run_dir: Path | None = None, progress: bool = False, compile: bool = False, device: Device = "cpu"
) -> dict:
    """Re-run a saved config.json as a fresh run (``compile`` switches torch.compile on and a ``device`` other than
    cpu moves its steps: how it runs, not what)."""
    cfg = load_config(path)
    if compile:
        cfg = dataclasses.replace(cfg, compile=True)
    if device != "cpu":
        cfg = dataclasses.replace(cfg, device=device)
    return train(cfg, run_dir=run_dir, progress=progress)
