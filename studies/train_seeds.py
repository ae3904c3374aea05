"""Train one method on one env for several seeds at a fixed budget of env steps (the learning checks).

Resumable: finished seeds are skipped, killed ones resumed from their checkpoint. Run dirs go to
results/METHOD-ENV/seedS (metrics.csv, config.json and summary.json are committed; checkpoints and
TensorBoard events are not). Prints the final evaluation per seed and their mean.

    # rl with the differentiable channel on pp-5x5, 2M env steps (target <= 12 steps/episode)
    .venv/bin/python studies/train_seeds.py --method rl --comm-channel differentiable --env pp-5x5
    # the thesis method without BC at 2M env steps (targets: pp 10.3, pcp 11.6, fc 21.7)
    .venv/bin/python studies/train_seeds.py --method ours --env pcp-5x5
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

from teamgail.experiment.config import TrainConfig
from teamgail.experiment.run import resume, train
from teamgail.experiment.shared import same_config


def main() -> None:
    """Train (or resume) every seed, then print the table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--env-steps", type=int, default=2_000_000)
    parser.add_argument("--env", default="pp-5x5")
    parser.add_argument("--method", default="rl", choices=["rl", "ours", "comm-lfd", "nocomm-lfd", "control"])
    parser.add_argument("--comm-channel", choices=["differentiable", "discrete"], help="default: the method's")
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args()
    iterations = math.ceil(args.env_steps / 4096)
    cfg = TrainConfig(
        env=args.env, method=args.method, comm_channel=args.comm_channel, iterations=iterations, eval_every=10
    )
    rows = []
    for seed in args.seeds:
        run_dir = args.out / f"{args.method}-{args.env}" / f"seed{seed}"
        if (run_dir / "config.json").exists() and not same_config(replace(cfg, seed=seed), run_dir / "config.json"):
            # e.g. rl's channel: the dir name does not say it, so a saved run of the other one must not stand in
            raise SystemExit(f"{run_dir} holds a run of another config; pass its options or choose another --out.")
        if (run_dir / "summary.json").exists():
            summary = json.loads((run_dir / "summary.json").read_text())
        elif (run_dir / "config.json").exists():
            summary = resume(run_dir, progress=True)
        else:
            summary = train(cfg, seed=seed, run_dir=run_dir, progress=True)
        rows.append(summary)
        print(json.dumps(summary), flush=True)
    finals = [r["final_eval_mean_steps"] for r in rows]
    print(f"{args.env} {args.method}: final eval steps per episode {finals}; mean {sum(finals) / len(finals):.2f}")


if __name__ == "__main__":
    main()
