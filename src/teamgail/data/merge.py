"""Several demonstration datasets of one team as one: concatenation (with provenance) and loading many files."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from teamgail.data.dataset import DatasetError, Demonstrations, load_demonstrations
from teamgail.data.sources import merge_sources
from teamgail.spaces import TeamSpec


def concat_demonstrations(parts: Sequence[Demonstrations]) -> Demonstrations:
    """The episodes of ``parts`` in order, with each episode's source kept; the first part's metadata leads.

    Every part must hold the same team in the same env (id, agents, spaces and env config). The merged
    ``meta.expert`` lists the parts' controllers joined by ``+`` (e.g. ``human+pcp-heuristic``).
    """
    if not parts:
        raise DatasetError("no demonstrations were given.")
    first = parts[0].meta
    layout = ("env_id", "agent_ids", "agent_classes", "obs_dims", "n_actions", "env_config")
    for d in parts[1:]:
        for name in layout:
            if getattr(d.meta, name) != getattr(first, name):
                raise DatasetError(
                    f"datasets of different teams cannot be mixed: {name} is {getattr(d.meta, name)!r}, "
                    f"not {getattr(first, name)!r}."
                )
    if len(parts) == 1 and parts[0].sources is not None:
        return parts[0]
    experts = list(dict.fromkeys(d.meta.expert for d in parts))
    lengths = np.concatenate([d.episode_lengths for d in parts])
    per_agent = {
        name: {a: np.concatenate([getattr(d, name)[a] for d in parts]) for a in first.agent_ids}
        for name in ("obs", "actions", "rewards", "final_obs")
    }
    return Demonstrations(
        episode_starts=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        episode_lengths=lengths,
        terminated=np.concatenate([d.terminated for d in parts]),
        truncated=np.concatenate([d.truncated for d in parts]),
        meta=dataclasses.replace(first, expert="+".join(experts)),
        sources=merge_sources(parts),
        **per_agent,
    )


def load_demo_files(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], spec: TeamSpec) -> Demonstrations:
    """Load and validate one file or several against ``spec``; several are concatenated (``--demos a.h5 b.h5``)."""
    if isinstance(paths, (str, os.PathLike)):
        return load_demonstrations(paths, spec)
    if not paths:
        raise DatasetError("--demos names no file.")
    loaded = [load_demonstrations(p, spec) for p in paths]
    return loaded[0] if len(loaded) == 1 else concat_demonstrations(loaded)


def absolute_demos(paths: str | Sequence[str]) -> str | tuple[str, ...]:
    """``paths`` (one path or several) made absolute, keeping its shape (a run stays resumable from any directory)."""
    if isinstance(paths, str):
        return str(Path(paths).resolve())
    return tuple(str(Path(p).resolve()) for p in paths)


def take_episodes(demos: Demonstrations, k: int) -> Demonstrations:
    """The first ``k`` episodes of ``demos`` (all of them when it holds fewer), sources included."""
    k = min(int(k), demos.num_episodes)
    if k < 1:
        raise DatasetError(f"cannot take {k} episodes; take at least one.")
    t = int(demos.episode_starts[k - 1] + demos.episode_lengths[k - 1])
    s = demos.sources
    return dataclasses.replace(
        demos,
        obs={a: v[:t] for a, v in demos.obs.items()},
        actions={a: v[:t] for a, v in demos.actions.items()},
        rewards={a: v[:t] for a, v in demos.rewards.items()},
        final_obs={a: v[:k] for a, v in demos.final_obs.items()},
        episode_starts=demos.episode_starts[:k],
        episode_lengths=demos.episode_lengths[:k],
        terminated=demos.terminated[:t],
        truncated=demos.truncated[:t],
        sources=None if s is None else dataclasses.replace(s, index=s.index[:k], recorded=s.recorded[:k]),
    )
