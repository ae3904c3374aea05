"""Benchmark: seconds per PPO iteration (collect + update) of the easy and medium presets, on one thread.

Run: ``.venv/bin/python bench/train_throughput.py [--iterations 5] [--presets easy medium]``.
Easy: pp-5x5, H 64, concat comm, rollout 4096, B 8. Medium: pcp-10x10 (pp-10x10 until it exists),
H 256, attention comm, B 32. Environment reward; the first iteration is a warm-up and not timed.
Targets: easy ≤ 0.35 s, medium ≤ 1.5 s.
"""

from __future__ import annotations

import argparse
import os
import statistics

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from teamgail.algos import PPOConfig, make_learner, train_iteration
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.nn import CentralCritic, TeamPolicy

TARGETS = {"easy": 0.35, "medium": 1.5}


def _env(preset: str, num_envs: int, seed: int):
    if preset == "easy":
        return make_env("pp-5x5", num_envs, seed)
    try:
        return make_env("pcp-10x10", num_envs, seed)
    except (ImportError, ModuleNotFoundError, AttributeError, TeamGailError):
        return make_env("pp-10x10", num_envs, seed)


def measure(preset: str, num_envs: int, iterations: int, seed: int = 0) -> dict[str, float]:
    """Median seconds per iteration (and its collect/update parts) over ``iterations`` timed iterations."""
    env = _env(preset, num_envs, seed)
    hidden, comm, segs = (64, "concat", 8) if preset == "easy" else (256, "attention", 32)
    gen = torch.Generator().manual_seed(seed)
    policy = TeamPolicy(env.spec, hidden, comm, generator=gen)
    critic = CentralCritic(env.spec, hidden, generator=gen)
    cfg = PPOConfig(rollout_steps=4096, segments_per_minibatch=segs)
    learner = make_learner(env, policy, critic, cfg, seed)
    train_iteration(learner)  # warm-up
    stats = [train_iteration(learner) for _ in range(iterations)]
    out = {k: statistics.median(s[k] for s in stats) for k in ("time_iteration", "time_collect", "time_update")}
    out["env_id"] = env.spec.env_id  # type: ignore[assignment]
    return out


def main() -> None:
    """Print a markdown table of seconds per iteration per preset, with targets."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations per preset")
    parser.add_argument("--presets", nargs="*", default=["easy", "medium"], choices=sorted(TARGETS))
    parser.add_argument("--num-envs", type=int, default=64, help="batched copies E (T = 4096 // E)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| preset | env | E | s/iteration | collect | update | target |")
    print("|---|---|---|---|---|---|---|")
    for preset in args.presets:
        r = measure(preset, args.num_envs, args.iterations)
        print(
            f"| {preset} | {r['env_id']} | {args.num_envs} | {r['time_iteration']:.3f} | {r['time_collect']:.3f} "
            f"| {r['time_update']:.3f} | ≤ {TARGETS[preset]} |"
        )


if __name__ == "__main__":
    main()
