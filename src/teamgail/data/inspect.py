"""A human-readable summary of a demonstration dataset (what ``teamgail inspect`` prints)."""

from __future__ import annotations

import numpy as np

from teamgail.data.dataset import Demonstrations
from teamgail.data.sources import default_sources, describe


def summarize(demos: Demonstrations) -> str:
    """Provenance, size, team layout, episode-length statistics, success rate and mean return per agent."""
    m = demos.meta
    lengths = demos.episode_lengths.astype(np.float64)
    returns = demos.episode_returns().mean(axis=0)
    seed = "unknown" if m.seed is None else str(m.seed)
    lines = [
        f"env:            {m.env_id}",
        f"expert:         {m.expert}",
        f"seed:           {seed}",
        f"created:        {m.created} (teamgail {m.teamgail_version})",
        f"schema version: {m.schema_version}",
        f"episodes:       {demos.num_episodes}",
        f"steps:          {demos.num_steps}",
        f"episode length: {lengths.mean():.2f} ± {lengths.std():.2f} "
        f"(min {lengths.min():.0f}, max {lengths.max():.0f})",
        f"success rate:   {demos.success.mean():.3f}",
        "agents:",
    ]
    width = max(len(a) for a in m.agent_ids)
    cls_width = max(len(c) for c in m.agent_classes)
    for i, a in enumerate(m.agent_ids):
        lines.append(
            f"  {a:<{width}}  class {m.agent_classes[i]:<{cls_width}}  obs {m.obs_dims[i]:>4}  "
            f"actions {m.n_actions[i]}  mean return {returns[i]:+.3f}"
        )
    return "\n".join(lines + sources_lines(demos))


def sources_lines(demos: Demonstrations) -> list[str]:
    """Episodes by source (human or heuristic), each with its count, steps, length and success rate."""
    s = default_sources(demos)
    lines = ["sources:"]
    for source in dict.fromkeys(str(r["source"]) for r in s.records):
        ids = [i for i, r in enumerate(s.records) if r["source"] == source]
        mask = np.isin(s.index, ids)
        lengths = demos.episode_lengths[mask].astype(np.float64)
        lines.append(
            f"  {source}: {int(mask.sum())} episodes, {int(lengths.sum())} steps, length {lengths.mean():.2f} ± "
            f"{lengths.std():.2f}, success rate {demos.success[mask].mean():.3f}"
        )
        for i in ids:
            n = int((s.index == i).sum())
            lines.append(f"    {n:>5} × {describe(s.records[i])}")
    return lines
