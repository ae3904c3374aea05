"""Arms of run directories (a glob under results/) → per-seed values, mean and 95 % bootstrap CI; claim verdicts.

An *arm* is a selection of finished runs, e.g. ``fig2/ours/env=pp-5x5/seed*``, and a metric read from
each run's committed files (steps per episode, lower is better):

- ``final``: the final policy on 1,000 fresh episodes (``final-eval-1000.json``, written by
  studies/final_evals.py) where cached, else the run's last logged evaluation (100 episodes);
- ``first_eval``: the first logged evaluation (where a run starts: pretraining's claim in §5.5);
- ``eval_mean``: the mean of all logged evaluations (the area under the curve: sample efficiency, §5.4);
- ``eval_at_N``: the evaluation logged at iteration N (runs of different budgets compared at one budget).

A *claim* (studies/claims.toml) names two or more arms and what the thesis expects of them:
``lower`` (the first arm ends below every other) or ``similar`` (no arm apart from the others). Its
verdict compares the arms' 95 % percentile-bootstrap intervals of the mean over seeds (stats.py):
``lower`` is *held* when the first arm's interval lies below every other's, *not held* when some
other arm's lies below the first's, and *inconclusive* when they overlap; ``similar`` is *not held*
when two intervals are apart and *inconclusive* otherwise (with a few seeds overlapping intervals do
not show equality). With 3 seeds an interval spans nearly the seeds' range.
"""

from __future__ import annotations

import csv
import functools
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.analysis.stats import bootstrap_ci
from teamgail.errors import TeamGailError
from teamgail.experiment.shared import data_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

METRICS = ("final", "first_eval", "eval_mean", "final_unfinished")
"""final: the final policy's steps per episode (1,000 episodes where re-evaluated, else its last logged
evaluation); final_unfinished: the per cent of those 1,000 episodes the time limit cut short (re-evaluated
runs only); first_eval, eval_mean: the first and the mean of the logged evaluations."""
EXPECTS = ("lower", "similar")
FINAL_EVAL_FILE = "final-eval-1000.json"
N_BOOT = 10_000


@dataclass(frozen=True)
class RunValue:
    """One finished run's value of a metric."""

    run_dir: Path
    """The run directory as selected (a shared trial's own directory)."""
    seed: int
    """Its seed."""
    value: float
    """Steps per episode."""
    episodes: int
    """Episodes behind the value: 1,000 for a cached final evaluation, else the logged evaluations'."""
    code: str
    """Which code produced it: a short commit (``+dirty``), or ``before provenance``."""
    source: Path
    """The directory that holds its files (another spec's run for a shared trial)."""


@dataclass(frozen=True)
class Arm:
    """The runs of one arm and the mean over seeds with its 95 % bootstrap interval."""

    name: str
    """Label."""
    runs: tuple[RunValue, ...]
    """Finished runs, by seed."""
    mean: float
    """Mean over seeds (nan without runs)."""
    low: float
    """Lower 95 % bound."""
    high: float
    """Upper 95 % bound."""
    metric: str = "final"
    """What the values are (METRICS)."""

    @property
    def seeds(self) -> int:
        """How many seeds (runs) the arm has."""
        return len(self.runs)

    def cell(self) -> str:
        """``mean [low, high]``, or ``not run``."""
        return "not run" if not self.runs else f"{self.mean:.2f} [{self.low:.2f}, {self.high:.2f}]"


@functools.lru_cache(maxsize=8)
def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict (cached: do not modify it); TeamGailError when it is missing or malformed."""
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise TeamGailError(f"cannot read {path}: {err}.") from None


def code_of(run: Path) -> str:
    """The commit (12 characters, ``+dirty`` when the tree was) in ``run``/provenance.json, or ``before provenance``."""
    path = run / "provenance.json"
    if not path.is_file():
        return "before provenance"
    record = json.loads(path.read_text())
    commit = record.get("git_commit")
    if not commit:
        return f"{record.get('teamgail_version', '?')} (no git)"
    return commit[:12] + ("+dirty" if record.get("git_dirty") else "")


@functools.cache
def eval_curve(run: Path) -> tuple[float, ...]:
    """The logged evaluations' mean steps per episode, in order, from ``run``/metrics.csv (cached)."""
    with open(run / "metrics.csv", newline="") as f:
        rows = csv.reader(f)
        header = next(rows, [])
        if "eval_mean_steps" not in header:
            return ()
        i = header.index("eval_mean_steps")
        return tuple(float(r[i]) for r in rows if len(r) > i and r[i])


@functools.cache
def eval_at(run: Path, iteration: int) -> float | None:
    """The evaluation's mean steps per episode logged at ``iteration`` in ``run``/metrics.csv (None: none there)."""
    with open(run / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row.get("eval_mean_steps") and float(row["iteration"]) == iteration:
                return float(row["eval_mean_steps"])
    return None


def _known(metric: str) -> bool:
    return metric in METRICS or (metric.startswith("eval_at_") and metric.removeprefix("eval_at_").isdigit())


@functools.cache
def run_value(run_dir: Path, metric: str) -> RunValue | None:
    """``metric`` of the run in ``run_dir`` (through shared.json), or None while it is unfinished.

    Cached: a report reads each run several times, and run files do not change while it runs.
    """
    src = data_dir(run_dir)
    summary_path = src / "summary.json"
    if not summary_path.is_file() or not (src / "metrics.csv").is_file():
        return None
    summary = json.loads(summary_path.read_text())
    config = json.loads((src / "config.json").read_text())
    episodes = int(config.get("eval_episodes", 0))
    if metric == "final":
        cached = src / FINAL_EVAL_FILE
        if cached.is_file():
            record = json.loads(cached.read_text())
            value, episodes = float(record["mean_steps"]), int(record["episodes"])
        else:
            value = float(summary["final_eval_mean_steps"])
    elif metric == "final_unfinished":
        cached = src / FINAL_EVAL_FILE
        if not cached.is_file():
            return None
        record = json.loads(cached.read_text())
        value, episodes = 100.0 * (1.0 - float(record["success_rate"])), int(record["episodes"])
    elif metric.startswith("eval_at_"):
        found = eval_at(src, int(metric.removeprefix("eval_at_")))
        if found is None:
            return None
        value = found
    else:
        curve = eval_curve(src)
        if not curve:
            return None
        value = curve[0] if metric == "first_eval" else float(np.mean(curve))
    return RunValue(Path(run_dir), int(config["seed"]), value, episodes, code_of(src), src)


def select(results: Path, pattern: str) -> list[Path]:
    """The run directories matching ``pattern`` (a glob relative to ``results``), sorted."""
    return sorted(p for p in Path(results).glob(pattern) if p.is_dir())


def make_arm(results: Path, name: str, pattern: str, metric: str = "final") -> Arm:
    """The arm ``name``: the finished runs matching ``pattern`` under ``results`` and their mean and CI."""
    if not _known(metric):
        raise TeamGailError(f"unknown metric {metric!r} for arm {name!r}; use one of {', '.join(METRICS)}, eval_at_N.")
    values = [v for v in (run_value(d, metric) for d in select(results, pattern)) if v is not None]
    values.sort(key=lambda v: v.seed)
    if not values:
        return Arm(name, (), float("nan"), float("nan"), float("nan"), metric)
    # Seeded per arm, so an arm's interval does not depend on which other arms were computed first.
    ci = bootstrap_ci(np.array([v.value for v in values]), np.random.default_rng(0), n_boot=N_BOOT)
    return Arm(name, tuple(values), float(ci.estimate), float(ci.low), float(ci.high), metric)


def verdict(arms: list[Arm], expect: str) -> str:
    """held / not held / inconclusive for ``expect`` over ``arms`` (the first arm is the claimed one)."""
    if expect not in EXPECTS:
        raise TeamGailError(f"unknown expectation {expect!r}; use one of {', '.join(EXPECTS)}.")
    if any(not a.runs for a in arms):
        return "not run"
    if expect == "lower":
        first, others = arms[0], arms[1:]
        if any(o.high < first.low for o in others):
            return "not held"
        if all(first.high < o.low for o in others):
            return "held"
        return "inconclusive"
    apart = any(a.high < b.low for a in arms for b in arms)
    return "not held" if apart else "inconclusive"


@dataclass(frozen=True)
class Claim:
    """One thesis claim and its arms."""

    thesis: str
    """Where the thesis makes it (e.g. ``§5.2, Fig. 2``)."""
    text: str
    """The claim, in a sentence."""
    expect: str
    """``lower`` or ``similar``."""
    arms: tuple[Arm, ...]
    """The arms; for ``lower`` the first is the one claimed to end below the others."""
    figure: str
    """The docs section (figure name) that shows it."""

    @property
    def verdict(self) -> str:
        """held / not held / inconclusive (or not run)."""
        return verdict(list(self.arms), self.expect)


def load_claims(path: Path, results: Path) -> list[Claim]:
    """Every ``[[claim]]`` of the claims file, its arms read from ``results``."""
    claims = []
    for i, entry in enumerate(read_toml(path).get("claim", [])):
        try:
            metric = entry.get("metric", "final")
            arms = tuple(make_arm(results, a["name"], a["runs"], a.get("metric", metric)) for a in entry["arms"])
            claim = Claim(entry["thesis"], entry["text"], entry.get("expect", "lower"), arms, entry.get("figure", ""))
        except KeyError as err:
            raise TeamGailError(f"{path}: claim {i + 1} has no {err.args[0]!r}.") from None
        if len(arms) < 2:
            raise TeamGailError(f"{path}: claim {i + 1} ({claim.text!r}) needs at least two arms.")
        claims.append(claim)
    return claims


def _seeds(arms: tuple[Arm, ...]) -> str:
    counts = [a.seeds for a in arms]
    return str(counts[0]) if len(set(counts)) == 1 else " / ".join(map(str, counts))


def claims_table(claims: list[Claim], link_prefix: str = "#") -> str:
    """Markdown: claim → each arm's mean [95 % CI] → verdict, seeds per arm, a link to its section."""
    rows = [
        "| thesis | claim | our result: mean [95 % CI], steps per episode | seeds | verdict |",
        "|---|---|---|---|---|",
    ]
    for c in claims:
        result = "; ".join(f"{a.name} {a.cell()}" for a in c.arms)
        where = f"[{c.thesis}]({link_prefix}{c.figure})" if c.figure else c.thesis
        rows.append(f"| {where} | {c.text} | {result} | {_seeds(c.arms)} | **{c.verdict}** |")
    counts = {v: sum(c.verdict == v for c in claims) for v in ("held", "not held", "inconclusive", "not run")}
    summary = ", ".join(f"{n} {v}" for v, n in counts.items() if n)
    return "\n".join(rows) + f"\n\n{len(claims)} claims: {summary}.\n"


def claims_summary(claims: list[Claim]) -> dict[str, int]:
    """How many claims got each verdict."""
    out: dict[str, int] = {}
    for c in claims:
        out[c.verdict] = out.get(c.verdict, 0) + 1
    return out
