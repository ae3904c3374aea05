"""Per-episode provenance of a dataset (who played each episode: a heuristic, or people through `teamgail play`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

import numpy as np

from teamgail.data.demonstrations import DatasetError, require

if TYPE_CHECKING:
    from teamgail.data.demonstrations import Demonstrations

HUMAN = "human"
"""``source`` of episodes played by people in the browser (`teamgail play`)."""
HEURISTIC = "heuristic"
"""``source`` of episodes written by a controller program (`teamgail demos`), the default of files without records."""


@dataclass(frozen=True, eq=False)
class EpisodeSources:
    """Where each of K episodes came from: a few provenance records and, per episode, which one and when.

    A record is a JSON object with at least ``source`` (``"human"`` or ``"heuristic"``); `teamgail play`
    adds ``agents`` (the agents people played), ``teammates``, ``env_id``, ``teamgail_version`` and
    ``started`` (ISO-8601 UTC) for each recording session.
    """

    records: tuple[dict[str, Any], ...]
    """Provenance records (one per recording session or source file)."""
    index: np.ndarray
    """int64 [K]: the record of each episode."""
    recorded: np.ndarray
    """float64 [K]: Unix time at which each episode was recorded."""

    def __post_init__(self) -> None:
        try:  # normalised by a JSON round trip so that saved == loaded
            records = tuple(json.loads(json.dumps(list(self.records), allow_nan=False)))
        except (TypeError, ValueError) as e:
            raise DatasetError(f"episode source records must be JSON objects ({e}).") from None
        object.__setattr__(self, "records", records)
        check_sources(self, None)

    def equals(self, other: EpisodeSources | None) -> bool:
        """Same records, indices and times."""
        return (
            other is not None
            and self.records == other.records
            and np.array_equal(self.index, other.index)
            and np.array_equal(self.recorded, other.recorded)
        )


def check_sources(s: EpisodeSources, episodes: int | None) -> None:
    """Raise DatasetError unless ``s`` is well-formed (for ``episodes`` episodes when given)."""
    require(len(s.records) >= 1, "episode sources list no records.")
    for r in s.records:
        require(isinstance(r, dict), "every episode source record must be a JSON object.")
        require(isinstance(r.get("source"), str) and bool(r.get("source")), "a source record has no 'source' name.")
    for name, dtype in (("index", np.int64), ("recorded", np.float64)):
        x = getattr(s, name)
        require(isinstance(x, np.ndarray) and x.dtype == dtype and x.ndim == 1, f"episodes/{name} must be {dtype}[K].")
    require(s.index.shape == s.recorded.shape, "episodes/source and episodes/recorded differ in length.")
    if episodes is not None:
        require(s.index.shape[0] == episodes, f"episode sources cover {s.index.shape[0]} of {episodes} episodes.")
    require(bool(((s.index >= 0) & (s.index < len(s.records))).all()), "an episode names a source record not listed.")
    require(bool(np.isfinite(s.recorded).all()), "episodes/recorded has NaN/inf values.")


def default_sources(demos: Demonstrations) -> EpisodeSources:
    """The sources of a dataset as stored, or, for files without them, one heuristic record from its metadata."""
    if demos.sources is not None:
        return demos.sources
    m = demos.meta
    record: dict[str, Any] = {"source": HEURISTIC, "controller": m.expert, "started": m.created}
    record["teamgail_version"] = m.teamgail_version
    if m.seed is not None:
        record["seed"] = m.seed
    when = _unix(m.created)
    k = demos.num_episodes
    return EpisodeSources((record,), np.zeros(k, np.int64), np.full(k, when, np.float64))


def merge_sources(parts: Sequence[Demonstrations]) -> EpisodeSources:
    """The sources of ``parts`` concatenated in order (identical records are shared)."""
    records: list[dict[str, Any]] = []
    index, recorded = [], []
    for d in parts:
        s = default_sources(d)
        remap = []
        for r in s.records:
            if r not in records:
                records.append(r)
            remap.append(records.index(r))
        index.append(np.asarray(remap, np.int64)[s.index])
        recorded.append(s.recorded)
    return EpisodeSources(tuple(records), np.concatenate(index), np.concatenate(recorded))


def describe(record: dict[str, Any]) -> str:
    """One line naming a record: ``human (capture_0; teammates expert; 2026-01-31T12:00:00+00:00)``."""
    details = []
    if record.get("agents"):
        details.append(", ".join(map(str, record["agents"])))
    for key in ("teammates", "controller"):
        if record.get(key):
            details.append(f"{key} {record[key]}")
    if record.get("started"):
        details.append(str(record["started"]))
    return f"{record['source']} ({'; '.join(details)})" if details else str(record["source"])


def _unix(iso: str) -> float:
    try:
        return datetime.fromisoformat(iso).timestamp()
    except ValueError:
        return 0.0
