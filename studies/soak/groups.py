"""The soak's population parts: ``train --seeds 0,1`` and ``sweep --population-size 2``, SIGKILLed and recovered."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from soak.checks import Rows, after_recovery, metrics, run_files
from soak.kill import kill_after, rerun, teamgail
from soak.single import ITERATIONS, METHODS, TRAIN

SEEDS = "0,1"
INDEX = "population.json"
SWEEP_SPEC = f"""name = "soak"
seeds = [0, 1]
[base]
env = "pp-5x5"
iterations = {ITERATIONS}
num_envs = 16
eval_every = 2
eval_episodes = 10
checkpoint_every = 2
ppo.rollout_steps = 256
ppo.epochs = 1
[[variants]]
name = "rl"
method = "rl"
[[variants]]
name = "ours"
method = "ours"
imitation.demo_steps = 1000
"""
"""Four trials (rl and ours, seeds 0 and 1) that ``--population-size 2`` packs into two populations."""
SWEEP_FLAGS = ["--workers", "2", "--population-size", "2", "--no-progress"]


def population_command(method: str, out: Path) -> list[str]:
    return teamgail("train", *TRAIN, *METHODS[method], "--seeds", SEEDS, "--out", out)


def rows_at_least(dirs: Callable[[], list[Path]], k: int) -> Callable[[], bool]:
    """An anchor: some run directory of ``dirs()`` has ``k`` complete metrics rows."""

    def ready() -> bool:
        return any((d / "metrics.csv").exists() and (d / "metrics.csv").read_text().count("\n") > k for d in dirs())

    return ready


def population_events(out: Path) -> dict[str, Callable[[], bool]]:
    """The anchors of a population (after the process start): population.json written, a member's first
    metrics row written; then every member's summary.json."""
    members = [out / f"seed-{s}" for s in SEEDS.split(",")]
    return {
        "index": (out / INDEX).exists,
        "row": rows_at_least(lambda: members, 1),
        "summary": lambda: all((m / "summary.json").exists() for m in members),
    }


def population_anchor(out: Path, anchor: str) -> Callable[[], bool]:
    """``start`` (the launch), ``setup`` (population.json written) or ``row K`` (a member's K-th row)."""
    if anchor == "start":
        return lambda: True
    if anchor == "setup":
        return (out / INDEX).exists
    members = [out / f"seed-{s}" for s in SEEDS.split(",")]
    return rows_at_least(lambda: members, int(anchor.split()[1]))


def population_metrics(out: Path) -> dict[str, Rows]:
    """Each member's metrics, keyed by its directory name as population.json lists them."""
    names = json.loads((out / INDEX).read_text())["members"]
    return {str(n): metrics(out / str(n)) for n in names}


def _landed(where: dict[str, str]) -> str:
    """Where a kill landed in each member: one phrase when they agree, else member by member."""
    if len(set(where.values())) == 1:
        return f"every member {next(iter(where.values()))}"
    return "; ".join(f"{name} {phrase}" for name, phrase in where.items())


def population_trial(
    work: Path, i: int, method: str, anchor: str, delay: float, reference: dict[str, Rows]
) -> dict[str, Any]:
    """Kill ``train --seeds`` ``delay`` s after ``anchor`` (``population_anchor``); check every member's files;
    resume with ``train --resume OUT``, or start again when the kill came before every member had its config."""
    out = work / f"pop-{i}"
    cmd = population_command(method, out)
    killed, elapsed = kill_after(cmd, population_anchor(out, anchor), delay, work / "log.txt")
    record: dict[str, Any] = {"trial": i, "method": method, "anchor": anchor, "delay": round(delay, 3)}
    record.update(killed=killed, elapsed=round(elapsed, 3))
    try:
        if not (out / INDEX).exists():
            record["landed"], started = "before population.json", False
        else:
            where = {name: run_files(out / name) for name in json.loads((out / INDEX).read_text())["members"]}
            record["landed"] = _landed(where)
            started = "before config.json" not in where.values()
        record["recovery"] = "resumed" if started else "restarted"
        rerun(teamgail("train", "--resume", out, "--no-progress") if started else cmd)
        after_recovery(record, out, population_metrics(out), reference)
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    shutil.rmtree(out, ignore_errors=True)
    return record


def sweep_command(spec: Path, results: Path) -> list[str]:
    return teamgail("sweep", spec, "--results", results, *SWEEP_FLAGS)


def sweep_metrics(root: Path) -> dict[str, Rows]:
    """Every trial's metrics (timing columns aside), keyed by its run directory under ``root``."""
    return {str(p.parent.relative_to(root)): metrics(p.parent) for p in sorted(root.rglob("metrics.csv"))}


def sweep_events(results: Path) -> dict[str, Callable[[], bool]]:
    """The anchors of a sweep: a trial's config.json written, a trial's first metrics row; then all summaries."""
    return {
        "config": lambda: any(results.rglob("config.json")),
        "row": sweep_anchor(results, "row 1"),
        "summary": lambda: len(list(results.rglob("summary.json"))) == 4,
    }


def sweep_anchor(results: Path, anchor: str) -> Callable[[], bool]:
    """``config`` (a trial's config.json written) or ``row K`` (some trial's K-th row)."""
    if anchor == "config":
        return lambda: any(results.rglob("config.json"))
    return rows_at_least(lambda: [p.parent for p in results.rglob("trial.json")], int(anchor.split()[1]))


def sweep_trial(
    work: Path, i: int, anchor: str, delay: float, spec: Path, reference: dict[str, Rows]
) -> dict[str, Any]:
    """Kill the sweep's whole process group ``delay`` s after ``anchor`` (``config``: the first config.json;
    ``row K``: some trial's K-th row); rerun it; compare every trial."""
    results = work / f"sweep-{i}"
    cmd = sweep_command(spec, results)
    killed, elapsed = kill_after(cmd, sweep_anchor(results, anchor), delay, work / "log.txt", group=True)
    record: dict[str, Any] = {"trial": i, "anchor": anchor, "delay": round(delay, 3), "killed": killed}
    record["elapsed"] = round(elapsed, 3)
    try:
        landed = [run_files(d.parent) for d in sorted(results.rglob("trial.json"))]
        record["landed"] = ", ".join(sorted(set(landed))) or "before any trial"
        record["recovery"] = "rerun"
        rerun(cmd)
        report = json.loads((results / "soak" / "sweep.json").read_text())
        failed = [r for r in report["results"] if r["status"] not in ("finished", "skipped")]
        assert not failed, f"trials not finished after the rerun: {failed}"
        after_recovery(record, results, sweep_metrics(results / "soak"), reference)
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    shutil.rmtree(results, ignore_errors=True)
    return record
