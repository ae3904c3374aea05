"""What the soak checks in a killed or recovered run directory: files load, metrics compare, no temporaries left."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from teamgail.data.dataset import load_demonstrations
from teamgail.experiment.checkpoint import load_checkpoint
from teamgail.experiment.config import load_config
from teamgail.experiment.run import TIMING_PREFIX, MetricsFile

Rows = list[dict[str, str]]


def metrics(run_dir: Path) -> Rows:
    """metrics.csv without its timing columns (the only ones allowed to differ between runs)."""
    rows = MetricsFile.read(run_dir / "metrics.csv")
    return [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIX)} for r in rows]


def difference(got: Rows, want: Rows) -> str | None:
    """None when ``got`` equals ``want`` exactly; else where they first differ, in a few words."""
    if len(got) != len(want):
        return f"{len(got)} rows instead of {len(want)}"
    for i, (a, b) in enumerate(zip(got, want), start=1):
        if a != b:
            key = next(k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))
            return f"row {i} {key}: {a.get(key)} instead of {b.get(key)}"
    return None


def run_files(run_dir: Path) -> str:
    """Check every file of a killed run loads or is absent; returns where the kill landed."""
    if not (run_dir / "config.json").exists():
        return "before config.json"
    load_config(run_dir / "config.json")
    for demos in run_dir.glob("demos-*.h5"):
        load_demonstrations(demos)
    rows = MetricsFile.read(run_dir / "metrics.csv")
    text = (run_dir / "metrics.csv").read_text() if (run_dir / "metrics.csv").exists() else ""
    assert len(rows) == max(text.count("\n") - 1, 0), f"{run_dir}: a complete metrics line did not parse"
    assert [int(float(r["iteration"])) for r in rows] == list(range(1, len(rows) + 1)), f"{run_dir}: rows out of order"
    if (run_dir / "best.pt").exists():
        load_checkpoint(run_dir / "best.pt")
    if (run_dir / "summary.json").exists():
        json.loads((run_dir / "summary.json").read_text())
        return "after summary.json"
    if (run_dir / "checkpoint.pt").exists():
        it = int(load_checkpoint(run_dir / "checkpoint.pt")["iteration"])
        assert len(rows) >= it, f"{run_dir}: checkpoint {it} with only {len(rows)} metrics rows"
        return f"after checkpoint {it}"
    return f"before the first checkpoint ({len(rows)} rows)"


def stray_temporaries(root: Path) -> list[str]:
    """The hidden ``.NAME.*.tmp`` files of atomic writes left anywhere under ``root``."""
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*.tmp"))


def weights_only_loads(root: Path) -> int:
    """Load every checkpoint.pt and best.pt under ``root`` with ``torch.load(weights_only=True)``; how many.

    The unpickler that cannot build arbitrary objects or call functions; one that needed more would raise."""
    paths = sorted([*root.rglob("checkpoint.pt"), *root.rglob("best.pt")])
    for p in paths:
        torch.load(p, weights_only=True, map_location="cpu")
    return len(paths)


def after_recovery(record: dict[str, object], root: Path, got: dict[str, Rows], want: dict[str, Rows]) -> None:
    """Fill ``record`` with what the recovered runs under ``root`` show: runs compared and how each differs
    from the uninterrupted one (keyed alike), stray temporaries, checkpoints loaded with weights_only."""
    record["compared"] = len(want)
    found = {name: difference(got.get(name, []), rows) for name, rows in want.items()}
    record["differences"] = {name: d for name, d in found.items() if d is not None}
    record["stray"] = stray_temporaries(root)
    record["loads"] = weights_only_loads(root)
