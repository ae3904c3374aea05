"""Thesis-style figures and results tables from run directories (reads run files only, never builds models).

One panel per environment, one line per method/variant: evaluation steps per episode against
environment interactions, the mean across seeds with a bootstrapped 95% CI band (thesis Figs. 2–6),
and the expert's level as a dashed line (Table 2, or measured by the ``table2`` spec). The table
gives each line's final value (the last evaluation all its seeds reached) with its CI.

A line's label comes from the run's ``trial.json`` (written by the sweep: variant and grid values
other than ``env``); a run without one (``teamgail train``) is labelled by its method. A trial that
stands on another spec's identical run (``shared.json``) is drawn from that run's files under its
own label.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.analysis.curves import read_eval_curve
from teamgail.analysis.stats import bootstrap_ci
from teamgail.atomic import atomic_path, write_text
from teamgail.errors import TeamGailError
from teamgail.experiment.shared import SHARED_FILE, data_dir

_FAMILY_ORDER = {"pp": 0, "pcp": 1, "fc": 2}


@dataclass(frozen=True)
class RunCurve:
    """One run's evaluation curve and how it is grouped."""

    run_dir: Path
    """The run directory."""
    env: str
    """Panel: the env id."""
    label: str
    """Line: variant and grid values (or the method)."""
    seed: int
    """The run's seed."""
    env_steps: np.ndarray
    """float [K] environment interactions at each evaluation."""
    steps: np.ndarray
    """float [K] mean steps per episode at each evaluation."""
    finished: bool
    """summary.json exists."""


@dataclass(frozen=True)
class Line:
    """The seeds of one (env, label): aligned on their common evaluations, with the CI of the mean."""

    env: str
    """Panel."""
    label: str
    """Legend entry."""
    env_steps: np.ndarray
    """float [K] common evaluation points."""
    mean: np.ndarray
    """float [K] mean across seeds."""
    low: np.ndarray
    """float [K] lower 95% bootstrap bound."""
    high: np.ndarray
    """float [K] upper bound."""
    seeds: tuple[int, ...]
    """Seeds included."""
    finished: int
    """How many of them finished."""


def find_runs(results_dir: Path) -> list[RunCurve]:
    """Every training run (config.json + metrics.csv) under ``results_dir`` that has at least one evaluation."""
    root = Path(results_dir)
    if not root.is_dir():
        raise TeamGailError(f"results directory {root} does not exist.")
    runs = []
    own = {p.parent for p in root.rglob("config.json")} | {p.parent for p in root.rglob(SHARED_FILE)}
    for d in sorted(own):
        src = data_dir(d)  # a trial standing on another spec's identical run reads that run's files
        if "_ray" in d.relative_to(root).parts or not (src / "metrics.csv").is_file():
            continue
        try:
            cfg = json.loads((src / "config.json").read_text())
            x, y = read_eval_curve(src)
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as err:
            raise TeamGailError(f"cannot read the run in {src}: {err}.") from None
        if len(x):
            done = (src / "summary.json").exists()
            runs.append(RunCurve(d, str(cfg["env"]), _label(d, cfg), int(cfg["seed"]), x, y, done))
    return runs


def _label(run_dir: Path, cfg: dict) -> str:
    trial = run_dir / "trial.json"
    if trial.is_file():
        info = json.loads(trial.read_text())
        extra = [f"{k}={v}" for k, v in info.get("point", {}).items() if k != "env"]
        return " ".join([info.get("variant", "base"), *extra])
    method = str(cfg.get("method", "?"))
    return f"{method} (discrete)" if method == "rl" and cfg.get("comm_channel") == "discrete" else method


def group_lines(runs: list[RunCurve], rng: np.random.Generator, n_boot: int = 10_000) -> list[Line]:
    """Seeds of each (env, label) cut to their common evaluations (the shortest run), mean and bootstrap CI."""
    groups: dict[tuple[str, str], list[RunCurve]] = {}
    for r in runs:
        groups.setdefault((r.env, r.label), []).append(r)
    lines = []
    for (env, label), members in groups.items():
        members.sort(key=lambda r: r.seed)
        k = min(len(r.steps) for r in members)
        x = members[0].env_steps[:k]
        if any(not np.array_equal(r.env_steps[:k], x) for r in members):
            raise TeamGailError(f"the seeds of {env} {label!r} evaluated at different env steps; rerun them alike.")
        ci = bootstrap_ci(np.stack([r.steps[:k] for r in members]), rng, n_boot=n_boot)
        seeds = tuple(r.seed for r in members)
        lines.append(Line(env, label, x, ci.estimate, ci.low, ci.high, seeds, sum(r.finished for r in members)))
    return sorted(lines, key=lambda ln: (env_sort_key(ln.env), ln.label))


def env_sort_key(env: str) -> tuple[int, int, str]:
    """pp, pcp, fc; then by grid size; unknown ids last."""
    family, _, size = env.partition("-")
    n = size.split("x")[0]
    return (_FAMILY_ORDER.get(family, 9), int(n) if n.isdigit() else 0, env)


def expert_levels(experts: Path | None = None) -> dict[str, float]:
    """Expert steps per episode per env: measured (summary.json of ``kind = "expert"`` runs), else Table 2."""
    if experts is None:
        from teamgail.experts.registry import THESIS_TABLE2

        return {env: mean for env, (mean, _) in THESIS_TABLE2.items()}
    measured: dict[str, list[float]] = {}
    for row in read_expert_summaries(experts):
        measured.setdefault(row["env"], []).append(float(row["mean_steps"]))
    if not measured:
        raise TeamGailError(f"{experts} holds no expert results; run `teamgail sweep studies/table2.toml`.")
    return {env: float(np.mean(v)) for env, v in measured.items()}


def read_expert_summaries(results_dir: Path) -> list[dict]:
    """The summary.json of every expert evaluation under ``results_dir``."""
    rows = []
    for path in sorted(Path(results_dir).rglob("summary.json")):
        data = json.loads(path.read_text())
        if data.get("method") == "expert":
            rows.append(data)
    return rows


def plot_lines(lines: list[Line], levels: dict[str, float], out: Path, title: str, expert_label: str) -> Path:
    """One panel per env (up to 3 per row), a line and CI band per label, the expert level dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    envs = sorted({ln.env for ln in lines}, key=env_sort_key)
    labels = sorted({ln.label for ln in lines})
    colors = {label: f"C{i % 10}" for i, label in enumerate(labels)}
    ncols = min(3, len(envs))
    nrows = math.ceil(len(envs) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.3 * nrows + 0.6), dpi=120, squeeze=False)
    for ax, env in zip(axes.flat, envs):
        for ln in (ln for ln in lines if ln.env == env):
            marker = "o" if len(ln.env_steps) == 1 else None  # a one-evaluation line is otherwise invisible
            ax.plot(ln.env_steps, ln.mean, color=colors[ln.label], label=ln.label, lw=1.5, marker=marker)
            ax.fill_between(ln.env_steps, ln.low, ln.high, color=colors[ln.label], alpha=0.2, lw=0)
        if env in levels:
            ax.axhline(levels[env], color="black", ls="--", lw=1, label=expert_label)
        ax.set_title(env)
        ax.set_xlabel("environment interactions")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 500k, 1M: no overlapping digits
        ax.set_ylabel("steps per episode")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(envs) :]:
        ax.axis("off")
    handles: dict[str, Any] = {}  # label -> matplotlib Artist (matplotlib is imported lazily)
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    ncol = min(5, len(handles)) if ncols > 1 else 2  # one panel is too narrow for a legend of one row
    fig.legend(list(handles.values()), list(handles.keys()), loc="lower center", ncol=ncol, fontsize=8)
    fig.suptitle(title)
    bottom = (0.08 if ncol >= len(handles) else 0.16) if nrows == 1 else 0.05
    fig.tight_layout(rect=(0, bottom, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".tmp.png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return out


def results_table(lines: list[Line], levels: dict[str, float]) -> list[dict[str, object]]:
    """Per line: final mean and 95% CI (the last common evaluation), its env steps, seeds, the expert level."""
    rows: list[dict[str, object]] = []
    for ln in lines:
        rows.append(
            {
                "env": ln.env,
                "label": ln.label,
                "seeds": len(ln.seeds),
                "finished": ln.finished,
                "env_steps": int(ln.env_steps[-1]),
                "final_mean": float(ln.mean[-1]),
                "ci_low": float(ln.low[-1]),
                "ci_high": float(ln.high[-1]),
                "expert": levels.get(ln.env, float("nan")),
            }
        )
    return rows


def _markdown(rows: list[dict[str, object]], title: str) -> str:
    out = [f"# {title}", "", "Final evaluation: mean steps per episode across seeds [bootstrapped 95% CI].", ""]
    out += [
        "| env | method | final | 95% CI | expert | env steps | seeds (finished) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['env']} | {r['label']} | {r['final_mean']:.2f} | [{r['ci_low']:.2f}, {r['ci_high']:.2f}] "
            f"| {r['expert']:.2f} | {r['env_steps']:,} | {r['seeds']} ({r['finished']}) |"
        )
    return "\n".join(out) + "\n"


def _expert_markdown(rows: list[dict]) -> str:
    out = ["# Expert heuristics (thesis Appendix B, Table 2)", ""]
    out += ["| env | measured mean ± std | episodes | thesis Table 2 |", "|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: env_sort_key(r["env"])):
        out.append(
            f"| {r['env']} | {r['mean_steps']:.3f} ± {r['std_steps']:.3f} | {r['episodes']} "
            f"| {r['thesis_mean_steps']:.3f} ± {r['thesis_std_steps']:.3f} |"
        )
    return "\n".join(out) + "\n"


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _keep(runs: list[RunCurve], wanted: Sequence[str], key: Callable[[RunCurve], str], what: str) -> list[RunCurve]:
    """The runs whose ``key`` is in ``wanted`` (all when empty); an error naming the absent ones ({} in ``what``)."""
    if not wanted:
        return runs
    unknown = sorted(set(wanted) - {key(r) for r in runs})
    if unknown:
        head, _, tail = what.partition("{}")  # not str.format: a directory name may hold braces
        raise TeamGailError(f"no evaluated runs {head}{', '.join(unknown)}{tail}.")
    return [r for r in runs if key(r) in wanted]


def plot_results(
    results_dir: Path | Sequence[Path],
    out: Path,
    experts: Path | None = None,
    n_boot: int = 10_000,
    seed: int = 0,
    envs: Sequence[str] = (),
    lines: Sequence[str] = (),
) -> list[Path]:
    """Figure ``curves.png`` + ``results.md`` / ``results.csv`` (or the expert table) in ``out``.

    ``results_dir``: one results directory or several (their runs are drawn together, e.g. a spec
    and the spec that adds one arm to it); ``envs``: only these env panels, ``lines``: only these
    legend entries (a sweep's variant names; default: all of each).
    """
    dirs = [Path(results_dir)] if isinstance(results_dir, (str, Path)) else [Path(d) for d in results_dir]
    if not dirs:
        raise TeamGailError("give at least one results directory.")
    out = Path(out)
    runs = [r for d in dirs for r in find_runs(d)]
    where = ", ".join(map(str, dirs))
    runs = _keep(runs, envs, lambda r: r.env, f"of {{}} in {where}")
    runs = _keep(runs, lines, lambda r: r.label, f"labelled {{}} in {where}")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if not runs:
        rows = [row for d in dirs for row in read_expert_summaries(d)]
        if not rows:
            raise TeamGailError(f"{', '.join(map(str, dirs))} holds no evaluated runs and no expert results.")
        write_text(out / "results.md", _expert_markdown(rows))
        write_text(out / "results.csv", _csv(rows))
        return [out / "results.md", out / "results.csv"]
    levels = expert_levels(experts)
    expert_label = "expert (measured)" if experts is not None else "expert (thesis Table 2)"
    curves = group_lines(runs, np.random.default_rng(seed), n_boot)
    title = " + ".join(d.resolve().name for d in dirs)
    written.append(plot_lines(curves, levels, out / "curves.png", title, expert_label))
    rows = results_table(curves, levels)
    write_text(out / "results.md", _markdown(rows, title))
    write_text(out / "results.csv", _csv(rows))
    return [*written, out / "results.md", out / "results.csv"]
