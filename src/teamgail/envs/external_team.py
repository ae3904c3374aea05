"""Reading a foreign PettingZoo ParallelEnv's team: agent classes, canonical order, flat sizes, horizon, and checks.

What is supported: a fixed team (every agent lives from ``reset`` to the episode's end), Discrete
actions, and observations made of Box, Discrete, MultiBinary, MultiDiscrete, Dict and Tuple
spaces, at most ``MAX_OBS_FEATURES`` floats per agent once flattened, and no images (uint8 Box of
two or more axes). Observations are flattened with ``gymnasium.spaces.flatten`` and cast to float32: Dict
entries in the space's key order (sorted by gymnasium unless built from an OrderedDict), Box
values C-order, Discrete one-hot (MultiDiscrete: one one-hot per entry), MultiBinary as is.

Agents are grouped into classes by name prefix (``speaker_0`` → class ``speaker``; a name without
a ``_<digits>`` suffix is its own class) or by an explicit ``{agent: class}`` mapping; agents of one
class must share observation and action spaces. The TeamSpec lists classes in order of first
appearance in ``possible_agents`` and, within a class, agents by numeric suffix (else in
``possible_agents`` order); its ids are ``{class}_{k}`` and ``Team.agent_names`` holds the env's
own name of each (the two coincide for ``{class}_{k}`` names). The horizon is ``max_steps`` if
given, else the env's ``max_cycles`` attribute.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from teamgail.errors import TeamGailError
from teamgail.spaces import AgentClass, TeamSpec

Factory = Callable[[], Any]
"""A zero-argument callable returning a fresh PettingZoo ParallelEnv."""
SUPPORTED = (
    "teamgail supports PettingZoo ParallelEnvs with Discrete action spaces, observations built from Box, Discrete, "
    "MultiBinary, MultiDiscrete, Dict and Tuple spaces, and a fixed team (no agent appears or leaves mid-episode)"
)
_OBS_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiBinary, spaces.MultiDiscrete)
MAX_OBS_FEATURES = 4096
"""Most floats an agent's flattened observation may have: the networks are MLP/GRU layers over flat vectors, and a
rollout stores every step's observations (a 280×480×3 image, 403,200 floats, would need 13 GB per rollout)."""
_SUFFIX = re.compile(r"^(.+)_(\d+)$")


@dataclass(frozen=True)
class FlatAgentClass(AgentClass):
    """An agent class of a foreign env: no grid vision, an arbitrary flat observation of ``features`` floats."""

    features: int = 0
    """Length of the flattened observation (before any ``extra_obs`` appended by wrappers)."""

    @property
    def obs_dim(self) -> int:
        """Flat observation length: the env's features plus wrapper features."""
        return self.features + self.extra_obs


@dataclass(frozen=True)
class Team:
    """How a foreign env's agents map onto a TeamSpec (picklable, sent to worker processes)."""

    spec: TeamSpec
    """The team in canonical order (ids ``{class}_{k}``)."""
    agent_names: tuple[str, ...]
    """The env's own name of each canonical agent."""
    action_starts: tuple[int, ...]
    """``start`` of each agent's Discrete action space (teamgail actions count from 0)."""


def class_of(agent: str) -> str:
    """Class name inferred from an agent name: ``speaker_0`` → ``speaker``; no numeric suffix → the name itself."""
    m = _SUFFIX.match(agent)
    return m.group(1) if m else agent


def _check_obs_space(agent: str, space: Any) -> None:
    if isinstance(space, spaces.Dict):
        for sub in space.spaces.values():
            _check_obs_space(agent, sub)
    elif isinstance(space, spaces.Tuple):
        for sub in space.spaces:
            _check_obs_space(agent, sub)
    elif not isinstance(space, _OBS_SPACES):
        raise TeamGailError(f"agent {agent!r} has an unsupported observation space {space}; {SUPPORTED}.")
    elif isinstance(space, spaces.Box) and len(space.shape) >= 2 and space.dtype == np.uint8:
        raise TeamGailError(
            f"agent {agent!r} observes an image (Box {space.shape} uint8); teamgail's networks take flat feature "
            "vectors, not pixels: wrap the env so that it observes features (positions, distances) instead."
        )


def _check_obs_size(agent: str, space: Any) -> None:
    n = int(spaces.flatdim(space))
    if n > MAX_OBS_FEATURES:
        raise TeamGailError(
            f"agent {agent!r} observes {n:,} floats once flattened; the networks take at most {MAX_OBS_FEATURES:,} "
            "per agent: wrap the env so that it observes a smaller feature vector."
        )


def _check_action_space(agent: str, space: Any) -> None:
    if isinstance(space, spaces.Discrete):
        return
    kind = {spaces.Box: "continuous (Box)", spaces.MultiDiscrete: "MultiDiscrete"}.get(type(space), str(space))
    hint = " (wrap it as one Discrete of the product size)" if isinstance(space, spaces.MultiDiscrete) else ""
    raise TeamGailError(f"agent {agent!r} has {kind} actions{hint}; {SUPPORTED}.")


def infer_team(env: Any, env_id: str, max_steps: int | None = None, classes: Mapping[str, str] | None = None) -> Team:
    """The Team of a fresh env: classes, canonical order, flat sizes and horizon (TeamGailError if unsupported)."""
    agents = list(getattr(env, "possible_agents", None) or [])
    if not agents:
        raise TeamGailError(f"env {env_id!r} lists no possible_agents; {SUPPORTED}.")
    if classes is not None:
        unknown = sorted(set(classes) - set(agents))
        missing = [a for a in agents if a not in classes]
        if unknown or missing:
            raise TeamGailError(f"classes must map every agent of {env_id!r}; missing {missing}, unknown {unknown}.")
    members: dict[str, list[str]] = {}
    for a in agents:
        members.setdefault(classes[a] if classes is not None else class_of(a), []).append(a)
    out_classes, names, starts = [], [], []
    for cname, group in members.items():
        numbered = {a: int(m.group(2)) for a in group if (m := _SUFFIX.match(a))}
        if classes is None and len(numbered) == len(group):
            group = sorted(group, key=numbered.__getitem__)  # agent_2 before agent_10
        obs_space, act_space = env.observation_space(group[0]), env.action_space(group[0])
        for a in group:
            _check_obs_space(a, env.observation_space(a))
            _check_obs_size(a, env.observation_space(a))
            _check_action_space(a, env.action_space(a))
            if env.observation_space(a) != obs_space or env.action_space(a) != act_space:
                raise TeamGailError(
                    f"agents {group[0]!r} and {a!r} of class {cname!r} have different spaces; agents of one class "
                    "share spaces (give classes={agent: class} to group them otherwise)."
                )
        if not cname or "/" in cname:
            raise TeamGailError(f"class name {cname!r} must be non-empty and contain no '/'.")
        out_classes.append(
            FlatAgentClass(cname, len(group), int(act_space.n), None, features=int(spaces.flatdim(obs_space)))
        )
        names += group
        starts += [int(act_space.start)] * len(group)
    horizon = max_steps if max_steps is not None else _max_cycles(env)
    if horizon is None:
        raise TeamGailError(
            f"env {env_id!r} has no max_cycles attribute; give the episode horizon (max_steps=..., or "
            "UserEnv(..., max_steps=...))."
        )
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise TeamGailError(f"max_steps of {env_id!r} must be a positive integer, got {horizon!r}.")
    spec = TeamSpec(env_id, tuple(out_classes), grid_size=0, max_steps=int(horizon))
    return Team(spec, tuple(names), tuple(starts))


def _max_cycles(env: Any) -> Any:
    for obj in (env, getattr(env, "unwrapped", None), getattr(env, "aec_env", None)):
        value = getattr(obj, "max_cycles", None) if obj is not None else None
        if value is not None:
            return value
    return None


def build(factory: Factory) -> Any:
    """Call the user's factory; anything it raises becomes one TeamGailError sentence."""
    try:
        env = factory()
    except TeamGailError:
        raise
    except Exception as e:
        raise TeamGailError(f"the env factory {_name(factory)} raised {type(e).__name__}: {e}.") from e
    if not (hasattr(env, "reset") and hasattr(env, "step") and hasattr(env, "possible_agents")):
        raise TeamGailError(f"the env factory {_name(factory)} returned {type(env).__name__}, not a ParallelEnv.")
    return env


def _name(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"
