"""How `ours` learns from demonstrations recorded through the play page by scripted players of differing skill.

Scripted players (the expert heuristic with ε-random actions) play pcp-5x5 through the real page in
headless Chromium, key press by key press (`teamgail.play.browser`); `ours` then trains on the first
5 / 20 / 50 episodes of each recording and of the heuristic's own demonstrations, one seed each on a short
budget, and each final policy is evaluated on fresh episodes. Also writes the screenshot docs/play.md shows.

    .venv/bin/python studies/play_study.py            # record, train, evaluate (resumes), write the table
    .venv/bin/python studies/play_study.py --table    # only rewrite the table from what is there
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.analysis.pages import fill_marked
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import Demonstrations, load_demonstrations, save_demonstrations
from teamgail.data.merge import take_episodes
from teamgail.experiment import run
from teamgail.experiment.config import ImitationConfig, TrainConfig
from teamgail.experiment.replay import FINAL_EVAL_SEED, final_eval
from teamgail.experts.base import RandomController
from teamgail.experts.evaluate import evaluate_expert
from teamgail.experts.registry import make_expert
from teamgail.play.browser import PagePlayer, action_keys, open_page, play_episodes
from teamgail.play.command import build_session
from teamgail.play.server import background

ENV = "pcp-5x5"
PLAYERS = {"careful": 0.1, "careless": 0.3}
"""Scripted players: the probability ε that a key press is a uniformly random action instead of the expert's."""


def record(out: Path, name: str, epsilon: float, episodes: int, seed: int) -> Path:
    """``episodes`` whole-team episodes played through the page by the ε-expert player ``name`` (resumable)."""
    path = out / "demos" / f"recorded-{name}.h5"
    have = load_demonstrations(path).num_episodes if path.exists() else 0
    if have >= episodes:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    session = build_session(ENV, path, agent="all", seed=seed + have)
    with background(session) as url, open_page(url) as page:
        expert = make_expert(ENV, 1, np.random.default_rng(seed))
        rng = np.random.default_rng([seed, have])
        play_episodes(PagePlayer(page), session.spec, episodes - have, expert, epsilon, rng, noise_keys=0.05)
    print(f"recorded {path}: {load_demonstrations(path).num_episodes} episodes", flush=True)
    return path


def heuristic(out: Path, episodes: int, seed: int) -> Path:
    """The heuristic's first ``episodes`` episodes (by start time, so not biased toward short ones)."""
    path = out / "demos" / "heuristic.h5"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        demos = collect_demonstrations(ENV, 40 * episodes, seed)
        save_demonstrations(path, take_episodes(demos, episodes))
    return path


def screenshot(path: Path) -> None:
    """The page mid-episode: a person playing the blind capture agent of pcp-10x10 beside the expert predators."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        session = build_session("pcp-10x10", Path(tmp) / "shot.h5", agent="capture_0", seed=7)
        with background(session) as url, open_page(url, width=1400, height=800) as page:
            player = PagePlayer(page)
            for action in (1, 1, 2, 2, 1, 2):
                player.press(action_keys(6, "capture")[action])
            path.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(path), full_page=True)
    print(f"wrote {path}", flush=True)


def train_one(out: Path, source: str, demos: Demonstrations, k: int, iterations: int, eval_episodes: int) -> dict:
    """``ours`` on the first ``k`` episodes of ``demos`` (one seed); its final policy's evaluation."""
    run_dir = out / "trials" / source / f"k{k}" / "seed0"
    subset = out / "subsets" / f"demos-{source}-k{k}.h5"  # ignored by git: regenerated from the recordings
    subset.parent.mkdir(parents=True, exist_ok=True)
    part = take_episodes(demos, k)
    if not subset.exists():
        save_demonstrations(subset, part)
    if not (run_dir / "summary.json").exists():
        cfg = TrainConfig(
            env=ENV,
            method="ours",
            iterations=iterations,
            seed=0,
            eval_every=10,
            eval_episodes=50,
            imitation=ImitationConfig(disc_lr=1e-3),
            demos=str(subset),
        )
        if (run_dir / "config.json").exists():
            run.resume(run_dir)
        else:
            run.train(cfg, run_dir=run_dir)
    ev = final_eval(run_dir, eval_episodes)
    assert ev is not None
    lengths = part.episode_lengths
    return {
        "source": source,
        "episodes": k,
        "demo_steps": int(lengths.sum()),
        "demo_mean_length": float(lengths.mean()),
        "demo_success_rate": float(part.success.mean()),
        "iterations": iterations,
        "eval_episodes": ev["episodes"],
        "eval_mean_steps": ev["mean_steps"],
        "eval_sem_steps": ev["sem_steps"],
        "eval_success_rate": ev["success_rate"],
    }


def references(episodes: int) -> dict[str, dict[str, float]]:
    """The heuristic and a random team on ``episodes`` episodes of the final evaluations' seed."""
    out = {}
    for name, factory in (("heuristic", None), ("random", RandomController)):
        stats = evaluate_expert(ENV, episodes, FINAL_EVAL_SEED, factory=factory)
        out[name] = {"mean_steps": stats.mean, "sem_steps": stats.sem, "success_rate": stats.success_rate}
    return out


def table(rows: list[dict[str, Any]], epsilons: dict[str, float], refs: dict[str, dict[str, float]]) -> str:
    """The markdown table docs/play.md quotes."""
    lines = [
        "| demonstrations | ε | episodes | demo steps | demo length | learned team: steps per episode | success |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, ref in refs.items():
        steps = f"{ref['mean_steps']:.2f} ± {ref['sem_steps']:.2f}"
        lines.append(f"| *{name} team itself* | | | | | {steps} | {ref['success_rate']:.2f} |")
    for r in rows:
        eps = "expert" if r["source"] == "heuristic" else f"{epsilons[r['source']]:.1f}"
        lines.append(
            f"| {r['source']} | {eps} | {r['episodes']} | {r['demo_steps']} | {r['demo_mean_length']:.2f} | "
            f"{r['eval_mean_steps']:.2f} ± {r['eval_sem_steps']:.2f} | {r['eval_success_rate']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    """Record, train and evaluate, then write study.json and table.md under --out."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/play-study"))
    p.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=[5, 50, 20],
        help="demonstration episodes per run (trained in this order)",
    )
    p.add_argument("--iterations", type=int, default=20, help="PPO iterations of each run (4,096 env steps each)")
    p.add_argument("--eval-episodes", type=int, default=500, help="episodes of each final evaluation")
    p.add_argument("--screenshot", type=Path, default=Path("docs/figures/play.png"))
    p.add_argument("--table", action="store_true", help="only rewrite the table (and --doc's copy) from study.json")
    p.add_argument("--doc", type=Path, default=Path("docs/play.md"), help="page whose marked table is rewritten")
    p.add_argument("--screenshot-only", action="store_true", help="only write the screenshot")
    args = p.parse_args()
    out: Path = args.out
    if args.table:
        study = json.loads((out / "study.json").read_text())
        study["references"] = references(args.eval_episodes)
        (out / "study.json").write_text(json.dumps(study, indent=2) + "\n")
        (out / "table.md").write_text(table(study["runs"], PLAYERS, study["references"]))
        update_doc(args.doc, (out / "table.md").read_text())
        return
    screenshot(args.screenshot)
    if args.screenshot_only:
        return
    most = max(args.sizes)
    sources = {name: record(out, name, eps, most, seed=100 + i) for i, (name, eps) in enumerate(PLAYERS.items())}
    sources = {"heuristic": heuristic(out, most, seed=0), **sources}
    loaded = {source: load_demonstrations(path) for source, path in sources.items()}
    rows = []
    for k in args.sizes:  # size by size, so a stopped study has every source at the sizes it reached
        for source, demos in loaded.items():
            rows.append(train_one(out, source, demos, k, args.iterations, args.eval_episodes))
            print(json.dumps(rows[-1]), flush=True)
            write(out, args, rows)
    rows.sort(key=lambda r: (list(loaded).index(r["source"]), r["episodes"]))
    write(out, args, rows)
    update_doc(args.doc, (out / "table.md").read_text())
    print((out / "table.md").read_text())


def update_doc(doc: Path, text: str) -> None:
    """Put the table in the ``play-study:table`` block of ``doc`` (docs/play.md), never typed by hand."""
    try:
        doc.write_text(fill_marked(doc.read_text(), "play-study:table", text))
    except ValueError as err:
        raise SystemExit(f"{doc}: {err}") from None


_REFS: dict[str, Any] = {}


def write(out: Path, args: argparse.Namespace, rows: list[dict[str, Any]]) -> None:
    """study.json and table.md of the runs finished so far."""
    if "refs" not in _REFS:
        _REFS["refs"] = references(args.eval_episodes)
    study = {
        "env": ENV,
        "method": "ours",
        "players": PLAYERS,
        "seeds": 1,
        "config": dataclasses.asdict(ImitationConfig(disc_lr=1e-3)),
        "iterations": args.iterations,
        "eval_episodes": args.eval_episodes,
        "references": _REFS["refs"],
        "runs": rows,
    }
    (out / "study.json").write_text(json.dumps(study, indent=2) + "\n")
    (out / "table.md").write_text(table(rows, PLAYERS, study["references"]))


if __name__ == "__main__":
    main()
