"""Demonstration datasets on disk: the versioned, sealed HDF5 file, written atomically and validated on load."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from teamgail.atomic import atomic_path
from teamgail.data.demonstrations import (
    FORMAT,
    SCHEMA_VERSION,
    DatasetError,
    DemoMeta,
    Demonstrations,
    check_spec,
    require,
    validate_demonstrations,
)
from teamgail.data.sources import EpisodeSources
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

__all__ = [
    "FORMAT",
    "SCHEMA_VERSION",
    "DatasetError",
    "DemoMeta",
    "Demonstrations",
    "check_spec",
    "load_demonstrations",
    "save_demonstrations",
    "validate_demonstrations",
]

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
    try:
        with atomic_path(p) as tmp:
            with h5py.File(tmp, "w", libver=_LIBVER, userblock_size=_USERBLOCK) as f:
                _write(f, demos)
            _seal(tmp)
    except OSError as e:
        raise TeamGailError(f"could not write {p}: {e}.") from None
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
    if d.sources is not None:  # optional (docs/datasets.md): who played each episode
        f.attrs["sources"] = json.dumps(list(d.sources.records))
        ep.create_dataset("source", data=d.sources.index, **_COMPRESSION)
        ep.create_dataset("recorded", data=d.sources.recorded, **_COMPRESSION)


def load_demonstrations(path: str | os.PathLike[str], spec: TeamSpec | None = None) -> Demonstrations:
    """Read and fully validate a demonstration file; any problem is one DatasetError sentence naming it."""
    p = Path(path)
    require(p.exists(), f"demonstration file {p} does not exist.")
    require(not p.is_dir(), f"{p} is a directory, not a demonstration file.")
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
    if m is None:
        raise DatasetError("it is not an HDF5 file with a teamgail header, so it is not a demonstration file.")
    version, size = int(m.group(1)), int(m.group(2))
    require(version <= SCHEMA_VERSION, f"schema version {version} is newer than this teamgail reads; upgrade it.")
    actual = p.stat().st_size
    require(actual == size, f"the file is truncated or padded: it has {actual} bytes but was written with {size}.")
    ok = head[:_USERBLOCK] == _header(size, m.group(3).decode()) and head[_USERBLOCK:] == _SIGNATURE
    require(ok and _digest(p) == m.group(3).decode(), "checksum mismatch: the file is corrupt.")


def _read(f: h5py.File, p: Path) -> Demonstrations:
    version = f.attrs.get("schema_version")
    require(version is not None, "it has no schema_version attribute, so it is not a teamgail demonstration file.")
    version = _plain_int(version, "schema_version")
    require(version <= SCHEMA_VERSION, f"schema version {version} is newer than this teamgail reads; upgrade it.")
    require(version == SCHEMA_VERSION, f"unknown schema version {version} (this teamgail reads version 1).")
    require(_plain_str(f.attrs.get("format"), "format") == FORMAT, f"its format attribute is not {FORMAT!r}.")
    meta_kw: dict[str, Any] = {n: _plain_str(f.attrs.get(n), n) for n in _STR_ATTRS}
    for name in _JSON_ATTRS:
        try:
            meta_kw[name] = json.loads(_plain_str(f.attrs.get(name), name))
        except ValueError:
            raise DatasetError(f"attribute {name} is not valid JSON.") from None
        want = dict if name == "env_config" else list
        require(isinstance(meta_kw[name], want), f"attribute {name} must be a JSON {want.__name__}.")
    seed = _plain_int(f.attrs.get("seed"), "seed")
    meta = DemoMeta(seed=None if seed == -1 else seed, **meta_kw)
    budget = _MAX_RATIO * max(os.path.getsize(p), 1) + _SLACK_BYTES
    ep, st = _group(f, "episodes"), _group(f, "steps")
    flags = {n: _dataset(st, n, budget) for n in ("terminated", "truncated")}
    for n, x in flags.items():
        require(x.dtype.kind in "biu" and bool(np.isin(x, (0, 1)).all()), f"steps/{n} must hold only 0 and 1.")
    agents = _group(f, "agents")
    per_agent: dict[str, dict[str, np.ndarray]] = {"obs": {}, "actions": {}, "rewards": {}, "final_obs": {}}
    for a in meta.agent_ids:
        g = _group(agents, a)
        for name, d in per_agent.items():
            d[a] = _dataset(g, name, budget)
    return Demonstrations(
        sources=_read_sources(f, ep, budget),
        episode_starts=_dataset(ep, "starts", budget),
        episode_lengths=_dataset(ep, "lengths", budget),
        terminated=flags["terminated"].astype(bool),
        truncated=flags["truncated"].astype(bool),
        meta=meta,
        **per_agent,
    )


def _read_sources(f: h5py.File, ep: h5py.Group, budget: int) -> EpisodeSources | None:
    """The optional per-episode provenance (absent in files written before it existed)."""
    if "sources" not in f.attrs:
        return None
    try:
        records = json.loads(_plain_str(f.attrs.get("sources"), "sources"))
    except ValueError:
        raise DatasetError("attribute sources is not valid JSON.") from None
    require(isinstance(records, list), "attribute sources must be a JSON list.")
    return EpisodeSources(tuple(records), _dataset(ep, "source", budget), _dataset(ep, "recorded", budget))


def _member(parent: h5py.Group, name: str) -> Any:
    # Soft and external links are refused: an external link would make us open some other file.
    link = parent.get(name, getlink=True)
    require(link is None or isinstance(link, h5py.HardLink), f"{_where(parent, name)} is a link, not stored data.")
    return parent.get(name)


def _group(parent: h5py.Group, name: str) -> h5py.Group:
    obj = _member(parent, name)
    require(isinstance(obj, h5py.Group), f"group {_where(parent, name)} is missing.")
    return obj


def _dataset(parent: h5py.Group, name: str, budget: int) -> np.ndarray:
    obj = _member(parent, name)
    where = _where(parent, name)
    require(isinstance(obj, h5py.Dataset), f"dataset {where} is missing.")
    require(obj.dtype.kind in "biuf", f"dataset {where} has non-numeric dtype {obj.dtype}.")
    nbytes = math.prod(obj.shape or ()) * obj.dtype.itemsize
    require(nbytes <= budget, f"dataset {where} claims {nbytes} bytes, far more than the file holds.")
    return np.asarray(obj[()])


def _where(parent: h5py.Group, name: str) -> str:
    return f"{parent.name}/{name}".lstrip("/")


def _plain_str(x: Any, name: str) -> str:
    if isinstance(x, bytes):
        try:
            x = x.decode("utf-8")
        except UnicodeDecodeError:
            raise DatasetError(f"attribute {name} is not valid UTF-8.") from None
    require(isinstance(x, str), f"attribute {name} is missing or is not a string.")
    return x


def _plain_int(x: Any, name: str) -> int:
    ok = isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))
    require(ok, f"attribute {name} is missing or is not an integer.")
    return int(x)
