"""Benchmark: the easy minibatch step's matrix products alone, one thread — call overhead or arithmetic?

Run: ``.venv/bin/python bench/gemm_shapes.py [--repeats 2000]``.

The shapes are the largest products of one easy PPO step (pp-5x5, GRU 64: B 8 segments × L 8
steps × 3 agents = 192 agent rows; the recurrence's 24 rows per step; the critic's 64 team rows),
as the compiled step calls them (``torch.bmm``, one batch entry per member). For each: µs per call
as a plain ``mm``, as a ``bmm`` of one member, per member of a ``bmm`` of 16, and the GFLOP/s of the
``mm``. Equal µs per member at K = 1 and 16 mean the product is bound by its arithmetic, which
stacking members does not reduce on a CPU.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

SHAPES = [(192, 64, 192), (192, 192, 64), (64, 192, 192), (24, 64, 192), (24, 192, 64), (192, 64, 64)]
"""(m, k, n) of [m, k] @ [k, n]: GRU input gates and their backward, the recurrence, an MLP layer."""


def _us(fn: Callable[..., object], args: tuple[torch.Tensor, ...], repeats: int) -> float:
    """Mean µs per call ``fn(*args)`` over ``repeats`` calls after a warm-up."""
    for _ in range(50):
        fn(*args)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn(*args)
    return (time.perf_counter() - t0) / repeats * 1e6


def main() -> None:
    """Time each shape three ways and print one table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| m × k × n | MFLOP | mm µs | bmm K=1 µs | bmm K=16 µs per member | mm GFLOP/s |")
    print("|---|---|---|---|---|---|")
    for m, k, n in SHAPES:
        a, b = torch.randn(m, k), torch.randn(k, n)
        a16, b16 = torch.randn(16, m, k), torch.randn(16, k, n)
        flop = 2 * m * k * n
        mm = _us(torch.mm, (a, b), args.repeats)
        bmm1 = _us(torch.bmm, (a[None], b[None]), args.repeats)
        bmm16 = _us(torch.bmm, (a16, b16), args.repeats // 8) / 16
        print(f"| {m} × {k} × {n} | {flop / 1e6:.2f} | {mm:.1f} | {bmm1:.1f} | {bmm16:.1f} | {flop / mm / 1e3:.0f} |")


if __name__ == "__main__":
    main()
