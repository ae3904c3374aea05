"""Crash soak: SIGKILL `teamgail train` and `teamgail demos` at random moments, then check, resume and compare.

For each train trial a fresh `teamgail train` (alternately rl and ours; ours generates its demos
inside the run directory, so that write is in the window too) is SIGKILLed at a moment drawn
uniformly from its working life: from a sign of work to the end, a span W measured on an
uninterrupted reference run. Half the train trials count from config.json to the process exit,
half from the first metrics row to summary.json (setup and interpreter exit take most of a tiny
run; this puts half the kills inside the training loop); demos trials from the first progress
output to the exit. Anchoring at such an event
instead of the process start keeps the kills inside the work when the machine's load (and so the
2-10 s interpreter start) changes between the reference and a trial.
Then every file must load or be absent (config.json, checkpoint.pt CRC-checked, metrics.csv rows
complete, summary.json, the demos cache), `teamgail train --resume` (or a fresh start when the kill
came before config.json) must finish, and its metrics.csv must equal the uninterrupted run's,
timing columns aside. Demos trials kill `teamgail demos` the same way; the output must be absent or
complete, and the rerun must produce the reference dataset. Sweep trials SIGKILL the whole process
group of `teamgail sweep --workers 2` (driver and pool workers, as a crash or an OOM kill of the
session would) over a 4-trial spec, rerun the sweep, and compare every trial's metrics with an
uninterrupted sweep's. Results go to WORK/soak.json and a summary table to stdout
(docs/reliability.md quotes it).

    .venv/bin/python experiments/crash_soak.py --trials 20 --work /tmp/teamgail-soak
    .venv/bin/python experiments/crash_soak.py --parts sweep --trials 10
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from teamgail.data.dataset import load_demonstrations
from teamgail.experiment.checkpoint import load_checkpoint
from teamgail.experiment.config import load_config
from teamgail.experiment.run import TIMING_PREFIX, MetricsFile

TRAIN = ["--env", "pp-5x5", "--iterations", "6", "--num-envs", "16", "--ppo.rollout-steps", "256"]
TRAIN += ["--ppo.epochs", "1", "--eval-every", "2", "--eval-episodes", "10", "--checkpoint-every", "2", "--no-progress"]
METHODS = {"rl": [], "ours": ["--method", "ours", "--imitation.demo-steps", "1000"]}
DEMOS = ["pp-5x5", "--steps", "20000", "--seed", "3"]
SWEEP_SPEC = """name = "soak"
seeds = [0, 1]
[base]
env = "pp-5x5"
iterations = 6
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


def teamgail(*args: str | Path) -> list[str]:
    return [sys.executable, "-m", "teamgail.cli", *map(str, args)]


def start(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh)


def wait_ready(proc: subprocess.Popen[bytes], ready: Callable[[], bool]) -> None:
    while proc.poll() is None and not ready():
        time.sleep(0.002)


def event_times(cmd: list[str], events: dict[str, Callable[[], bool]], log: Path) -> dict[str, float]:
    """Run ``cmd`` to completion (it must succeed); when each event (in order) and the exit happened."""
    proc, seen = start(cmd, log), {}
    for name, ready in events.items():
        wait_ready(proc, ready)
        seen[name] = time.perf_counter()
    if proc.wait() != 0:
        raise SystemExit(f"reference run failed: {log.read_text()[-2000:]}")
    return {**seen, "exit": time.perf_counter()}


def train_events(run_dir: Path) -> dict[str, Callable[[], bool]]:
    """The kill anchors of a train run: config.json written, first metrics row written; then summary.json."""
    rows = run_dir / "metrics.csv"
    return {
        "config": (run_dir / "config.json").exists,
        "row": lambda: rows.exists() and rows.read_text().count("\n") > 1,
        "summary": (run_dir / "summary.json").exists,
    }


def kill_after(cmd: list[str], ready: Callable[[], bool], delay: float, log: Path, group: bool = False) -> bool:
    """Start ``cmd``, SIGKILL it (``group``: its whole process group) ``delay`` s after ``ready()``.

    True when it was still running (a real kill)."""
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh, start_new_session=group)
    wait_ready(proc, ready)
    try:
        proc.wait(timeout=delay)
        return False
    except subprocess.TimeoutExpired:
        if group:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        return True


def metrics(run_dir: Path) -> list[dict[str, str]]:
    rows = MetricsFile.read(run_dir / "metrics.csv")
    return [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIX)} for r in rows]


def run_files(run_dir: Path) -> str:
    """Check every file of a killed run loads or is absent; returns where the kill landed."""
    if not (run_dir / "config.json").exists():
        return "before config.json"
    load_config(run_dir / "config.json")
    for demos in run_dir.glob("demos-*.h5"):
        load_demonstrations(demos)
    rows = MetricsFile.read(run_dir / "metrics.csv")
    text = (run_dir / "metrics.csv").read_text() if (run_dir / "metrics.csv").exists() else ""
    assert len(rows) == max(text.count("\n") - 1, 0), "a complete metrics line did not parse"
    assert [int(float(r["iteration"])) for r in rows] == list(range(1, len(rows) + 1))
    if (run_dir / "summary.json").exists():
        json.loads((run_dir / "summary.json").read_text())
        return "after summary.json"
    if (run_dir / "checkpoint.pt").exists():
        it = int(load_checkpoint(run_dir / "checkpoint.pt")["iteration"])
        assert len(rows) >= it
        return f"after checkpoint {it}"
    return f"before the first checkpoint ({len(rows)} rows)"


def train_trial(
    work: Path, i: int, method: str, anchor: str, delay: float, reference: list[dict[str, str]]
) -> dict[str, Any]:
    run_dir = work / f"train-{i}"
    cmd = teamgail("train", *TRAIN, *METHODS[method], "--out", run_dir)
    killed = kill_after(cmd, train_events(run_dir)[anchor], delay, work / "log.txt")
    record: dict[str, Any] = {"trial": i, "method": method, "anchor": anchor, "delay": round(delay, 3)}
    record["killed"] = killed
    try:
        record["landed"] = run_files(run_dir)
        fresh = not (run_dir / "config.json").exists()
        again = cmd if fresh else teamgail("train", "--resume", run_dir, "--no-progress")
        subprocess.run(again, check=True, capture_output=True, text=True)
        record["resumed"] = True
        record["identical"] = metrics(run_dir) == reference
    except (AssertionError, subprocess.CalledProcessError, Exception) as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    shutil.rmtree(run_dir, ignore_errors=True)
    return record


def demos_trial(work: Path, i: int, delay: float, reference: Any) -> dict[str, Any]:
    out = work / f"demos-{i}.h5"
    cmd = teamgail("demos", *DEMOS, "--out", out)
    log = work / "log.txt"
    killed = kill_after(cmd, lambda: log.stat().st_size > 0, delay, log)
    record: dict[str, Any] = {"trial": i, "delay": round(delay, 3), "killed": killed}
    try:
        if out.exists():
            load_demonstrations(out)
            record["landed"] = "after the rename (complete file)"
        else:
            temps = list(work.glob(f".{out.name}.*.tmp"))
            record["landed"] = "while writing the temp file" if temps else "before writing"
            subprocess.run(cmd, check=True, capture_output=True, text=True)
        data = load_demonstrations(out)
        same = dataclasses.replace(data, meta=dataclasses.replace(data.meta, created=reference.meta.created))
        record["identical"] = same.equals(reference)
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    out.unlink(missing_ok=True)
    return record


def sweep_metrics(root: Path) -> dict[str, list[dict[str, str]]]:
    """Every trial's metrics (timing columns aside), keyed by its run directory under ``root``."""
    return {str(p.parent.relative_to(root)): metrics(p.parent) for p in sorted(root.rglob("metrics.csv"))}


def sweep_trial(work: Path, i: int, delay: float, spec: Path, reference: dict[str, Any]) -> dict[str, Any]:
    results = work / f"sweep-{i}"
    cmd = teamgail("sweep", spec, "--workers", "2", "--results", results, "--no-progress")
    killed = kill_after(cmd, lambda: any(results.rglob("config.json")), delay, work / "log.txt", group=True)
    record: dict[str, Any] = {"trial": i, "delay": round(delay, 3), "killed": killed}
    try:
        landed = [run_files(d.parent) for d in sorted(results.rglob("trial.json"))]
        record["landed"] = ", ".join(sorted(set(landed))) or "before any trial"
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        record["identical"] = sweep_metrics(results / "soak") == reference
    except Exception as err:
        record["error"] = f"{type(err).__name__}: {getattr(err, 'stderr', None) or err}"
    shutil.rmtree(results, ignore_errors=True)
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=20, help="kills of train and of demos, each")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--work", type=Path, default=Path("/tmp/teamgail-soak"))
    parser.add_argument("--parts", default="train,demos", help="comma-separated: train, demos, sweep")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    work = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    rng = random.Random(args.seed)

    durations, refs, log = {}, {}, work / "log.txt"
    for method, extra in METHODS.items() if "train" in parts else ():
        ref = work / f"ref-{method}"
        cmd = teamgail("train", *TRAIN, *extra, "--out", ref)
        t = event_times(cmd, train_events(ref), log)
        durations[f"{method} from config"] = t["exit"] - t["config"]
        durations[f"{method} from row"] = t["summary"] - t["row"]
        refs[method] = metrics(ref)
    if "demos" in parts:
        cmd = teamgail("demos", *DEMOS, "--out", work / "ref.h5")
        t = event_times(cmd, {"output": lambda: log.stat().st_size > 0}, log)
        durations["demos"] = t["exit"] - t["output"]
        ref_demos = load_demonstrations(work / "ref.h5")
    if "sweep" in parts:
        spec = work / "soak.toml"
        spec.write_text(SWEEP_SPEC)
        cmd = teamgail("sweep", spec, "--workers", "2", "--results", work / "ref-sweep", "--no-progress")
        t = event_times(cmd, {"config": lambda: any((work / "ref-sweep").rglob("config.json"))}, log)
        durations["sweep"] = t["exit"] - t["config"]
        ref_sweep = sweep_metrics(work / "ref-sweep" / "soak")
    print("working life of uninterrupted runs (s):", {k: round(v, 2) for k, v in durations.items()}, flush=True)

    train_records: list[dict[str, Any]] = []
    demos_records: list[dict[str, Any]] = []
    sweep_records: list[dict[str, Any]] = []
    for i in range(args.trials if "train" in parts else 0):
        method, anchor = list(METHODS)[i % 2], ("config", "row")[(i // 2) % 2]
        delay = rng.uniform(0, durations[f"{method} from {anchor}"])
        rec = train_trial(work, i, method, anchor, delay, refs[method])
        train_records.append(rec)
        print("train", rec, flush=True)
    for i in range(args.trials if "demos" in parts else 0):
        rec = demos_trial(work, i, rng.uniform(0, durations["demos"]), ref_demos)
        demos_records.append(rec)
        print("demos", rec, flush=True)
    for i in range(args.trials if "sweep" in parts else 0):
        rec = sweep_trial(work, i, rng.uniform(0, durations["sweep"]), spec, ref_sweep)
        sweep_records.append(rec)
        print("sweep", rec, flush=True)

    parts_records = {"train": train_records, "demos": demos_records, "sweep": sweep_records}
    (work / "soak.json").write_text(json.dumps({"durations": durations, **parts_records}, indent=2))
    for name, recs in parts_records.items():
        if not recs:
            continue
        ok = sum(1 for r in recs if r.get("identical") and "error" not in r)
        kills = sum(r["killed"] for r in recs)
        print(
            f"\n{name}: {kills}/{len(recs)} SIGKILLed while running, {ok}/{len(recs)} recovered with identical results"
        )
        for landed, n in sorted(Counter(r.get("landed", "?") for r in recs).items()):
            print(f"  {n:3d} x kill landed {landed}")
        for r in recs:
            if "error" in r or not r.get("identical"):
                print("  FAILED:", r)


if __name__ == "__main__":
    main()
