"""Driving the play page from headless Chromium through Playwright: scripted players for tests and studies."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.play.controls import MOVES, SPECIAL_NAMES
from teamgail.spaces import TeamSpec

CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)
"""Flags for a headless Chromium that never reaches the network on its own."""
INSTALL_HINT = "no Chromium found: install it with `apt-get install -y chromium` (and `pip install playwright`)"


def chromium_path() -> str | None:
    """The Chromium executable: ``$TEAMGAIL_CHROMIUM``, else ``chromium`` on the PATH, else None."""
    path = os.environ.get("TEAMGAIL_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    return path if path and os.path.exists(path) else None


@contextmanager
def open_page(url: str, width: int = 1200, height: int = 720) -> Iterator[Any]:
    """A Playwright page showing the play page at ``url``, connected (its first state arrived)."""
    path = chromium_path()
    if path is None:
        raise TeamGailError(INSTALL_HINT + ".")
    from playwright.sync_api import sync_playwright  # lazy: a development dependency

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=path, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            page.wait_for_function("window.teamgail && window.teamgail.replies >= 1", timeout=20_000)
            yield page
        finally:
            browser.close()


def action_keys(n_actions: int, class_name: str, style: int = 0) -> list[str]:
    """Playwright key names for actions 0..n-1 of a class: arrows (style 0) or letters (style 1)."""
    keys = [keys[0] if style == 0 else keys[1] for _, keys in MOVES]
    keys.append("Space" if style == 0 else "x")
    keys.append("Enter" if style == 0 else SPECIAL_NAMES.get(class_name, "special")[0])
    return keys[:n_actions]


class PagePlayer:
    """Presses keys on the page one at a time, each time waiting for the server's reply."""

    def __init__(self, page: Any) -> None:
        self.page = page

    def state(self) -> dict[str, Any]:
        """The latest state the server sent."""
        return dict(self.page.evaluate("window.teamgail.state"))

    def press(self, key: str) -> dict[str, Any]:
        """Press ``key`` (a Playwright key name) and return the server's reply to it."""
        n = int(self.page.evaluate("window.teamgail.replies"))
        self.page.keyboard.press(key)
        self.page.wait_for_function(f"window.teamgail.replies > {n}", timeout=20_000)
        return self.state()


@dataclass
class PlayLog:
    """What a scripted player pressed: per finished episode, the joint actions it chose for its agents."""

    episodes: list[list[dict[str, int]]] = field(default_factory=list)
    """``[episode][step] -> {agent_id: action}`` for the played agents."""
    ignored: int = 0
    """Keys pressed that are not controls (each must have changed nothing)."""


def play_episodes(
    player: PagePlayer,
    spec: TeamSpec,
    episodes: int,
    expert: TeamController,
    epsilon: float,
    rng: np.random.Generator,
    noise_keys: float = 0.0,
) -> PlayLog:
    """Play ``episodes`` whole episodes through the page: each played agent's key is the expert's action, or with
    probability ``epsilon`` a uniformly random one; with probability ``noise_keys`` a non-control key comes first.

    ``expert`` (one copy) reads the joint observation the page shows in team view, once per step, as a person
    watching the team would; key styles (arrows or letters) alternate at random.
    """
    log = PlayLog()
    state = player.state()
    if "team" not in state:
        raise TeamGailError("scripted players need the page in team view (--view team).")
    expert.reset(np.arange(1))
    current: list[dict[str, int]] = []
    index = {a: i for i, a in enumerate(spec.agent_ids)}
    while len(log.episodes) < episodes:
        obs = {c: np.asarray(v, dtype=np.float32)[None] for c, v in state["team"]["observations"].items()}
        wanted = expert.act(obs)[0]
        step: dict[str, int] = {}
        saved = state["episodes_saved"]
        for agent in state["played"]:
            i = index[agent]
            if rng.random() < noise_keys:
                reply = player.press(str(rng.choice(["q", "1", "Shift", "z", "m"])))
                if reply["accepted"] or reply["step"] != state["step"] or reply["turn"] != agent:
                    raise TeamGailError(f"a non-control key changed the game at step {state['step']}.")
                log.ignored += 1
            n = int(spec.n_actions[i])
            action = int(rng.integers(n)) if rng.random() < epsilon else int(wanted[i])
            keys = action_keys(n, spec.agent_class[i], style=int(rng.integers(2)))
            state = player.press(keys[action])
            if not state["accepted"]:
                raise TeamGailError(f"the page refused key {keys[action]} for {agent}.")
            step[agent] = action
        current.append(step)
        if state["episodes_saved"] > saved:
            log.episodes.append(current)
            current = []
            expert.reset(np.arange(1))
        elif state["message"].startswith("episode not saved"):
            raise TeamGailError(state["message"])
    return log
