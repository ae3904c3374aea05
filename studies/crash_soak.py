"""Crash soak: SIGKILL `teamgail train`, `train --seeds`, `sweep --population-size` and `demos` at random moments,
then check every file, recover, and compare with uninterrupted runs; the figures go to docs/reliability.md.

Each kill's moment is drawn uniformly from the working life of the same command run uninterrupted
first (the reference), counted from a sign of work so that the 2-10 s interpreter start, which
changes with the machine's load, does not push the kills out of the work:

- ``train`` (alternately rl and ours; ours generates its demos inside the run directory): half the
  kills from config.json to the exit, half from the first metrics row to summary.json (setup and
  interpreter exit take most of a tiny run; this puts half the kills inside the training loop).
  Recovery: ``train --resume``, or the same command again when the kill came before config.json.
- ``population`` (``train --seeds 0,1``, rl and ours): a third of the kills from the launch to the
  first metrics row (start-up, population.json, the members' configs and demos), a third from
  population.json to the exit, a third from the first row to the last summary.json. Recovery:
  ``train --resume OUT``, or the same command again when some member has no config.json yet.
- ``sweep`` (4 trials packed by ``--population-size 2`` into two populations, ``--workers 2``):
  the whole process group (driver and pool workers) from the first config.json to the exit; the
  sweep is then run again.
- ``demos``: from the first progress output to the exit; the output must be absent or complete,
  and the rerun must give the reference arrays.

After recovery every member's and trial's metrics.csv must equal the uninterrupted run's (timing
columns aside), every checkpoint.pt and best.pt must load with ``torch.load(weights_only=True)``,
and no ``.NAME.*.tmp`` file of an atomic write may be left. The records go to
results/crash-soak/soak.json and the figures into docs/reliability.md's ``<!-- soak -->`` block:

    nice -n 5 .venv/bin/python studies/crash_soak.py --trials train=10,population=20,sweep=10,demos=10
    .venv/bin/python studies/crash_soak.py --update docs/reliability.md   # the block from the stored json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import random
import shlex
import shutil
import sys
from pathlib import Path
from typing import Any

from soak.checks import metrics
from soak.groups import (
    SWEEP_SPEC,
    population_command,
    population_events,
    population_metrics,
    population_trial,
    sweep_command,
    sweep_events,
    sweep_metrics,
    sweep_trial,
)
from soak.kill import event_times, teamgail
from soak.report import PARTS, update_page
from soak.single import DEMOS, ITERATIONS, METHODS, TRAIN, demos_trial, train_events, train_trial
from teamgail.data.dataset import load_demonstrations

ROOT = Path(__file__).resolve().parents[1]
ANCHORS = (
    "config.json or the first metrics row (train); the launch, population.json, or a member's K-th "
    "metrics row with K random and the moment within one iteration's time (train --seeds); the first "
    "config.json or some trial's K-th row (sweep); the first progress output (demos). A moment drawn past "
    "the end of a run (the load fell) is no kill, and the next moments are drawn over the shorter life seen"
)


def parse_trials(text: str, parts: list[str]) -> dict[str, int]:
    """``20`` (every part) or ``train=10,population=20``: trials per part."""
    if "=" not in text:
        return {p: int(text) for p in parts}
    counts = {k: int(v) for k, v in (item.split("=") for item in text.split(","))}
    unknown = set(counts) - set(PARTS)
    if unknown:
        raise SystemExit(f"unknown parts {sorted(unknown)}; the parts are {', '.join(PARTS)}.")
    return {p: counts.get(p, 0) for p in parts}


def references(work: Path, parts: set[str]) -> tuple[dict[str, float], dict[str, Any]]:
    """Run each part's command uninterrupted: the working-life spans (s) and what the recovered runs must equal."""
    spans: dict[str, float] = {}
    refs: dict[str, Any] = {}
    log = work / "log.txt"
    for method, extra in METHODS.items() if "train" in parts else ():
        ref = work / f"ref-{method}"
        t = event_times(teamgail("train", *TRAIN, *extra, "--out", ref), train_events(ref), log)
        spans[f"train {method} from config"] = t["exit"] - t["config"]
        spans[f"train {method} from row"] = t["summary"] - t["row"]
        refs[f"train {method}"] = metrics(ref)
    for method in METHODS if "population" in parts else ():
        ref = work / f"ref-pop-{method}"
        t = event_times(population_command(method, ref), population_events(ref), log)
        spans[f"population {method} from start"] = t["index"] - t["start"]
        spans[f"population {method} from setup"] = t["row"] - t["index"]
        spans[f"population {method} per iteration"] = (t["summary"] - t["row"]) / (ITERATIONS - 1)
        refs[f"population {method}"] = population_metrics(ref)
    if "sweep" in parts:
        (work / "soak.toml").write_text(SWEEP_SPEC)
        ref = work / "ref-sweep"
        t = event_times(sweep_command(work / "soak.toml", ref), sweep_events(ref), log)
        spans["sweep from config"] = t["row"] - t["config"]
        spans["sweep per iteration"] = (t["summary"] - t["row"]) / (ITERATIONS - 1)
        refs["sweep"] = sweep_metrics(ref / "soak")
    if "demos" in parts:
        cmd = teamgail("demos", *DEMOS, "--out", work / "ref.h5")
        t = event_times(cmd, {"output": lambda: log.stat().st_size > 0}, log)
        spans["demos"] = t["exit"] - t["output"]
        refs["demos"] = load_demonstrations(work / "ref.h5")
    return spans, refs


def soak(work: Path, trials: dict[str, int], seed: int) -> dict[str, Any]:
    """Every part's trials; the data soak.json stores."""
    machine = {"cpus": os.cpu_count(), "load": os.getloadavg()[0], "date": datetime.date.today().isoformat()}
    spans, refs = references(work, {p for p, n in trials.items() if n})
    print("working life of the uninterrupted runs (s):", {k: round(v, 2) for k, v in spans.items()}, flush=True)
    rng = random.Random(seed)
    measured = dict(spans)
    records: dict[str, list[dict[str, Any]]] = {p: [] for p in PARTS}

    def keep(part: str, record: dict[str, Any], span: str) -> None:
        records[part].append(record)
        print(part, record, flush=True)
        if not record["killed"] and "per iteration" not in span:
            # It ended before the kill: its working life is shorter now (a lighter load), and the next
            # moments are drawn over what was seen, so that kills stay inside the work.
            spans[span] = record["elapsed"]

    def loop_anchor(prefix: str) -> tuple[str, str]:
        """A kill within the training loop: after the K-th metrics row, within one iteration's time."""
        return f"row {rng.randint(1, ITERATIONS - 1)}", f"{prefix} per iteration"

    for i in range(trials.get("train", 0)):
        method, anchor = list(METHODS)[i % 2], ("config", "row")[(i // 2) % 2]
        span = f"train {method} from {anchor}"
        keep("train", train_trial(work, i, method, anchor, rng.uniform(0, spans[span]), refs[f"train {method}"]), span)
    for i in range(trials.get("population", 0)):
        method, anchor = list(METHODS)[i % 2], ("start", "setup", "row", "row")[(i // 2) % 4]
        anchor, span = (
            loop_anchor(f"population {method}") if anchor == "row" else (anchor, f"population {method} from {anchor}")
        )
        rec = population_trial(work, i, method, anchor, rng.uniform(0, spans[span]), refs[f"population {method}"])
        keep("population", rec, span)
    for i in range(trials.get("sweep", 0)):
        anchor, span = loop_anchor("sweep") if i % 2 else ("config", "sweep from config")
        rec = sweep_trial(work, i, anchor, rng.uniform(0, spans[span]), work / "soak.toml", refs["sweep"])
        keep("sweep", rec, span)
    for i in range(trials.get("demos", 0)):
        keep("demos", demos_trial(work, i, rng.uniform(0, spans["demos"]), refs["demos"]), "demos")
    spans = {k: round(v, 3) for k, v in measured.items()}
    return {"machine": machine, "anchors": ANCHORS, "spans": spans, "parts": records}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", default="20", help="kills per part: N for each, or e.g. train=10,population=20")
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of: {', '.join(PARTS)}")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--work", type=Path, default=Path("/tmp/teamgail-soak"), help="scratch directory (emptied)")
    parser.add_argument("--json", type=Path, default=ROOT / "results" / "crash-soak" / "soak.json")
    parser.add_argument("--page", type=Path, default=ROOT / "docs" / "reliability.md", help="page to fill")
    parser.add_argument("--update", type=Path, metavar="PAGE", help="only rewrite PAGE's block from --json")
    args = parser.parse_args()
    if args.update is not None:
        args.update.write_text(update_page(args.update.read_text(), json.loads(args.json.read_text())))
        return
    parts = args.parts.split(",")
    trials = parse_trials(args.trials, parts)
    shutil.rmtree(args.work, ignore_errors=True)
    args.work.mkdir(parents=True)
    niceness = os.nice(0)
    command = (f"nice -n {niceness} " if niceness else "") + ".venv/bin/python studies/crash_soak.py "
    command += shlex.join(sys.argv[1:])
    data = {"command": command, **soak(args.work, trials, args.seed)}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(data, indent=1) + "\n")
    args.page.write_text(update_page(args.page.read_text(), data))
    print(update_page(f"<!-- {'soak'} -->\n<!-- /soak -->", data))


if __name__ == "__main__":
    main()
