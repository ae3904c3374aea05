"""Using a finished (or running) run: rebuild its policy from its latest or best checkpoint to evaluate or render it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import torch

from teamgail.atomic import write_text
from teamgail.envs.registry import is_user_env
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env, build_policy
from teamgail.experiment.checkpoint import CheckpointError, load_checkpoint
from teamgail.experiment.config import TrainConfig, load_config, resolve
from teamgail.experiment.evaluate import PolicyController, evaluate_policy, message_strips
from teamgail.experiment.shared import data_dir
from teamgail.experts.evaluate import EpisodeStats
from teamgail.nn.channel import ChannelConfig, check_channel_for
from teamgail.nn.policy import TeamPolicy

Which = Literal["latest", "best"]
"""latest: checkpoint.pt, the policy as training left it; best: best.pt, the policy at its best logged evaluation."""

CHECKPOINT_FILES: dict[str, str] = {"latest": "checkpoint.pt", "best": "best.pt"}

FINAL_EVAL_SEED = 12345
"""The evaluation seed of every run's final-policy evaluation (the same episodes for every run)."""


def load_run_policy(run_dir: Path, checkpoint: Which = "latest") -> tuple[TeamPolicy, TrainConfig]:
    """The policy of ``run_dir``'s latest or best checkpoint and its resolved config (a shared trial: its run's)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise TeamGailError(f"run directory {run_dir} does not exist.")
    if checkpoint not in CHECKPOINT_FILES:
        raise TeamGailError(f"checkpoint must be one of {', '.join(CHECKPOINT_FILES)}, got {checkpoint!r}.")
    run_dir = data_dir(run_dir)
    cfg = resolve(load_config(run_dir / "config.json"))
    path = run_dir / CHECKPOINT_FILES[checkpoint]
    if checkpoint == "best" and not path.exists() and (run_dir / "checkpoint.pt").exists():
        raise CheckpointError(
            f"{run_dir} has no best.pt (it is written at the run's first evaluation, by teamgail versions that "
            "keep it); use the latest checkpoint instead."
        )
    state = load_checkpoint(path)
    env = build_env(cfg, 1, 0)
    policy = build_policy(cfg, env, torch.Generator().manual_seed(0))
    try:
        policy.load_state_dict(state["policy"])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint in {run_dir} does not match its config.json ({err}).") from None
    return policy, cfg


def checked_channel(cfg: TrainConfig, channel: ChannelConfig | None) -> ChannelConfig:
    """The channel to evaluate a run of ``cfg`` on (None: the perfect one), refused where the run has none."""
    channel = channel or ChannelConfig()
    check_channel_for(channel, "channel", cfg.method, cfg.comm_channel, cfg.model.comm, is_user_env(cfg.env))
    return channel


def evaluate_run(
    run_dir: Path,
    episodes: int,
    seed: int,
    greedy: bool = False,
    checkpoint: Which = "latest",
    channel: ChannelConfig | None = None,
) -> EpisodeStats:
    """Evaluate the run's latest (or best) checkpoint over ``episodes`` fresh episodes (on ``channel``: perfect)."""
    policy, cfg = load_run_policy(run_dir, checkpoint)
    return _play(policy, cfg, episodes, seed, greedy, channel)


def _play(
    policy: TeamPolicy, cfg: TrainConfig, episodes: int, seed: int, greedy: bool, channel: ChannelConfig | None
) -> EpisodeStats:
    """``episodes`` fresh episodes of ``policy`` on the run's env, seeded with ``seed``, over ``channel``."""
    env = build_env(cfg, min(episodes, 100), seed)
    return evaluate_policy(policy, env, episodes, seed, greedy, channel=checked_channel(cfg, channel))


def evaluation_summary(
    run_dir: Path,
    episodes: int,
    seed: int,
    greedy: bool = False,
    checkpoint: Which = "latest",
    channel: ChannelConfig | None = None,
) -> str:
    """One line for ``teamgail eval``: steps per episode, success, and the env's own return, team and per agent."""
    policy, cfg = load_run_policy(run_dir, checkpoint)
    stats = _play(policy, cfg, episodes, seed, greedy, channel)
    team = stats.team_return
    agents = ", ".join(f"{a} {r:.3f}" for a, r in zip(policy.spec.agent_ids, stats.agent_returns, strict=True))
    return (
        f"{stats.mean:.3f} ± {stats.std:.3f} steps per episode, success {stats.success_rate:.1%}; "
        f"return {team.mean():.3f} ± {team.std():.3f} per episode (team; per agent: {agents})"
    )


def final_eval(run_dir: Path, episodes: int, compute: bool = True) -> dict | None:
    """The final checkpoint's evaluation on ``episodes`` episodes (seed ``FINAL_EVAL_SEED``), cached in the run.

    The record lives in ``final-eval-{episodes}.json`` beside the run's files, so tables regenerate from a
    results tree without its (uncommitted) checkpoints. Without a cache it is computed (``compute``) from a
    finished run's checkpoint.pt and written atomically; None when there is neither, or ``compute`` is off.
    """
    run_dir = data_dir(Path(run_dir))  # a trial standing on another spec's run shares that run's evaluation
    cache = run_dir / f"final-eval-{episodes}.json"
    if cache.exists():
        return json.loads(cache.read_text())
    if not compute or not (run_dir / "summary.json").exists() or not (run_dir / "checkpoint.pt").exists():
        return None  # unfinished, trained on another machine, or only the cache was asked for
    stats = evaluate_run(run_dir, episodes, FINAL_EVAL_SEED)
    summary = json.loads((run_dir / "summary.json").read_text())
    record = {
        "episodes": stats.episodes,
        "eval_seed": FINAL_EVAL_SEED,
        "mean_steps": stats.mean,
        "std_steps": stats.std,
        "sem_steps": stats.sem,
        "success_rate": stats.success_rate,
        "env_steps": summary["env_steps"],
    }
    write_text(cache, json.dumps(record, indent=2) + "\n")  # atomic: a killed evaluation leaves no half file
    return record


def render_run(
    run_dir: Path,
    out: Path,
    seed: int,
    greedy: bool = False,
    fps: int = 4,
    checkpoint: Which = "latest",
    messages: bool = False,
    channel: ChannelConfig | None = None,
) -> int:
    """Write a GIF of one episode of the run's latest (or best) checkpoint; returns the frame count.

    ``messages``: a strip per agent under the grid with what it sent (or, with attention, whom it heard).
    """
    from teamgail.envs.render import gif_frames, record_episode, write_gif

    policy, cfg = load_run_policy(run_dir, checkpoint)
    env = build_env(cfg, 1, seed)
    ctrl = PolicyController(policy, 1, seed, greedy, checked_channel(cfg, channel))
    policy.eval()
    with torch.no_grad():
        if not messages:
            frames = record_episode(env, ctrl, seed=seed)
            write_gif(gif_frames(frames), out, fps=fps)
            return len(frames)
        frames, strips = message_strips(env, ctrl, seed)
    write_gif(gif_frames(frames, bars=strips, bar_labels=list(policy.spec.agent_ids)), out, fps=fps)
    return len(frames)
