"""The spread behind the CI learning test: its two arms over ten seeds, each arm one population.

tests/learning/test_learns_from_demos.py trains `ours` (absorbing states, disc lr 1e-3) and the
untrained-discriminator control briefly on pp-5x5 for one seed and asserts a margin. This runs the
same configs for seeds 0-9 (``train --seeds`` populations), prints every seed's final evaluation and
whether each seed would pass, and writes the table to OUT/learning-check.json.

    .venv/bin/python studies/learning_check.py --out /tmp/learning-check
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from teamgail.experiment.config import TrainConfig
from teamgail.experiment.population import resume_population, train_population

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "learning"))
from test_learns_from_demos import CONTROL, EPISODES, MARGIN, OURS, random_play  # type: ignore[import-not-found]


def arm(cfg: TrainConfig, seeds: list[int], out: Path) -> list[float]:
    """Final eval mean steps of each seed (a finished population is read back, a killed one resumed)."""
    configs = [dataclasses.replace(cfg, seed=s) for s in seeds]
    finished = (out / "population.json").exists()
    summaries = resume_population(out) if finished else train_population(configs, out)
    return [float(s["final_eval_mean_steps"]) for s in summaries]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args()
    seeds = list(range(args.seeds))
    ours = arm(OURS, seeds, args.out / "ours")
    control = arm(CONTROL, seeds, args.out / "control")
    rows = []
    print(f"{'seed':>4} {'random':>7} {'control':>8} {'ours':>7}  pass (ours < both - {MARGIN:g})")
    for s, o, c in zip(seeds, ours, control):
        r = random_play(dataclasses.replace(OURS, seed=s), EPISODES)
        ok = o < r - MARGIN and o < c - MARGIN
        rows.append({"seed": s, "random": r, "control": c, "ours": o, "pass": ok})
        print(f"{s:>4} {r:>7.2f} {c:>8.2f} {o:>7.2f}  {ok}")
    gaps = [min(r["random"], r["control"]) - r["ours"] for r in rows]
    print(f"passed {sum(r['pass'] for r in rows)}/{len(rows)}; smallest gap {min(gaps):.2f}, margin {MARGIN:g}")
    (args.out / "learning-check.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
