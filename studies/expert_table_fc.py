"""Episode-length table of the FireCommander expert against thesis Table 2 (ENVS.md §5.1).

Usage: ``.venv/bin/python studies/expert_table_fc.py [--episodes 2000] [--envs 100] [--seed 0] [ids...]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from teamgail.envs.registry import make_env
from teamgail.experts.evaluate import run_episodes
from teamgail.experts.fire_commander import FireCommanderExpert
from teamgail.experts.registry import THESIS_TABLE2

TABLE2 = {k: v for k, v in THESIS_TABLE2.items() if k.startswith("fc-")}
"""Thesis Table 2 (mean, std of episode length) of the FireCommander settings."""
RERUN = {"fc-5x5": (14.89, 9.31), "fc-10x10": (15.83, 7.95), "fc-20x20": (23.46, 11.96)}
"""Re-run of the reference heuristic (ENVS.md §5.1)."""


def episode_lengths(
    env_id: str, episodes: int, num_envs: int, seed: int, max_steps: int | None = None, swap: bool = True
) -> np.ndarray:
    """Lengths int [episodes] of the expert's episodes, a fixed quota per copy (``run_episodes``)."""
    env = make_env(env_id, num_envs, seed=seed, **({} if max_steps is None else {"max_steps": max_steps}))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    ctrl = FireCommanderExpert(env.spec, num_envs, rng, swap_tiebreak_xy=swap)
    return run_episodes(env, ctrl, episodes, seed).lengths


def main() -> None:
    """Print one markdown row per env id: mean ± std, standard error, Table 2 and the ratios."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("ids", nargs="*", default=list(TABLE2))
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--envs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=None, help="override the registry horizon (80)")
    ap.add_argument("--no-swap", action="store_true", help="tie-break without the reference's x/y swap")
    args = ap.parse_args()
    print("| env | episodes | mean ± std (s.e.) | median | capped | Table 2 | mean/T2 | std/T2 | re-run | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for env_id in args.ids:
        t0 = time.perf_counter()
        lens = episode_lengths(env_id, args.episodes, args.envs, args.seed, args.max_steps, not args.no_swap)
        wall = time.perf_counter() - t0
        mean, std = lens.mean(), lens.std()
        t_mean, t_std = TABLE2[env_id]
        r_mean, r_std = RERUN[env_id]
        capped = (lens >= (args.max_steps or 80)).mean()
        print(
            f"| {env_id} | {lens.size} | {mean:.2f} ± {std:.2f} ({std / np.sqrt(lens.size):.2f}) | "
            f"{np.median(lens):.0f} | {capped:.1%} | {t_mean} ± {t_std} | {mean / t_mean:.3f} | "
            f"{std / t_std:.3f} | {r_mean} ± {r_std} | {wall:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
