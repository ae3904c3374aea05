"""Atomic writes: legal long names work, a killed writer's temporary is removed by the next write, git ignores it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from teamgail.atomic import NAME_MAX, atomic_path, leftover_temporaries, temp_prefix, write_text

KILLED_WRITER = """
import os, sys
from teamgail.atomic import atomic_path
tmp = atomic_path(sys.argv[1], suffix=sys.argv[2]).__enter__()
tmp.write_text("half")
os._exit(9)  # killed mid-write: the temporary is never renamed nor removed
"""


def _killed_write(target: Path, suffix: str = ".tmp") -> Path:
    subprocess.run([sys.executable, "-c", KILLED_WRITER, str(target), suffix], check=False, timeout=60)
    (left,) = [p for p in target.parent.iterdir() if p.name != target.name]
    return left


@pytest.mark.parametrize("suffix", [".tmp", ".tmp.gif"])
def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path: Path, suffix: str) -> None:
    target = tmp_path / "demos.h5"
    left = _killed_write(target, suffix)
    assert left.name.startswith(".demos.h5.") and left.name.endswith(suffix)
    assert leftover_temporaries(target, suffix) == [left]
    with atomic_path(target, suffix) as tmp:
        tmp.write_text("whole")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.h5"] and target.read_text() == "whole"


def test_a_live_writers_temporary_and_other_targets_are_kept(tmp_path: Path) -> None:
    target, other = tmp_path / "a.json", tmp_path / "a.json.bak"
    other_left = _killed_write(other)
    with atomic_path(target) as live:
        live.write_text("in progress")
        write_text(target, "meanwhile")  # another write to the same target while the first is under way
        assert live.exists()
    assert other_left.exists()  # the leftover of another target is that target's business
    assert target.read_text() == "in progress"


def test_a_legal_long_name_is_written_and_its_temporary_fits(tmp_path: Path) -> None:
    name = "d" * (NAME_MAX - 4) + ".h5"  # 254 bytes: a legal name whose ".NAME.XXXXXXXX.tmp" would not be
    assert len(temp_prefix(tmp_path / name)) + 8 + len(".tmp") <= NAME_MAX
    write_text(tmp_path / name, "ok")
    assert (tmp_path / name).read_text() == "ok"
    left = _killed_write(tmp_path / name)
    assert leftover_temporaries(tmp_path / name) == [left]  # shortened names are still found and cleaned
    write_text(tmp_path / name, "again")
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_git_ignores_the_temporaries() -> None:
    root = Path(__file__).resolve().parents[1]
    names = [".demos.h5.ab12cd34.tmp", "runs/x/.config.json.ab12cd34.tmp", ".expert.gif.ab12cd34.tmp.gif"]
    proc = subprocess.run(["git", "check-ignore", *names], cwd=root, capture_output=True, text=True, timeout=60)
    if proc.returncode == 128:
        pytest.skip("not a git checkout")
    assert proc.stdout.split() == names


def test_umask_mode_of_the_finished_file(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    try:
        write_text(tmp_path / "f.txt", "x")
    finally:
        os.umask(mask)
    assert (tmp_path / "f.txt").stat().st_mode & 0o777 == 0o644
