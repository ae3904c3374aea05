"""``train --seeds``: K runs of one shape trained in one process as one batched model, each a complete run directory.

Layout::

    OUT/population.json   the member directories, in order (written first; ``--resume OUT`` reads it)
    OUT/seed-0/ ...       one run directory per member, the same files as a single run's

Each member collects its own rollouts, rewards them and trains its discriminator exactly as it
would alone; only the PPO minibatch steps of all members run as one vmapped (and, with
``compile``, compiled) program (algos/step.py). So a member's numbers equal those of the single
run with its seed and config (to float tolerance), and ``eval``, ``render``, ``plot`` and a
member's own ``--resume`` work on its directory unchanged. A member that stops with a numerical
error is reported and dropped; the others go on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from teamgail.algos.trainer import Member, Population, train_iteration
from teamgail.atomic import write_text
from teamgail.errors import TeamGailError
from teamgail.experiment.checkpoint import load_checkpoint, restored_best
from teamgail.experiment.config import TrainConfig, load_config, resolve, to_dict
from teamgail.experiment.device import Device, check_device
from teamgail.experiment.health import NumericalError
from teamgail.experiment.lock import run_lock
from teamgail.experiment.preflight import check_fresh_run, saved_config_only
from teamgail.experiment.provenance import write_provenance
from teamgail.experiment.recorder import RunRecorder
from teamgail.experiment.run import make_run_dir, remove_stale_temporaries, setup_run
from teamgail.progress import progress_bar

INDEX = "population.json"

# Config fields that members may differ in: they act outside the batched PPO step (rollouts, rewards,
# discriminators, GAE) or enter it as data (the Adam rate, the λ1/λ2 weights while both are on or off).
FREE = {"seed", "ppo.lr", "ppo.gamma", "ppo.gae_lambda", "imitation.disc_lr", "imitation.demo_seed", "demos"}
FREE |= {"imitation.pretrain_lr", "imitation.reward", "imitation.bc_weight", "imitation.reconstruction"}
FREE |= {"imitation.discriminator", "imitation.disc_hidden", "imitation.absorbing", "eval_greedy"}
# The discriminator steps run per member, outside the batched step.
FREE |= {"imitation.disc_schedule", "imitation.grad_penalty", "imitation.disc_replay", "imitation.disc_history"}
# Each member's rate is set in its own optimiser before every iteration (algos/trainer.py).
FREE |= {"ppo.lr_schedule"}
# Each member scales its own rewards, before the batched step.
FREE |= {"ppo.reward_std"}


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> [0, 1, 2]; empty, non-integer or repeated seeds are one TeamGailError sentence."""
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise TeamGailError(f"--seeds needs a comma-separated list of integers such as 0,1,2, got {text!r}.")
    try:
        seeds = [int(p) for p in parts]
    except ValueError:
        raise TeamGailError(f"--seeds needs integers such as 0,1,2, got {text!r}.") from None
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise TeamGailError(f"--seeds lists seed {repeated[0]} more than once; each member needs its own seed.")
    return seeds


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out |= _flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v}
    return out


def _shared(cfg: TrainConfig) -> dict[str, Any]:
    """What members of one population must share: the resolved config's flat fields without the free ones,
    plus whether each loss term that enters the step as data (λ1, λ2) is on."""
    flat = _flat(to_dict(cfg))
    kept = {k: v for k, v in flat.items() if k not in FREE}
    return kept | {f"{k} > 0": bool(flat.get(k)) for k in ("imitation.bc_weight", "imitation.reconstruction")}


def population_key(cfg: TrainConfig) -> str:
    """``_shared`` as one string: configs with equal keys can train as one population."""
    return json.dumps(_shared(cfg), sort_keys=True, default=str)


def check_compatible(configs: Sequence[TrainConfig]) -> None:
    """Refuse, in one sentence, resolved configs that cannot share one batched model (other shapes or losses)."""
    first = _shared(configs[0])
    for cfg in configs[1:]:
        other = _shared(cfg)
        for key in sorted(set(first) | set(other)):
            if first.get(key) != other.get(key):
                if key.endswith(" > 0"):
                    raise TeamGailError(
                        f"these runs cannot train as one population: {key[:-4]} is 0 in some members only."
                    )
                raise TeamGailError(
                    f"these runs cannot train as one population: they differ in {key} "
                    f"({first.get(key)!r} vs {other.get(key)!r})."
                )


def member_dirs(out: Path, seeds: Sequence[int]) -> list[Path]:
    """OUT/seed-S for each member."""
    return [Path(out) / f"seed-{s}" for s in seeds]


def train_population(
    configs: Sequence[TrainConfig],
    out: Path | None,
    progress: bool = False,
    names: Sequence[str] | None = None,
    dirs: Sequence[Path] | None = None,
) -> list[dict[str, Any]]:
    """Train fresh runs of ``configs`` (one per member) as one population; their summaries.

    The members go to ``out``/``names`` (default seed-S), listed in ``out``/population.json, or, with
    ``dirs`` (a sweep's trials), to those run directories with no index: each is then a run of its own
    that ``train --resume DIR`` continues alone. Every refusal comes before anything is written.
    """
    cfgs = [check_fresh_run(resolve(c)) for c in configs]
    check_compatible(cfgs)
    if dirs is None:
        assert out is not None, "a population needs out or dirs"
        dirs = [Path(out) / n for n in names] if names is not None else member_dirs(out, [c.seed for c in cfgs])
    dirs = [Path(d) for d in dirs]
    if len({d.resolve() for d in dirs}) != len(dirs):
        raise TeamGailError("the members of a population need distinct directories (distinct seeds).")
    again = out is not None and _killed_while_starting(Path(out))  # nothing was trained: start over it
    held = (out is not None and (Path(out) / INDEX).exists()) or any((d / "config.json").exists() for d in dirs)
    if held and not again:
        where = out if out is not None else next(d for d in dirs if (d / "config.json").exists())
        raise TeamGailError(f"{where} already holds a run; resume it with --resume {where} or pick another --out.")
    if out is not None:
        make_run_dir(Path(out))
        write_text(Path(out) / INDEX, json.dumps({"members": [d.name for d in dirs]}, indent=2) + "\n")
    with contextlib.ExitStack() as locks:
        for cfg, d in zip(cfgs, dirs):
            make_run_dir(d)
            locks.enter_context(run_lock(d))
            write_text(d / "config.json", json.dumps(to_dict(cfg), indent=2) + "\n")
            write_provenance(d, check_device(cfg.device), cfg.compile)
        built = [setup_run(cfg, d) for cfg, d in zip(cfgs, dirs)]
        recorders = [RunRecorder(cfg, d, lrn, im, None) for cfg, d, (lrn, im) in zip(cfgs, dirs, built)]
        return _loop(recorders, progress)


def _killed_while_starting(out: Path) -> bool:
    """``out``'s population was killed while its members' configs were written, before any member trained.

    Every config.json is written before any member's setup, so a member without one means nothing was
    learned yet: starting the population again over it loses nothing (and nothing else can continue it)."""
    try:
        dirs = [out / str(n) for n in json.loads((out / INDEX).read_text())["members"]]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    trained = any((d / f).exists() for d in dirs for f in ("metrics.csv", "checkpoint.pt"))
    return not trained and any(not (d / "config.json").exists() for d in dirs)


def is_population(path: Path) -> bool:
    """``path`` holds a population (its index file)."""
    return (Path(path) / INDEX).is_file()


def resume_population(
    out: Path,
    progress: bool = False,
    compile: bool | None = None,
    iterations: int | None = None,
    device: Device | None = None,
) -> list[dict[str, Any]]:
    """Continue a killed (or finished) population from its members' checkpoints; their summaries.

    Members checkpointed at different iterations (a kill between two members' writes) first catch up
    alone to the one furthest on, then train together again: each member's run stays exactly its own.
    """
    try:
        names = json.loads((Path(out) / INDEX).read_text())["members"]
    except (OSError, ValueError, KeyError, TypeError):
        raise TeamGailError(f"{out}/{INDEX} is missing or corrupt; it lists the population's member runs.") from None
    dirs = [Path(out) / str(n) for n in names]
    if iterations is not None and iterations < 1:
        raise TeamGailError(f"--iterations must be a positive integer, got {iterations}.")
    with contextlib.ExitStack() as locks:
        states: list[dict[str, Any] | None] = []
        cfgs: list[TrainConfig] = []
        for d in dirs:
            if not (d / "config.json").exists() and _killed_while_starting(Path(out)):
                raise TeamGailError(
                    f"member {d} holds no run (no config.json): the population was killed as it started; "
                    f"start it again with the same `teamgail train --seeds ... --out {out}`."
                )
            if not (d / "config.json").exists():
                raise TeamGailError(f"member {d} holds no run (no config.json); start the population anew.")
            locks.enter_context(run_lock(d))
            remove_stale_temporaries(d)  # as a single run's resume does: a file not written again keeps none
            cfg = resolve(load_config(d / "config.json"))
            cfgs.append(
                dataclasses.replace(
                    cfg,
                    compile=cfg.compile if compile is None else compile,
                    device=cfg.device if device is None else device,
                )
            )
            states.append(load_checkpoint(d / "checkpoint.pt") if (d / "checkpoint.pt").exists() else None)
        done = max(int(s["iteration"]) if s is not None else 0 for s in states)
        if iterations is not None and iterations < done:
            raise TeamGailError(f"--iterations {iterations} is below the {done} iterations {out} has already run.")
        if iterations is not None:
            cfgs = [dataclasses.replace(c, iterations=iterations) for c in cfgs]
            for d in dirs:  # the raised budget, saved once nothing refused it
                saved = dataclasses.replace(load_config(d / "config.json"), iterations=iterations)
                write_text(d / "config.json", json.dumps(to_dict(saved), indent=2) + "\n")
        built = [setup_run(c, d, s) for c, d, s in zip(cfgs, dirs, states)]
        recorders = [
            RunRecorder(c, d, lrn, im, restored_best(lrn, s) if s is not None else None)
            for c, d, (lrn, im), s in zip(cfgs, dirs, built, states)
        ]
        for rec in recorders:  # catch up alone to the population's furthest member
            hooks = {} if rec.imitation is None else rec.imitation.hooks()
            while rec.learner.iteration < done and not rec.finished:
                rec.record(train_iteration(rec.learner, **hooks))
        return _loop(recorders, progress)


def from_command_line(
    cfg: TrainConfig, seeds: str | None, out: Path | None, resume: Path | None, config: Path | None, progress: bool
) -> list[dict[str, Any]] | None:
    """``teamgail train --seeds S --out OUT`` and ``--resume OUT`` of a population; None when neither applies."""
    if seeds is not None:
        if resume is not None or config is not None:
            raise TeamGailError("--seeds starts a fresh population; resume one with --resume OUT alone.")
        if out is None:
            raise TeamGailError("--seeds needs --out, the directory that will hold one run per seed.")
        return train_population([dataclasses.replace(cfg, seed=s) for s in parse_seeds(seeds)], out, progress)
    if resume is None or not is_population(resume):
        return None
    if config is not None or out is not None:
        raise TeamGailError("--resume continues the population in its own directory as saved; drop --config and --out.")
    saved_config_only(cfg, "--resume", ("iterations",))
    device = cfg.device if cfg.device != "cpu" else None  # the default keeps the saved one
    return resume_population(resume, progress, True if cfg.compile else None, cfg.iterations, device)


def _loop(recorders: list[RunRecorder], progress: bool) -> list[dict[str, Any]]:
    """Iterate the unfinished members together until each is finished or has failed; every member's summary."""
    cfg = recorders[0].cfg
    assert cfg.iterations is not None
    start = min(r.learner.iteration for r in recorders)
    label = f"{cfg.env} {cfg.method} ×{len(recorders)}"
    bar = progress_bar(cfg.iterations, label, "it", initial=start, enabled=progress)
    failed: dict[int, str] = {}
    try:
        running = [i for i, r in enumerate(recorders) if not r.finished]
        population: Population | None = None
        while running:
            if population is None:  # (re)built when the set of running members changes
                members = [Member(recorders[i].learner, _hooks(recorders[i])) for i in running]
                population = Population(members, compile=cfg.compile)
            for i, stats in zip(running, population.iteration()):
                try:
                    recorders[i].record(stats)
                except NumericalError as err:  # this member stops, its last good checkpoint kept; the others go on
                    failed[i] = str(err)
                    print(f"member {recorders[i].run_dir}: {err}", file=sys.stderr)
            still = [i for i in running if i not in failed and not recorders[i].finished]
            if still != running:
                population = None
            running = still
            bar.update(1)
    finally:
        bar.close()
        for r in recorders:
            r.close()
    summaries = [r.summarize() for i, r in enumerate(recorders) if i not in failed]
    if failed:
        first = next(iter(failed.values()))
        raise NumericalError(f"{len(failed)} of {len(recorders)} members stopped ({first}); the others finished.")
    return summaries


def _hooks(recorder: RunRecorder) -> Any:
    return {} if recorder.imitation is None else recorder.imitation.hooks()
