"""provenance.json: which code, libraries and machine created a run, so a results table can name them.

Written once, when a run (or a population member) is created. Every field is best effort: a run
outside a git checkout records ``git_commit: null``; nothing here ever stops a run.
"""

from __future__ import annotations

import json
import platform
import subprocess
from pathlib import Path
from typing import Any

from teamgail.atomic import write_text

PROVENANCE_FILE = "provenance.json"


def _git(*args: str) -> str | None:
    """``git args`` run in this package's source tree; None when git or a checkout is missing."""
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def collect(device: str, compile: bool) -> dict[str, Any]:
    """The provenance record of a run created now on ``device`` with torch.compile ``compile``."""
    import numpy
    import torch

    from teamgail import __version__

    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit is not None else None
    return {
        "teamgail_version": __version__,
        "git_commit": commit.strip() if commit else None,
        "git_dirty": bool(status.strip()) if status is not None else None,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "device": device,
        "compile": compile,
        "cpu": cpu_model(),
        "platform": platform.platform(),
    }


def write_provenance(run_dir: Path, device: str, compile: bool) -> None:
    """Write ``run_dir``/provenance.json (an OSError is the caller's, like any other run file's)."""
    write_text(Path(run_dir) / PROVENANCE_FILE, json.dumps(collect(device, compile), indent=2) + "\n")
