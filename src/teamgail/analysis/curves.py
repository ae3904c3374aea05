"""Learning-curve figures from run directories: evaluation steps per episode against environment steps."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from teamgail.atomic import atomic_path
from teamgail.errors import TeamGailError


def read_eval_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(env_steps [K], eval mean steps per episode [K]) at the evaluation iterations of a run's metrics.csv."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise TeamGailError(f"{path} does not exist; is {run_dir} a run directory?")
    steps, values = [], []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            v = row.get("eval_mean_steps") or ""
            if v and row.get("env_steps"):
                steps.append(float(row["env_steps"]))
                values.append(float(v))
    return np.asarray(steps), np.asarray(values)


def plot_learning_curves(
    curves: dict[str, Sequence[Path]],
    out: Path,
    title: str,
    levels: dict[str, float] | None = None,
) -> Path:
    """Draw one line per label (mean over its runs, min–max band when several) and horizontal reference levels.

    ``curves``: label -> run directories; ``levels``: label -> steps per episode (e.g. expert, random).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for label, dirs in curves.items():
        data = [read_eval_curve(d) for d in dirs]
        data = [(x, y) for x, y in data if len(x)]
        if not data:
            continue
        n = min(len(x) for x, _ in data)
        x = data[0][0][:n]
        ys = np.stack([y[:n] for _, y in data])
        (line,) = ax.plot(x, ys.mean(0), label=f"{label} ({len(data)} run{'s' if len(data) > 1 else ''})")
        if len(data) > 1:
            ax.fill_between(x, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
    for i, (label, value) in enumerate((levels or {}).items()):
        ax.axhline(value, linestyle="--", color=f"C{i + 5}", label=f"{label} ({value:.2f})")
    ax.set_xlabel("environment steps")
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 500k, 1M: no overlapping digits
    ax.set_ylabel("steps per episode (lower is better)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".tmp.png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return out
