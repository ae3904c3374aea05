"""CLI errors: user mistakes exit 2 with one line on stderr and no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``teamgail ARGS`` in a fresh interpreter."""
    return subprocess.run(
        [sys.executable, "-m", "teamgail.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def assert_one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> None:
    """Exit 2, no traceback, a single 'teamgail: error:' line naming the problem."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("teamgail: error:"), proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_unknown_env_id() -> None:
    assert_one_line_error(run_cli("expert", "pp-7x7", "--episodes", "5"), "unknown env id", "pp-7x7")


def test_non_positive_sizes() -> None:
    assert_one_line_error(run_cli("expert", "pp-5x5", "--episodes", "0"), "--episodes")
    assert_one_line_error(run_cli("demos", "pp-5x5", "--out", "x.h5", "--steps", "-3"), "--steps")


def test_existing_output_needs_force(tmp_path: Path) -> None:
    out = tmp_path / "d.h5"
    out.write_bytes(b"keep me")
    assert_one_line_error(run_cli("demos", "pp-5x5", "--out", str(out), "--steps", "10"), "--force")
    assert out.read_bytes() == b"keep me"


def test_directory_as_output(tmp_path: Path) -> None:
    assert_one_line_error(run_cli("demos", "pp-5x5", "--out", str(tmp_path), "--steps", "10"), "directory")


@pytest.mark.parametrize("content", [None, b"not an hdf5 file", b""])
def test_inspect_bad_files(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "bad.h5"
    if content is not None:
        path.write_bytes(content)
    assert_one_line_error(run_cli("inspect", str(path)), str(path.name))


def test_help_documents_every_command() -> None:
    proc = run_cli("--help")
    assert proc.returncode == 0
    for cmd in ("envs", "expert", "demos", "inspect", "gif", "quickstart"):
        assert cmd in proc.stdout


def test_resume_and_config_take_compile_and_refuse_options_they_would_ignore(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from teamgail.cli import main
    from teamgail.experiment import run

    calls: list[tuple[str, bool | None, str | None]] = []
    monkeypatch.setattr(
        run,
        "resume",
        lambda d, progress, compile, iterations, device: calls.append(("resume", compile, device)) or {},
    )
    monkeypatch.setattr(
        run,
        "run_config",
        lambda p, run_dir, progress, compile, device: calls.append(("config", compile, device)) or {},
    )
    main(["train", "--resume", str(tmp_path), "--compile"])
    main(["train", "--resume", str(tmp_path)])  # None: the saved config's own switches
    main(["train", "--resume", str(tmp_path), "--device", "auto"])  # how it runs: applies beside the saved config
    main(["train", "--config", str(tmp_path / "c.json"), "--compile", "--out", str(tmp_path / "o")])
    assert calls == [("resume", True, None), ("resume", None, None), ("resume", None, "auto"), ("config", True, "cpu")]
    for argv, option in (
        (["--resume", str(tmp_path), "--ppo.lr", "0.01"], "--ppo.lr"),
        (["--config", "c.json", "--imitation.disc-lr", "0.1"], "--imitation.disc-lr"),
        (["--config", "c.json", "--iterations", "3"], "--iterations"),
        (["--resume", str(tmp_path), "--out", str(tmp_path / "o")], "--out"),
        (["--resume", str(tmp_path), "--config", "c.json"], "--config"),
    ):
        with pytest.raises(SystemExit):
            main(["train", *argv])
        err = capsys.readouterr().err
        assert err.startswith("teamgail: error:") and option in err and ("ignored" in err or "drop" in err), err
    assert len(calls) == 4  # nothing ran


def test_python_dash_m_teamgail_is_the_cli() -> None:
    """`python -m teamgail` (no script on PATH, e.g. in a notebook kernel) parses as `teamgail` does."""
    proc = subprocess.run(
        [sys.executable, "-m", "teamgail", "sweep", "--help"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and "--only" in proc.stdout, proc.stderr
    assert_one_line_error(
        subprocess.run(
            [sys.executable, "-m", "teamgail", "expert", "pp-7x7"], capture_output=True, text=True, timeout=120
        ),
        "unknown env id",
    )


def test_demos_writes_a_legal_long_file_name(tmp_path: Path) -> None:
    """A 251-character name is legal (255 is the limit), so its temporary must not be longer than allowed."""
    from teamgail.cli import main

    out = tmp_path / ("d" * 248 + ".h5")
    main(["demos", "pp-5x5", "--steps", "20", "--num-envs", "2", "--out", str(out)])
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
