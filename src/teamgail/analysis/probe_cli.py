"""``teamgail probe RUN_DIR``: what a run's messages encode, as a table of held-out R² and a bar plot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import tyro

from teamgail.arguments import check_seed, positive, run_dir_path, writable
from teamgail.nn.channel import PERFECT, ChannelConfig, check_channel


def probe(
    run_dir: Annotated[Path, tyro.conf.Positional],
    episodes: int = 200,
    seed: int = 12345,
    out: Path | None = None,
    force: bool = False,
    checkpoint: Literal["latest", "best"] = "latest",
    channel: ChannelConfig = PERFECT,
) -> None:
    """Decode from a run's messages what they say: the target's position, the sender's, the time since a sighting.

    Linear (ridge) probes fitted on 70 % of fresh episodes, R² on the rest, beside the same probe on
    shuffled messages (the control, ≈ 0); see teamgail.analysis.probe.

    Args:
        run_dir: A run directory written by `teamgail train`.
        episodes: Fresh episodes to play and record (at least 4).
        seed: Episode seed.
        out: Bar plot of the R² (.png or .svg; default RUN_DIR/probe.png).
        force: Overwrite an existing plot.
        checkpoint: latest (checkpoint.pt) or best (best.pt).
        channel: The channel the team talks over while recorded (default: the perfect one).
    """
    import torch

    from teamgail.analysis.probe import plot, probe_run, table

    positive(episodes=episodes)
    check_seed(seed)
    check_channel(channel)
    run_dir_path(run_dir)
    path = out or Path(run_dir) / "probe.png"
    writable(path, force)
    torch.set_num_threads(1)
    rows, title = probe_run(run_dir, episodes, seed, channel, checkpoint)
    print(table(rows, title))
    print(f"wrote {plot(rows, title, path)}")
