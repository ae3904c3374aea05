"""Draw the figures of docs/results.md from the committed run files under results/.

.venv/bin/python experiments/learning_figures.py      # writes docs/figures/*, prints the tables
.venv/bin/python experiments/learning_figures.py --update docs/results.md   # and puts the per-run table there

The learning checks (results/METHOD-ENV/seedS, experiments/train_seeds.py) get one PNG each; the
sweeps (results/<spec>/, with a sweep.json) get ``teamgail plot``'s curves.png + results.md in
docs/figures/<figure>/ (SWEEP_FIGURES).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from teamgail.analysis.curves import plot_learning_curves, read_eval_curve
from teamgail.analysis.plots import find_runs, plot_results
from teamgail.atomic import write_text
from teamgail.experiment.shared import data_dir
from teamgail.experts.registry import THESIS_TABLE2

SWEEP_FIGURES: dict[str, tuple[list[str], list[str], list[str]]] = {
    "fig2": (["fig2"], [], []),
    "disc-lr-and-control": (["fig2", "disc-lr", "control"], [], ["ours", "disc-lr-1e-3", "control"]),
    "fig3": (["fig3"], [], []),
    "policy-lr": (["disc-lr", "policy-lr"], ["pp-5x5", "pcp-5x5", "fc-5x5"], ["disc-lr-1e-3", "lr-3e-4"]),
    # Figs. 4-6: their default arms stand on fig2's / fig3's runs of the same config (spec `reuse`).
    "fig4": (["fig4"], [], []),
    "fig5": (["fig5"], [], []),
    # where fc-5x5 learns; pcp-5x5 at the same rate for comparison
    "fig5-disc-lr-1e-3": (["disc-lr"], ["fc-5x5", "pcp-5x5"], ["disc-lr-1e-3", "no-reconstruction-1e-3"]),
    "fig6": (["fig6"], [], []),
    # fig4's `mixed` is the 1e-5 arm of the same config (no BC, 200 iterations)
    "disc-lr-10x10": (["disc-lr-10x10", "fig4"], ["pcp-10x10", "fc-10x10"], ["disc-lr-1e-3", "mixed"]),
    "absorbing": (["absorbing"], [], []),  # beyond the thesis: the termination bias removed (DAC)
    "pretrain-lr": (["pretrain-lr"], [], []),  # beyond the thesis: BC pretraining, online lr 1e-3 vs 1e-4
    "kl-stop": (["kl-stop"], [], []),  # beyond the thesis: pcp-10x10 discriminators with a PPO KL early stop
}
"""docs/figures/<name>: (the results/<spec> dirs drawn together, the env panels, the lines; [] = all)."""

RANDOM_PLAY = {"pp-5x5": 19.84, "pcp-5x5": 38.90}
"""Exact random-play episode lengths (tests/envs/test_contract.py computes them from the rules)."""


def main() -> None:
    """One figure per results/METHOD-ENV directory; a markdown table of final evaluations on stdout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", type=Path, help="a markdown file whose per-run table to replace")
    args = parser.parse_args()
    root, out = Path("results"), Path("docs/figures")
    print("| method | env | seeds | env steps | final eval steps/episode per seed | mean |")
    print("|---|---|---|---|---|---|")
    for group in sorted(p for p in root.iterdir() if p.is_dir() and not (p / "sweep.json").exists()):
        method, env = group.name.split("-", 1)
        if env.startswith("lfd-"):  # nocomm-lfd / comm-lfd
            method, env = f"{method}-lfd", env[4:]
        seed_dirs = sorted(d for d in group.iterdir() if (d / "metrics.csv").exists())
        if not seed_dirs:
            continue
        levels = {"expert (Table 2)": THESIS_TABLE2[env][0]}
        if env in RANDOM_PLAY:
            levels["random"] = RANDOM_PLAY[env]
        plot_learning_curves({method: seed_dirs}, out / f"{group.name}.png", f"{method} on {env}", levels)
        done = [json.loads((d / "summary.json").read_text()) for d in seed_dirs if (d / "summary.json").exists()]
        finals = [s["final_eval_mean_steps"] for s in done]
        mean = f"{sum(finals) / len(finals):.2f}" if finals else "—"
        steps = max((s["env_steps"] for s in done), default=0)
        per_seed = ", ".join(f"{f:.2f}" for f in finals)
        print(f"| {method} | {env} | {len(done)}/{len(seed_dirs)} | {steps:,} | {per_seed} | {mean} |")

    print()
    table = sweep_table(root)
    print(table)
    if args.update is not None:
        write_text(args.update, replace_table(args.update.read_text(), table))
        print(f"updated the per-run table of {args.update}")
    for name, (specs, envs, lines) in SWEEP_FIGURES.items():
        if not (root / specs[0]).is_dir():
            continue  # the figure's own spec has not been run yet
        dirs = [root / spec for spec in specs if (root / spec).is_dir()]
        runs = [r for d in dirs for r in find_runs(d)]
        keep_envs = [e for e in envs if e in {r.env for r in runs}]
        keep_lines = [x for x in lines if x in {r.label for r in runs}]
        for path in plot_results(dirs, out / name, envs=keep_envs, lines=keep_lines):
            print(f"wrote {path}")


def sweep_table(root: Path, last: int = 5) -> str:
    """Markdown: every sweep run with its env steps, final eval, mean of the last ``last`` evals, best eval."""
    lines = [
        f"| spec | variant | env | seed | env steps | final eval | mean of last {last} evals | best | finished |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for spec in sorted(p for p in root.iterdir() if (p / "sweep.json").exists()):
        for run in sorted(spec.glob("*/*/seed*")):
            src = data_dir(run)  # a shared trial (reuse): the run it stands on
            if not (run / "trial.json").exists() or not (src / "metrics.csv").exists():
                continue  # not a trial, or one that has not logged an iteration yet
            trial = json.loads((run / "trial.json").read_text())
            x, y = read_eval_curve(src)
            if not len(y):
                continue
            env = trial["point"].get("env", json.loads((src / "config.json").read_text())["env"])
            done = "yes" if (src / "summary.json").exists() else "no"
            if src != run:
                done += f" (= {src.relative_to(root.resolve()).parts[0]})"
            lines.append(
                f"| {spec.name} | {trial['variant']} | {env} | {trial['seed']} | {int(x[-1]):,} | {y[-1]:.2f} | "
                f"{y[-last:].mean():.2f} | {y.min():.2f} | {done} |"
            )
    return "\n".join(lines)


def replace_table(text: str, table: str) -> str:
    """``text`` with the markdown table that starts with ``table``'s header line replaced by ``table``."""
    header, lines = table.splitlines()[0], text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.rstrip("\n") == header]
    if len(starts) != 1:
        raise SystemExit(f"expected one per-run table (a line {header!r}), found {len(starts)}.")
    end = starts[0]
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    return "".join(lines[: starts[0]]) + table + "\n" + "".join(lines[end:])


if __name__ == "__main__":
    main()
