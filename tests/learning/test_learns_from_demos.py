"""The thesis method learns from the demonstrations: a short pp-5x5 run beats random play and the control.

With absorbing states the imitation reward has no sign bias, so ending episodes early no longer pays
by itself (the termination bias that lets an untrained discriminator "learn" the pursuit tasks): the
untrained-discriminator control stays at random play, and whatever `ours` gains comes from the
demonstrations. The budget and margin were set from ten seeds of both arms as populations
(`studies/learning_check.py --out DIR`, which prints the spread this test relies on).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from teamgail.experiment import run as run_mod
from teamgail.experiment.build import build_env, build_policy
from teamgail.experiment.config import ImitationConfig, TrainConfig, resolve
from teamgail.experiment.evaluate import evaluate_policy

torch.set_num_threads(1)

ITERATIONS = 40
EPISODES = 200
MARGIN = 3.0
"""Steps per episode by which `ours` must end below both random play and the control. Over seeds 0-9 `ours` ended
at 13.75-14.84, the control at 19.84-20.00 and random play at 19.67-19.96: the smallest gap was 4.92
(results/learning-check.json)."""

OURS = TrainConfig(
    env="pp-5x5",
    method="ours",
    seed=0,
    iterations=ITERATIONS,
    eval_every=ITERATIONS,
    eval_episodes=EPISODES,
    checkpoint_every=ITERATIONS,
    imitation=ImitationConfig(absorbing=True, disc_lr=1e-3),
)
CONTROL = dataclasses.replace(OURS, method="control", imitation=ImitationConfig(absorbing=True))


def random_play(cfg: TrainConfig, episodes: int) -> float:
    """Mean steps per episode of the run's untrained team (its policy at iteration 0)."""
    cfg = resolve(cfg)
    env = build_env(cfg, 100, seed=cfg.seed + 1)
    policy = build_policy(cfg, env, torch.Generator().manual_seed(cfg.seed))
    return evaluate_policy(policy, env, episodes, seed=cfg.seed + 1).mean


@pytest.mark.slow
def test_ours_beats_random_play_and_the_untrained_discriminator(tmp_path: Path) -> None:
    untrained = random_play(OURS, EPISODES)
    ours = run_mod.train(OURS, run_dir=tmp_path / "ours")["final_eval_mean_steps"]
    control = run_mod.train(CONTROL, run_dir=tmp_path / "control")["final_eval_mean_steps"]
    assert ours < untrained - MARGIN and ours < control - MARGIN, (ours, control, untrained)
