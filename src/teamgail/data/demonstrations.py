"""Demonstrations in memory: metadata, the validated frozen dataclass in canonical agent order, and checks."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import TYPE_CHECKING, Any

import numpy as np

from teamgail import __version__
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

if TYPE_CHECKING:
    from teamgail.data.sources import EpisodeSources

SCHEMA_VERSION = 1
"""Version of the on-disk layout (docs/datasets.md); bumped on any incompatible change."""
FORMAT = "teamgail-demonstrations"
"""Value of the root ``format`` attribute that marks a teamgail demonstration file."""


class DatasetError(TeamGailError):
    """A demonstration dataset is missing, unreadable, malformed or for a different team."""


def require(cond: bool, reason: str) -> None:
    """Raise DatasetError(reason) unless cond."""
    if not cond:
        raise DatasetError(reason)


@dataclass(frozen=True)
class DemoMeta:
    """Provenance and team layout of a dataset; per-agent tuples are in canonical agent order."""

    env_id: str
    """Registered environment id, e.g. ``pp-5x5``."""
    agent_ids: tuple[str, ...]
    """Agent ids in canonical order (class by class, then by index)."""
    agent_classes: tuple[str, ...]
    """Class name of each agent."""
    obs_dims: tuple[int, ...]
    """Flat observation length O_i of each agent."""
    n_actions: tuple[int, ...]
    """Discrete action count of each agent."""
    expert: str
    """Name of the controller that produced the demonstrations."""
    seed: int | None
    """Collection seed (None when unknown; stored as -1)."""
    env_config: dict[str, Any] = field(default_factory=dict)
    """The full env config (``dataclasses.asdict`` of the registry config), JSON-normalised."""
    teamgail_version: str = __version__
    """Package version that wrote the data."""
    created: str = ""
    """Creation time, ISO-8601 UTC; filled with the current time when empty."""
    schema_version: int = SCHEMA_VERSION
    """Layout version (see ``SCHEMA_VERSION``)."""

    def __post_init__(self) -> None:
        if not self.created:
            object.__setattr__(self, "created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        for name in ("agent_ids", "agent_classes", "obs_dims", "n_actions"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        try:  # a JSON round trip turns tuples into lists, so do it now and saved == loaded
            object.__setattr__(self, "env_config", json.loads(json.dumps(dict(self.env_config), allow_nan=False)))
        except (TypeError, ValueError) as e:
            raise DatasetError(f"env_config must be a JSON-serialisable dict ({e}).") from None
        _check_meta(self)

    @classmethod
    def for_spec(
        cls, spec: TeamSpec, expert: str, seed: int | None, env_config: dict[str, Any] | None = None
    ) -> DemoMeta:
        """Metadata of a dataset for ``spec``'s team, stamped with the current time and package version."""
        dims = tuple(spec.cls(c).obs_dim for c in spec.agent_class)
        return cls(
            env_id=spec.env_id,
            agent_ids=spec.agent_ids,
            agent_classes=spec.agent_class,
            obs_dims=dims,
            n_actions=tuple(int(a) for a in spec.n_actions),
            expert=expert,
            seed=seed,
            env_config=env_config or {},
        )


def _check_meta(m: DemoMeta) -> None:
    require(m.schema_version == SCHEMA_VERSION, f"unknown schema version {m.schema_version!r} (expected 1).")
    for name in ("env_id", "expert", "created", "teamgail_version"):
        require(isinstance(getattr(m, name), str), f"meta {name} must be a string.")
    require(m.seed is None or (isinstance(m.seed, int) and m.seed >= 0), "meta seed must be a non-negative int.")
    n = len(m.agent_ids)
    require(n > 0, "the dataset lists no agents.")
    require(all(isinstance(a, str) and a and "/" not in a for a in m.agent_ids), "agent ids must be plain names.")
    require(len(set(m.agent_ids)) == n, f"agent ids {list(m.agent_ids)} are not unique.")
    for name in ("agent_classes", "obs_dims", "n_actions"):
        require(len(getattr(m, name)) == n, f"meta {name} has {len(getattr(m, name))} entries for {n} agents.")
    require(all(isinstance(c, str) and c for c in m.agent_classes), "agent classes must be non-empty strings.")
    for name in ("obs_dims", "n_actions"):
        ok = all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in getattr(m, name))
        require(ok, f"meta {name} must be positive integers.")
    seen: dict[str, tuple[int, int]] = {}
    for i, c in enumerate(m.agent_classes):
        # canonical order is class by class, and a class shares one observation and action space
        require(c not in seen or m.agent_classes[i - 1] == c, f"the agents of class {c!r} are not contiguous.")
        dims = seen.setdefault(c, (m.obs_dims[i], m.n_actions[i]))
        require(dims == (m.obs_dims[i], m.n_actions[i]), f"agents of class {c!r} have different spaces.")


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """Expert episodes laid out contiguously: T steps in K whole episodes, per agent in canonical order.

    Step t holds the observation the action was taken from, the action, the reward received and
    whether the episode ended after it. Episode k covers steps ``[starts[k], starts[k] + lengths[k])``
    and ``final_obs[a][k]`` is the observation after its last step (bootstrapping a truncation).
    """

    obs: dict[str, np.ndarray]
    """``{agent_id: float32 [T, O_i]}``."""
    actions: dict[str, np.ndarray]
    """``{agent_id: int64 [T]}``, each in ``[0, n_actions_i)``."""
    rewards: dict[str, np.ndarray]
    """``{agent_id: float32 [T]}`` ground-truth env rewards."""
    episode_starts: np.ndarray
    """int64 [K]: first step of each episode (0, then the running sum of lengths)."""
    episode_lengths: np.ndarray
    """int64 [K]: steps in each episode (each ≥ 1)."""
    terminated: np.ndarray
    """bool [T]: True only at the last step of an episode that reached a terminal state."""
    truncated: np.ndarray
    """bool [T]: True only at the last step of an episode cut by the time limit (or by the collector)."""
    final_obs: dict[str, np.ndarray]
    """``{agent_id: float32 [K, O_i]}``: the observation after each episode's last step."""
    meta: DemoMeta
    """Provenance and team layout."""
    sources: EpisodeSources | None = None
    """Who played each episode (optional; None: every episode came from ``meta.expert``)."""

    def __post_init__(self) -> None:
        ids = self.meta.agent_ids
        for name in ("obs", "actions", "rewards", "final_obs"):
            d = getattr(self, name)
            require(isinstance(d, dict), f"{name} must be a dict keyed by agent id.")
            missing, extra = [a for a in ids if a not in d], [a for a in d if a not in ids]
            require(not missing, f"{name} is missing agents {missing}.")
            require(not extra, f"{name} has agents {extra} that the metadata does not list.")
            object.__setattr__(self, name, {a: d[a] for a in ids})  # canonical order
        _check_arrays(self)

    @property
    def num_steps(self) -> int:
        """T, the number of transitions."""
        return int(self.terminated.shape[0])

    @property
    def num_episodes(self) -> int:
        """K, the number of episodes."""
        return int(self.episode_starts.shape[0])

    @property
    def success(self) -> np.ndarray:
        """bool [K]: whether each episode terminated (rather than being truncated)."""
        return self.terminated[self.episode_starts + self.episode_lengths - 1]

    @property
    def dones(self) -> np.ndarray:
        """bool [T]: the episode ended after this step."""
        return self.terminated | self.truncated

    def joint_actions(self) -> np.ndarray:
        """int64 [T, N] actions in canonical agent order."""
        return np.stack(list(self.actions.values()), axis=1)

    def joint_rewards(self) -> np.ndarray:
        """float32 [T, N] rewards in canonical agent order."""
        return np.stack(list(self.rewards.values()), axis=1)

    def episode_returns(self) -> np.ndarray:
        """float64 [K, N] undiscounted return of each agent in each episode."""
        return np.add.reduceat(self.joint_rewards().astype(np.float64), self.episode_starts, axis=0)

    def class_obs(self, spec: TeamSpec | None = None) -> dict[str, np.ndarray]:
        """Observations stacked per class, ``{class: float32 [T, N_c, O_c]}`` (checked against ``spec`` if given)."""
        return self._by_class(self.obs, spec)

    def class_final_obs(self, spec: TeamSpec | None = None) -> dict[str, np.ndarray]:
        """Final observations stacked per class, ``{class: float32 [K, N_c, O_c]}``."""
        return self._by_class(self.final_obs, spec)

    def _by_class(self, per_agent: dict[str, np.ndarray], spec: TeamSpec | None) -> dict[str, np.ndarray]:
        if spec is not None:
            check_spec(self.meta, spec)
        out: dict[str, list[np.ndarray]] = {}
        for a, c in zip(self.meta.agent_ids, self.meta.agent_classes):
            out.setdefault(c, []).append(per_agent[a])
        return {c: np.stack(v, axis=1) for c, v in out.items()}

    def equals(self, other: Demonstrations) -> bool:
        """True when both hold the same arrays (dtype, shape, values) and the same metadata."""
        arrays = ("episode_starts", "episode_lengths", "terminated", "truncated")
        same = self.meta == other.meta and all(_same(getattr(self, n), getattr(other, n)) for n in arrays)
        for name in ("obs", "actions", "rewards", "final_obs"):
            a, b = getattr(self, name), getattr(other, name)
            same = same and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
        sources = other.sources is None if self.sources is None else self.sources.equals(other.sources)
        return bool(same and sources)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and bool(np.array_equal(a, b))


def _array(x: Any, what: str, dtype: type, shape: tuple[int | None, ...]) -> np.ndarray:
    require(isinstance(x, np.ndarray), f"{what} must be a numpy array.")
    require(x.dtype == np.dtype(dtype), f"{what} has dtype {x.dtype}, expected {np.dtype(dtype)}.")
    ok = x.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
    want = "[" + ", ".join("?" if s is None else str(s) for s in shape) + "]"
    require(ok, f"{what} has shape {list(x.shape)}, expected {want}.")
    return x


def _check_arrays(d: Demonstrations) -> None:
    """Dtypes, shapes, tiling, end flags, finiteness and action ranges (everything but the spec)."""
    m = d.meta
    term = _array(d.terminated, "terminated", np.bool_, (None,))
    T = term.shape[0]
    _array(d.truncated, "truncated", np.bool_, (T,))
    starts = _array(d.episode_starts, "episode_starts", np.int64, (None,))
    K = starts.shape[0]
    lengths = _array(d.episode_lengths, "episode_lengths", np.int64, (K,))
    require(K >= 1, "the dataset holds no episodes.")
    require(bool(((lengths >= 1) & (lengths <= T)).all()), f"an episode length lies outside [1, {T}].")
    require(int(lengths.sum()) == T, f"episode lengths sum to {int(lengths.sum())} but there are {T} steps.")
    tiled = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    require(np.array_equal(starts, tiled), "episode starts do not tile the steps (start[k+1] = start[k] + length[k]).")
    is_end = np.zeros(T, dtype=bool)
    is_end[starts + lengths - 1] = True
    done = term | d.truncated
    _no_steps(term & d.truncated, "step {} is marked both terminated and truncated.")
    _no_steps(done & ~is_end, "step {} is marked done but is not an episode's last step.")
    _no_steps(is_end & ~done, "the episode ending at step {} is not marked done.")
    for a, o, n in zip(m.agent_ids, m.obs_dims, m.n_actions):
        floats = (("obs", d.obs, (T, o)), ("rewards", d.rewards, (T,)), ("final_obs", d.final_obs, (K, o)))
        for name, arrays, shape in floats:
            x = _array(arrays[a], f"{name} of {a}", np.float32, shape)
            require(bool(np.isfinite(x).all()), f"{name} of {a} has NaN/inf values.")
        act = _array(d.actions[a], f"actions of {a}", np.int64, (T,))
        bad = np.flatnonzero((act < 0) | (act >= n))
        require(bad.size == 0, f"agent {a} has action {act[bad[0]] if bad.size else 0} outside [0, {n}).")
    if d.sources is not None:
        from teamgail.data.sources import check_sources  # lazy: sources.py builds on this module

        check_sources(d.sources, K)


def _no_steps(mask: np.ndarray, message: str) -> None:
    bad = np.flatnonzero(mask)
    require(bad.size == 0, message.format(bad[0] if bad.size else 0))


def check_spec(meta: DemoMeta, spec: TeamSpec) -> None:
    """Raise DatasetError unless the dataset's team matches ``spec`` (env id, agents, classes, spaces)."""
    require(meta.env_id == spec.env_id, f"the dataset is for env {meta.env_id!r}, not {spec.env_id!r}.")
    require(meta.agent_ids == spec.agent_ids, f"agent ids {list(meta.agent_ids)} differ from {list(spec.agent_ids)}.")
    require(meta.agent_classes == spec.agent_class, "agent classes differ from the environment's.")
    dims = tuple(spec.cls(c).obs_dim for c in spec.agent_class)
    require(meta.obs_dims == dims, f"observation sizes {list(meta.obs_dims)} differ from the env's {list(dims)}.")
    acts = tuple(int(a) for a in spec.n_actions)
    require(meta.n_actions == acts, f"action counts {list(meta.n_actions)} differ from the env's {list(acts)}.")


def validate_demonstrations(demos: Demonstrations, spec: TeamSpec | None = None) -> None:
    """Re-check in-memory demonstrations (arrays may have been mutated since construction) and match ``spec``."""
    _check_meta(demos.meta)
    _check_arrays(demos)
    if spec is not None:
        check_spec(demos.meta, spec)


# --- HDF5 ------------------------------------------------------------------------------------------
