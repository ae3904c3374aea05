"""Checks on command-line values, made before any long work starts so a mistake costs nothing; one-line parse errors."""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

from teamgail.atomic import NAME_MAX
from teamgail.errors import TeamGailError

PATH_MAX = 4096
"""Bytes of a whole path on Linux (a file name's limit is ``atomic.NAME_MAX``)."""


def positive(**values: int) -> None:
    """Each named value is at least 1 (named as its --flag in the error)."""
    for name, value in values.items():
        if value < 1:
            raise TeamGailError(f"--{name.replace('_', '-')} must be a positive integer, got {value}.")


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


def user_error_line(err: BaseException) -> str | None:
    """The one line a user error prints: a TeamGailError's sentence, or a path too long for the file system.

    None for any other error (a bug, which keeps its traceback).
    """
    if isinstance(err, TeamGailError):
        return " ".join(str(err).split())
    if isinstance(err, OSError) and err.errno == errno.ENAMETOOLONG:
        name = os.fsdecode(err.filename) if err.filename is not None else "a path"
        shown = name if len(name) <= 60 else f"{name[:40]}…{name[-15:]}"
        return (
            f"file name too long: {shown} ({len(os.fsencode(name))} bytes); each name in a path may have at most "
            f"{NAME_MAX} bytes and the whole path fewer than {PATH_MAX}: shorten it."
        )
    return None


def _parse_error_hook(event: object) -> None:
    """tyro parse-error hook: raise the problem as one TeamGailError sentence instead of tyro's multi-line box."""
    from tyro import _errors as e

    def name(arg: object) -> str:
        return arg.display_name() if arg is not None else "an argument"  # type: ignore[attr-defined]

    if isinstance(event, e.InvalidChoice):
        msg = f"invalid value {event.value!r} for {name(event.argument)}; expected one of {', '.join(event.choices)}"
    elif isinstance(event, e.InstantiationFailure):
        msg = f"invalid value for {name(event.argument)}: {' '.join(str(event.message).split()).rstrip('.')}"
    elif isinstance(event, e.UnrecognizedArgs):
        msg = f"unrecognized option(s) {' '.join(event.tokens)}"
    elif isinstance(event, e.MissingArgs):
        msg = f"missing required argument(s) {', '.join(a.arg.display_name() for a in event.missing_arguments)}"
    elif isinstance(event, e.MissingSubcommand):
        msg = f"expected a command, one of {', '.join(event.subcommand_spec.parser_from_name)}"
    elif isinstance(event, e.BadValue):
        msg = f"wrong number of values for {name(event.argument)}"
    else:  # tyro may add event types: still one line
        msg = f"invalid command line ({type(event).__name__})"
    raise TeamGailError(f"{msg}; see `{getattr(event, 'prog', 'teamgail')} --help`.")


def one_line_parse_errors() -> contextlib.AbstractContextManager[None]:
    """Route tyro's parse errors through ``_parse_error_hook`` (a private tyro ≥ 1.0 hook; a no-op before)."""
    try:
        from tyro._errors import on_parse_error
    except ImportError:
        return contextlib.nullcontext()
    return on_parse_error(_parse_error_hook)
