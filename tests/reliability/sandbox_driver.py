"""Run by test_sandbox.py as root inside ``unshare -m``: a real full disk, a read-only mount, an unprivileged user.

Usage: ``unshare -m --propagation private python sandbox_driver.py WORK SHARED OUT.json``. WORK is
a scratch directory; SHARED an empty directory every user can reach (a tmpfs is mounted on it for
the unprivileged phase). Mounts live in the private namespace only and vanish with this process.
Writes ``{"phases": {phase: [case, ...]}}`` (or ``{"skip": reason}``) to OUT.json; each case holds
the argv, rc, stderr and whether the watched files stayed unchanged. Root ignores file modes,
so the last phase drops to uid/gid 65534 (nobody), which cannot be undone: it must come last.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))

import torch
from reliability_helpers import TINY, TINY_FLAGS, check_run_files, metric_values, run_cli, snapshot

from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import save_demonstrations
from teamgail.experiment import run as run_mod


def mount(*args: str) -> None:
    subprocess.run(["mount", *args], check=True, capture_output=True)


def stats(root: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime) of every file: what an unprivileged user may not read can still be compared."""
    return {str(p.relative_to(root)): (p.lstat().st_size, p.lstat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def case(results: list[dict[str, Any]], watch: Path, *argv: str | Path, use_stats: bool = False) -> None:
    take = stats if use_stats else snapshot
    before = take(watch)
    r = run_cli(*argv)
    results.append({"argv": [str(a) for a in argv], "rc": r.rc, "stderr": r.stderr, "unchanged": take(watch) == before})


def disk_full(work: Path, ref: Path) -> dict[str, Any]:
    """A tmpfs with room for one checkpoint but not for the temp copy of the next one."""
    full = work / "full"
    full.mkdir()
    size_kb = int((ref / "checkpoint.pt").stat().st_size * 1.6) // 1024
    mount("-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(full))
    first = run_cli("train", *TINY_FLAGS, "--out", full / "run")
    found = check_run_files(full / "run")
    leftovers = [p.name for p in (full / "run").glob(".*.tmp")]
    mount("-o", "remount,size=64m", str(full))  # space freed
    resumed = run_cli("train", "--resume", full / "run", "--no-progress")
    return {
        "rc": first.rc,
        "stderr": first.stderr,
        "checkpoint": found["checkpoint"],
        "leftovers": leftovers,
        "resume_rc": resumed.rc,
        "resume_stderr": resumed.stderr,
        "identical": metric_values(full / "run") == metric_values(ref),
    }


def read_only(work: Path, ref: Path) -> list[dict[str, Any]]:
    src, ro = work / "ro-src", work / "ro"
    src.mkdir()
    ro.mkdir()
    shutil.copytree(ref, src / "run")
    shutil.copy(work / "pp.h5", src / "pp.h5")
    mount("--bind", str(src), str(ro))
    mount("-o", "remount,bind,ro", str(ro))
    out: list[dict[str, Any]] = []
    case(out, src, "demos", "pp-5x5", "--out", ro / "new.h5", "--steps", "50")
    case(out, src, "gif", "pp-5x5", "--out", ro / "x.gif")
    case(out, src, "render", ro / "run", "--out", ro / "x.gif")
    case(out, src, "train", *TINY_FLAGS, "--out", ro / "newrun")
    case(out, src, "train", "--resume", ro / "run", "--no-progress")
    case(out, src, "quickstart", "--out", ro / "qs")
    case(out, src, "eval", ro / "run", "--episodes", "3")  # reading works: rc 0
    case(out, src, "inspect", ro / "pp.h5")  # rc 0
    return out


def unprivileged(work: Path, shared: Path, ref: Path) -> list[dict[str, Any]]:
    mount("-t", "tmpfs", "-o", "size=64m,mode=0755", "tmpfs", str(shared))
    home = shared / "home"
    home.mkdir(mode=0o777)
    home.chmod(0o777)
    shutil.copy(work / "pp.h5", shared / "secret.h5")
    shutil.copy(ref / "config.json", shared / "secret.json")
    shutil.copytree(ref, shared / "run-secret")
    shutil.copytree(ref, shared / "run-locked")  # root's, so not writable for nobody
    (shared / "locked").mkdir(mode=0o755)
    for p in (shared / "secret.h5", shared / "secret.json", shared / "run-secret" / "checkpoint.pt"):
        p.chmod(0o000)
    os.environ.update(HOME=str(home), MPLCONFIGDIR=str(home), TMPDIR=str(home))
    os.setgroups([])
    os.setgid(65534)
    os.setuid(65534)
    out: list[dict[str, Any]] = []
    watch = {"use_stats": True}
    case(out, shared, "inspect", shared / "secret.h5", **watch)
    demos = ["--method", "ours", "--demos", shared / "secret.h5"]
    case(out, shared, "train", *TINY_FLAGS, *demos, "--out", home / "r", **watch)
    case(out, shared, "train", "--config", shared / "secret.json", "--out", home / "r2", **watch)
    case(out, shared, "eval", shared / "run-secret", "--episodes", "3", **watch)
    case(out, shared, "demos", "pp-5x5", "--out", shared / "locked" / "x.h5", "--steps", "50", **watch)
    case(out, shared, "gif", "pp-5x5", "--out", shared / "locked" / "x.gif", **watch)
    case(out, shared, "train", *TINY_FLAGS, "--out", shared / "locked" / "run", **watch)
    case(out, shared, "train", "--resume", shared / "run-locked", "--no-progress", **watch)
    return out


def main(work: Path, shared: Path, out_json: Path) -> None:
    torch.set_num_threads(1)
    try:
        mount("-t", "tmpfs", "-o", "size=1m", "tmpfs", str(shared))
        subprocess.run(["umount", str(shared)], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as err:
        out_json.write_text(json.dumps({"skip": f"cannot mount a tmpfs here ({err})"}))
        return
    ref = work / "ref"
    run_mod.train(TINY, run_dir=ref)
    save_demonstrations(work / "pp.h5", collect_demonstrations("pp-5x5", 200, 0))
    result: dict[str, Any] = {"disk_full": disk_full(work, ref), "read_only": read_only(work, ref)}
    out_json.write_text(json.dumps(result))  # in case the unprivileged phase dies
    with open(out_json, "w") as fh:  # opened as root: nobody could not reach this path afterwards
        result["unprivileged"] = unprivileged(work, shared, ref)
        fh.write(json.dumps(result))


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]))
