"""Helpers of the play tests: scripted key presses without a browser."""

from __future__ import annotations

import numpy as np

from teamgail.play.session import PlaySession

KEYS = ("ArrowUp", "ArrowRight", "ArrowDown", "ArrowLeft", " ", "Enter")
"""Action index -> a key choosing it (Enter only for classes with a sixth action)."""


def play_random(session: PlaySession, episodes: int, rng: np.random.Generator) -> list[list[dict[int, int]]]:
    """Press random controls until ``episodes`` more episodes are saved; returns the chosen actions per step."""
    spec = session.spec
    log: list[list[dict[int, int]]] = []
    step: dict[int, int] = {}
    current: list[dict[int, int]] = []
    target = session.episodes_saved + episodes
    while session.episodes_saved < target:
        agent = session.turn
        action = int(rng.integers(int(spec.n_actions[agent])))
        before = session.episodes_saved
        assert session.press(KEYS[action])
        step[agent] = action
        if not session.pending:
            current.append(step)
            step = {}
        if session.episodes_saved > before:
            log.append(current)
            current = []
    return log
