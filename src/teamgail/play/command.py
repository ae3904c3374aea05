"""`teamgail play`: check every argument, open the output file, bind the port, then serve the page until Ctrl-C."""

from __future__ import annotations

import dataclasses
import secrets
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from teamgail import __version__
from teamgail.envs.registry import ENVS, env_config, make_env
from teamgail.errors import TeamGailError
from teamgail.play.server import bind, serve, url
from teamgail.play.session import PlaySession, View
from teamgail.play.store import EpisodeStore
from teamgail.play.teammates import make_teammates
from teamgail.seeds import check_seed
from teamgail.spaces import TeamSpec


def played_agents(spec: TeamSpec, agent: str) -> tuple[int, ...]:
    """Canonical indices of the agents people play: one by name, or ``all``."""
    if agent == "all":
        return tuple(range(spec.n_agents))
    if agent not in spec.agent_ids:
        raise TeamGailError(f"unknown agent {agent!r}; {spec.env_id} has {', '.join(spec.agent_ids)} (or all).")
    return (spec.agent_ids.index(agent),)


def build_session(
    env_id: str, out: Path, agent: str = "all", teammates: str = "expert", seed: int | None = None, view: View = "team"
) -> PlaySession:
    """A ready play session, or a TeamGailError (unknown env or agent, bad teammates, unusable output file)."""
    if env_id not in ENVS:
        raise TeamGailError(f"teamgail play knows the grid settings {', '.join(ENVS)}, not {env_id!r}.")
    if view not in ("team", "agent"):
        raise TeamGailError(f"--view must be team or agent, got {view!r}.")
    seed = secrets.randbelow(2**31) if seed is None else seed
    check_seed(seed)
    env = make_env(env_id, 1, seed=seed)
    spec = env.spec
    played = played_agents(spec, agent)
    ctrl, who = (
        (None, "none (all agents played)") if len(played) == spec.n_agents else make_teammates(teammates, spec, seed)
    )
    record: dict[str, Any] = {
        "agents": [spec.agent_ids[i] for i in played],
        "teammates": who,
        "env_id": env_id,
        "teamgail_version": __version__,
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "seed": seed,
        "view": view,
    }
    store = EpisodeStore(out, spec, dataclasses.asdict(env_config(env_id)), record)
    return PlaySession(env, played, ctrl, store, seed, view)


def run_play(
    env_id: str, out: Path, agent: str, teammates: str, port: int, host: str, seed: int | None, view: View
) -> None:
    """Everything `teamgail play` does: refusals first, then the URL, then serving until interrupted."""
    session = build_session(env_id, out, agent, teammates, seed, view)
    sock = bind(host, port)
    held = session.store.episodes_before
    print(f"recording {env_id} into {out}" + (f" (it holds {held} episodes; new ones are appended)" if held else ""))
    print(
        f"open {url(sock, host)} in a browser; Ctrl-C stops the server (finished episodes are already saved)",
        flush=True,
    )
    serve(session, sock)
