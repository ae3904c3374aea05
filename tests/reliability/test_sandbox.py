"""Real write failures: a full tmpfs, a read-only mount and an unprivileged user (sandbox_driver.py, ~5 s).

Needs root (to mount) and ``unshare`` (so the mounts stay private to one short-lived process);
skipped otherwise. The driver drops to uid 65534 for the permission cases because root ignores
file modes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest


def _one_line(case: dict[str, Any], *needles: str) -> None:
    lines = [ln for ln in case["stderr"].splitlines() if ln.strip()]
    assert case["rc"] == 2 and len(lines) == 1 and lines[0].startswith("teamgail: error: "), case
    for needle in needles:
        assert needle.lower() in lines[0].lower(), (needle, lines[0])


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("mount") is None:
        pytest.skip("needs root, unshare and mount to make private mounts")
    work = tmp_path_factory.mktemp("sandbox")
    shared = Path(tempfile.mkdtemp(prefix="teamgail-sandbox-", dir="/tmp"))  # reachable by every user
    shared.chmod(0o755)
    out = work / "result.json"
    driver = Path(__file__).with_name("sandbox_driver.py")
    try:
        proc = subprocess.run(
            [
                "unshare",
                "-m",
                "--propagation",
                "private",
                sys.executable,
                str(driver),
                str(work),
                str(shared),
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        shutil.rmtree(shared, ignore_errors=True)  # the tmpfs on it lived in the driver's namespace only
    if proc.returncode != 0 and "unshare failed" in proc.stderr:
        pytest.skip(f"unshare is not permitted here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    if "skip" in result:
        pytest.skip(result["skip"])
    return result


def test_real_full_disk_stops_cleanly_and_resumes_exactly(sandbox: dict[str, Any]) -> None:
    r = sandbox["disk_full"]
    _one_line(r, "No space left on device", f"last checkpoint (iteration {r['checkpoint']}) is intact")
    assert r["checkpoint"] is not None and 1 <= r["checkpoint"] < 3, r
    assert r["leftovers"] == [], "the failed atomic write removed its temp file"
    assert r["resume_rc"] == 0 and r["identical"], r["resume_stderr"]


def test_read_only_mount(sandbox: dict[str, Any]) -> None:
    cases = sandbox["read_only"]
    writers, readers = cases[:-2], cases[-2:]
    for case in writers:
        _one_line(case, "read-only file system")
    for case in readers:  # eval and inspect only read, so they work
        assert case["rc"] == 0, case
    assert all(c["unchanged"] for c in cases), [c["argv"] for c in cases if not c["unchanged"]]


def test_unreadable_files_and_unwritable_directories(sandbox: dict[str, Any]) -> None:
    cases = sandbox["unprivileged"]
    for case in cases:
        _one_line(case, "permission denied")
    assert all(c["unchanged"] for c in cases), [c["argv"] for c in cases if not c["unchanged"]]
    assert len(cases) == 8
