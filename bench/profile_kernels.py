"""Benchmark: which kernels one compiled ``ours`` iteration spends its time in (torch.profiler), one thread.

.venv/bin/python bench/profile_kernels.py [--preset medium] [--precision bfloat16] [--attention module]

Builds the run as `teamgail train --compile` does (``build_run``), runs one warm-up iteration (it
compiles), then profiles one with inductor's per-kernel profiling on, so the fused C++ kernels and
the library calls inside the compiled programs (``bmm``, attention) appear by name, and prints the
operations with the most self time. ``--attention module`` measures the attention the project
replaced: it routes the channel's and the reverse model's attention back through
``nn.MultiheadAttention`` itself (which calls ``scaled_dot_product_attention``), in this process only.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch
import torch._inductor.config as inductor_config
from torch import Tensor, nn
from torch.profiler import ProfilerActivity, profile

from teamgail.algos import train_iteration
from teamgail.algos.step import PRECISIONS
from teamgail.data.collect import collect_demonstrations
from teamgail.experiment.build import build_run
from teamgail.experiment.config import TrainConfig, resolve
from teamgail.nn import comm, reverse

PRESET_ENVS = {"easy": "pp-5x5", "medium": "pcp-10x10"}


def _through_the_module(
    attn: nn.MultiheadAttention, query: Tensor, key: Tensor, value: Tensor, mask: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """``attend`` as ``nn.MultiheadAttention`` computes it (training never reads the weights, so none are made)."""
    out, _ = attn(query, key, value, attn_mask=mask, need_weights=False)
    return out, out.new_empty(0)


def main() -> None:
    """Warm up, profile one iteration, print the top operations by self time."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESET_ENVS), default="medium")
    parser.add_argument("--precision", choices=PRECISIONS, default="float32")
    parser.add_argument("--attention", choices=["plain", "module"], default="plain", help="see the docstring")
    parser.add_argument("--rows", type=int, default=15, help="operations printed")
    args = parser.parse_args()
    torch.set_num_threads(1)
    inductor_config.cpp.enable_kernel_profile = True
    if args.attention == "module":
        comm.attend = reverse.attend = _through_the_module
    env_id = PRESET_ENVS[args.preset]
    cfg = resolve(TrainConfig(env=env_id, method="ours", compile=True, precision=args.precision))
    learner, imitation = build_run(cfg, collect_demonstrations(env_id, cfg.imitation.demo_steps, 0))
    assert imitation is not None
    hooks = imitation.hooks()
    train_iteration(learner, **hooks)  # compiles
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        stats = train_iteration(learner, **hooks)
    print(f"one iteration: {stats['time_iteration']:.2f} s ({args.preset}, {args.precision}, {args.attention})\n")
    print("| operation | self s | share | calls |")
    print("|---|---|---|---|")
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    for e in events[: args.rows]:
        name = e.key if len(e.key) <= 60 else e.key[:57] + "..."
        share = e.self_cpu_time_total / total
        print(f"| `{name}` | {e.self_cpu_time_total / 1e6:.2f} | {share:.0%} | {e.count} |")


if __name__ == "__main__":
    main()
