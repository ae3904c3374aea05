"""Benchmark: where one PPO iteration's time goes (cProfile): collect, discriminator, losses, backward, optimiser.

.venv/bin/python bench/profile_iteration.py [--method ours] [--preset easy] [--compile]
    [--compile-mode max-autotune-no-cudagraphs]

Builds the run exactly as `teamgail train` does (``build_run``), runs one warm-up iteration (it
compiles, if asked), times ``--repeat`` more without the profiler (their median is the figure to
compare), then profiles one and prints the cumulative seconds of each part and
the number and total time of the GEMM calls (the matmuls are few and small; the rest is per-call
overhead). ``--compile-mode`` passes a ``torch.compile`` mode (the project uses the default; the
option exists to measure the alternatives) by replacing ``maybe_compile`` in this process only.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch

PARTS = {
    "collect (rollout, eager)": ("collect_rollout", "teamgail"),
    "rewards from the discriminator": ("reward_fn", "teamgail"),
    "discriminator steps": ("fit_reward", "teamgail"),
    "  of which their backward (eager)": ("backward", "_tensor"),
    "  of which their functional steps (compiled)": ("__call__", "algos/imitation"),
    "GAE with the current critic (per epoch)": ("compute_advantages", "teamgail"),
    "minibatches dealt and stacked over members (per epoch)": ("epoch_minibatches", "teamgail"),
    "extra-loss batches stacked over members": ("stack_members", "teamgail"),
    "PPO and discriminator steps (loss, backward, clip, Adam)": ("__call__", "algos/step"),
}
"""Label → (function name, a part of its file's path) whose cumulative time is reported."""


def _patch_mode(mode: str) -> None:
    """Make the minibatch step's ``maybe_compile`` use ``torch.compile(mode=mode)``."""
    import teamgail.algos.step as step_mod

    def maybe_compile(fn: Callable[..., Any], enabled: bool, device: str = "cpu") -> Callable[..., Any]:
        # torch.compile takes a mode or options, not both: the project's options (the C++ wrapper, tensor-only
        # guards) are left out here, so compare a mode against the default measured the same way.
        return torch.compile(fn, dynamic=False, mode=mode) if enabled else fn

    setattr(step_mod, "maybe_compile", maybe_compile)  # noqa: B010 (mypy refuses to type a module's attribute swap)


def _cumulative(stats: pstats.Stats, name: str, path_part: str = "") -> tuple[int, float]:
    """(calls, cumulative seconds) of the function ``name``, summed over the files matching ``path_part``."""
    calls, total = 0, 0.0
    for (path, _, func), (_, nc, _, ct, _) in stats.stats.items():  # type: ignore[attr-defined]
        if func == name and path_part in path:
            calls, total = calls + nc, total + ct
    return calls, total


def main() -> None:
    """Parse the flags, build the run, profile one iteration, print the split."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", choices=["rl", "ours"], default="ours")
    parser.add_argument("--preset", choices=["easy", "medium"], default="easy")
    parser.add_argument("--compile", action="store_true", help="torch.compile the step (TrainConfig.compile)")
    parser.add_argument("--compile-mode", default=None, help="a torch.compile mode (default: the project's)")
    parser.add_argument("--repeat", type=int, default=4, help="unprofiled iterations timed before the profiled one")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.compile_mode:
        _patch_mode(args.compile_mode)

    from teamgail.algos import train_iteration
    from teamgail.data.collect import collect_demonstrations
    from teamgail.experiment.build import build_run
    from teamgail.experiment.config import TrainConfig, resolve

    env_id = "pp-5x5" if args.preset == "easy" else "pcp-10x10"
    # rl with the differentiable channel, as docs/performance.md measured it (rl's default is the env's comm action)
    cfg = resolve(
        TrainConfig(env=env_id, method=args.method, comm_channel="differentiable", seed=0, compile=args.compile)
    )
    demos = collect_demonstrations(env_id, cfg.imitation.demo_steps, 0) if args.method == "ours" else None
    learner, imitation = build_run(cfg, demos)
    hooks = imitation.hooks() if imitation is not None else {}
    t0 = time.perf_counter()
    train_iteration(learner, **hooks)
    print(f"warm-up iteration {time.perf_counter() - t0:.1f} s")
    times = [train_iteration(learner, **hooks)["time_iteration"] for _ in range(max(args.repeat, 1))]
    print(f"median of {len(times)} unprofiled iterations: {statistics.median(times):.2f} s/iteration")
    profile = cProfile.Profile()
    profile.enable()
    out = train_iteration(learner, **hooks)
    profile.disable()
    stats = pstats.Stats(profile)
    total = out["time_iteration"]
    print(f"{args.method} {args.preset} ({env_id}) compile={args.compile} mode={args.compile_mode or 'default'}:")
    collect, update = out["time_collect"], out["time_update"]
    print(f"  iteration {total:.2f} s under the profiler (collect {collect:.2f}, update {update:.2f})")
    for label, (name, path_part) in PARTS.items():
        calls, secs = _cumulative(stats, name, path_part)
        if calls:
            print(f"  {label:58s} {secs:6.2f} s  {secs / total:5.1%}  ({calls} calls)")
    for op in ("addmm", "mm", "bmm"):
        calls, secs = _cumulative(stats, f"<built-in method torch.{op}>")
        if calls:
            print(f"  GEMM torch.{op:5s} {calls:6d} calls  {secs:5.2f} s  ({secs / calls * 1e6:.0f} µs each)")


if __name__ == "__main__":
    main()
