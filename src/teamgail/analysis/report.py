"""``teamgail report``: the README's results table, docs/results.md's tables and every figure, from results/.

What is generated is declared in studies/report.toml (tables, figures) and studies/claims.toml
(the thesis' claims, claims.py). A page holds ``<!-- report:NAME -->`` ... ``<!-- /report:NAME -->``
markers (pages.fill_marked); ``render_page`` fills each from the run directories, so no number in
them is typed by hand, and ``check`` says which page differs from what it would write (the test
suite runs it). Table kinds:

- ``matrix``: rows × columns of arms (a column's ``runs`` glob is formatted with the row's keys);
- ``arms``: one arm per row with its per-seed values and the code that produced them;
- ``targets``: arms against a multiple of the thesis' expert (Table 2);
- ``rerun``: the same configs trained again (an engine change): is the new mean inside the old CI;
- ``experts``: the expert heuristics against Table 2; ``runs``: every run directory, one row each;
- ``channel``, ``action-use``, ``pretrained``: the probe scripts' JSON outputs (probes.py).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.analysis.claims import Arm, RunValue, claims_table, code_of, eval_curve, load_claims, make_arm, read_toml
from teamgail.analysis.pages import fill_marked, marked_names
from teamgail.analysis.probes import MAKERS
from teamgail.errors import TeamGailError
from teamgail.experiment.shared import data_dir

PREFIX = "report:"


@dataclass(frozen=True)
class Sources:
    """Where the report reads from."""

    results: Path
    """The results root (run directories under it)."""
    spec: Path
    """studies/report.toml."""
    claims: Path
    """studies/claims.toml."""


def _expert(env: str) -> float:
    from teamgail.experts.registry import THESIS_TABLE2

    return THESIS_TABLE2[env][0]


def _codes(arms: list[Arm]) -> str:
    """A footnote naming the code behind the table's runs (provenance.json), with counts."""
    counts = Counter(code for _, code in {(r.source, r.code) for a in arms for r in a.runs})
    if not counts:
        return ""
    parts = [f"{code} ({n} run{'s' if n > 1 else ''})" for code, n in sorted(counts.items())]
    return "\nCode: " + ", ".join(parts) + ".\n"


def _episodes(arms: list[Arm]) -> str:
    """A footnote when some final values are logged 100-episode evaluations rather than 1,000-episode ones."""
    counts = Counter(e for _, e in {(r.source, r.episodes) for a in arms if a.metric == "final" for r in a.runs})
    if set(counts) <= {1000}:
        return ""
    parts = [f"{n} on {e:,} episodes" for e, n in sorted(counts.items())]
    why = "1,000: the final policy re-evaluated; else its last logged evaluation"
    return f"\nFinal values: {', '.join(parts)} ({why}).\n"


def _values(runs: tuple[RunValue, ...]) -> str:
    return ", ".join(f"{r.value:.2f}" for r in runs) or "—"


def _matrix(results: Path, table: dict[str, Any], link_prefix: str) -> str:
    columns, metric = table["columns"], table.get("metric", "final")
    head = [table.get("row_header", "setting")]
    if table.get("expert", False):
        head.append("expert (Table 2)")
    head += [c["name"] for c in columns]
    ratio = table.get("ratio")
    if ratio:
        head.append(f"{ratio} × expert")
    head.append("seeds")
    if table.get("link"):
        head.append("figure")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    every: list[Arm] = []
    for row in table["rows"]:
        row = {"label": row} if isinstance(row, str) else row
        keys = {"row": row["label"], **row}
        arms = [make_arm(results, c["name"], c["runs"].format(**keys), c.get("metric", metric)) for c in columns]
        every += arms
        best = min((a.mean for a in arms if a.runs), default=float("nan"))
        cells = [row["label"]]
        if table.get("expert", False):
            cells.append(f"{_expert(row.get('env', row['label'])):.2f}")
        bold = table.get("bold", False)
        cells += [f"**{a.cell()}**" if bold and a.runs and a.mean == best else a.cell() for a in arms]
        if ratio:
            arm = next(a for a in arms if a.name == ratio)
            cells.append(f"{arm.mean / _expert(row.get('env', row['label'])):.2f}" if arm.runs else "—")
        counts = {a.seeds for a in arms}
        cells.append(str(counts.pop()) if len(counts) == 1 else " / ".join(str(a.seeds) for a in arms))
        if table.get("link"):
            name = row.get(table["link"], "")
            cells.append(f"[{name}]({link_prefix}figures/{name}/curves.png)" if name else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + _episodes(every) + _codes(every)


def _arms(results: Path, table: dict[str, Any]) -> str:
    metric = table.get("metric", "final")
    lines = ["| arm | per seed | mean [95 % CI] | seeds |", "|---|---|---|---|"]
    arms = [make_arm(results, r["label"], r["runs"], r.get("metric", metric)) for r in table["rows"]]
    for a in arms:
        lines.append(f"| {a.name} | {_values(a.runs)} | {a.cell()} | {a.seeds} |")
    return "\n".join(lines) + "\n" + _episodes(arms) + _codes(arms)


def _targets(results: Path, table: dict[str, Any]) -> str:
    lines = [
        "| setting | target | per seed | mean [95 % CI] | seeds | verdict |",
        "|---|---|---|---|---|---|",
    ]
    arms = []
    for r in table["rows"]:
        arm = make_arm(results, r["label"], r["runs"])
        arms.append(arm)
        target = float(r["factor"]) * _expert(r["env"])
        if not arm.runs:
            verdict = "not run"
        else:
            verdict = "met" if arm.high <= target else "missed" if arm.low > target else "inconclusive"
        lines.append(
            f"| {arm.name} | ≤ {target:.1f} ({r['factor']}× {_expert(r['env']):.2f}) | {_values(arm.runs)} "
            f"| {arm.cell()} | {arm.seeds} | **{verdict}** |"
        )
    return "\n".join(lines) + "\n" + _episodes(arms) + _codes(arms)


def _rerun(results: Path, table: dict[str, Any]) -> str:
    lines = [
        "| setting | runs | per seed | mean [95 % CI] | new mean inside the old CI |",
        "|---|---|---|---|---|",
    ]
    arms = []
    for r in table["rows"]:
        old, new = make_arm(results, "old", r["old"]), make_arm(results, "new", r["new"])
        arms += [old, new]
        inside = "" if not (old.runs and new.runs) else ("yes" if old.low <= new.mean <= old.high else "**no**")
        lines.append(f"| {r['label']} | {r.get('old_name', 'before')} | {_values(old.runs)} | {old.cell()} | |")
        lines.append(f"| {r['label']} | {r.get('new_name', 'after')} | {_values(new.runs)} | {new.cell()} | {inside} |")
    return "\n".join(lines) + "\n" + _episodes(arms) + _codes(arms)


def _experts(results: Path, table: dict[str, Any]) -> str:
    from teamgail.analysis.plots import env_sort_key, read_expert_summaries

    rows = read_expert_summaries(results / table["dir"])
    lines = [
        "| env | measured mean ± std | episodes | thesis Table 2 | mean off by | std off by |",
        "|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: env_sort_key(r["env"])):
        dm = 100 * (r["mean_steps"] / r["thesis_mean_steps"] - 1)
        ds = 100 * (r["std_steps"] / r["thesis_std_steps"] - 1)
        lines.append(
            f"| {r['env']} | {r['mean_steps']:.3f} ± {r['std_steps']:.3f} | {r['episodes']:,} "
            f"| {r['thesis_mean_steps']:.3f} ± {r['thesis_std_steps']:.3f} | {dm:+.1f} % | {ds:+.1f} % |"
        )
    return "\n".join(lines) + "\n"


def _runs(results: Path, table: dict[str, Any]) -> str:
    """Every sweep trial under ``results``: its env steps, final evaluations and the code that produced it."""
    last = int(table.get("last", 5))
    lines = [
        f"| spec | variant | env | seed | env steps | final policy, 1,000 episodes | last logged eval "
        f"| mean of last {last} | best | code |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for spec in sorted(p for p in results.iterdir() if (p / "sweep.json").is_file()):
        for run in sorted(spec.glob("*/*/seed*")):
            src = data_dir(run)
            if not (run / "trial.json").is_file() or not (src / "metrics.csv").is_file():
                continue
            curve = np.array(eval_curve(src))
            if not len(curve):
                continue
            trial = json.loads((run / "trial.json").read_text())
            config = json.loads((src / "config.json").read_text())
            summary = src / "summary.json"
            steps = json.loads(summary.read_text())["env_steps"] if summary.is_file() else None
            cached = src / "final-eval-1000.json"
            final = f"{json.loads(cached.read_text())['mean_steps']:.2f}" if cached.is_file() else "—"
            code = code_of(src) if src == run else f"= {src.relative_to(results.resolve()).parts[0]}"
            lines.append(
                f"| {spec.name} | {trial['variant']} | {config['env']} | {trial['seed']} "
                f"| {'unfinished' if steps is None else f'{steps:,}'} | {final} | {curve[-1]:.2f} "
                f"| {curve[-last:].mean():.2f} | {curve.min():.2f} | {code} |"
            )
    return "\n".join(lines) + "\n"


def render_block(name: str, src: Sources, link_prefix: str) -> str:
    """The markdown of block ``name`` (``claims``, ``claims-summary`` or a table of report.toml)."""
    if name in ("claims", "claims-summary"):
        claims = load_claims(src.claims, src.results)
        text = claims_table(claims, link_prefix=f"{link_prefix}results.md#" if link_prefix else "#")
        return text if name == "claims" else text.split("\n\n")[-1]
    tables = {t["name"]: t for t in read_toml(src.spec).get("table", [])}
    if name not in tables:
        raise TeamGailError(f"no table {name!r} in {src.spec}; the page's <!-- {PREFIX}{name} --> has nothing to fill.")
    table = tables[name]
    kind = table.get("kind", "matrix")
    if kind == "matrix":
        return _matrix(src.results, table, link_prefix)
    makers = {"arms": _arms, "targets": _targets, "rerun": _rerun, "experts": _experts, "runs": _runs, **MAKERS}
    if kind not in makers:
        raise TeamGailError(f"{src.spec}: table {name!r} has unknown kind {kind!r}.")
    return makers[kind](src.results, table)


def render_page(text: str, src: Sources, link_prefix: str = "") -> str:
    """``text`` with every ``report:NAME`` block filled; ``link_prefix`` leads links (``docs/`` in the README)."""
    for marker in marked_names(text, PREFIX):
        text = fill_marked(text, marker, render_block(marker.removeprefix(PREFIX), src, link_prefix))
    return text


def pages(docs: Path, readme: Path) -> dict[Path, str]:
    """The pages the report fills and the link prefix each needs to reach docs/figures."""
    return {readme: f"{docs.name}/", docs / "results.md": ""}


def stale_pages(src: Sources, docs: Path, readme: Path) -> list[Path]:
    """The pages whose generated blocks differ from what the results would give."""
    return [p for p, prefix in pages(docs, readme).items() if render_page(p.read_text(), src, prefix) != p.read_text()]


def draw_figures(src: Sources, docs: Path) -> list[Path]:
    """Every figure of report.toml into ``docs``/figures: sweeps' curves (plots.py) and plain runs' curves."""
    from teamgail.analysis.curves import plot_learning_curves
    from teamgail.analysis.plots import find_runs, plot_results

    written: list[Path] = []
    for fig in read_toml(src.spec).get("figure", []):
        out = docs / "figures" / fig["name"]
        if "runs" in fig:  # plain runs (no sweep): one learning-curve PNG
            dirs = sorted(d for d in src.results.glob(fig["runs"]) if (d / "metrics.csv").is_file())
            if dirs:
                levels = {"expert (Table 2)": _expert(fig["env"]), **fig.get("levels", {})}
                png = out.with_suffix(".png")
                written.append(plot_learning_curves({fig["label"]: dirs}, png, fig["title"], levels))
            continue
        specs = [src.results / s for s in fig["specs"] if (src.results / s).is_dir()]
        if not specs or specs[0].name != fig["specs"][0]:
            continue  # the figure's own spec has not been run yet
        runs = [r for d in specs for r in find_runs(d)]
        envs = [e for e in fig.get("envs", []) if e in {r.env for r in runs}]
        lines = [x for x in fig.get("lines", []) if x in {r.label for r in runs}]
        written += plot_results(specs, out, envs=envs, lines=lines)
    return written


def report(src: Sources, docs: Path, readme: Path, figures: bool = True, check: bool = False) -> list[Path]:
    """Write (or, with ``check``, compare) the pages and draw the figures; the paths written."""
    for path in pages(docs, readme):
        if not path.is_file():
            raise TeamGailError(f"{path} does not exist; the report fills its <!-- {PREFIX}NAME --> blocks.")
    if check:
        stale = stale_pages(src, docs, readme)
        if stale:
            names = ", ".join(map(str, stale))
            raise TeamGailError(f"{names} differ from what results/ gives; run `make results` and commit.")
        return []
    written = []
    for path, prefix in pages(docs, readme).items():
        new = render_page(path.read_text(), src, prefix)
        if new != path.read_text():
            path.write_text(new)
        written.append(path)
    if figures:
        written += draw_figures(src, docs)
    return written


def command(results: Path, docs: Path, readme: Path, figures: bool, check: bool) -> None:
    """``teamgail report``: read the specs beside ``results`` (../studies/), then write or check the pages."""
    spec = results.resolve().parent / "studies"
    src = Sources(results, spec / "report.toml", spec / "claims.toml")
    for path in report(src, docs, readme, figures=figures, check=check):
        print(f"wrote {path}")
    if check:
        print("the generated pages are up to date")
