"""The analysis commands of the CLI: ``teamgail plot`` (thesis figures), ``report`` (the results docs), ``probe``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import tyro

from teamgail.arguments import positive, run_dir_path, writable
from teamgail.errors import TeamGailError
from teamgail.nn.channel import PERFECT, ChannelConfig, check_channel
from teamgail.seeds import check_seed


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


def plot(
    results_dirs: Annotated[tuple[Path, ...], tyro.conf.Positional],
    out: Path | None = None,
    envs: tuple[str, ...] = (),
    lines: tuple[str, ...] = (),
    experts: Path | None = None,
    n_boot: int = 10000,
) -> None:
    """Thesis-style figures and a results table from results directories (e.g. results/fig2).

    Args:
        results_dirs: Directories of run directories (a sweep's results, or results/); several are drawn together.
        out: Output directory (default: the results directory; required with several).
        envs: Only these env panels (default: every env with runs).
        lines: Only these legend entries, i.e. a sweep's variant names (default: all), e.g. ours control.
        experts: Results of the table2 spec: measured expert levels instead of thesis Table 2.
        n_boot: Bootstrap resamples for the 95% confidence intervals.
    """
    from teamgail.analysis.plots import plot_results

    positive(n_boot=n_boot)
    if not results_dirs:
        raise TeamGailError("give a results directory, e.g. `teamgail plot results/fig2`.")
    if out is None and len(results_dirs) > 1:
        raise TeamGailError("several results directories need --out DIR for the figure and table.")
    for path in plot_results(
        results_dirs, out or results_dirs[0], experts=experts, n_boot=n_boot, envs=envs, lines=lines
    ):
        print(f"wrote {path}")


def report(
    results: Annotated[Path, tyro.conf.Positional] = Path("results"),
    out: Path = Path("docs"),
    figures: bool = True,
    check: bool = False,
) -> None:
    """Regenerate the README's results table, docs/results.md's tables and claims, and every figure from results/.

    Args:
        results: The results root; the tables and claims are RESULTS/../studies/{report,claims}.toml.
        out: The docs directory: OUT/results.md and OUT/../README.md are filled, figures go to OUT/figures/.
        figures: Draw the figures too (the pages alone take seconds).
        check: Write nothing; fail when a page differs from what the results give.
    """
    from teamgail.analysis.report import command

    command(results, out, out.resolve().parent / "README.md", figures, check)
