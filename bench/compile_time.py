"""Benchmark: the cold-start cost of ``--compile`` (the first iteration, compilation included) and the seconds per
iteration after it, with inductor's C++ wrapper (the project's choice) and with its default Python wrapper.

Run: ``.venv/bin/python bench/compile_time.py [--envs pcp-5x5] [--iterations 8] [--wrappers cpp python]``.

Each measurement runs in a fresh process with an empty inductor cache (``TORCHINDUCTOR_CACHE_DIR`` set to a new
temporary directory), so the first iteration pays the whole compilation, as on a fresh machine or in `make run`.
``python`` patches ``torch.compile`` to drop the ``cpp_wrapper`` option ``algos/compile.py`` passes, which is how
the step was compiled before. One thread per process; the rows run one after another.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time


def measure(env_id: str, iterations: int, wrapper: str) -> dict[str, float]:
    """In this process (fresh cache): seconds of the first `ours` iteration, and the median of the next ones."""
    import torch

    torch.set_num_threads(1)
    if wrapper == "python":
        compile_fn = torch.compile

        def python_wrapper(fn, dynamic=None, options=None):
            rest = {k: v for k, v in (options or {}).items() if k != "cpp_wrapper"} or None
            return compile_fn(fn, dynamic=dynamic, options=rest)

        torch.compile = python_wrapper  # type: ignore[assignment]

    from teamgail.algos.trainer import train_iteration
    from teamgail.data.collect import collect_demonstrations
    from teamgail.experiment.build import build_run
    from teamgail.experiment.config import TrainConfig, resolve

    cfg = resolve(TrainConfig(env=env_id, method="ours", seed=0, compile=True))
    learner, imitation = build_run(cfg, collect_demonstrations(env_id, cfg.imitation.demo_steps, 0))
    assert imitation is not None
    hooks = imitation.hooks()
    t0 = time.perf_counter()
    train_iteration(learner, **hooks)
    first = time.perf_counter() - t0
    times = []
    for _ in range(iterations):
        t = time.perf_counter()
        train_iteration(learner, **hooks)
        times.append(time.perf_counter() - t)
    return {"first": first, "median": statistics.median(times)}


def main() -> None:
    """Print a markdown table: env, wrapper, first (cold) iteration seconds, then seconds per iteration."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="*", default=["pcp-5x5"], help="settings to time `ours` on")
    parser.add_argument("--iterations", type=int, default=8, help="timed iterations after the first")
    parser.add_argument("--wrappers", nargs="*", default=["cpp", "python"], choices=["cpp", "python"])
    parser.add_argument("--child", nargs=2, metavar=("ENV", "WRAPPER"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.child[0], args.iterations, args.child[1])))
        return
    print("| setting | wrapper | first iteration s (cold compile) | s/iteration after |")
    print("|---|---|---|---|")
    for env_id in args.envs:
        for wrapper in args.wrappers:
            with tempfile.TemporaryDirectory(prefix="inductor-") as cache:
                env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache, "OMP_NUM_THREADS": "1"}
                cmd = [sys.executable, __file__, "--iterations", str(args.iterations), "--child", env_id, wrapper]
                out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            print(f"| {env_id} | {wrapper} | {r['first']:.1f} | {r['median']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
