"""The population engine against the engine it replaced: the same configs' final evaluations, side by side.

.venv/bin/python experiments/engine_check.py [--update docs/results.md]

Reads the committed 1,000-episode final evaluations (final-eval-1000.json, written by
experiments/final_evals.py) of the replaced engine's runs — fig2's ``ours`` on pp-5x5 and disc-lr's
fc-5x5 at discriminator lr 1e-3 — and of the same configs and seeds rerun by
experiments/engine_check.toml, and prints a markdown table: per-seed means, the mean over seeds with
a 95 % percentile-bootstrap interval over seeds, and whether the new mean lies inside the old one's
interval. ``--update`` writes the table between the ``<!-- engine-check -->`` markers of the page.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from teamgail.analysis.pages import fill_marked
from teamgail.analysis.stats import bootstrap_ci

RESULTS = Path(__file__).resolve().parents[1] / "results"
PAIRS = {
    "pp-5x5, disc lr 1e-5 (fig2 `ours`)": ("fig2/ours/env=pp-5x5", "engine-check/pp-5x5/default"),
    "fc-5x5, disc lr 1e-3 (disc-lr)": ("disc-lr/disc-lr-1e-3/env=fc-5x5", "engine-check/fc-5x5-disc-lr-1e-3/default"),
}
SEEDS = (0, 1, 2)


def _means(run_group: str) -> list[float] | None:
    """The final 1,000-episode mean steps of each seed, or None while a seed has none."""
    out = []
    for s in SEEDS:
        path = RESULTS / run_group / f"seed{s}" / "final-eval-1000.json"
        if not path.is_file():
            return None
        out.append(float(json.loads(path.read_text())["mean_steps"]))
    return out


def _interval(values: list[float]) -> tuple[float, float, float]:
    ci = bootstrap_ci(np.asarray(values), np.random.default_rng(0))
    return float(ci.estimate), float(ci.low), float(ci.high)


def table() -> str:
    """The markdown table of every pair whose runs are all evaluated."""
    rows = [
        "| setting | engine | seeds 0 / 1 / 2 | mean [95 % bootstrap CI] | new mean inside the old CI |",
        "|---|---|---|---|---|",
    ]
    for label, (old_dir, new_dir) in PAIRS.items():
        old, new = _means(old_dir), _means(new_dir)
        if old is None:
            continue
        m, lo, hi = _interval(old)
        rows.append(f"| {label} | replaced | {' / '.join(f'{v:.2f}' for v in old)} | {m:.2f} [{lo:.2f}, {hi:.2f}] | |")
        if new is None:
            rows.append(f"| {label} | population | not run | | |")
            continue
        nm, nlo, nhi = _interval(new)
        verdict = "yes" if lo <= nm <= hi else "**no**"
        vals = " / ".join(f"{v:.2f}" for v in new)
        rows.append(f"| {label} | population | {vals} | {nm:.2f} [{nlo:.2f}, {nhi:.2f}] | {verdict} |")
    return "\n".join(rows) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", type=Path, default=None, help="write the table into this page's markers")
    args = parser.parse_args()
    text = table()
    print(text, end="")
    if args.update is not None:
        try:
            args.update.write_text(fill_marked(args.update.read_text(), "engine-check", text))
        except ValueError as err:
            raise SystemExit(f"{args.update}: {err}") from None


if __name__ == "__main__":
    main()
