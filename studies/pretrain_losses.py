"""Redo the BC pretraining of finished `bc pretrain` runs on this machine and print each epoch's loss.

Compares with the losses the runs logged in their own pretrain.json, which tells a config's
effect from the machine's: the same config on another CPU can round differently.

    .venv/bin/python studies/pretrain_losses.py results/fig6/bc-pretrain/env=pcp-10x10/seed0 \\
        results/pretrain-lr/bc-pretrain-kl-0.1/env=pcp-10x10/seed0
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from teamgail.experiment.config import load_config, resolve
from teamgail.experiment.run import setup_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories of bc pretrain runs")
    args = parser.parse_args()
    for run in args.runs:
        cfg = resolve(load_config(run / "config.json"))
        logged = json.loads((run / "pretrain.json").read_text())["bc_loss_per_epoch"]
        with tempfile.TemporaryDirectory() as scratch:
            for demos in run.glob("demos-*.h5"):  # the cached expert demos, if the run still has them
                shutil.copy(demos, scratch)
            setup_run(cfg, Path(scratch))  # regenerates the (seeded) demos when absent, then pretrains
            here = json.loads((Path(scratch) / "pretrain.json").read_text())["bc_loss_per_epoch"]
        print(run)
        print("  logged:", " ".join(f"{x:.5f}" for x in logged))
        print("  here:  ", " ".join(f"{x:.5f}" for x in here), flush=True)


if __name__ == "__main__":
    main()
