"""Re-evaluate every finished sweep run's final checkpoint on many episodes, against the learning targets.

.venv/bin/python studies/final_evals.py [--episodes 1000] [--specs fig2 disc-lr ...]

A run's logged evaluations use 100 episodes (standard error ~0.3–0.8 steps), too few to say
whether a mean lands on one side of a target 0.2 steps away. This plays ``--episodes`` fresh
episodes (sampled actions, ``replay.FINAL_EVAL_SEED``, the same for every run) with each finished
run's final policy (results/<spec>/<variant>/<point>/seedS/checkpoint.pt, present only where the
run was trained: checkpoints are not committed) through ``replay.final_eval``, which caches the
figures next to it in final-eval-N.json. That file is committed, so `teamgail report` (make
results) reads the figures without the checkpoints. Prints one markdown
row per (spec, variant, env): the per-seed means, the mean over seeds ± its standard error (the
spread of the seed means), and the target.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from teamgail.experiment.replay import final_eval
from teamgail.experiment.shared import data_dir
from teamgail.experts.registry import THESIS_TABLE2

TARGET_FACTORS = {"pp-5x5": 1.2, "pcp-5x5": 1.2, "fc-5x5": 1.5, "pcp-10x10": 1.3}
"""The learning targets as multiples of the thesis' expert (Table 2): ≤ 1.2× / 1.2× / 1.5× at 2M env
steps without BC, ≤ 1.3× on pcp-10x10 with online BC at 800k (studies/report.toml's ``targets``)."""


def table(root: Path, specs: list[str] | None, episodes: int) -> str:
    """Markdown: per (spec, variant, env), the seeds' final means and their mean ± standard error."""
    groups: dict[tuple[str, str, str], list[tuple[int, dict]]] = defaultdict(list)
    for spec_dir in sorted(p for p in root.iterdir() if (p / "sweep.json").exists()):
        if specs and spec_dir.name not in specs:
            continue
        for run in sorted(spec_dir.glob("*/*/seed*")):
            if not (run / "trial.json").exists():
                continue
            record = final_eval(run, episodes)
            if record is None:
                continue
            trial = json.loads((run / "trial.json").read_text())
            env = json.loads((data_dir(run) / "config.json").read_text())["env"]
            groups[(spec_dir.name, trial["variant"], env)].append((trial["seed"], record))
    lines = [
        f"| spec | variant | env | env steps | final mean steps/episode per seed ({episodes} episodes each) "
        "| mean over seeds ± s.e. | learning target | met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (spec, variant, env), rows in sorted(groups.items()):
        rows.sort(key=lambda x: x[0])
        means = np.array([r["mean_steps"] for _, r in rows])
        per_seed = ", ".join(f"s{s}: {r['mean_steps']:.2f}" for s, r in rows)
        se = f" ± {means.std(ddof=1) / math.sqrt(len(means)):.2f}" if len(means) > 1 else ""
        factor = TARGET_FACTORS.get(env)
        target = factor * THESIS_TABLE2[env][0] if factor else None
        met = "—" if target is None else ("yes" if means.mean() <= target else "no")
        steps = max(r["env_steps"] for _, r in rows)
        lines.append(
            f"| {spec} | {variant} | {env} | {steps:,} | {per_seed} | {means.mean():.2f}{se} (n={len(means)}) | "
            f"{'' if target is None else f'≤ {target:.1f}'} | {met} |"
        )
    return "\n".join(lines)


def main() -> None:
    """Parse the flags, evaluate what is missing, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000, help="fresh episodes per run (default 1000)")
    parser.add_argument("--specs", nargs="*", help="results/<spec> names to include (default: all sweeps)")
    parser.add_argument("--results", type=Path, default=Path("results"), help="the results root")
    args = parser.parse_args()
    if args.episodes < 2:
        parser.error(f"--episodes must be at least 2 (a standard error needs two), got {args.episodes}")
    if not args.results.is_dir():
        parser.error(f"results directory {args.results} does not exist")
    print(table(args.results, args.specs, args.episodes))


if __name__ == "__main__":
    main()
