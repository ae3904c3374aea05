"""Benchmark: env-steps/s of every env id at E = 1, 64 and 1024 with random actions, on one thread.

Run: ``.venv/bin/python bench/env_throughput.py [--steps 200] [--ids pp-5x5 ...]``. One env-step is
one copy advancing one step; actions are pre-drawn so only the simulator is timed.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from teamgail.envs.registry import env_ids, make_env

TARGETS = {"pp-5x5": 2e6, "pcp-5x5": 2e6, "fc-5x5": 4e5, "pp-20x20": 3e5, "pcp-20x20": 3e5, "fc-20x20": 3e5}


def measure(env_id: str, num_envs: int, steps: int, repeats: int = 3) -> float:
    """Best-of-``repeats`` env-steps/s over ``steps`` batched steps of ``num_envs`` copies."""
    env = make_env(env_id, num_envs=num_envs, seed=0)
    env.reset(0)
    rng = np.random.default_rng(0)
    actions = (rng.random((steps, num_envs, env.spec.n_agents)) * env.spec.n_actions).astype(np.int64)
    for a in actions[: min(20, steps)]:  # warm-up
        env.step(a)
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        best = max(best, steps * num_envs / (time.perf_counter() - t0))
    return best


def main() -> None:
    """Print a markdown table of env-steps/s per env id and batch size, with the E=1024 targets."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=200, help="batched steps per measurement")
    parser.add_argument("--ids", nargs="*", default=list(env_ids()), help="env ids to measure")
    parser.add_argument("--sizes", nargs="*", type=int, default=[1, 64, 1024], help="batch sizes E")
    args = parser.parse_args()
    print("| env | " + " | ".join(f"E={e}" for e in args.sizes) + " | target (E=1024) |")
    print("|---" * (len(args.sizes) + 2) + "|")
    for env_id in args.ids:
        rates = [measure(env_id, e, args.steps if e > 1 else args.steps * 5) for e in args.sizes]
        target = TARGETS.get(env_id)
        verdict = ""
        if target is not None and 1024 in args.sizes:
            ok = rates[args.sizes.index(1024)] >= target
            verdict = f"≥ {target / 1e3:.0f}k {'met' if ok else 'MISSED'}"
        cells = " | ".join(f"{r / 1e3:,.0f}k" for r in rates)
        print(f"| {env_id} | {cells} | {verdict} |", flush=True)


if __name__ == "__main__":
    main()
