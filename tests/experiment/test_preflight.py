"""A fresh run refuses everything it can up front, before its run directory exists."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import TrainConfig

TINY = TrainConfig(env="pp-5x5", iterations=1, num_envs=16, eval_episodes=4, ppo=PPOConfig(rollout_steps=256))


def _broken_factory() -> None:
    raise RuntimeError("simulator licence expired")


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"device": "cuda"}, "--device cuda needs an accelerator"),
        ({"compile": True}, "needs a C\\+\\+ compiler"),
        ({"env": "test_preflight:_broken_factory"}, "licence expired"),
        ({"env": "examples.speaker_listener:make_env", "method": "ours"}, "no built-in expert"),
        ({"method": "rl", "demos": "any.h5"}, "ignore --demos"),
    ],
)
def test_a_refused_run_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, change: dict, words: str
) -> None:
    monkeypatch.setattr(shutil, "which", lambda name: None)  # no C++ compiler on this machine
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # and no accelerator
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    with pytest.raises(TeamGailError, match=words):
        run_mod.train(dataclasses.replace(TINY, **change), run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()
