"""Checkpoints: everything a run needs to resume exactly, written atomically and loaded without pickle code paths.

Saved with ``torch.save`` and loaded with ``torch.load(weights_only=True)``, which only rebuilds
tensors and plain containers, so a checkpoint from elsewhere can never execute code. numpy
arrays are stored as tensors and the numpy generator state as a JSON string.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from teamgail.algos.imitation import Imitation
from teamgail.algos.rollout import RolloutCarry
from teamgail.algos.trainer import Learner
from teamgail.atomic import atomic_path
from teamgail.errors import TeamGailError

FORMAT = "teamgail-checkpoint"
VERSION = 1


class CheckpointError(TeamGailError):
    """A checkpoint is missing, corrupt, from an unknown version or for another run."""


def learner_state(learner: Learner) -> dict[str, Any]:
    """The learner's full mutable state as tensors and plain containers."""
    env = learner.env
    return {
        "format": FORMAT,
        "version": VERSION,
        "iteration": learner.iteration,
        "env_steps": learner.env_steps,
        "policy": learner.policy.state_dict(),
        "critic": learner.critic.state_dict(),
        "optimizer": learner.optimizer.state_dict(),
        "normalizer": learner.normalizer.state_dict(),
        "generator": learner.generator.get_state(),
        "env_state": {k: torch.from_numpy(np.array(v)) for k, v in env.state.items()},
        "env_rng": json.dumps(env.rng.bit_generator.state),
        "carry_obs": {k: torch.from_numpy(np.array(v)) for k, v in learner.carry.obs.items()},
        "carry_h": learner.carry.h.clone(),
        "carry_starts": learner.carry.starts.clone(),
    }


def restore_learner(learner: Learner, state: dict[str, Any]) -> None:
    """Load ``learner_state`` output into a freshly built learner of the same config."""
    try:
        learner.policy.load_state_dict(state["policy"])
        learner.critic.load_state_dict(state["critic"])
        learner.optimizer.load_state_dict(state["optimizer"])
        learner.normalizer.load_state_dict(state["normalizer"])
        learner.generator.set_state(state["generator"])
        learner.env.set_state({k: v.numpy().copy() for k, v in state["env_state"].items()})
        # In place, so wrappers sharing this generator object stay in sync.
        learner.env.rng.bit_generator.state = json.loads(state["env_rng"])
        learner.carry = RolloutCarry(
            {k: v.numpy().copy() for k, v in state["carry_obs"].items()}, state["carry_h"], state["carry_starts"]
        )
        learner.iteration = int(state["iteration"])
        learner.env_steps = int(state["env_steps"])
    except (KeyError, RuntimeError, ValueError, TypeError) as err:
        raise CheckpointError(f"checkpoint does not match this run's config ({type(err).__name__}: {err}).") from None


def run_state(learner: Learner, imitation: Imitation | None) -> dict[str, Any]:
    """``learner_state`` plus, for imitation runs, the discriminator, its optimiser, reverse model and samplers."""
    state = learner_state(learner)
    if imitation is not None:
        state["imitation"] = imitation.state_dict()
    return state


def restore_run(learner: Learner, imitation: Imitation | None, state: dict[str, Any]) -> None:
    """Load ``run_state`` output into a freshly built learner (and Imitation) of the same config."""
    restore_learner(learner, state)
    if imitation is None:
        if "imitation" in state:
            raise CheckpointError("checkpoint holds imitation state but this run's method has none.")
        return
    try:
        imitation.load_state_dict(state["imitation"])
    except (KeyError, RuntimeError, ValueError, TypeError, TeamGailError) as err:
        raise CheckpointError(f"checkpoint does not match this run's imitation config ({err}).") from None


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write atomically: a temporary file in the same directory, fsync, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; CheckpointError names the problem otherwise."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist.")
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory, not a file.")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickle protocols before refusing them
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for corrupt/unsafe files; all mean "unusable"
        reason = "it holds objects that are not plain tensors (refused unsafe content)"
        if "weights_only" not in str(err) and "Unsupported" not in str(err):
            reason = f"it is corrupt or truncated ({type(err).__name__})"
        raise CheckpointError(f"cannot load checkpoint {path}: {reason}.") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a teamgail checkpoint.")
    if state.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path} has version {state.get('version')}; this teamgail reads {VERSION}.")
    return state
