"""Bring your own expert: demonstrations from recorded per-agent arrays (or an .npz file), and functions as controllers.

``demonstrations_from_arrays`` turns trajectories recorded anywhere (a simulator log, another
library, a human) into the validated ``Demonstrations`` of ``teamgail demos``: observations in the
flat encoding ``{agent: [T, O_i]}``, actions ``{agent: [T]}``, and where episodes end. The .npz
layout read by ``teamgail demos --from-arrays`` (loaded with ``allow_pickle=False``)::

    obs/<agent>        float [T, O_i]   flat observation the action was taken from
    actions/<agent>    int   [T]        action in [0, n_actions_i)
    episode_ends       int   [K]        index of each episode's last step (or: dones bool [T])
    truncated          bool  [T]        optional: which episode ends were time-limit truncations
    rewards/<agent>    float [T]        optional (zeros when absent)
    final_obs/<agent>  float [K, O_i]   optional: observation after each episode's last step

``controller_factory`` makes a TeamController subclass, a ``(spec, num_envs, rng)`` factory or a
plain team function ``obs -> actions [E, N]`` usable by ``collect_demonstrations``.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.data.collect import ControllerFactory
from teamgail.data.demonstrations import DatasetError, DemoMeta, Demonstrations
from teamgail.envs.base import Obs
from teamgail.envs.registry import env_config, make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.spaces import TeamSpec

TeamFunction = Callable[[Obs], np.ndarray]
"""A memoryless team policy: flat observations ``{class: [E, N_c, O_c]}`` -> joint actions int [E, N]."""


def demonstrations_from_arrays(
    env: str | TeamSpec,
    obs: Mapping[str, Any],
    actions: Mapping[str, Any],
    *,
    episode_ends: Any = None,
    dones: Any = None,
    truncated: Any = None,
    rewards: Mapping[str, Any] | None = None,
    final_obs: Mapping[str, Any] | None = None,
    expert: str = "recorded",
    seed: int | None = None,
) -> Demonstrations:
    """Validated Demonstrations of env id (or TeamSpec) ``env`` from recorded arrays, T steps in K whole episodes.

    Give exactly one of ``episode_ends`` (int [K], the index of each episode's last step, increasing,
    the last = T-1) and ``dones`` (bool [T], True at each episode's last step). ``truncated`` (bool
    [T]) marks the ends that were time-limit cuts; without it an episode is truncated iff its length
    reaches the env's horizon (else terminated). Agents are keyed by the TeamSpec's ids (or, for a
    user env id, the env's own agent names). ``rewards`` default to zeros. ``final_obs`` default to
    each episode's last observation, a stand-in: teamgail's training never reads demonstrations'
    final observations, but the dataset format stores one per episode.
    """
    spec, names, cfg = _team(env)
    obs, actions = _rekey(obs, "obs", spec, names), _rekey(actions, "actions", spec, names)
    first = spec.agent_ids[0]
    T = int(np.shape(actions[first])[0]) if np.ndim(actions[first]) >= 1 else 0
    if T < 1:
        raise DatasetError("actions hold no steps.")
    ends = _episode_ends(episode_ends, dones, T)
    starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
    lengths = (ends - starts + 1).astype(np.int64)
    cut = np.zeros(T, dtype=bool)
    if truncated is not None:
        cut = _flags(truncated, "truncated", T)
        if (cut & ~np.isin(np.arange(T), ends)).any():
            raise DatasetError("truncated is True at a step that is not an episode's last step.")
        is_cut = cut[ends]
    else:
        is_cut = lengths >= spec.max_steps
    term, trunc = np.zeros(T, dtype=bool), np.zeros(T, dtype=bool)
    trunc[ends[is_cut]] = True
    term[ends[~is_cut]] = True
    dims = {a: spec.cls(c).obs_dim for a, c in zip(spec.agent_ids, spec.agent_class)}
    o = {a: _floats(obs[a], f"obs of {a}", (T, dims[a])) for a in spec.agent_ids}
    act = {a: _ints(actions[a], f"actions of {a}", T) for a in spec.agent_ids}
    rew = {a: np.zeros(T, np.float32) for a in spec.agent_ids}
    if rewards is not None:
        rewards = _rekey(rewards, "rewards", spec, names)
        rew = {a: _floats(rewards[a], f"rewards of {a}", (T,)) for a in spec.agent_ids}
    if final_obs is not None:
        final_obs = _rekey(final_obs, "final_obs", spec, names)
        fin = {a: _floats(final_obs[a], f"final_obs of {a}", (len(ends), dims[a])) for a in spec.agent_ids}
    else:
        fin = {a: o[a][ends].copy() for a in spec.agent_ids}
    meta = DemoMeta.for_spec(spec, expert=expert, seed=seed, env_config=cfg)
    return Demonstrations(o, act, rew, starts, lengths, term, trunc, fin, meta)


def _team(env: str | TeamSpec) -> tuple[TeamSpec, tuple[str, ...] | None, dict[str, Any]]:
    """(spec, the env's own agent names when they differ from the spec ids or None, env config dict)."""
    if isinstance(env, TeamSpec):
        return env, None, {}
    built = make_env(env, 1)
    try:
        names = getattr(built, "agent_names", None)
        return built.spec, names, dataclasses.asdict(env_config(env))
    finally:
        close = getattr(built, "close", None)
        if close is not None:
            close()


def _rekey(d: Mapping[str, Any], what: str, spec: TeamSpec, names: tuple[str, ...] | None) -> dict[str, Any]:
    """``d`` keyed by spec ids; accepts the env's own agent names too."""
    if not isinstance(d, Mapping):
        raise DatasetError(f"{what} must be a dict keyed by agent id.")
    ids = list(spec.agent_ids)
    if names is not None and set(d) == set(names) and set(d) != set(ids):
        d = {spec_id: d[name] for spec_id, name in zip(ids, names)}
    missing, extra = [a for a in ids if a not in d], sorted(set(d) - set(ids))
    if missing or extra:
        raise DatasetError(f"{what} must have one entry per agent {ids}; missing {missing}, unknown {extra}.")
    return dict(d)


def _episode_ends(episode_ends: Any, dones: Any, T: int) -> np.ndarray:
    if (episode_ends is None) == (dones is None):
        raise DatasetError("give exactly one of episode_ends (int [K]) and dones (bool [T]).")
    if dones is not None:
        ends = np.flatnonzero(_flags(dones, "dones", T))
    else:
        ends = np.asarray(episode_ends)
        if ends.ndim != 1 or ends.dtype.kind not in "iu":
            raise DatasetError(f"episode_ends must be a 1-D integer array, got {ends.dtype} {list(ends.shape)}.")
        ends = ends.astype(np.int64)
        if ends.size and ((np.diff(ends) <= 0).any() or ends[0] < 0):
            raise DatasetError("episode_ends must be strictly increasing, non-negative step indices.")
    if ends.size == 0 or ends[-1] != T - 1:
        last = "none" if ends.size == 0 else int(ends[-1])
        raise DatasetError(f"the last episode must end at step {T - 1} (last end: {last}); drop an unfinished one.")
    return ends


def _flags(x: Any, what: str, T: int) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != (T,) or a.dtype.kind not in "biu" or not np.isin(a, (0, 1)).all():
        raise DatasetError(f"{what} must be a boolean array of shape [{T}], got {a.dtype} {list(a.shape)}.")
    return a.astype(bool)


def _floats(x: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise DatasetError(f"{what} must be numeric, got dtype {a.dtype}.")
    if a.shape != shape:
        raise DatasetError(f"{what} has shape {list(a.shape)}, expected {list(shape)}.")
    return np.ascontiguousarray(a, dtype=np.float32)


def _ints(x: Any, what: str, T: int) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "iu":
        raise DatasetError(f"{what} must be integers, got dtype {a.dtype}.")
    if a.shape != (T,):
        raise DatasetError(f"{what} has shape {list(a.shape)}, expected [{T}].")
    return np.ascontiguousarray(a, dtype=np.int64)


def load_arrays_npz(path: str | os.PathLike[str], env: str | TeamSpec, expert: str = "recorded") -> Demonstrations:
    """Demonstrations from an .npz file in the layout of the module docstring (never unpickles anything)."""
    p = Path(path)
    if not p.is_file():
        raise TeamGailError(f"arrays file {p} does not exist or is not a file.")
    try:
        with np.load(p, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise DatasetError(
            f"{p} is not a readable .npz file without pickled objects ({type(e).__name__}: {e})."
        ) from None
    groups: dict[str, dict[str, np.ndarray]] = {"obs": {}, "actions": {}, "rewards": {}, "final_obs": {}}
    top = {}
    for key, value in arrays.items():
        head, _, agent = key.partition("/")
        if agent and head in groups:
            groups[head][agent] = value
        elif not agent and key in ("episode_ends", "dones", "truncated"):
            top[key] = value
        else:
            raise DatasetError(f"{p} has an unexpected array {key!r} (see docs/custom_env.md for the layout).")
    try:
        return demonstrations_from_arrays(
            env,
            groups["obs"],
            groups["actions"],
            rewards=groups["rewards"] or None,
            final_obs=groups["final_obs"] or None,
            expert=expert,
            **top,
        )
    except DatasetError as e:
        raise DatasetError(f"{p}: {e}") from None


class FunctionController(TeamController):
    """A memoryless team function ``obs -> actions [E, N]`` as a TeamController."""

    def __init__(
        self, fn: TeamFunction, spec: TeamSpec, num_envs: int, rng: np.random.Generator, name: str = "function"
    ) -> None:
        super().__init__(spec, num_envs, rng)
        self.fn, self.name = fn, name

    def reset(self, idx: np.ndarray) -> None:
        """A function keeps no memory (subclass TeamController for an expert that does)."""

    def act(self, obs: Obs) -> np.ndarray:
        """The function's joint actions, checked to be integers of shape [E, N]."""
        out = np.asarray(self.fn(obs))
        if out.shape != (self.num_envs, self.spec.n_agents) or out.dtype.kind not in "iu":
            raise TeamGailError(
                f"the team function {self.name} must return integers of shape {(self.num_envs, self.spec.n_agents)}, "
                f"got {out.dtype} {list(out.shape)}."
            )
        return out.astype(np.int64, copy=False)


def controller_factory(obj: Any, name: str | None = None) -> ControllerFactory:
    """A ControllerFactory from a TeamController subclass, a ``(spec, num_envs, rng)`` factory, or a team function.

    Which one is decided by the call signature: a class or a callable accepting three positional
    arguments is a factory; a callable accepting exactly one is a team function ``obs -> actions``.
    """
    if isinstance(obj, type):
        if not issubclass(obj, TeamController):
            raise TeamGailError(f"{obj.__name__} is a class but not a TeamController subclass.")
        return obj
    if not callable(obj):
        raise TeamGailError(f"an expert must be a TeamController subclass or a function, got {type(obj).__name__}.")
    label = name or str(getattr(obj, "__name__", "function"))
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return obj  # builtins without a signature: trust it to be a factory
    if _binds(sig, 3):
        return obj
    if _binds(sig, 1):
        return lambda spec, n, rng: FunctionController(obj, spec, n, rng, name=label)
    raise TeamGailError(f"{label} must take (obs) as a team function or (spec, num_envs, rng) as a factory.")


def _binds(sig: inspect.Signature, n: int) -> bool:
    try:
        sig.bind(*range(n))
    except TypeError:
        return False
    return True
