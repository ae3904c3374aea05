"""Showcases a new user runs first: an expert GIF, and the quickstart that learns pcp-5x5 from demonstrations.

The quickstart (`make run`): expert demonstrations for pcp-5x5, the expert against Table 2, the
thesis method (`ours`) trained from the demonstrations on a bounded budget, then the learned team
against the expert and a random team, with a learning-curve PNG, a GIF and a markdown report.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from teamgail.envs.registry import make_env

QUICKSTART_ENV = "pcp-5x5"


def expert_gif(
    env_id: str, out: Path, team: str = "expert", seed: int = 0, fps: int = 4, expert: str | None = None
) -> int:
    """Write a GIF of one episode of ``env_id`` played by the expert (``expert``: yours, ``package.module:name``)
    or a random team; returns the frame count."""
    from teamgail.envs.render import gif_frames, record_episode, write_gif
    from teamgail.experts.base import RandomController
    from teamgail.experts.registry import expert_factory

    factory = expert_factory(env_id, expert) if team == "expert" else None  # refused before the env is built
    env = make_env(env_id, num_envs=1, seed=seed)
    rng = np.random.default_rng(seed)
    ctrl = factory(env.spec, 1, rng) if factory is not None else RandomController(env.spec, 1, rng)
    frames = record_episode(env, ctrl, seed=seed)
    write_gif(gif_frames(frames), out, fps=fps)
    return len(frames)


def run_quickstart(out: Path, iterations: int = 150, episodes: int = 500, seed: int = 0, steps: int = 10000) -> Path:
    """Demos → expert vs Table 2 → train `ours` for ``iterations`` → learned vs expert vs random; returns report.md."""
    from teamgail.analysis.curves import plot_learning_curves
    from teamgail.data.collect import collect_demonstrations
    from teamgail.data.dataset import save_demonstrations
    from teamgail.experiment.config import TrainConfig
    from teamgail.experiment.replay import evaluate_run, render_run
    from teamgail.experiment.run import resume, train
    from teamgail.experts.base import RandomController
    from teamgail.experts.evaluate import evaluate_expert, run_episodes
    from teamgail.experts.registry import THESIS_TABLE2

    out.mkdir(parents=True, exist_ok=True)
    env_id, t0 = QUICKSTART_ENV, time.perf_counter()
    demo_path = out / f"demos-{env_id}.h5"
    print(f"[1/5] expert demonstrations for {env_id} ({steps} steps) -> {demo_path}")
    if not demo_path.exists():
        save_demonstrations(demo_path, collect_demonstrations(env_id, steps, seed, progress=True))
    print(f"[2/5] the expert against the thesis' Table 2 ({episodes} episodes)")
    expert = evaluate_expert(env_id, episodes, seed + 1, progress=True)
    random_env = make_env(env_id, num_envs=100, seed=seed + 2)
    random = run_episodes(
        random_env, RandomController(random_env.spec, 100, np.random.default_rng(seed)), episodes, seed + 2
    )
    run_dir = out / "run-ours"
    print(f"[3/5] training the thesis method on the demonstrations ({iterations} iterations) -> {run_dir}")
    cfg = TrainConfig(env=env_id, method="ours", iterations=iterations, seed=seed, demos=str(demo_path))
    summary = resume(run_dir, progress=True) if (run_dir / "config.json").exists() else None
    if summary is None:
        summary = train(cfg, run_dir=run_dir, progress=True)
    print(f"[4/5] the learned team over {episodes} episodes")
    learned = evaluate_run(run_dir, episodes, seed + 3)
    print("[5/5] learning curve, GIF and report")
    curve = plot_learning_curves(
        {"ours (learned from demos)": [run_dir]},
        out / "learning-curve.png",
        f"{env_id}: steps per episode while learning",
        {"expert": expert.mean, "random": random.mean},
    )
    gif = out / f"learned-{env_id}.gif"
    n_frames = render_run(run_dir, gif, seed)
    expert_gif(env_id, out / f"expert-{env_id}.gif", seed=seed)
    t_mean, t_std = THESIS_TABLE2[env_id]
    rows = [
        ("learned team (ours)", learned),
        ("expert heuristic", expert),
        ("random team", random),
    ]
    table = "\n".join(
        f"| {name} | {s.mean:.2f} ± {s.std:.2f} | {s.success_rate:.1%} | {s.episodes} |" for name, s in rows
    )
    report = out / "report.md"
    report.write_text(
        f"# teamgail quickstart: {env_id}\n\n"
        f"A team of 2 sighted predators and 1 blind capture agent learned from {steps:,} steps of expert\n"
        f"demonstrations (which contain no communication) with the thesis method: a differentiable\n"
        f"channel, a mixed discriminator as the only reward, and the reconstruction loss.\n"
        f"Budget: {summary['iterations']} PPO iterations = {summary['env_steps']:,} environment steps.\n\n"
        f"| team | steps per episode (mean ± std) | success | episodes |\n|---|---|---|---|\n{table}\n"
        f"| thesis Table 2 expert | {t_mean:.2f} ± {t_std:.2f} | | |\n\n"
        f"![learning curve]({curve.name})\n\n"
        f"The learned team playing ({n_frames} frames): ![learned team]({gif.name})\n\n"
        f"The expert playing: ![expert](expert-{env_id}.gif)\n\n"
        f"Run directory: `{run_dir}` (metrics.csv, TensorBoard events in tb/, checkpoint.pt; "
        f"`teamgail eval {run_dir}`, `teamgail render {run_dir}`).\n\n"
        f"Wall time {time.perf_counter() - t0:.0f} s.\n"
    )
    print(f"learned {learned.mean:.2f} vs expert {expert.mean:.2f} vs random {random.mean:.2f} steps per episode")
    return report
