"""Atomic file writes: a temporary sibling that is fsynced and renamed over the target, or removed on failure.

Readers (and a run resumed after a crash) therefore see either the previous complete file or the
new complete file, never a half-written one. The temporary is ``.NAME.XXXXXXXX.tmp`` (a name too
long for that is shortened and tagged with a hash of it, so any legal target name works). While it
is written the writer holds an open-file-description lock on one byte far past its end (Linux
``F_OFD_SETLK``: unlike ``flock`` it leaves HDF5's own locking alone, and unlike ``lockf`` it is not
dropped when a library closes its own descriptor of the file); a temporary that no live process
holds was left by a killed writer, and the next write to the same target deletes it. Where such
locks do not exist, leftovers are kept.
"""

from __future__ import annotations

import hashlib
import os
import struct
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_RANDOM = 8
"""Length of the random part tempfile puts between prefix and suffix."""
NAME_MAX = 255
"""Bytes of one file name on the usual file systems (ext4, xfs, btrfs, tmpfs, APFS, NTFS)."""


def temp_prefix(target: Path, suffix: str = ".tmp") -> str:
    """The prefix of ``target``'s temporaries: ``.NAME.``, or ``.SHORTENED~HASH.`` where that would be too long."""
    room = NAME_MAX - 2 - _RANDOM - len(os.fsencode(suffix))  # the two dots around NAME
    name = target.name
    if len(os.fsencode(name)) <= room:
        return f".{name}."
    digest = hashlib.sha256(os.fsencode(name)).hexdigest()[:8]
    keep = name
    while len(os.fsencode(keep)) > room - 1 - len(digest):
        keep = keep[:-1]
    return f".{keep}~{digest}."


def leftover_temporaries(target: Path, suffix: str = ".tmp") -> list[Path]:
    """Temporaries of ``target`` that no live writer holds (killed writes), which are safe to delete."""
    prefix = temp_prefix(target, suffix)
    try:
        names = os.listdir(target.parent if str(target.parent) else ".")
    except OSError:
        return []
    size = len(prefix) + _RANDOM + len(suffix)
    found = [target.parent / n for n in names if n.startswith(prefix) and n.endswith(suffix) and len(n) == size]
    return [p for p in found if not _held(p)]


_LOCK_BYTE = 2**62
"""The locked byte: far beyond any file's data, so no reader or writer of the data ever meets the lock."""


def _lock(fd: int, wait: bool, write: bool = True) -> bool | None:
    """Lock ``_LOCK_BYTE`` of ``fd``'s open file description: True if taken, False if another holds a write lock.

    None where OFD locks do not exist (not Linux).
    """
    try:
        import fcntl

        cmd = getattr(fcntl, "F_OFD_SETLKW" if wait else "F_OFD_SETLK")  # Linux only
    except (ImportError, AttributeError):  # pragma: no cover - not Linux
        return None
    # struct flock {short l_type, l_whence; off_t l_start, l_len; pid_t l_pid (0 for OFD locks)}
    kind = fcntl.F_WRLCK if write else fcntl.F_RDLCK  # a read lock is enough to probe, on a read-only descriptor
    record = struct.pack("hhqqi", kind, os.SEEK_SET, _LOCK_BYTE, 1, 0)
    try:
        fcntl.fcntl(fd, cmd, record)
    except OSError:
        return False
    return True


def _held(path: Path) -> bool:
    """Whether a live process holds ``path``'s write lock (where that cannot be told: assume it does)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # gone meanwhile, or unreadable: not ours to delete
        return True
    try:
        return _lock(fd, wait=False, write=False) is not True
    finally:
        os.close(fd)


def _locked_temp(target: Path, suffix: str) -> tuple[int, Path]:
    """A fresh temporary for ``target``, created and write-locked (retried if a cleaner removed it in between)."""
    while True:
        fd, name = tempfile.mkstemp(dir=target.parent, prefix=temp_prefix(target, suffix), suffix=suffix)
        if _lock(fd, wait=True) is None or os.fstat(fd).st_nlink > 0:  # not deleted before the lock was taken
            return fd, Path(name)
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success fsync it and rename it over ``path``.

    Leftover temporaries of earlier, killed writes to ``path`` are deleted first.
    """
    target = Path(path)
    for stale in leftover_temporaries(target, suffix):
        stale.unlink(missing_ok=True)
    fd, tmp = _locked_temp(target, suffix)
    mask = os.umask(0)
    os.umask(mask)
    try:
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600 files; the finished file gets the usual mode
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
        os.close(fd)  # releases the lock


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
