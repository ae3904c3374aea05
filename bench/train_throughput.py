"""Benchmark: seconds per PPO iteration (collect + update) of the easy and medium presets, on one thread.

Run: ``.venv/bin/python bench/train_throughput.py [--iterations 5] [--presets easy medium]``.
Easy: pp-5x5, H 64, concat comm, rollout 4096, B 8. Medium: pcp-10x10,
H 256, attention comm, B 32. Environment reward; the first iteration is a warm-up and not timed.
Targets: easy ≤ 0.35 s, medium ≤ 1.5 s.

``--method ours`` times the thesis method instead (built from the run config: mixed discriminator,
reconstruction, 10,000 expert demo steps; medium adds online BC with λ2 = 10^-0.5 on the preset's B 32).

``--compile`` times the ``torch.compile``d losses (``TrainConfig.compile``); the compilation happens in
the warm-up iteration, whose time is printed separately. ``--device cuda`` (or auto) runs the PPO and
discriminator steps on the accelerator and adds its peak memory to the population table.

``--precision float32 bfloat16`` times ``ours`` with the minibatch steps' matmuls in each precision
(``TrainConfig.precision``), one after the other per preset, so the two are measured side by side.

``--learn-seconds S`` instead runs the ``rl`` learning check for about S seconds: easy preset,
concat (differentiable) channel, environment reward on pp-5x5, printing the mean steps per
finished episode (random play ≈ 19.9, expert 8.57, target ≤ 12 at 2M env steps).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Mapping
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from teamgail.algos import Learner, PPOConfig, make_learner, train_iteration
from teamgail.algos.step import PRECISIONS, Precision
from teamgail.envs.registry import make_env
from teamgail.experiment.device import Device, check_device
from teamgail.nn import CentralCritic, TeamPolicy

TARGETS = {"easy": 0.35, "medium": 1.5}
PRESET_ENVS = {"easy": "pp-5x5", "medium": "pcp-10x10", "hard": "pcp-20x20"}


def _timed(learner: Learner, hooks: Mapping[str, Any], iterations: int) -> dict[str, float]:
    """Median seconds per iteration (and its parts) after one untimed warm-up (which compiles, if asked)."""
    t0 = time.perf_counter()
    train_iteration(learner, **hooks)
    warmup = time.perf_counter() - t0
    stats = [train_iteration(learner, **hooks) for _ in range(iterations)]
    out = {k: statistics.median(s[k] for s in stats) for k in ("time_iteration", "time_collect", "time_update")}
    out["warmup"] = warmup
    return out


def measure(
    preset: str, num_envs: int, iterations: int, seed: int = 0, compile: bool = False, device: str = "cpu"
) -> dict[str, float]:
    """Median seconds per iteration (and its collect/update parts) over ``iterations`` timed iterations."""
    env = make_env(PRESET_ENVS[preset], num_envs, seed)
    hidden, comm, segs = (64, "concat", 8) if preset == "easy" else (256, "attention", 32)
    gen = torch.Generator().manual_seed(seed)
    policy = TeamPolicy(env.spec, hidden, comm, generator=gen)
    critic = CentralCritic(env.spec, hidden, generator=gen)
    cfg = PPOConfig(rollout_steps=4096, segments_per_minibatch=segs)
    learner = make_learner(env, policy, critic, cfg, seed, compile=compile, device=check_device(device))
    return _timed(learner, {}, iterations)


def measure_ours(
    preset: str,
    num_envs: int,
    iterations: int,
    seed: int = 0,
    compile: bool = False,
    device: Device = "cpu",
    precision: Precision = "float32",
) -> dict[str, float]:
    """Like ``measure`` for method ``ours`` (discriminator steps, L_R, and on medium the online BC term)."""
    from teamgail.data.collect import collect_demonstrations
    from teamgail.experiment.build import build_run
    from teamgail.experiment.config import TrainConfig, resolve

    env_id = PRESET_ENVS[preset]
    cfg = TrainConfig(
        env=env_id, method="ours", num_envs=num_envs, seed=seed, compile=compile, device=device, precision=precision
    )
    cfg = resolve(cfg)
    demos = collect_demonstrations(env_id, cfg.imitation.demo_steps, seed)
    learner, imitation = build_run(cfg, demos)
    assert imitation is not None
    return _timed(learner, imitation.hooks(), iterations)


def measure_population(
    preset: str, size: int, num_envs: int, iterations: int, compile: bool = False, device: Device = "cpu"
) -> dict[str, float]:
    """Per-member median seconds per iteration of ``ours`` as a population of ``size`` (seeds 0..K-1); peak RSS."""
    import resource

    from teamgail.algos.trainer import Member, Population
    from teamgail.data.collect import collect_demonstrations
    from teamgail.experiment.build import build_run
    from teamgail.experiment.config import TrainConfig, resolve

    env_id = PRESET_ENVS[preset]
    demos = collect_demonstrations(env_id, resolve(TrainConfig(env=env_id, method="ours")).imitation.demo_steps, 0)
    members = []
    for seed in range(size):
        cfg = TrainConfig(env=env_id, method="ours", num_envs=num_envs, seed=seed, compile=compile, device=device)
        learner, imitation = build_run(resolve(cfg), demos)
        assert imitation is not None
        members.append(Member(learner, imitation.hooks()))
    population = Population(members, compile=compile)
    if device != "cpu":
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    population.iteration()
    warmup = time.perf_counter() - t0
    times = []
    for _ in range(iterations):
        t = time.perf_counter()
        population.iteration()
        times.append((time.perf_counter() - t) / size)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    gpu = torch.cuda.max_memory_allocated() / 2**30 if device != "cpu" else 0.0
    return {"per_member": statistics.median(times), "warmup": warmup, "peak_gib": peak, "gpu_gib": gpu}


def calibrate() -> tuple[float, float]:
    """This machine's µs per tiny tensor op (overhead-bound easy preset) and GFLOP/s of a 512² GEMM (medium)."""
    a, b = torch.randn(24, 64), torch.randn(512, 512)
    t0 = time.perf_counter()
    for _ in range(2000):
        a + 1.0
    op_us = (time.perf_counter() - t0) / 2000 * 1e6
    t0 = time.perf_counter()
    for _ in range(20):
        b @ b
    gflops = 20 * 2 * 512**3 / (time.perf_counter() - t0) / 1e9
    return op_us, gflops


def learn(seconds: float, num_envs: int, seed: int = 0) -> None:
    """Train the easy preset with the env reward for about ``seconds``; print steps per episode as it goes."""
    env = make_env(PRESET_ENVS["easy"], num_envs, seed)
    gen = torch.Generator().manual_seed(seed)
    policy = TeamPolicy(env.spec, 64, "concat", generator=gen)
    critic = CentralCritic(env.spec, 64, generator=gen)
    learner = make_learner(env, policy, critic, PPOConfig(rollout_steps=4096, segments_per_minibatch=8), seed)
    t0, history = time.perf_counter(), []
    print("| iteration | env steps | mean steps/episode (last 5 its) | success | seconds |")
    print("|---|---|---|---|---|")
    while time.perf_counter() - t0 < seconds:
        history.append(train_iteration(learner))
        if len(history) % 5 == 0:
            tail = history[-5:]
            length = statistics.fmean(h["mean_episode_length"] for h in tail)
            success = statistics.fmean(h["success_rate"] for h in tail)
            print(
                f"| {len(history)} | {int(history[-1]['env_steps'])} | {length:.2f} | {success:.2f} "
                f"| {time.perf_counter() - t0:.0f} |",
                flush=True,
            )


def main() -> None:
    """Print a markdown table of seconds per iteration per preset, with targets."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations per preset")
    parser.add_argument("--presets", nargs="*", default=["easy", "medium"], choices=sorted(PRESET_ENVS))
    parser.add_argument("--num-envs", type=int, default=64, help="batched copies E (T = 4096 // E)")
    parser.add_argument("--learn-seconds", type=float, default=0.0, help="run the rl learning check instead")
    parser.add_argument(
        "--method", choices=["rl", "ours"], default="rl", help="rl: env reward; ours: the thesis method"
    )
    parser.add_argument("--compile", action="store_true", help="torch.compile the minibatch step")
    parser.add_argument(
        "--device", choices=["cpu", "cuda", "auto"], default="cpu", help="where the PPO and discriminator steps run"
    )
    parser.add_argument(
        "--precision", nargs="*", choices=PRECISIONS, default=[], help="time ours in each of these precisions"
    )
    parser.add_argument(
        "--population", type=int, nargs="*", default=[], help="time ours as populations of these sizes K instead"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    device: Device = "cuda" if check_device(args.device) == "cuda" else "cpu"
    if device != "cpu":
        print(f"device: {torch.cuda.get_device_name()}\n")
    if args.population:
        print("| preset | K | compile | device | s/iteration per member | warm-up s | peak RSS GiB | peak GPU GiB |")
        print("|---|---|---|---|---|---|---|---|")
        per = {}
        for k in args.population:
            for preset in args.presets:
                r = measure_population(preset, k, args.num_envs, args.iterations, args.compile, device)
                per[(preset, k)] = r["per_member"]
                print(
                    f"| {preset} | {k} | {'yes' if args.compile else 'no'} | {device} | {r['per_member']:.3f} "
                    f"| {r['warmup']:.1f} | {r['peak_gib']:.2f} | {r['gpu_gib']:.2f} |",
                    flush=True,
                )
        sizes = sorted(args.population)
        if len(sizes) > 1:
            for preset in args.presets:
                ratio = per[(preset, sizes[0])] / per[(preset, sizes[-1])]
                print(f"ratio single/per-member: {ratio:.2f} ({preset}, K = {sizes[0]} vs {sizes[-1]})")
        return
    if args.learn_seconds > 0:
        learn(args.learn_seconds, args.num_envs)
        return
    op_us, gflops = calibrate()
    print(f"machine: {op_us:.1f} µs per tiny tensor op, {gflops:.0f} GFLOP/s single-thread GEMM\n")
    if args.precision:
        if args.method != "ours":
            parser.error("--precision times the method ours; add --method ours")
        print("| preset | env | E | compile | device | precision | s/iteration | collect | update | warm-up |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for preset in args.presets:
            for precision in args.precision:
                r = measure_ours(preset, args.num_envs, args.iterations, 0, args.compile, device, precision)
                print(
                    f"| {preset} | {PRESET_ENVS[preset]} | {args.num_envs} | {'yes' if args.compile else 'no'} "
                    f"| {device} | {precision} | {r['time_iteration']:.3f} | {r['time_collect']:.3f} "
                    f"| {r['time_update']:.3f} | {r['warmup']:.1f} |",
                    flush=True,
                )
        return
    print("| preset | env | E | compile | device | s/iteration | collect | update | warm-up | target |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for preset in args.presets:
        fn = measure_ours if args.method == "ours" else measure
        r = fn(preset, args.num_envs, args.iterations, compile=args.compile, device=device)
        target = f"≤ {TARGETS[preset]}" if args.method == "rl" and preset in TARGETS else "(rl targets only)"
        print(
            f"| {preset} | {PRESET_ENVS[preset]} | {args.num_envs} | {'yes' if args.compile else 'no'} | {device} "
            f"| {r['time_iteration']:.3f} | {r['time_collect']:.3f} | {r['time_update']:.3f} | {r['warmup']:.1f} "
            f"| {target} |"
        )


if __name__ == "__main__":
    main()
