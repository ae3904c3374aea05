"""What the play page draws, decoded from observations only: the team's joint view and one agent's own view."""

from __future__ import annotations

from typing import Any

import numpy as np

from teamgail.spaces import AgentClass, TeamSpec

OUT_OF_BOUNDS = "out_of_bounds"


def decode_cell(pos: np.ndarray, size: int) -> tuple[int, int]:
    """Grid cell (x, y) of a normalised position ``pos = p / (N-1) * 2 - 1`` (spaces.py)."""
    xy = np.rint((np.asarray(pos[:2], dtype=np.float64) + 1.0) * (size - 1) / 2.0).astype(int)
    return int(xy[0]), int(xy[1])


def window(cls: AgentClass, obs: np.ndarray, size: int) -> list[dict[str, Any]]:
    """The vision window of a sighted agent's flat observation: one entry per cell, rows (dy) outer, dx inner.

    Each entry: ``dx``, ``dy``, ``x``, ``y``, ``inside`` (on the grid) and ``seen``, the channel names set there.
    """
    assert cls.vision is not None
    v, w = cls.vision, cls.window
    block = np.asarray(obs[2 : 2 + len(cls.channels) * w * w]).reshape(len(cls.channels), w, w)
    x0, y0 = decode_cell(obs, size)
    out = []
    for r in range(w):
        for c in range(w):
            x, y = x0 + c - v, y0 + r - v
            seen = [name for k, name in enumerate(cls.channels) if block[k, r, c] > 0.5 and name != OUT_OF_BOUNDS]
            inside = 0 <= x < size and 0 <= y < size
            out.append({"dx": c - v, "dy": r - v, "x": x, "y": y, "inside": inside, "seen": seen})
    return out


def team_view(spec: TeamSpec, obs: dict[str, np.ndarray]) -> dict[str, Any]:
    """The grid as the team sees it at this step: every agent's position and what the sighted ones see.

    ``obs``: ``{class: [N_c, O_c]}`` of one copy. Returns ``agents`` (id, class, x, y), ``seen`` (cells [x, y]
    inside some agent's window), ``targets`` (``{channel: [[x, y], ...]}`` for what is not an agent, e.g. prey,
    fire) and ``reports`` (one sentence per target a sighted agent sees, what its teammates are told).
    """
    unit_channels = {c.name for c in spec.classes}
    agents, seen, reports = [], set(), []
    targets: dict[str, set[tuple[int, int]]] = {}
    for cls in spec.classes:
        for k, agent_id in enumerate(cls.agent_ids()):
            o = obs[cls.name][k]
            x, y = decode_cell(o, spec.grid_size)
            agents.append({"id": agent_id, "class": cls.name, "x": x, "y": y, "blind": cls.blind})
            if cls.blind:
                continue
            for cell in window(cls, o, spec.grid_size):
                if not cell["inside"]:
                    continue
                seen.add((cell["x"], cell["y"]))
                for name in cell["seen"]:
                    if name not in unit_channels:
                        targets.setdefault(name, set()).add((cell["x"], cell["y"]))
                        reports.append(f"{agent_id} sees {name} at ({cell['x']}, {cell['y']})")
    return {
        "agents": agents,
        "seen": sorted([x, y] for x, y in seen),
        "targets": {name: sorted([x, y] for x, y in cells) for name, cells in sorted(targets.items())},
        "reports": reports,
    }


def agent_view(spec: TeamSpec, obs: dict[str, np.ndarray], agent: int) -> dict[str, Any]:
    """Exactly what agent ``agent`` (canonical index) observes: its flat observation, decoded.

    A blind agent gets its position only; a sighted one also its window (``window``). ``obs`` is one copy's
    ``{class: [N_c, O_c]}``.
    """
    name = spec.agent_class[agent]
    cls = spec.cls(name)
    k = agent - spec.class_slices[name].start
    o = obs[name][k]
    x, y = decode_cell(o, spec.grid_size)
    return {
        "id": spec.agent_ids[agent],
        "class": name,
        "blind": cls.blind,
        "x": x,
        "y": y,
        "vision": cls.vision,
        "obs": [round(float(v), 3) for v in o],
        "window": None if cls.blind else window(cls, o, spec.grid_size),
    }
