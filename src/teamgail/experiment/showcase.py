"""Showcases a new user runs first: an expert GIF and the quickstart (demos, expert vs Table 2, GIF, report)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from teamgail.envs.registry import make_env

QUICKSTART_ENV = "pcp-5x5"


def expert_gif(env_id: str, out: Path, team: str = "expert", seed: int = 0, fps: int = 4) -> int:
    """Write a GIF of one episode of ``env_id`` played by the expert (or a random team); returns the frame count."""
    from teamgail.envs.render import record_episode, render_rgb, write_gif
    from teamgail.experts.base import RandomController
    from teamgail.experts.registry import make_expert

    env = make_env(env_id, num_envs=1, seed=seed)
    rng = np.random.default_rng(seed)
    ctrl = make_expert(env_id, 1, rng) if team == "expert" else RandomController(env.spec, 1, rng)
    frames = record_episode(env, ctrl, seed=seed)
    write_gif([render_rgb(f, cell=48) for f in frames], out, fps=fps)
    return len(frames)


def run_quickstart(out: Path, episodes: int = 2000, seed: int = 0, steps: int = 10000) -> Path:
    """Demos for pcp-5x5, the expert's episode length against Table 2, a GIF and a markdown report; returns its path."""
    from teamgail.data.collect import collect_demonstrations
    from teamgail.data.dataset import load_demonstrations, save_demonstrations
    from teamgail.data.inspect import summarize
    from teamgail.experts.evaluate import evaluate_expert
    from teamgail.experts.registry import THESIS_TABLE2

    out.mkdir(parents=True, exist_ok=True)
    env_id = QUICKSTART_ENV
    t0 = time.perf_counter()
    print(f"[1/3] expert demonstrations for {env_id} ({steps} steps)")
    data = collect_demonstrations(env_id, steps, seed, progress=True)
    demo_path = save_demonstrations(out / f"demos-{env_id}.h5", data, force=True)
    summary = summarize(load_demonstrations(demo_path, make_env(env_id).spec))
    print(f"[2/3] expert evaluation over {episodes} episodes")
    stats = evaluate_expert(env_id, episodes, seed + 1, progress=True)
    thesis_mean, thesis_std = THESIS_TABLE2[env_id]
    print("[3/3] GIF of one expert episode")
    gif_path = out / f"expert-{env_id}.gif"
    n_frames = expert_gif(env_id, gif_path, seed=seed)
    off = 100 * (stats.mean / thesis_mean - 1)
    report = out / "report.md"
    report.write_text(
        f"# teamgail quickstart: {env_id}\n\n"
        f"| | mean steps per episode | std | episodes |\n|---|---|---|---|\n"
        f"| expert heuristic (ours) | {stats.mean:.3f} | {stats.std:.3f} | {len(stats.lengths)} |\n"
        f"| thesis Table 2 | {thesis_mean:.3f} | {thesis_std:.3f} | 2000 |\n\n"
        f"Mean off by {off:+.1f}% (target ±5%); std ratio {stats.std / thesis_std:.2f} (target 0.8–1.2).\n\n"
        f"![expert episode]({gif_path.name}) ({n_frames} frames)\n\n"
        f"## Dataset `{demo_path.name}`\n\n```\n{summary}\n```\n\n"
        f"Wall time {time.perf_counter() - t0:.0f} s.\n"
    )
    print(f"expert {stats.mean:.3f} ± {stats.std:.3f} vs thesis {thesis_mean:.3f} ± {thesis_std:.3f} ({off:+.1f}%)")
    return report
