"""Progress bars: tqdm on a terminal; where stderr is a file or a pipe, one plain line every half minute instead."""

from __future__ import annotations

import sys
import time
from typing import IO, Any

LOG_INTERVAL_S = 30.0
"""Seconds between two progress lines written to a file or a pipe (the last state is always written)."""


class PlainLines:
    """A stream for tqdm that turns its carriage-return redraws into plain lines, at most one per ``interval``.

    A redraw (text after a carriage return) that comes sooner is held back and written only if it is
    the bar's last (tqdm ends a closed bar with a newline); other text (``tqdm.write``) passes at once.
    """

    def __init__(self, stream: IO[str], interval: float = LOG_INTERVAL_S) -> None:
        self.stream, self.interval = stream, interval
        self._last: float | None = None
        self._pending: str | None = None

    def write(self, s: str) -> int:
        """Take one tqdm write; returns its length as a stream does."""
        text = s.replace("\r", "").strip()
        if text and s.startswith("\r"):
            now = time.monotonic()
            if self._last is None or now - self._last >= self.interval:
                self._emit(text)
                self._last = now
            else:
                self._pending = text
        elif text:
            self._emit(text)
        if "\n" in s and self._pending is not None:
            self._emit(self._pending)
        return len(s)

    def _emit(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()
        self._pending = None

    def flush(self) -> None:
        """Flush the underlying stream."""
        self.stream.flush()


def progress_bar(total: int, desc: str | None = None, unit: str = "it", initial: int = 0, enabled: bool = True) -> Any:
    """A tqdm bar on stderr: redrawn in place on a terminal, else as periodic plain lines (``PlainLines``)."""
    from tqdm import tqdm  # lazy: only commands that show progress import it

    stream = sys.stderr
    tty = bool(getattr(stream, "isatty", lambda: False)())
    file: Any = stream if tty else PlainLines(stream)
    return tqdm(total=total, desc=desc, unit=unit, initial=initial, disable=not enabled, file=file, ascii=not tty)
