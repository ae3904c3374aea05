"""`teamgail play` on the command line: bad input is one line and exit 2 before any page starts; good input serves."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from teamgail import cli
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import save_demonstrations


def _run(*argv: str) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            cli.main(list(argv))
        except SystemExit as e:
            return int(e.code or 0), err.getvalue()
    return 0, err.getvalue()


@pytest.fixture
def busy_port():  # type: ignore[no-untyped-def]
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(1)
    yield sock.getsockname()[1]
    sock.close()


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, busy_port: int) -> None:
    other = tmp_path / "pp.h5"
    save_demonstrations(other, collect_demonstrations("pp-5x5", 30, 0))
    (tmp_path / "run").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    out = str(tmp_path / "h.h5")
    cases = [
        (["pcp-5x5", "--out", out, "--agent", "capture_9"], ["unknown agent", "capture_0"]),
        (["pcp-5x5", "--out", out, "--port", str(busy_port)], ["in use", "--port"]),
        (["pcp-5x5", "--out", out, "--agent", "capture_0", "--teammates", str(tmp_path / "run")], ["checkpoint"]),
        (["pcp-5x5", "--out", out, "--agent", "capture_0", "--teammates", "experts"], ["experts", "neither"]),
        (["pcp-5x5", "--out", str(other)], ["pp-5x5"]),
        (["pcp-5x5", "--out", str(tmp_path / "notes.txt")], ["not a demonstration file"]),
        (["pcp-5x5", "--out", str(tmp_path / "nodir" / "h.h5")], ["does not exist"]),
        (["pcp-5x5", "--out", str(tmp_path)], ["directory"]),
        (["pcp-7x7", "--out", out], ["pcp-7x7"]),
        (["pcp-5x5", "--out", out, "--port", "70000"], ["--port"]),
        (["pcp-5x5", "--out", out, "--seed", "-1"], ["--seed"]),
    ]
    for argv, needles in cases:
        rc, err = _run("play", *argv)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("teamgail: error: "), (argv, err)
        assert "Traceback" not in err
        for needle in needles:
            assert needle in lines[0], (argv, lines[0])
    assert not (tmp_path / "h.h5").exists()  # nothing was recorded by a refused start


def test_play_prints_the_url_and_serves_the_page(tmp_path: Path) -> None:
    out = tmp_path / "h.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "teamgail", "play", "fc-5x5", "--out", str(out), "--port", "0", "--agent", "action_0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(2)]
        url = next(w for ln in lines for w in ln.split() if w.startswith("http://127.0.0.1:"))
        html = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "teamgail play" in html and "/static/play.js" in html
        js = urllib.request.urlopen(url + "static/play.js", timeout=10).read().decode()
        assert "keydown" in js
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    assert not out.exists()  # no episode was finished, so nothing was written
