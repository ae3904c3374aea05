"""Benchmark: the easy minibatch step's matrix products alone, one thread — call overhead or arithmetic?

Run: ``.venv/bin/python bench/gemm_shapes.py [--repeats 2000]``.

The shapes are the largest products of one easy PPO step (pp-5x5, GRU 64: B 8 segments × L 8
steps × 3 agents = 192 agent rows; the recurrence's 24 rows per step; the critic's 64 team rows),
as the compiled step calls them (``torch.bmm``, one batch entry per member). For each: µs per call
as a plain ``mm``, as a ``bmm`` of one member, per member of a ``bmm`` of 16, and the GFLOP/s of the
``mm``. Equal µs per member at K = 1 and 16 mean the product is bound by its arithmetic, which
stacking members does not reduce on a CPU. The last column is the same ``mm`` in bfloat16 (what
``precision = "bfloat16"`` gives the steps' matmuls; fast on CPUs with AVX512-BF16 or AMX).

``--medium`` times the medium step's products instead (pcp-10x10, H 256: 32 segments × 8 steps ×
6 agents = 1,536 agent rows, the recurrence's 192 rows per step; a class's share of them in the step).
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
MEDIUM = [(1536, 256, 768), (1536, 768, 256), (256, 1536, 768), (192, 256, 768), (192, 768, 256), (1536, 256, 256)]
"""The same products of the medium step (H 256, 3H = 768 gate rows)."""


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
    parser.add_argument("--medium", action="store_true", help="the medium step's shapes (H 256)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    repeats = args.repeats // 20 if args.medium else args.repeats
    print("| m × k × n | MFLOP | mm µs | bmm K=1 µs | bmm K=16 µs per member | mm GFLOP/s | bfloat16 mm µs |")
    print("|---|---|---|---|---|---|---|")
    for m, k, n in MEDIUM if args.medium else SHAPES:
        a, b = torch.randn(m, k), torch.randn(k, n)
        a16, b16 = torch.randn(16, m, k), torch.randn(16, k, n)
        flop = 2 * m * k * n
        mm = _us(torch.mm, (a, b), repeats)
        bmm1 = _us(torch.bmm, (a[None], b[None]), repeats)
        bmm16 = _us(torch.bmm, (a16, b16), max(repeats // 8, 1)) / 16
        half = _us(torch.mm, (a.bfloat16(), b.bfloat16()), repeats)
        print(
            f"| {m} × {k} × {n} | {flop / 1e6:.2f} | {mm:.1f} | {bmm1:.1f} | {bmm16:.1f} | {flop / mm / 1e3:.0f} "
            f"| {half:.1f} |"
        )


if __name__ == "__main__":
    main()
