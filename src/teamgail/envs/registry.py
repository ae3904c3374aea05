"""Env ids: the nine thesis settings (ENVS.md §2.1, §3.1, §4.1), users' PettingZoo envs, and ``make_env`` for any.

A user env id is either a name given to ``register_env`` (known to this process only) or an
import path ``package.module:attr`` naming a zero-argument factory that returns a PettingZoo
ParallelEnv, or a ``UserEnv`` (a factory plus options). Resolving an import path imports that
module, i.e. runs its code: naming it in a command or a config is the user's explicit choice
(datasets and checkpoints, by contrast, never execute code). Like ``uvicorn main:app``, a module
not found on ``sys.path`` is looked for in the current directory too.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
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


DIFFICULTIES = ("easy", "medium", "hard")
_IMPORT_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


@dataclass(frozen=True)
class UserEnv:
    """A user's PettingZoo ParallelEnv factory and the options teamgail needs to train on it."""

    factory: Callable[[], Any]
    """Zero-argument callable returning a fresh ParallelEnv (built with render_mode='rgb_array' to draw GIFs)."""
    difficulty: str = "easy"
    """Thesis preset used by ``preset auto``: easy, medium or hard."""
    max_steps: int | None = None
    """Episode horizon (None: the env's ``max_cycles`` attribute)."""
    classes: Mapping[str, str] | None = field(default=None, hash=False)
    """``{agent: class}``; None infers classes from name prefixes (``speaker_0`` → ``speaker``)."""
    workers: int = 0
    """Worker processes stepping the copies (0: in this process); the factory must then be importable by name."""

    def __post_init__(self) -> None:
        if not callable(self.factory):
            raise TeamGailError(f"the env factory must be callable, got {type(self.factory).__name__}.")
        if self.difficulty not in DIFFICULTIES:
            raise TeamGailError(f"difficulty must be one of {', '.join(DIFFICULTIES)}, got {self.difficulty!r}.")
        _check_positive("max_steps", self.max_steps, allow_none=True)
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise TeamGailError(f"workers must be a non-negative integer, got {self.workers!r}.")
        if self.classes is not None:
            object.__setattr__(self, "classes", dict(self.classes))


@dataclass(frozen=True)
class UserEnvConfig:
    """What ``env_config`` gives for a user env (recorded in datasets' metadata)."""

    factory: str
    """Import name ``module.qualname`` of the factory."""
    difficulty: str
    """Preset difficulty."""
    max_steps: int | None
    """Horizon override (None: the env's ``max_cycles``)."""
    classes: dict[str, str] | None
    """Explicit ``{agent: class}`` mapping, if any."""


_USER_ENVS: dict[str, UserEnv] = {}


def env_ids() -> tuple[str, ...]:
    """The nine thesis env ids (user envs: ``user_env_ids``)."""
    return tuple(ENVS)


def user_env_ids() -> tuple[str, ...]:
    """The ids given to ``register_env`` in this process."""
    return tuple(_USER_ENVS)


def register_env(
    env_id: str,
    factory: Callable[[], Any],
    *,
    difficulty: str = "easy",
    max_steps: int | None = None,
    classes: Mapping[str, str] | None = None,
    workers: int = 0,
    overwrite: bool = False,
) -> UserEnv:
    """Name a PettingZoo ParallelEnv factory so that ``make_env(env_id)`` and ``TrainConfig(env=env_id)`` find it.

    The name lives in this process only; to use an env from the command line, give its import
    path ``package.module:factory`` instead.
    """
    if not isinstance(env_id, str) or not env_id or ":" in env_id or "/" in env_id:
        raise TeamGailError(f"env id {env_id!r} must be a non-empty name without ':' or '/'.")
    if env_id in ENVS:
        raise TeamGailError(f"{env_id!r} is a thesis env id and cannot be replaced; pick another name.")
    if env_id in _USER_ENVS and not overwrite:
        raise TeamGailError(f"env id {env_id!r} is already registered; pass overwrite=True to replace it.")
    entry = UserEnv(factory, difficulty, max_steps, classes, workers)
    _USER_ENVS[env_id] = entry
    return entry


def unregister_env(env_id: str) -> None:
    """Forget a name given to ``register_env`` (no error if unknown)."""
    _USER_ENVS.pop(env_id, None)


def is_user_env(env_id: str) -> bool:
    """True for ids that are not thesis settings (registered names and import paths)."""
    return env_id not in ENVS


def check_env_id(env_id: str) -> EnvEntry | UserEnv:
    """The entry of ``env_id`` (thesis setting, registered name or import path), or a TeamGailError naming the forms."""
    if not isinstance(env_id, str):
        raise TeamGailError(f"an env id must be a string, got {type(env_id).__name__}.")
    if env_id in ENVS:
        return ENVS[env_id]
    if env_id in _USER_ENVS:
        return _USER_ENVS[env_id]
    if ":" in env_id:
        obj = import_object(env_id, "env id")
        if isinstance(obj, UserEnv):
            return obj
        if callable(obj):
            return UserEnv(obj)
        raise TeamGailError(f"{env_id!r} names a {type(obj).__name__}, not an env factory or a UserEnv.")
    known = ", ".join(ENVS) + "".join(f", {k}" for k in _USER_ENVS)
    raise TeamGailError(
        f"unknown env id {env_id!r}; known ids: {known}; or give 'package.module:factory' naming a function that "
        "returns a PettingZoo ParallelEnv (docs/custom_env.md)."
    )


def import_object(path: str, what: str = "import path") -> Any:
    """The object named by ``package.module:attr`` (attr may be dotted); importing runs the module's code."""
    if not _IMPORT_PATH.match(path):
        raise TeamGailError(f"{what} {path!r} must look like 'package.module:name'.")
    module_name, attr = path.split(":")
    try:
        module = _import(module_name)
    except ImportError as e:  # the missing module first: often a dependency of the user's module, not the module
        raise TeamGailError(
            f"{e} (importing {module_name!r}, named by {what} {path!r}); install it, run from the directory that "
            "holds it, or add that directory to PYTHONPATH."
        ) from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise TeamGailError(f"module {module_name!r} has no attribute {attr!r} (named by {what} {path!r}).")
        obj = getattr(obj, part)
    return obj


def _import(module_name: str) -> Any:
    """Import a module; if it is not found, retry with the current directory on sys.path (uvicorn-style)."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        cwd = os.getcwd()
        top = module_name.split(".")[0]
        if e.name not in {top, module_name} or cwd in sys.path or "" in sys.path:
            raise
        sys.path.insert(0, cwd)  # kept on success: spawned worker processes inherit sys.path and import it too
        try:
            return importlib.import_module(module_name)
        except ModuleNotFoundError:
            sys.path.remove(cwd)
            raise


def env_config(env_id: str, **overrides: Any) -> Any:
    """The frozen config dataclass of ``env_id``, with fields replaced by ``overrides``."""
    entry = check_env_id(env_id)
    if isinstance(entry, UserEnv):
        _check_user_overrides(overrides)
        f = entry.factory
        name = f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', type(f).__name__)}"
        max_steps = overrides.get("max_steps", entry.max_steps)
        return UserEnvConfig(name, entry.difficulty, max_steps, None if entry.classes is None else dict(entry.classes))
    cfg_cls = getattr(importlib.import_module(entry.module), entry.config_class)
    cfg = cfg_cls(**dict(entry.kwargs))
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def make_env(env_id: str, num_envs: int = 1, seed: int | None = None, **overrides: Any) -> BatchedEnv:
    """Build E batched copies of an env id; ``overrides`` replace config fields (e.g. max_steps).

    User envs accept ``max_steps`` and ``workers`` and return an ``ExternalEnv`` (docs/custom_env.md).
    """
    entry = check_env_id(env_id)
    for key, value in overrides.items():
        if key == "max_steps":
            _check_positive(key, value)
    if isinstance(entry, UserEnv):
        from teamgail.envs.external import ExternalEnv  # lazy: only user envs need the PettingZoo adapter

        _check_user_overrides(overrides)
        return ExternalEnv(
            entry.factory,
            num_envs=num_envs,
            seed=seed,
            env_id=env_id,
            max_steps=overrides.get("max_steps", entry.max_steps),
            classes=entry.classes,
            workers=overrides.get("workers", entry.workers),
        )
    env_cls = getattr(importlib.import_module(entry.module), entry.env_class)
    return env_cls(env_config(env_id, **overrides), num_envs=num_envs, seed=seed, env_id=env_id)


def _check_user_overrides(overrides: Mapping[str, Any]) -> None:
    unknown = sorted(set(overrides) - {"max_steps", "workers"})
    if unknown:
        raise TeamGailError(f"user envs accept only the overrides max_steps and workers, got {', '.join(unknown)}.")


def _check_positive(name: str, value: Any, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise TeamGailError(f"{name} must be a positive integer, got {value!r}.")
