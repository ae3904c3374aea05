"""Means of logged training metrics over the last N iterations of runs (the "over the last 100 iterations" figures).

.venv/bin/python studies/metric_tails.py results/absorbing/*/env=pp-5x5/seed0 --columns mean_episode_length \
    absorbing_logit absorbing_share_policy disc_logit_expert disc_logit_policy --last 100

.venv/bin/python studies/metric_tails.py results/fig4/*/env=pcp-10x10/seed0 --columns eval_mean_steps \
    --at 30 110 190

.venv/bin/python studies/metric_tails.py results/control/control/env=pp-5x5/seed0 \
    results/fig2/ours/env=pp-5x5/seed0 --between 41 60

Reads each run's metrics.csv (through a shared trial's ``shared.json``) and prints one markdown row
per run; a column a run did not log shows as "—". With ``--at`` it prints the logged values at those
iterations instead of tail means (the "the logged evaluations read ... at iteration ..." figures); with
``--between FIRST LAST`` it averages over those iterations (the "around iteration N" figures).
Nothing is recomputed or trained.

A plain mean weighs every iteration alike. For the per-episode columns (``mean_episode_length``,
``success_rate``: means over the episodes that finished in an iteration), ``--weighted`` weighs
each iteration by its ``episodes`` instead, which gives the share of *training episodes*: at the
first iterations from a synchronised reset only the short episodes have finished yet (one to three
successes at iteration 1 of an 80-step env), which a plain mean counts as a whole iteration.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from teamgail.experiment.run import MetricsFile
from teamgail.experiment.shared import data_dir

EPISODE_COLUMNS = frozenset({"mean_episode_length", "success_rate"})
"""Columns that are means over the episodes finished in an iteration (``--weighted`` weighs them by ``episodes``)."""


def _means(rows: list[dict[str, str]], columns: list[str], weighted: bool = False) -> dict[str, float]:
    """Mean of each column over ``rows``, blanks and NaN skipped (NaN where never logged).

    ``weighted``: the per-episode columns weighted by each row's ``episodes`` (rows without one skipped).
    """
    out = {}
    for col in columns:
        pairs = [(float(r[col]), float(r.get("episodes") or 1.0)) for r in rows if r.get(col) not in (None, "")]
        pairs = [(v, w) for v, w in pairs if not math.isnan(v)]
        if not (weighted and col in EPISODE_COLUMNS):
            pairs = [(v, 1.0) for v, _ in pairs]
        total = sum(w for _, w in pairs)
        out[col] = sum(v * w for v, w in pairs) / total if total else float("nan")
    return out


def tail_means(run: Path, columns: list[str], last: int, weighted: bool = False) -> dict[str, float]:
    """Mean of each column over the last ``last`` rows of ``run``'s metrics.csv (NaN where never logged)."""
    return _means(MetricsFile.read(data_dir(run) / "metrics.csv")[-last:], columns, weighted)  # drops a torn row


def window_means(run: Path, columns: list[str], first: int, last: int, weighted: bool = False) -> dict[str, float]:
    """Mean of each column over the rows of iterations ``first``..``last`` (inclusive) of ``run``'s metrics.csv."""
    rows = MetricsFile.read(data_dir(run) / "metrics.csv")
    return _means([r for r in rows if first <= int(float(r["iteration"])) <= last], columns, weighted)


def values_at(run: Path, columns: list[str], iterations: list[int]) -> dict[str, float]:
    """``{"<col>@<it>": value}`` from the rows of ``run``'s metrics.csv at ``iterations`` (NaN where not logged)."""
    rows = {int(float(r["iteration"])): r for r in MetricsFile.read(data_dir(run) / "metrics.csv")}
    out = {}
    for col in columns:
        for it in iterations:
            cell = rows.get(it, {}).get(col)
            out[f"{col}@{it}"] = float(cell) if cell not in (None, "") else float("nan")
    return out


def main() -> None:
    """Parse the flags, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (each with a metrics.csv)")
    parser.add_argument("--columns", nargs="+", default=["mean_episode_length"], help="metrics.csv columns")
    parser.add_argument("--last", type=int, default=100, help="iterations to average (default 100)")
    parser.add_argument("--at", nargs="+", type=int, help="print the values logged at these iterations instead")
    parser.add_argument(
        "--between",
        nargs=2,
        type=int,
        metavar=("FIRST", "LAST"),
        help="average over iterations FIRST..LAST (inclusive) instead of the last N",
    )
    parser.add_argument(
        "--weighted",
        action="store_true",
        help="weigh mean_episode_length and success_rate by each iteration's episodes (shares of training episodes)",
    )
    args = parser.parse_args()
    if args.last < 1:
        parser.error(f"--last must be at least 1, got {args.last}")
    if args.at and args.between:
        parser.error("--at and --between are exclusive: give one")
    if args.between and args.between[0] > args.between[1]:
        parser.error(f"--between wants FIRST <= LAST, got {args.between[0]} {args.between[1]}")
    missing = [str(r) for r in args.runs if not (data_dir(r) / "metrics.csv").is_file()]
    if missing:
        parser.error(f"no metrics.csv in {', '.join(missing)}")
    header = [f"{c}@{it}" for c in args.columns for it in args.at] if args.at else args.columns
    print("| run | " + " | ".join(header) + " |")
    print("|---|" + "---|" * len(header))
    for run in args.runs:
        if args.at:
            values = values_at(run, args.columns, args.at)
        elif args.between:
            first, last = args.between
            values = window_means(run, args.columns, first, last, weighted=args.weighted)
        else:
            values = tail_means(run, args.columns, args.last, weighted=args.weighted)
        cells = ["—" if math.isnan(v) else f"{v:.3f}" for v in values.values()]
        print(f"| {run} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
