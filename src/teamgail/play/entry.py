"""The `teamgail play` command's signature (what `--help` shows); everything heavy is imported when it runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import tyro

EnvId = Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="ENV_ID")]


def play(
    env_id: EnvId,
    out: Path,
    agent: str = "all",
    teammates: str = "expert",
    port: int = 8000,
    host: str = "127.0.0.1",
    seed: int | None = None,
    view: Literal["team", "agent"] = "team",
) -> None:
    """Record human demonstrations in the browser: serve a local page where people play the team (docs/play.md).

    Args:
        env_id: One of the grid settings, e.g. pcp-5x5.
        out: Dataset file; each finished episode is appended atomically (created if missing).
        agent: The agent people play (e.g. capture_0), or all: one key per agent each step, in turn.
        teammates: Who plays the other agents: expert (the heuristic), random, or a run directory (its policy).
        port: Port of the page (0: any free one).
        host: Address to listen on; the default serves this machine only.
        seed: Seed of the episodes and teammates (default: a fresh one, recorded with the episodes).
        view: team (the team's joint view beside the agent's own) or agent (only what the played agent observes).
    """
    from teamgail.play.command import run_play

    run_play(env_id, out, agent, teammates, port, host, seed, view)
