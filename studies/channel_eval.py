"""A team's performance over a constrained channel: each trained run evaluated under every constraint's strengths.

.venv/bin/python studies/channel_eval.py measure results/channel-pcp5 [--episodes 200] [--out results/channel]
    [--only VARIANT ...] [--label NAME]
.venv/bin/python studies/channel_eval.py report results/channel [--page docs/channel.md] [--block pcp5]
    [--name PREFIX]
.venv/bin/python studies/channel_eval.py probe RUN_DIR [RUN_DIR ...] [--page docs/channel.md]

``measure`` plays, for every finished run under the sweep's results directory (VARIANT/POINT/seedS
with a checkpoint.pt), ``--episodes`` fresh episodes (seed 12345, sampled actions) on the perfect
channel and on each setting of ``SETTINGS`` — Gaussian noise σ, drop-out p, bits per component,
range R (cells) and a one-step delay — and appends the mean steps per episode to
``OUT/<spec>-<variant>.json`` (settings already measured are skipped, so it resumes). Runs whose
training has not finished are measured at their latest checkpoint, and the iteration is recorded.
``--label`` records the selected variant under another name (a sweep that trained the clean team
under a name of its own, e.g. ``engine-check``'s ``fc-5x5-disc-lr-1e-3``, enters a table as ``clean``).
One OUT folder holds one setting's table: ``results/channel`` pcp-5x5, ``results/channel-fc5-eval`` fc-5x5
(a sweep's own results folder holds its runs).

``report`` draws one figure per constraint (mean steps per episode against its strength, a line
per training variant, 95% percentile-bootstrap CIs over the seeds) into OUT as ``PREFIX-<constraint>.png``
(PREFIX: ``--name``, default the first record's spec), and writes the table — every variant × setting,
and the fewest bits whose mean stays within 5 % of the perfect channel's — into the page's
``<!-- channel:BLOCK -->`` block (``--block``, default ``pcp5``). ``probe`` runs ``teamgail probe``'s
linear probes (200 episodes, perfect channel) on each run and writes their tables, with the plots
beside them in OUT, into the ``<!-- channel:probe -->`` block.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from teamgail.analysis.pages import fill_marked
from teamgail.analysis.stats import bootstrap_ci
from teamgail.atomic import atomic_path, write_text
from teamgail.experiment.replay import evaluate_run
from teamgail.nn.channel import ChannelConfig

EVAL_SEED = 12345
SETTINGS: dict[str, list[float]] = {
    "noise": [0.1, 0.25, 0.5, 1.0, 2.0],
    "drop": [0.1, 0.25, 0.5, 0.75, 1.0],
    "bits": [8, 6, 4, 3, 2, 1],
    "range": [3, 2, 1, 0],
    "delay": [1],
}
"""Strengths per constraint, from mild to harsh (the perfect channel is every constraint's strength 0)."""
LABELS = {"noise": "noise σ", "drop": "drop-out p", "bits": "bits per component", "range": "range R (cells)"}
LABELS["delay"] = "delay (steps)"


def channel(kind: str, strength: float) -> ChannelConfig:
    """The channel of one setting (``perfect`` for the kind ``perfect``)."""
    if kind == "perfect":
        return ChannelConfig()
    if kind in ("noise", "drop"):
        return ChannelConfig(noise=float(strength)) if kind == "noise" else ChannelConfig(drop=float(strength))
    if kind == "bits":
        return ChannelConfig(bits=int(strength))
    return ChannelConfig(range=int(strength)) if kind == "range" else ChannelConfig(delay=int(strength))


def runs(results: Path) -> list[Path]:
    """Run directories (VARIANT/POINT/seedS) under a sweep's results with a checkpoint."""
    return sorted(p.parent for p in results.glob("*/*/seed*/checkpoint.pt"))


def measure(results: Path, out: Path, episodes: int, only: list[str] | None = None, label: str | None = None) -> None:
    """Evaluate every run (of the variants ``only``) under every setting, appending to OUT/<spec>-<variant>.json
    (``variant`` recorded as ``label`` when given)."""
    torch.set_num_threads(1)
    # ``only`` names variants (``ours``) or one grid point of a variant (``ours/env=pcp-10x10``).
    chosen = [run for run in runs(results) if not only or {run.parts[-3], "/".join(run.parts[-3:-1])} & set(only)]
    if not chosen:
        raise SystemExit(
            f"no run with a checkpoint.pt under {results}/VARIANT/POINT/seedS" + (f" for {only}" if only else "")
        )
    if label is not None and len({run.parts[-3] for run in chosen}) > 1:
        raise SystemExit(
            f"--label names one variant, but the runs under {results} have several; select one with --only"
        )
    out.mkdir(parents=True, exist_ok=True)
    for run in chosen:
        variant, seed = label or run.parts[-3], run.name
        path = out / f"{results.name}-{variant}.json"
        env = json.loads((run / "config.json").read_text())["env"]
        fresh: dict[str, Any] = {"spec": results.name, "variant": variant, "env": env, "runs": [], "rows": []}
        record: dict[str, Any] = json.loads(path.read_text()) if path.exists() else fresh
        rows: list[dict[str, Any]] = record["rows"]
        # Where each seed came from, relative to the results' parent (the checkpoints are not committed).
        source = str(run.relative_to(results.parent))
        if source not in record.setdefault("runs", []):
            record["runs"].append(source)
        state = torch.load(run / "checkpoint.pt", weights_only=True, map_location="cpu")
        iteration = int(state["iteration"])
        done = {(r["seed"], r["kind"], r["strength"], r["iteration"]) for r in rows}
        for kind, strength in [("perfect", 0.0)] + [(k, float(s)) for k, v in SETTINGS.items() for s in v]:
            if (seed, kind, strength, iteration) in done:
                continue
            stats = evaluate_run(run, episodes, EVAL_SEED, channel=channel(kind, strength))
            rows.append(
                {
                    "seed": seed,
                    "iteration": iteration,
                    "kind": kind,
                    "strength": strength,
                    "episodes": stats.episodes,
                    "mean_steps": stats.mean,
                    "success_rate": stats.success_rate,
                }
            )
            print(f"{variant} {seed} it{iteration} {kind}={strength}: {stats.mean:.2f}", flush=True)
            write_text(path, json.dumps(record, indent=2) + "\n")


def _latest(rows: list[dict]) -> list[dict]:
    """Each seed's rows at its latest measured iteration."""
    last: dict[str, int] = {}
    for r in rows:
        last[r["seed"]] = max(last.get(r["seed"], -1), r["iteration"])
    return [r for r in rows if r["iteration"] == last[r["seed"]]]


def _values(rows: list[dict], kind: str, strength: float) -> np.ndarray:
    """Mean steps per episode [S] of each seed at one setting."""
    return np.array([r["mean_steps"] for r in rows if r["kind"] == kind and r["strength"] == strength])


def report(out: Path, page: Path | None, block: str = "pcp5", name: str | None = None, n_boot: int = 10_000) -> None:
    """Figures per constraint (OUT/NAME-<constraint>.png) and the page's ``channel:BLOCK`` table from OUT/*.json."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [json.loads(p.read_text()) for p in sorted(out.glob("*.json"))]
    # The clean-trained team first: the column every constrained-trained one is compared with.
    records = sorted((r for r in records if r.get("rows")), key=lambda r: (r["variant"] != "clean", r["variant"]))
    if not records:
        raise SystemExit(f"no measured rows in {out}/*.json; run `measure` first")
    data = {r["variant"]: _latest(r["rows"]) for r in records}
    spec = name or records[0]["spec"]
    where = records[0].get("env", spec)
    for kind, strengths in SETTINGS.items():
        fig, ax = plt.subplots(figsize=(4.6, 3.2))
        for variant, rows in data.items():
            xs = [0.0] + [float(s) for s in strengths] if kind not in ("bits",) else [float(s) for s in strengths]
            cis = []
            for x in xs:
                v = _values(rows, "perfect", 0.0) if (x == 0.0 and kind != "bits") else _values(rows, kind, x)
                cis.append(bootstrap_ci(v, np.random.default_rng(0), n_boot) if v.size else None)
            ok = [(x, c) for x, c in zip(xs, cis) if c is not None]
            if not ok:
                continue
            est = np.array([float(c.estimate) for _, c in ok])
            low, high = np.array([float(c.low) for _, c in ok]), np.array([float(c.high) for _, c in ok])
            seeds = len({r["seed"] for r in rows})
            line = ax.errorbar(
                [x for x, _ in ok],
                est,
                yerr=[est - low, high - est],
                marker="o",
                capsize=3,
                label=f"{variant} ({seeds})",
            )
            if kind == "bits":  # the perfect channel as a reference level
                ref = _values(rows, "perfect", 0.0)
                ax.axhline(float(ref.mean()), color=line[0].get_color(), ls=":", lw=1)
        ax.set_xlabel(LABELS[kind] + (" (dotted: perfect channel)" if kind == "bits" else ""))
        ax.set_ylabel("steps per episode (lower is better)")
        if kind == "bits":
            ax.invert_xaxis()
        ax.set_title(f"{where}: trained variant (seeds), evaluated under {kind}", fontsize=8)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"{spec}-{kind}.png"
        with atomic_path(path, suffix=".tmp.png") as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
        print(f"wrote {path}")
    body = table(data, n_boot)
    print(body)
    if page is not None:
        write_text(page, fill_marked(page.read_text(), f"channel:{block}", body))
        print(f"filled {page}")


def table(data: dict[str, list[dict]], n_boot: int) -> str:
    """Markdown: a row per setting, a column per variant (mean [95% bootstrap CI] over the seeds), then the bits
    needed."""
    settings = [("perfect", 0.0)] + [(k, float(s)) for k, v in SETTINGS.items() for s in v]
    head = ["evaluated on →"] + [("perfect" if k == "perfect" else f"{k} {s:g}") for k, s in settings]
    lines = []
    for variant, rows in data.items():
        iters = sorted({r["iteration"] for r in rows})
        cells = [f"{variant} (seeds {len({r['seed'] for r in rows})}, iteration {'/'.join(map(str, iters))})"]
        for kind, s in settings:
            v = _values(rows, kind, s)
            if not v.size:
                cells.append("—")
                continue
            ci = bootstrap_ci(v, np.random.default_rng(0), n_boot)
            cells.append(f"{float(ci.estimate):.2f} [{float(ci.low):.1f}, {float(ci.high):.1f}]")
        lines.append(cells)
    # Transposed: settings down, variants across (one column per trained variant reads more easily).
    out = ["| setting | " + " | ".join(row[0] for row in lines) + " |", "|---" * (len(lines) + 1) + "|"]
    for j, name in enumerate(head[1:], start=1):
        out.append(f"| {name} | " + " | ".join(row[j] for row in lines) + " |")
    for variant, rows in data.items():
        perfect = _values(rows, "perfect", 0.0)
        enough = [
            int(b)
            for b in SETTINGS["bits"]
            if _values(rows, "bits", float(b)).size
            and bootstrap_ci(_values(rows, "bits", float(b)), np.random.default_rng(0), n_boot).estimate
            <= 1.05 * perfect.mean()
        ]
        fewest = min(enough) if enough else None
        out.append("")
        out.append(
            f"{variant}: perfect channel {perfect.mean():.2f} steps; fewest bits per component within 5 % of it: "
            + (f"**{fewest}**" if fewest is not None else f"none of {SETTINGS['bits']}")
            + "."
        )
    return "\n".join(out) + "\n"


def probe_block(run_dirs: list[Path], out: Path, page: Path | None, episodes: int = 200) -> None:
    """The probe tables of ``run_dirs`` (perfect channel, seed 12345), plots in OUT, into the page's probe block."""
    from teamgail.analysis.probe import plot, probe_run
    from teamgail.analysis.probe import table as probe_table

    torch.set_num_threads(1)
    parts = []
    for run in run_dirs:
        rows, title = probe_run(run, episodes, EVAL_SEED)
        name = f"{run.parts[-3]}-{run.name}"
        plot(rows, title, out / f"probe-{name}.png")
        parts.append(probe_table(rows, f"{'/'.join(run.parts[-4:])}"))
    body = "\n\n".join(parts) + "\n"
    print(body)
    if page is not None:
        write_text(page, fill_marked(page.read_text(), "channel:probe", body))
        print(f"filled {page}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("measure", help="evaluate every run of a sweep under every setting")
    m.add_argument("results", type=Path, help="a sweep's results directory, e.g. results/channel-pcp5")
    m.add_argument("--episodes", type=int, default=200)
    m.add_argument("--out", type=Path, default=Path("results/channel"))
    m.add_argument("--only", nargs="+", default=None, help="only these training variants (VARIANT or VARIANT/POINT)")
    m.add_argument("--label", default=None, help="record the (one) selected variant under this name, e.g. clean")
    r = sub.add_parser("report", help="figures and the table from the measured files")
    r.add_argument("out", type=Path, nargs="?", default=Path("results/channel"))
    r.add_argument("--page", type=Path, default=None, help="fill this page's channel:BLOCK block")
    r.add_argument("--block", default="pcp5", help="the page's block: channel:BLOCK (default pcp5)")
    r.add_argument("--name", default=None, help="the figures' prefix (default: the first record's spec)")
    q = sub.add_parser("probe", help="linear probes of what the runs' messages encode")
    q.add_argument("runs", type=Path, nargs="+")
    q.add_argument("--out", type=Path, default=Path("results/channel"))
    q.add_argument("--page", type=Path, default=None, help="fill this page's channel:probe block")
    args = ap.parse_args()
    if args.cmd == "probe":
        probe_block(args.runs, args.out, args.page)
    elif args.cmd == "measure":
        if args.episodes < 1:
            ap.error(f"--episodes must be positive, got {args.episodes}")
        measure(args.results, args.out, args.episodes, args.only, args.label)
    else:
        report(args.out, args.page, args.block, args.name)


if __name__ == "__main__":
    main()
