"""Append-safe recording: each finished episode is added to the dataset file by an atomic rewrite of the whole file."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from teamgail.data.collect import Episode, demonstrations_from_episodes
from teamgail.data.dataset import DatasetError, DemoMeta, Demonstrations, load_demonstrations, save_demonstrations
from teamgail.data.merge import concat_demonstrations
from teamgail.data.sources import HUMAN, EpisodeSources
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


class EpisodeStore:
    """The dataset at ``path`` that whole episodes are appended to, one provenance ``record`` for this recording.

    Every append reads the file as saved, adds the episode and writes the result through
    ``save_demonstrations`` (a temporary file, fsynced, then renamed over the old one), under an
    exclusive lock on the directory. A crash at any moment therefore leaves either the file before the
    episode or the file with it, never a mix; only the episode being played is lost. Rewriting costs
    O(file size) per episode, which for human-sized datasets (thousands of episodes) is milliseconds.
    """

    def __init__(self, path: Path, spec: TeamSpec, env_config: dict[str, Any], record: dict[str, Any]) -> None:
        self.path = Path(path)
        self.spec = spec
        self.env_config = env_config
        self.record = {"source": HUMAN, **record}
        self.meta = DemoMeta.for_spec(spec, expert=str(self.record["source"]), seed=None, env_config=env_config)
        if self.path.is_dir():
            raise TeamGailError(f"--out {self.path} is a directory; give a file path such as demos/human.h5.")
        if not self.path.parent.is_dir():
            raise TeamGailError(f"the directory {self.path.parent} does not exist; create it first.")
        existing = self._load()
        self.episodes_before = 0 if existing is None else existing.num_episodes
        """Episodes the file held when this recording started."""
        self.saved = 0
        """Episodes this recording has appended."""

    def _load(self) -> Demonstrations | None:
        """The file as saved (checked against the env, its config included), or None when it does not exist yet."""
        if not self.path.exists():
            return None
        demos = load_demonstrations(self.path, self.spec)
        if demos.meta.env_config != self.meta.env_config:
            raise DatasetError(
                f"{self.path} was recorded with env config {demos.meta.env_config}, not {self.meta.env_config}; "
                "give another --out."
            )
        return demos

    def episode_demos(self, episode: Episode, recorded: float) -> Demonstrations:
        """One episode as validated Demonstrations carrying this recording's provenance record."""
        one = demonstrations_from_episodes([episode], self.meta)
        sources = EpisodeSources((self.record,), np.zeros(1, np.int64), np.full(1, recorded, np.float64))
        return dataclasses.replace(one, sources=sources)

    def append(self, episode: Episode, recorded: float) -> int:
        """Add ``episode`` (recorded at Unix time ``recorded``) to the file; returns the episodes it now holds."""
        new = self.episode_demos(episode, recorded)
        with _directory_lock(self.path.parent):
            existing = self._load()
            merged = new if existing is None else concat_demonstrations([existing, new])
            save_demonstrations(self.path, merged, force=True)
        self.saved += 1
        return merged.num_episodes


@contextmanager
def _directory_lock(directory: Path) -> Iterator[None]:
    """An exclusive ``flock`` on the directory for one read-modify-write (two servers on one file take turns)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: one writer per file is then the user's to keep
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock
