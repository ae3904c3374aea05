"""Checks on command-line values, made before any long work starts so a mistake costs nothing."""

from __future__ import annotations

import os
from pathlib import Path

from teamgail.errors import TeamGailError

SEED_LIMIT = 2**32


def positive(**values: int) -> None:
    """Each named value is at least 1 (named as its --flag in the error)."""
    for name, value in values.items():
        if value < 1:
            raise TeamGailError(f"--{name.replace('_', '-')} must be a positive integer, got {value}.")


def check_seed(seed: int) -> None:
    """A seed every generator accepts."""
    if not 0 <= seed < SEED_LIMIT:  # numpy refuses negative seeds, torch those of 2**64 and more
        raise TeamGailError(f"--seed must be an integer in [0, 2**32), got {seed}.")


def writable(out: Path, force: bool) -> None:
    """An output file that may be (over)written: not a directory, not existing unless forced, parent writable."""
    if out.is_dir():
        raise TeamGailError(f"output path {out} is a directory; give a file name.")
    if out.exists() and not force:
        raise TeamGailError(f"{out} already exists; pass --force to overwrite it.")
    writable_dir(out.parent)


def writable_dir(path: Path) -> None:
    """Fail before any long work if files cannot be created under ``path`` (its nearest existing ancestor)."""
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise TeamGailError(f"{existing} is a file, not a directory.")
    if not os.access(existing, os.W_OK | os.X_OK):  # also False on a read-only mount, even for root
        raise TeamGailError(f"cannot write to {existing}: permission denied or read-only file system.")


def run_dir_path(run_dir: Path) -> None:
    """A run directory path that is not an existing file."""
    if run_dir.exists() and not run_dir.is_dir():
        raise TeamGailError(f"run directory {run_dir} is a file, not a directory.")
