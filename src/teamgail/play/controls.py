"""Keyboard controls of the play page: which key is which action for each agent class (grid.py's action order)."""

from __future__ import annotations

from dataclasses import dataclass

from teamgail.envs.grid import SPECIAL, STAY
from teamgail.spaces import AgentClass

MOVES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("up", ("ArrowUp", "w")),
    ("right", ("ArrowRight", "d")),
    ("down", ("ArrowDown", "s")),
    ("left", ("ArrowLeft", "a")),
)
"""Actions 0-3 (grid.py: up is y-1) with their keys: arrows or WASD."""
STAY_KEYS = (" ", "x")
"""Action 4, stay: Space or x."""
SPECIAL_NAMES = {"capture": "capture", "action": "extinguish"}
"""Name of the sixth action of the classes that have one (Predator-Capture-Prey, FireCommander)."""


@dataclass(frozen=True)
class Control:
    """One action of an agent class and the keys that choose it."""

    action: int
    """Action index in the class's Discrete space."""
    name: str
    """What the action does, e.g. ``up`` or ``capture``."""
    keys: tuple[str, ...]
    """``KeyboardEvent.key`` values that choose it (letters in lower case)."""


def class_controls(cls: AgentClass) -> tuple[Control, ...]:
    """The controls of one agent class: moves, stay and, with 6 actions, its special action (Enter or its initial)."""
    out = [Control(a, name, keys) for a, (name, keys) in enumerate(MOVES)]
    out.append(Control(STAY, "stay", STAY_KEYS))
    if cls.n_actions > SPECIAL:
        name = SPECIAL_NAMES.get(cls.name, "special")
        out.append(Control(SPECIAL, name, ("Enter", name[0])))
    return tuple(c for c in out if c.action < cls.n_actions)


def key_action(cls: AgentClass, key: str) -> int | None:
    """The action that ``key`` chooses for an agent of ``cls``, or None when it is not one of its controls."""
    if not isinstance(key, str):
        return None
    key = key.lower() if len(key) == 1 else key
    for c in class_controls(cls):
        if key in c.keys:
            return c.action
    return None


def key_label(key: str) -> str:
    """How a key is written on the page: arrows as symbols, Space spelled out."""
    return {"ArrowUp": "↑", "ArrowRight": "→", "ArrowDown": "↓", "ArrowLeft": "←", " ": "Space"}.get(
        key, key.upper() if len(key) == 1 else key
    )
