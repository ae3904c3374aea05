"""Typed, frozen run configs (the CLI is generated from them by tyro), thesis presets, and JSON round trips.

Fields that the thesis sets per difficulty (Appendix A, Table 1) default to ``None`` = "from the
preset"; ``resolve`` returns a new, fully specified config — the one saved as config.json, so a
saved run re-runs exactly. Configs are never mutated after parsing.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from teamgail.algos.ppo import PPOConfig
from teamgail.envs.registry import check_env_id
from teamgail.errors import TeamGailError

Method = Literal["rl"]
CommMode = Literal["none", "concat", "attention"]
Preset = Literal["auto", "easy", "medium", "hard"]


@dataclass(frozen=True)
class PresetValues:
    """The per-difficulty hyperparameters of thesis Appendix A."""

    hidden: int
    comm: CommMode
    segments_per_minibatch: int
    iterations: int


PRESETS: dict[str, PresetValues] = {
    "easy": PresetValues(hidden=64, comm="concat", segments_per_minibatch=8, iterations=500),
    "medium": PresetValues(hidden=256, comm="attention", segments_per_minibatch=32, iterations=200),
    "hard": PresetValues(hidden=256, comm="attention", segments_per_minibatch=32, iterations=200),
}


@dataclass(frozen=True)
class ModelConfig:
    """Team policy and critic sizes (thesis §4.1)."""

    hidden: int | None = None
    """GRU and layer width H (preset: 64 easy, 256 medium/hard)."""
    comm: CommMode | None = None
    """Differentiable channel: none, concat (easy preset) or attention (medium/hard preset)."""
    message_dim: int | None = None
    """Message size M; None sends the GRU state itself (M = H)."""
    share_within_class: bool = True
    """One parameter set per agent class (False: one per agent)."""
    critic_hidden: int | None = None
    """Critic MLP width (None: the policy's H)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: environment, method, model, PPO and bookkeeping."""

    env: str = "pcp-5x5"
    """Environment id (see `teamgail envs`)."""
    method: Method = "rl"
    """Learning signal: rl = the environment's ground-truth reward (the thesis' RL baseline)."""
    comm_channel: Literal["differentiable", "discrete"] = "differentiable"
    """rl only: learn communication through the differentiable channel, or through a Discrete(26) comm action."""
    preset: Preset = "auto"
    """Thesis hyperparameters per difficulty; auto picks the env's (easy 5×5, medium 10×10, hard 20×20)."""
    iterations: int | None = None
    """PPO iterations (preset: 500 easy, 200 medium/hard)."""
    num_envs: int = 64
    """Env copies stepped together; rollout_steps // num_envs must be a multiple of the segment length."""
    seed: int = 0
    """Seed of everything (env, parameters, sampling)."""
    eval_every: int = 10
    """Evaluate every K iterations (and after the last)."""
    eval_episodes: int = 100
    """Episodes per evaluation (the thesis metric: mean steps per episode)."""
    eval_greedy: bool = False
    """Evaluate with the most likely actions instead of sampled ones."""
    checkpoint_every: int = 10
    """Write a checkpoint every K iterations (and after the last)."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Torch device for the networks (environments always run on the CPU)."""
    torch_threads: int = 1
    """torch intra-op threads (1 is fastest for these small models and lets runs share cores)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Policy and critic."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Recurrent PPO hyperparameters (segments_per_minibatch is replaced by the preset's unless changed)."""

    @property
    def difficulty(self) -> str:
        """The preset actually used."""
        return check_env_id(self.env).difficulty if self.preset == "auto" else self.preset


def resolve(cfg: TrainConfig) -> TrainConfig:
    """A fully specified copy of ``cfg``: preset values filled in, every field checked (TeamGailError)."""
    check_env_id(cfg.env)
    p = PRESETS[cfg.difficulty]
    model = dataclasses.replace(
        cfg.model,
        hidden=cfg.model.hidden or p.hidden,
        comm=cfg.model.comm or p.comm,
        critic_hidden=cfg.model.critic_hidden or cfg.model.hidden or p.hidden,
    )
    default_b = PPOConfig().segments_per_minibatch
    ppo = cfg.ppo
    if ppo.segments_per_minibatch == default_b and p.segments_per_minibatch != default_b:
        ppo = dataclasses.replace(ppo, segments_per_minibatch=p.segments_per_minibatch)
    out = dataclasses.replace(
        cfg, preset=cfg.difficulty, iterations=cfg.iterations or p.iterations, model=model, ppo=ppo
    )
    validate(out)
    return out


def validate(cfg: TrainConfig) -> None:
    """Raise a one-sentence TeamGailError for any impossible value."""
    for name in ("iterations", "num_envs", "eval_every", "eval_episodes", "checkpoint_every", "torch_threads"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise TeamGailError(f"{name} must be a positive integer, got {value}.")
    for name in ("hidden", "message_dim", "critic_hidden"):
        value = getattr(cfg.model, name)
        if value is not None and value < 1:
            raise TeamGailError(f"model.{name} must be a positive integer, got {value}.")
    for f in dataclasses.fields(cfg.ppo):
        value = getattr(cfg.ppo, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise TeamGailError(f"ppo.{f.name} must be a finite number, got {value}.")
    if cfg.comm_channel == "discrete" and cfg.method != "rl":
        raise TeamGailError("comm_channel 'discrete' is only available with method 'rl'.")
    steps = cfg.ppo.rollout_steps // cfg.num_envs
    if steps < cfg.ppo.segment_length or steps % cfg.ppo.segment_length:
        raise TeamGailError(
            f"rollout_steps // num_envs = {steps} must be a positive multiple of segment_length "
            f"{cfg.ppo.segment_length}; change num_envs or ppo.rollout_steps."
        )


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) config dataclass."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def from_dict(cls: type, data: Any, where: str = "config") -> Any:
    """Rebuild a config dataclass from plain JSON data, checking every key and type (never evaluates text)."""
    if not isinstance(data, dict):
        raise TeamGailError(f"{where} must be a JSON object, got {type(data).__name__}.")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise TeamGailError(f"{where} has unknown field(s) {', '.join(unknown)}.")
    kwargs: dict[str, Any] = {}
    hints = _hints(cls)
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{where}.{name}")
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise TeamGailError(f"{where} is incomplete: {err}.") from None


def load_config(path: Path) -> TrainConfig:
    """Read a config.json written by a run (TeamGailError when missing, unreadable or malformed)."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise TeamGailError(f"cannot read config {path}: {getattr(err, 'strerror', None) or err}.") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise TeamGailError(f"config {path} is not valid JSON ({err.msg} at line {err.lineno}).") from None
    cfg = from_dict(TrainConfig, data, where=str(path))
    validate(cfg)
    return cfg


def _hints(cls: type) -> dict[str, Any]:
    import typing

    return typing.get_type_hints(cls)


def _coerce(tp: Any, value: Any, where: str) -> Any:
    """Check a JSON value against a field type (int, float, bool, str, Literal, Optional, nested dataclass)."""
    import types
    import typing

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in (o for o in options if o is not type(None)):
            try:
                return _coerce(option, value, where)
            except TeamGailError as err:
                errors.append(str(err))
        raise TeamGailError(errors[0] if errors else f"{where} has an invalid value {value!r}.")
    if origin is Literal:
        if value not in get_args(tp):
            raise TeamGailError(f"{where} must be one of {', '.join(map(repr, get_args(tp)))}, got {value!r}.")
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise TeamGailError(f"{where} must be true or false, got {value!r}.")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TeamGailError(f"{where} must be an integer, got {value!r}.")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TeamGailError(f"{where} must be a number, got {value!r}.")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise TeamGailError(f"{where} must be a string, got {value!r}.")
        return value
    raise TeamGailError(f"{where} has an unsupported type {tp!r}.")
