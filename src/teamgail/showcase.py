"""Showcases a new user runs first: an expert GIF, and the quickstart that learns pcp-5x5 from demonstrations.

The quickstart (`make run`): expert demonstrations for pcp-5x5, the expert against Table 2, the
thesis method (`ours`) trained from the demonstrations on a bounded budget, then the learned team
against the expert and a random team, with a learning-curve PNG, a GIF and a markdown report.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.algos.compile import has_compiler
from teamgail.atomic import write_text
from teamgail.envs.registry import make_env
from teamgail.experts.evaluate import EpisodeStats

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


class StageLog:
    """``quickstart.json``: what each stage of an earlier quickstart in the directory did and how long it took.

    A stage whose settings (its ``key``) match its record is not redone on a rerun, and the report's
    wall time is the sum of the recorded stages' own seconds, so a rerun that redoes nothing keeps it.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        data = json.loads(path.read_text()) if path.exists() else {}
        self.stages: dict[str, dict[str, Any]] = data.get("stages", {}) if isinstance(data, dict) else {}
        self.redone: list[str] = []

    def done(self, name: str, key: list[Any]) -> dict[str, Any] | None:
        """The record of stage ``name`` if it was done with these settings, else None."""
        record = self.stages.get(name)
        return record if isinstance(record, dict) and record.get("key") == key else None

    def record(self, name: str, key: list[Any], seconds: float, result: Any = None) -> None:
        """Note that stage ``name`` was done now (atomically, so a kill leaves the previous log)."""
        self.stages[name] = {"key": key, "seconds": seconds, "result": result}
        self.redone.append(name)
        write_text(self.path, json.dumps({"stages": self.stages}, indent=2) + "\n")

    @property
    def seconds(self) -> float:
        """Wall time of the recorded stages, each as long as the run that did it took."""
        return float(sum(r.get("seconds", 0.0) for r in self.stages.values()))


def _stats_record(s: EpisodeStats) -> dict[str, Any]:
    return {"lengths": s.lengths.tolist(), "success": s.success.tolist(), "returns": s.returns.tolist()}


def _stats_from(record: dict[str, Any]) -> EpisodeStats:
    returns = np.asarray(record["returns"], dtype=np.float64).reshape(len(record["lengths"]), -1)
    return EpisodeStats(np.asarray(record["lengths"], np.int64), np.asarray(record["success"], bool), returns)


def _stage(n: int, what: str, done: bool) -> None:
    print(f"[{n}/5] {what}" + (": already done, kept" if done else ""))


def run_quickstart(
    out: Path,
    iterations: int = 150,
    episodes: int = 500,
    seed: int = 0,
    steps: int = 10000,
    compile: bool | None = None,
) -> Path:
    """Demos → expert vs Table 2 → train `ours` for ``iterations`` → learned vs expert vs random; returns report.md.

    ``compile`` (default: when a C++ compiler is found) compiles the PPO step (about 2 minutes cold, then ~2× faster).

    Rerunning in the same ``out`` redoes only the stages whose settings changed (``StageLog``).
    """
    from teamgail.data.collect import collect_demonstrations
    from teamgail.data.dataset import save_demonstrations
    from teamgail.experiment.config import TrainConfig, load_config
    from teamgail.experiment.replay import evaluate_run
    from teamgail.experiment.run import resume, train
    from teamgail.experts.base import RandomController
    from teamgail.experts.evaluate import evaluate_expert, run_episodes
    from teamgail.experts.registry import table2_verdict

    out.mkdir(parents=True, exist_ok=True)
    env_id, log = QUICKSTART_ENV, StageLog(out / "quickstart.json")
    demo_path, run_dir = out / f"demos-{env_id}.h5", out / "run-ours"
    key = [steps, seed]
    _stage(1, f"expert demonstrations for {env_id} ({steps} steps) -> {demo_path}", demo_path.exists())
    if not demo_path.exists():
        t = time.perf_counter()
        save_demonstrations(demo_path, collect_demonstrations(env_id, steps, seed, progress=True))
        log.record("demos", key, time.perf_counter() - t)
    key = [episodes, seed]
    cached = log.done("expert", key)
    _stage(2, f"the expert against the thesis' Table 2 ({episodes} episodes)", cached is not None)
    if cached is None:
        t = time.perf_counter()
        expert = evaluate_expert(env_id, episodes, seed + 1, progress=True)
        random_env = make_env(env_id, num_envs=100, seed=seed + 2)
        ctrl = RandomController(random_env.spec, 100, np.random.default_rng(seed))
        random = run_episodes(random_env, ctrl, episodes, seed + 2)
        log.record(
            "expert", key, time.perf_counter() - t, {"expert": _stats_record(expert), "random": _stats_record(random)}
        )
        cached = log.stages["expert"]
    expert, random = _stats_from(cached["result"]["expert"]), _stats_from(cached["result"]["random"])
    verdict = table2_verdict(env_id, expert.mean, expert.std)
    print(f"      expert {expert.mean:.2f} ± {expert.std:.2f} steps per episode: {verdict}")
    key = [iterations, seed, steps]
    summary_path = run_dir / "summary.json"
    finished = log.done("train", key) is not None and summary_path.exists()
    use_compile = has_compiler() if compile is None else compile
    _stage(3, f"training the thesis method on the demonstrations ({iterations} iterations) -> {run_dir}", finished)
    if not finished:
        t = time.perf_counter()
        if (run_dir / "config.json").exists():
            more = iterations if iterations > (load_config(run_dir / "config.json").iterations or 0) else None
            resume(run_dir, progress=True, iterations=more, compile=use_compile)
        else:
            cfg = TrainConfig(
                env=env_id, method="ours", iterations=iterations, seed=seed, demos=str(demo_path), compile=use_compile
            )
            train(cfg, run_dir=run_dir, progress=True)
        log.record("train", key, time.perf_counter() - t)
    summary = json.loads(summary_path.read_text())
    key = [episodes, seed, summary["iterations"]]
    cached = log.done("learned", key)
    _stage(4, f"the learned team over {episodes} episodes", cached is not None)
    if cached is None:
        t = time.perf_counter()
        log.record("learned", key, time.perf_counter() - t, _stats_record(evaluate_run(run_dir, episodes, seed + 3)))
        cached = log.stages["learned"]
    learned = _stats_from(cached["result"])
    report = out / "report.md"
    key = [steps, seed, episodes, summary["iterations"]]
    fresh = log.done("report", key) is not None and report.exists() and not log.redone
    _stage(5, "learning curve, GIFs and report", fresh)
    if not fresh:
        t = time.perf_counter()
        figures = _figures(out, run_dir, env_id, seed, expert.mean, random.mean)
        log.record("report", key, time.perf_counter() - t)
        rows = [("learned team (ours)", learned), ("expert heuristic", expert), ("random team", random)]
        write_text(report, _report(env_id, steps, summary, rows, verdict, figures, run_dir, log.seconds))
    print(f"learned {learned.mean:.2f} vs expert {expert.mean:.2f} vs random {random.mean:.2f} steps per episode")
    return report


def _figures(out: Path, run_dir: Path, env_id: str, seed: int, expert: float, random: float) -> dict[str, Any]:
    """The learning-curve PNG and the GIFs of the learned team and the expert; their names and the frame count."""
    from teamgail.analysis.curves import plot_learning_curves
    from teamgail.experiment.replay import render_run

    curve = plot_learning_curves(
        {"ours (learned from demos)": [run_dir]},
        out / "learning-curve.png",
        f"{env_id}: steps per episode while learning",
        {"expert": expert, "random": random},
    )
    gif = out / f"learned-{env_id}.gif"
    n_frames = render_run(run_dir, gif, seed)
    expert_gif(env_id, out / f"expert-{env_id}.gif", seed=seed)
    return {"curve": curve.name, "gif": gif.name, "frames": n_frames, "expert_gif": f"expert-{env_id}.gif"}


def _report(
    env_id: str,
    steps: int,
    summary: dict[str, Any],
    rows: list[tuple[str, EpisodeStats]],
    verdict: str,
    figures: dict[str, Any],
    run_dir: Path,
    seconds: float,
) -> str:
    """report.md: the three teams' episode lengths beside Table 2, the expert's verdict, the figures."""
    from teamgail.experts.registry import THESIS_TABLE2

    t_mean, t_std = THESIS_TABLE2[env_id]
    table = "\n".join(
        f"| {name} | {s.mean:.2f} ± {s.std:.2f} | {s.success_rate:.1%} | {s.episodes} |" for name, s in rows
    )
    return (
        f"# teamgail quickstart: {env_id}\n\n"
        f"A team of 2 sighted predators and 1 blind capture agent learned from {steps:,} steps of expert\n"
        f"demonstrations (which contain no communication) with the thesis method: a differentiable\n"
        f"channel, a mixed discriminator as the only reward, and the reconstruction loss.\n"
        f"Budget: {summary['iterations']} PPO iterations = {summary['env_steps']:,} environment steps.\n\n"
        f"| team | steps per episode (mean ± std) | success | episodes |\n|---|---|---|---|\n{table}\n"
        f"| thesis Table 2 expert | {t_mean:.2f} ± {t_std:.2f} | | |\n\n"
        f"The expert heuristic {verdict}.\n\n"
        f"![learning curve]({figures['curve']})\n\n"
        f"The learned team playing ({figures['frames']} frames): ![learned team]({figures['gif']})\n\n"
        f"The expert playing: ![expert]({figures['expert_gif']})\n\n"
        f"Run directory: `{run_dir}` (metrics.csv, TensorBoard events in tb/, checkpoint.pt; "
        f"`teamgail eval {run_dir}`, `teamgail render {run_dir}`).\n\n"
        f"Wall time {seconds:.0f} s (each stage timed in the run that did it).\n"
    )
