"""Episode-length table of the PP and PCP experts against thesis Table 2 (ENVS.md §5.1), for docs/experts.md.

Usage: ``.venv/bin/python studies/expert_table.py [--episodes 2000] [--envs 64] [--seed 0] [--demo-caps] [ids...]``

``--demo-caps`` also runs each id with the horizon the thesis demos used (20/80/200, ENVS.md §2.1, §3.1)
instead of the registry's training cap, to show whether the cap matters.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from teamgail.envs.registry import make_env
from teamgail.experts.evaluate import EpisodeStats, evaluate_expert, run_episodes
from teamgail.experts.registry import THESIS_TABLE2, make_expert

IDS = ("pp-5x5", "pp-10x10", "pp-20x20", "pcp-5x5", "pcp-10x10", "pcp-20x20")
DEMO_CAPS = {"5x5": 20, "10x10": 80, "20x20": 200}
"""Horizons used when the thesis demos were generated (MixTURE heuristic ``main()``)."""


def with_cap(env_id: str, episodes: int, seed: int, num_envs: int, max_steps: int) -> EpisodeStats:
    """Expert statistics with the horizon overridden to ``max_steps``."""
    env = make_env(env_id, num_envs, seed, max_steps=max_steps)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    return run_episodes(env, make_expert(env_id, num_envs, rng, spec=env.spec), episodes, seed)


def row(env_id: str, cap: int, stats: EpisodeStats, wall: float) -> str:
    """One markdown row: ours vs Table 2, ratios and whether the ±5% mean / ±20% std targets hold."""
    t_mean, t_std = THESIS_TABLE2[env_id]
    ok = abs(stats.mean / t_mean - 1) <= 0.05 and abs(stats.std / t_std - 1) <= 0.20
    capped = 1 - stats.success_rate
    return (
        f"| {env_id} | {cap} | {t_mean:.3f} ± {t_std:.3f} | {stats.mean:.3f} ± {stats.std:.3f} ({stats.sem:.3f}) | "
        f"{stats.mean / t_mean:.3f} | {stats.std / t_std:.3f} | {capped:.2%} | {'yes' if ok else 'NO'} | {wall:.1f} |"
    )


def main() -> None:
    """Print the table for every requested id."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("ids", nargs="*", default=list(IDS))
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demo-caps", action="store_true")
    args = ap.parse_args()
    print("| env | cap | Table 2 | ours mean ± std (sem) | mean/T2 | std/T2 | capped | within target? | wall s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for env_id in args.ids:
        t0 = time.perf_counter()
        stats = evaluate_expert(env_id, args.episodes, args.seed, num_envs=args.envs)
        print(row(env_id, make_env(env_id, 1).spec.max_steps, stats, time.perf_counter() - t0), flush=True)
        cap = DEMO_CAPS[env_id.split("-", 1)[1]]
        if args.demo_caps and cap != make_env(env_id, 1).spec.max_steps:
            t0 = time.perf_counter()
            stats = with_cap(env_id, args.episodes, args.seed, args.envs, cap)
            print(row(env_id, cap, stats, time.perf_counter() - t0), flush=True)


if __name__ == "__main__":
    main()
