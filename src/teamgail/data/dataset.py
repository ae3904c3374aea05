"""Demonstration datasets: the in-memory form, its validation, and the versioned HDF5 file (docs/datasets.md)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from teamgail import __version__
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

SCHEMA_VERSION = 1
"""Version of the HDF5 layout written by ``save_demonstrations``; bumped on any incompatible change."""
FORMAT = "teamgail-demonstrations"
"""Value of the root ``format`` attribute that marks a teamgail demonstration file."""
_COMPRESSION: dict[str, Any] = {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True}
# Deflate cannot compress more than ~1032:1, so a dataset whose shape claims far more bytes than the
# file stores is forged or corrupt; refusing it avoids allocating (or filling) an absurd array.
_MAX_RATIO = 1100
_SLACK_BYTES = 1 << 20
# The HDF5 1.8 file format checksums all metadata (superblock, object headers, heaps, B-trees), so a
# corrupted header is reported as an error instead of being parsed (pre-1.8 structures can crash the C library).
_LIBVER = ("v108", "v108")
# A 512-byte text header in the HDF5 user block seals the file: the whole-file SHA-256 is checked before
# HDF5 parses anything, because some corrupted files hang or crash the HDF5 C library itself.
_USERBLOCK = 512
_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_HEADER = re.compile(rb"teamgail-demonstrations schema=(\d{1,6}) size=(\d{1,20}) sha256=([0-9a-f]{64})")
_JSON_ATTRS = ("env_config", "agent_ids", "agent_classes", "obs_dims", "n_actions")
_STR_ATTRS = ("env_id", "expert", "created", "teamgail_version")


class DatasetError(TeamGailError):
    """A demonstration dataset is missing, unreadable, malformed or for a different team."""


def _require(cond: bool, reason: str) -> None:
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
    _require(m.schema_version == SCHEMA_VERSION, f"unknown schema version {m.schema_version!r} (expected 1).")
    for name in ("env_id", "expert", "created", "teamgail_version"):
        _require(isinstance(getattr(m, name), str), f"meta {name} must be a string.")
    _require(m.seed is None or (isinstance(m.seed, int) and m.seed >= 0), "meta seed must be a non-negative int.")
    n = len(m.agent_ids)
    _require(n > 0, "the dataset lists no agents.")
    _require(all(isinstance(a, str) and a and "/" not in a for a in m.agent_ids), "agent ids must be plain names.")
    _require(len(set(m.agent_ids)) == n, f"agent ids {list(m.agent_ids)} are not unique.")
    for name in ("agent_classes", "obs_dims", "n_actions"):
        _require(len(getattr(m, name)) == n, f"meta {name} has {len(getattr(m, name))} entries for {n} agents.")
    _require(all(isinstance(c, str) and c for c in m.agent_classes), "agent classes must be non-empty strings.")
    for name in ("obs_dims", "n_actions"):
        ok = all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in getattr(m, name))
        _require(ok, f"meta {name} must be positive integers.")
    seen: dict[str, tuple[int, int]] = {}
    for i, c in enumerate(m.agent_classes):
        # canonical order is class by class, and a class shares one observation and action space
        _require(c not in seen or m.agent_classes[i - 1] == c, f"the agents of class {c!r} are not contiguous.")
        dims = seen.setdefault(c, (m.obs_dims[i], m.n_actions[i]))
        _require(dims == (m.obs_dims[i], m.n_actions[i]), f"agents of class {c!r} have different spaces.")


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

    def __post_init__(self) -> None:
        ids = self.meta.agent_ids
        for name in ("obs", "actions", "rewards", "final_obs"):
            d = getattr(self, name)
            _require(isinstance(d, dict), f"{name} must be a dict keyed by agent id.")
            missing, extra = [a for a in ids if a not in d], [a for a in d if a not in ids]
            _require(not missing, f"{name} is missing agents {missing}.")
            _require(not extra, f"{name} has agents {extra} that the metadata does not list.")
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
        return bool(same)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and bool(np.array_equal(a, b))


def _array(x: Any, what: str, dtype: type, shape: tuple[int | None, ...]) -> np.ndarray:
    _require(isinstance(x, np.ndarray), f"{what} must be a numpy array.")
    _require(x.dtype == np.dtype(dtype), f"{what} has dtype {x.dtype}, expected {np.dtype(dtype)}.")
    ok = x.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
    want = "[" + ", ".join("?" if s is None else str(s) for s in shape) + "]"
    _require(ok, f"{what} has shape {list(x.shape)}, expected {want}.")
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
    _require(K >= 1, "the dataset holds no episodes.")
    _require(bool(((lengths >= 1) & (lengths <= T)).all()), f"an episode length lies outside [1, {T}].")
    _require(int(lengths.sum()) == T, f"episode lengths sum to {int(lengths.sum())} but there are {T} steps.")
    tiled = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    _require(np.array_equal(starts, tiled), "episode starts do not tile the steps (start[k+1] = start[k] + length[k]).")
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
            _require(bool(np.isfinite(x).all()), f"{name} of {a} has NaN/inf values.")
        act = _array(d.actions[a], f"actions of {a}", np.int64, (T,))
        bad = np.flatnonzero((act < 0) | (act >= n))
        _require(bad.size == 0, f"agent {a} has action {act[bad[0]] if bad.size else 0} outside [0, {n}).")


def _no_steps(mask: np.ndarray, message: str) -> None:
    bad = np.flatnonzero(mask)
    _require(bad.size == 0, message.format(bad[0] if bad.size else 0))


def check_spec(meta: DemoMeta, spec: TeamSpec) -> None:
    """Raise DatasetError unless the dataset's team matches ``spec`` (env id, agents, classes, spaces)."""
    _require(meta.env_id == spec.env_id, f"the dataset is for env {meta.env_id!r}, not {spec.env_id!r}.")
    _require(meta.agent_ids == spec.agent_ids, f"agent ids {list(meta.agent_ids)} differ from {list(spec.agent_ids)}.")
    _require(meta.agent_classes == spec.agent_class, "agent classes differ from the environment's.")
    dims = tuple(spec.cls(c).obs_dim for c in spec.agent_class)
    _require(meta.obs_dims == dims, f"observation sizes {list(meta.obs_dims)} differ from the env's {list(dims)}.")
    acts = tuple(int(a) for a in spec.n_actions)
    _require(meta.n_actions == acts, f"action counts {list(meta.n_actions)} differ from the env's {list(acts)}.")


def validate_demonstrations(demos: Demonstrations, spec: TeamSpec | None = None) -> None:
    """Re-check in-memory demonstrations (arrays may have been mutated since construction) and match ``spec``."""
    _check_meta(demos.meta)
    _check_arrays(demos)
    if spec is not None:
        check_spec(demos.meta, spec)


# --- HDF5 ------------------------------------------------------------------------------------------


def save_demonstrations(path: str | os.PathLike[str], demos: Demonstrations, force: bool = False) -> Path:
    """Write ``demos`` to ``path`` atomically (temp file in the same directory, then os.replace); return the path."""
    p = Path(path)
    if p.is_dir():
        raise TeamGailError(f"{p} is a directory; give a file path for the demonstrations.")
    if p.exists() and not force:
        raise TeamGailError(f"{p} already exists; pass --force (force=True) to overwrite it.")
    if not p.parent.is_dir():
        raise TeamGailError(f"the directory {p.parent} does not exist; create it first.")
    validate_demonstrations(demos)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w", libver=_LIBVER, userblock_size=_USERBLOCK) as f:
            _write(f, demos)
        _seal(Path(tmp))
        os.replace(tmp, p)
    except OSError as e:
        raise TeamGailError(f"could not write {p}: {e}.") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return p


def _write(f: h5py.File, d: Demonstrations) -> None:
    m = d.meta
    f.attrs["format"] = FORMAT
    f.attrs["schema_version"] = np.int64(SCHEMA_VERSION)
    for name in _STR_ATTRS:
        f.attrs[name] = getattr(m, name)
    f.attrs["seed"] = np.int64(-1 if m.seed is None else m.seed)
    for name in _JSON_ATTRS:
        f.attrs[name] = json.dumps(getattr(m, name) if name == "env_config" else list(getattr(m, name)))
    ep = f.create_group("episodes")
    ep.create_dataset("starts", data=d.episode_starts, **_COMPRESSION)
    ep.create_dataset("lengths", data=d.episode_lengths, **_COMPRESSION)
    st = f.create_group("steps")
    st.create_dataset("terminated", data=d.terminated.astype(np.uint8), **_COMPRESSION)
    st.create_dataset("truncated", data=d.truncated.astype(np.uint8), **_COMPRESSION)
    agents = f.create_group("agents")
    for a in m.agent_ids:
        g = agents.create_group(a)
        for name in ("obs", "actions", "rewards", "final_obs"):
            g.create_dataset(name, data=getattr(d, name)[a], **_COMPRESSION)


def load_demonstrations(path: str | os.PathLike[str], spec: TeamSpec | None = None) -> Demonstrations:
    """Read and fully validate a demonstration file; any problem is one DatasetError sentence naming it."""
    p = Path(path)
    _require(p.exists(), f"demonstration file {p} does not exist.")
    _require(not p.is_dir(), f"{p} is a directory, not a demonstration file.")
    try:
        _check_seal(p)
    except OSError as e:
        raise DatasetError(f"{p} cannot be read ({e.strerror or e}).") from None
    except DatasetError as e:
        raise DatasetError(f"{p}: {e}") from None
    try:
        with h5py.File(p, "r") as f:
            demos = _read(f, p)
        if spec is not None:
            check_spec(demos.meta, spec)
    except DatasetError as e:
        raise DatasetError(f"{p}: {e}") from None
    except (OSError, KeyError, ValueError, TypeError, RuntimeError, IndexError, OverflowError, MemoryError) as e:
        detail = " ".join(str(e).split())  # h5py messages can span lines; the report must be one sentence
        raise DatasetError(f"{p} is corrupt or truncated and cannot be read ({type(e).__name__}: {detail}).") from None
    return demos


def _header(size: int, digest: str) -> bytes:
    text = f"{FORMAT} schema={SCHEMA_VERSION} size={size} sha256={digest}".encode()
    return text.ljust(_USERBLOCK - 1, b" ") + b"\n"


def _digest(path: Path) -> str:
    """SHA-256 (hex) of everything after the user block."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        fh.seek(_USERBLOCK)
        while chunk := fh.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _seal(path: Path) -> None:
    """Write the header (size and checksum) into the user block of a finished file, and fsync it."""
    header = _header(path.stat().st_size, _digest(path))
    with open(path, "rb+") as fh:
        fh.write(header)
        fh.flush()
        os.fsync(fh.fileno())  # the bytes must be durable before the rename publishes them


def _check_seal(p: Path) -> None:
    """Verify a sealed file's size and checksum; a plain HDF5 file (signature at byte 0) is let through unchecked."""
    with open(p, "rb") as fh:
        head = fh.read(_USERBLOCK + len(_SIGNATURE))
    if head.startswith(_SIGNATURE):
        return  # written by another tool without our header: HDF5 and the validation below still apply
    m = _HEADER.match(head)
    _require(m is not None, "it is not an HDF5 file with a teamgail header, so it is not a demonstration file.")
    version, size = int(m.group(1)), int(m.group(2))
    _require(version <= SCHEMA_VERSION, f"schema version {version} is newer than this teamgail reads; upgrade it.")
    actual = p.stat().st_size
    _require(actual == size, f"the file is truncated or padded: it has {actual} bytes but was written with {size}.")
    ok = head[:_USERBLOCK] == _header(size, m.group(3).decode()) and head[_USERBLOCK:] == _SIGNATURE
    _require(ok and _digest(p) == m.group(3).decode(), "checksum mismatch: the file is corrupt.")


def _read(f: h5py.File, p: Path) -> Demonstrations:
    version = f.attrs.get("schema_version")
    _require(version is not None, "it has no schema_version attribute, so it is not a teamgail demonstration file.")
    version = _plain_int(version, "schema_version")
    _require(version <= SCHEMA_VERSION, f"schema version {version} is newer than this teamgail reads; upgrade it.")
    _require(version == SCHEMA_VERSION, f"unknown schema version {version} (this teamgail reads version 1).")
    _require(_plain_str(f.attrs.get("format"), "format") == FORMAT, f"its format attribute is not {FORMAT!r}.")
    meta_kw: dict[str, Any] = {n: _plain_str(f.attrs.get(n), n) for n in _STR_ATTRS}
    for name in _JSON_ATTRS:
        try:
            meta_kw[name] = json.loads(_plain_str(f.attrs.get(name), name))
        except ValueError:
            raise DatasetError(f"attribute {name} is not valid JSON.") from None
        want = dict if name == "env_config" else list
        _require(isinstance(meta_kw[name], want), f"attribute {name} must be a JSON {want.__name__}.")
    seed = _plain_int(f.attrs.get("seed"), "seed")
    meta = DemoMeta(seed=None if seed == -1 else seed, **meta_kw)
    budget = _MAX_RATIO * max(os.path.getsize(p), 1) + _SLACK_BYTES
    ep, st = _group(f, "episodes"), _group(f, "steps")
    flags = {n: _dataset(st, n, budget) for n in ("terminated", "truncated")}
    for n, x in flags.items():
        _require(x.dtype.kind in "biu" and bool(np.isin(x, (0, 1)).all()), f"steps/{n} must hold only 0 and 1.")
    agents = _group(f, "agents")
    per_agent: dict[str, dict[str, np.ndarray]] = {"obs": {}, "actions": {}, "rewards": {}, "final_obs": {}}
    for a in meta.agent_ids:
        g = _group(agents, a)
        for name, d in per_agent.items():
            d[a] = _dataset(g, name, budget)
    return Demonstrations(
        episode_starts=_dataset(ep, "starts", budget),
        episode_lengths=_dataset(ep, "lengths", budget),
        terminated=flags["terminated"].astype(bool),
        truncated=flags["truncated"].astype(bool),
        meta=meta,
        **per_agent,
    )


def _member(parent: h5py.Group, name: str) -> Any:
    # Soft and external links are refused: an external link would make us open some other file.
    link = parent.get(name, getlink=True)
    _require(link is None or isinstance(link, h5py.HardLink), f"{_where(parent, name)} is a link, not stored data.")
    return parent.get(name)


def _group(parent: h5py.Group, name: str) -> h5py.Group:
    obj = _member(parent, name)
    _require(isinstance(obj, h5py.Group), f"group {_where(parent, name)} is missing.")
    return obj


def _dataset(parent: h5py.Group, name: str, budget: int) -> np.ndarray:
    obj = _member(parent, name)
    where = _where(parent, name)
    _require(isinstance(obj, h5py.Dataset), f"dataset {where} is missing.")
    _require(obj.dtype.kind in "biuf", f"dataset {where} has non-numeric dtype {obj.dtype}.")
    nbytes = math.prod(obj.shape or ()) * obj.dtype.itemsize
    _require(nbytes <= budget, f"dataset {where} claims {nbytes} bytes, far more than the file holds.")
    return np.asarray(obj[()])


def _where(parent: h5py.Group, name: str) -> str:
    return f"{parent.name}/{name}".lstrip("/")


def _plain_str(x: Any, name: str) -> str:
    if isinstance(x, bytes):
        try:
            x = x.decode("utf-8")
        except UnicodeDecodeError:
            raise DatasetError(f"attribute {name} is not valid UTF-8.") from None
    _require(isinstance(x, str), f"attribute {name} is missing or is not a string.")
    return x


def _plain_int(x: Any, name: str) -> int:
    ok = isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))
    _require(ok, f"attribute {name} is missing or is not an integer.")
    return int(x)
