"""Progress bars written to a file or a pipe: periodic plain lines, never one long line of carriage returns."""

from __future__ import annotations

import io
import sys

import pytest

from teamgail import progress


def test_a_bar_on_a_file_writes_few_plain_lines(monkeypatch: pytest.MonkeyPatch) -> None:
    log = io.StringIO()  # not a terminal
    monkeypatch.setattr(sys, "stderr", log)
    bar = progress.progress_bar(5000, "collecting", "step")
    for _ in range(5000):
        bar.update(1)
        bar.set_postfix(loss="0.1")  # each forces a redraw on a terminal
    bar.close()
    text = log.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    assert len(lines) <= 3 and len(text) < 1000  # the first state, at most one periodic, the last
    assert "5000/5000" in lines[-1]


def test_lines_come_once_per_interval_and_messages_pass_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = {"t": 0.0}
    monkeypatch.setattr(progress.time, "monotonic", lambda: clock["t"])
    out = io.StringIO()
    lines = progress.PlainLines(out, interval=30.0)
    for second in range(100):
        clock["t"] = float(second)
        lines.write(f"\rstep {second}")
    lines.write("failed: a trial")  # tqdm.write: not a redraw
    assert out.getvalue().splitlines() == ["step 0", "step 30", "step 60", "step 90", "failed: a trial"]
    lines.write("\rstep 100")
    lines.write("\n")  # a closed bar: its held-back last state is written
    assert out.getvalue().splitlines()[-1] == "step 100"


def test_a_bar_on_a_terminal_is_left_to_tqdm(monkeypatch: pytest.MonkeyPatch) -> None:
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    bar = progress.progress_bar(10, "x")
    bar.update(10)
    bar.close()
    assert "\r" in term.getvalue()  # redrawn in place
