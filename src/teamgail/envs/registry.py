"""The nine thesis settings (ENVS.md §2.1, §3.1, §4.1) by id, and ``make_env`` to build any of them."""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any

from teamgail.envs.base import BatchedEnv
from teamgail.errors import TeamGailError


@dataclass(frozen=True)
class EnvEntry:
    """Where an env lives and the thesis config of one setting (training/evaluation horizons)."""

    module: str
    """Module holding the env class and its config dataclass."""
    env_class: str
    """Name of the BatchedEnv subclass."""
    config_class: str
    """Name of its frozen config dataclass."""
    kwargs: tuple[tuple[str, Any], ...]
    """Config fields of this setting."""
    difficulty: str
    """Thesis difficulty: easy, medium or hard (selects hyperparameter presets)."""


def _entry(module: str, cls: str, difficulty: str, **kw: Any) -> EnvEntry:
    return EnvEntry(f"teamgail.envs.{module}", cls, cls + "Config", tuple(kw.items()), difficulty)


# Horizons are the thesis' training/evaluation caps (MixTURE baseline scripts, ENVS.md §7.3).
ENVS: dict[str, EnvEntry] = {
    "pp-5x5": _entry("predator_prey", "PredatorPrey", "easy", size=5, n_predators=3, vision=0, max_steps=20),
    "pp-10x10": _entry("predator_prey", "PredatorPrey", "medium", size=10, n_predators=6, vision=1, max_steps=80),
    "pp-20x20": _entry("predator_prey", "PredatorPrey", "hard", size=20, n_predators=10, vision=2, max_steps=80),
    "pcp-5x5": _entry(
        "predator_capture", "PredatorCapture", "easy", size=5, n_predators=2, n_capture=1, vision=0, max_steps=40
    ),
    "pcp-10x10": _entry(
        "predator_capture", "PredatorCapture", "medium", size=10, n_predators=3, n_capture=3, vision=1, max_steps=80
    ),
    "pcp-20x20": _entry(
        "predator_capture", "PredatorCapture", "hard", size=20, n_predators=6, n_capture=4, vision=2, max_steps=80
    ),
    "fc-5x5": _entry(
        "fire_commander", "FireCommander", "easy", size=5, n_perception=2, n_action=1, vision=1, n_fires=1, max_steps=80
    ),
    "fc-10x10": _entry(
        "fire_commander",
        "FireCommander",
        "medium",
        size=10,
        n_perception=3,
        n_action=3,
        vision=1,
        n_fires=1,
        max_steps=80,
    ),
    "fc-20x20": _entry(
        "fire_commander",
        "FireCommander",
        "hard",
        size=20,
        n_perception=6,
        n_action=4,
        vision=2,
        n_fires=1,
        max_steps=80,
    ),
}


def env_ids() -> tuple[str, ...]:
    """Every registered env id."""
    return tuple(ENVS)


def check_env_id(env_id: str) -> EnvEntry:
    """The registry entry of ``env_id``, or a TeamGailError listing the known ids."""
    if env_id not in ENVS:
        raise TeamGailError(f"unknown env id {env_id!r}; known ids: {', '.join(ENVS)}.")
    return ENVS[env_id]


def env_config(env_id: str, **overrides: Any) -> Any:
    """The frozen config dataclass of ``env_id``, with fields replaced by ``overrides``."""
    entry = check_env_id(env_id)
    cfg_cls = getattr(importlib.import_module(entry.module), entry.config_class)
    cfg = cfg_cls(**dict(entry.kwargs))
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def make_env(env_id: str, num_envs: int = 1, seed: int | None = None, **overrides: Any) -> BatchedEnv:
    """Build E batched copies of a registered setting; ``overrides`` replace config fields (e.g. max_steps)."""
    entry = check_env_id(env_id)
    for key, value in overrides.items():
        if key == "max_steps" and (not isinstance(value, int) or value < 1):
            raise TeamGailError(f"max_steps must be a positive integer, got {value!r}.")
    env_cls = getattr(importlib.import_module(entry.module), entry.env_class)
    return env_cls(env_config(env_id, **overrides), num_envs=num_envs, seed=seed, env_id=env_id)
