"""``make mutation``: each mutant of the maths modules (targets.py) run against its module's fast tests.

Usage: ``python tests/mutation/run.py [--only algos/ppo.py ...] [--jobs 2]``; writes
tests/mutation/result.json (the modules run replace their entries) and regenerates docs/testing.md.

How it runs: this process imports the heavy libraries once (torch, numpy, hypothesis, pytest; never
teamgail) and forks one child per mutant. The child puts an import hook first on ``sys.meta_path``
that serves the mutated source for that one module, then runs pytest on the target's test files,
stopping at the first failure. Exit status 0 means the mutant survived; a failing test, a collection
error or a run past its timeout (4× the unmutated run + 10 s) kills it. Nothing is written to src/.
"""

from __future__ import annotations

import argparse
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import shutil
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SRC = ROOT / "src"
RESULT = HERE / "result.json"
sys.path[:0] = [str(HERE), str(SRC)]

from mutants import Mutant, mutants  # noqa: E402
from targets import TARGETS, Target  # noqa: E402


class _MutatedSource(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Serves ``source`` as the module ``name`` (its file stays untouched on disk)."""

    def __init__(self, name: str, path: Path, source: str) -> None:
        self.name, self.path, self.source = name, path, source

    def find_spec(self, fullname, path, target=None):  # type: ignore[no-untyped-def]
        if fullname != self.name:
            return None
        return importlib.util.spec_from_file_location(fullname, self.path, loader=self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        exec(compile(self.source, str(self.path), "exec"), module.__dict__)


def _module_name(target: Target) -> str:
    return "teamgail." + target.module.removesuffix(".py").replace("/", ".")


def _child(target: Target, source: str | None, log: Path) -> None:
    """In the forked child: hook the mutated module in, run the target's tests, exit with pytest's status."""
    os.setpgid(0, 0)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    try:
        import pytest

        if source is not None:
            sys.meta_path.insert(0, _MutatedSource(_module_name(target), SRC / "teamgail" / target.module, source))
        files = [str(ROOT / "tests" / t) for t in target.tests]
        args = [*files, "-x", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", "--rootdir", str(ROOT)]
        code = int(pytest.main(args))
    except BaseException:  # anything escaping pytest (e.g. an import that fails) is a failing run
        code = 99
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


@dataclass
class _Job:
    target: Target
    mutant: Mutant | None  # None: the unmutated baseline
    pid: int = 0
    started: float = 0.0
    timeout: float = 0.0
    timed_out: bool = False
    log: Path = field(default_factory=Path)


def _spawn(job: _Job, logs: Path, n: int) -> None:
    job.log = logs / f"{n}.log"
    pid = os.fork()
    if pid == 0:
        _child(job.target, None if job.mutant is None else job.mutant.source, job.log)
    job.pid, job.started = pid, time.monotonic()


def _run_all(jobs: list[_Job], parallel: int, logs: Path, done: dict[int, tuple[_Job, int, float]]) -> None:
    """Run the jobs ``parallel`` at a time; ``done[index] = (job, exit code, seconds)`` (-9 when timed out)."""
    queue = list(enumerate(jobs))
    running: dict[int, tuple[int, _Job]] = {}
    while queue or running:
        while queue and len(running) < parallel:
            i, job = queue.pop(0)
            _spawn(job, logs, i)
            running[job.pid] = (i, job)
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid == 0:
            now = time.monotonic()
            for _, job in running.values():
                if not job.timed_out and now - job.started > job.timeout:
                    job.timed_out = True
                    os.killpg(job.pid, signal.SIGKILL)
            time.sleep(0.02)
            continue
        i, job = running.pop(pid)
        code = -9 if job.timed_out else os.waitstatus_to_exitcode(status)
        done[i] = (job, code, time.monotonic() - job.started)
        _report(job, code, len(done), len(jobs))


def _report(job: _Job, code: int, n: int, total: int) -> None:
    what = "baseline" if job.mutant is None else f"line {job.mutant.line}: {job.mutant.after or '(deleted)'}"
    verdict = "survived" if code == 0 else ("timeout" if code == -9 else "killed")
    if job.mutant is None:
        verdict = "passed" if code == 0 else f"FAILED (log {job.log})"
    print(f"[{n}/{total}] {job.target.module} {verdict:8} {what}", flush=True)


def _third_party_modules(targets: Sequence[Target], logs: Path) -> list[str]:
    """The modules from outside this repository that collecting the targets' tests imports (found in a child)."""
    listing = logs / "modules.txt"
    pid = os.fork()
    if pid == 0:
        fd = os.open(logs / "collect.log", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        import pytest
        import torch.testing

        files = [str(ROOT / "tests" / f) for t in targets for f in t.tests]
        pytest.main(
            [*files, "--collect-only", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", "--rootdir", str(ROOT)]
        )
        torch.testing.assert_close(torch.zeros(1), torch.zeros(1))  # its first call imports a lot
        names = []
        for name, module in list(sys.modules.items()):
            path = getattr(module, "__file__", None) or ""
            if path and not path.startswith(str(ROOT)) and not name.startswith("teamgail"):
                names.append(name)
        listing.write_text("\n".join(sorted(names)))
        os._exit(0)
    os.waitpid(pid, 0)
    return listing.read_text().split() if listing.exists() else []


def _prepare(targets: Sequence[Target], logs: Path) -> None:
    """Import in this process what every child would otherwise import anew (torch, numpy, gymnasium, pytest,
    hypothesis, ...: ~10 s per child on a busy machine), single-threaded; never teamgail or the tests."""
    import importlib

    import torch

    torch.set_num_threads(1)
    os.environ["OMP_NUM_THREADS"] = "1"
    for name in _third_party_modules(targets, logs):
        try:
            importlib.import_module(name)
        except Exception:  # a module that only imports inside its package's context: the child imports it
            continue
    import torch.testing

    torch.testing.assert_close(torch.zeros(1), torch.zeros(1))


def run(targets: Sequence[Target], parallel: int, only_keys: dict[str, set[str]] | None = None) -> dict[str, dict]:
    """Baselines, then every in-scope mutant of ``targets`` (or only those named in ``only_keys[module]``);
    the result entry of each module (counting only the mutants run)."""
    logs = Path(os.environ.get("TMPDIR", "/tmp")) / f"teamgail-mutation-{os.getpid()}"
    logs.mkdir(parents=True, exist_ok=True)
    _prepare(targets, logs)
    done: dict[int, tuple[_Job, int, float]] = {}
    base = [_Job(t, None, timeout=600.0) for t in targets]
    _run_all(base, parallel, logs, done)
    failed = [job.target.module for job, code, _ in done.values() if code != 0]
    if failed:
        raise SystemExit(f"the unmutated tests fail for {', '.join(failed)}; see the logs in {logs}.")
    took = {job.target.module: sec for job, _, sec in done.values()}
    jobs = []
    for t in targets:
        source = (SRC / "teamgail" / t.module).read_text()
        for m in mutants(source):
            if t.covers(m.scope) and (only_keys is None or m.key in only_keys[t.module]):
                jobs.append(_Job(t, m, timeout=4 * took[t.module] + 10))
    done.clear()
    start = time.monotonic()
    _run_all(jobs, parallel, logs, done)
    print(f"{len(jobs)} mutants in {time.monotonic() - start:.0f} s", flush=True)
    shutil.rmtree(logs, ignore_errors=True)  # the children's pytest logs (kept when a baseline fails)
    out: dict[str, dict] = {}
    for t in targets:
        mine = [(job, code, sec) for job, code, sec in done.values() if job.target is t]
        mine.sort(key=lambda r: (r[0].mutant.line, r[0].mutant.key))  # type: ignore[union-attr]
        survivors = [job.mutant for job, code, _ in mine if code == 0]
        out[t.module] = {
            "tests": list(t.tests),
            "mutants": len(mine),
            "killed": sum(code != 0 for _, code, _ in mine),
            "timeouts": sum(code == -9 for _, code, _ in mine),
            "seconds": round(sum(sec for _, _, sec in mine)),
            "survivors": [
                {"key": m.key, "line": m.line, "operator": m.operator, "before": m.before, "after": m.after}
                for m in survivors
                if m is not None
            ],
        }
    return out


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="modules (e.g. algos/ppo.py) to run; default all")
    parser.add_argument("--jobs", type=int, default=2, help="mutants run at once")
    parser.add_argument("--count", action="store_true", help="only print how many mutants each module has")
    parser.add_argument(
        "--survivors",
        action="store_true",
        help="rerun only the stored survivors not explained in equivalent.json (after adding tests)",
    )
    args = parser.parse_args(argv)
    targets = [t for t in TARGETS if args.only is None or t.module in args.only]
    if args.only and len(targets) != len(args.only):
        raise SystemExit(f"unknown module among {args.only}; choose from {[t.module for t in TARGETS]}.")
    if args.count:
        for t in targets:
            n = sum(t.covers(m.scope) for m in mutants((SRC / "teamgail" / t.module).read_text()))
            print(f"{t.module}: {n}")
        return
    stored = json.loads(RESULT.read_text()) if RESULT.exists() else {"modules": {}}
    if args.survivors:
        targets = [t for t in targets if t.module in stored["modules"]]
        # Survivors already explained as equivalent cannot be killed by a test: they are carried over, not rerun.
        equivalent = json.loads((HERE / "equivalent.json").read_text())
        kept = {
            t.module: [x for x in stored["modules"][t.module]["survivors"] if x["key"] in equivalent.get(t.module, {})]
            for t in targets
        }
        keys = {
            t.module: {x["key"] for x in stored["modules"][t.module]["survivors"]} - {x["key"] for x in kept[t.module]}
            for t in targets
        }
        targets = [t for t in targets if keys[t.module]]
        results = run(targets, args.jobs, keys) if targets else {}
        for module, new in results.items():
            old = stored["modules"][module]
            new["survivors"] = sorted(kept[module] + new["survivors"], key=lambda x: (x["line"], x["key"]))
            new["killed"] += old["killed"]
            new["timeouts"] += old["timeouts"]
            new["seconds"] += old["seconds"]
            new["mutants"] = old["mutants"]
            new["survivors_rerun"] = True  # its survivors were run again after tests were added
    else:
        results = run(targets, args.jobs)
    stored["modules"].update(results)
    stored["modules"] = {t.module: stored["modules"][t.module] for t in TARGETS if t.module in stored["modules"]}
    RESULT.write_text(json.dumps(stored, indent=1, ensure_ascii=False) + "\n")
    import page

    page.write()


if __name__ == "__main__":
    main()
