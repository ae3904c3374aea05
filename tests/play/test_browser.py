"""The play page in a real browser: headless Chromium plays whole episodes by key presses; the file holds them."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

from teamgail.data.dataset import load_demonstrations
from teamgail.experts.registry import make_expert
from teamgail.play.browser import INSTALL_HINT, PagePlayer, action_keys, chromium_path, open_page, play_episodes
from teamgail.play.server import background


@pytest.fixture(autouse=True)
def _browser() -> None:
    missing = chromium_path() is None or importlib.util.find_spec("playwright") is None
    if missing and os.environ.get("TEAMGAIL_REQUIRE_BROWSER"):
        pytest.fail(f"TEAMGAIL_REQUIRE_BROWSER is set but {INSTALL_HINT}")
    if missing:
        pytest.skip(INSTALL_HINT)


def test_scripted_players_record_whole_team_episodes(session_factory, tmp_path: Path) -> None:
    s = session_factory("pcp-5x5", agent="all", seed=11)
    with background(s) as url, open_page(url) as page:
        player = PagePlayer(page)
        assert page.locator("#team-grid .cell").count() == 25
        assert "capture" in page.locator("#controls").inner_text().lower() or s.turn != 2
        expert = make_expert("pcp-5x5", 1, np.random.default_rng(0))
        log = play_episodes(player, s.spec, 2, expert, 0.2, np.random.default_rng(1), noise_keys=0.2)
        assert log.ignored > 0  # non-control keys were pressed and changed nothing
        page.screenshot(path=str(tmp_path / "play.png"))
        assert page.locator("#saved").inner_text() == "2"
    demos = load_demonstrations(tmp_path / "human.h5", s.spec)
    assert demos.num_episodes == 2
    assert demos.episode_lengths.tolist() == [len(ep) for ep in log.episodes]
    pressed = np.array([[step[a] for a in s.spec.agent_ids] for ep in log.episodes for step in ep])
    assert np.array_equal(demos.joint_actions(), pressed)
    assert (tmp_path / "play.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_blind_agent_sees_only_its_own_observation(session_factory, tmp_path: Path) -> None:
    s = session_factory("pcp-5x5", agent="capture_0", teammates="expert", seed=12, view="agent")
    rng = np.random.default_rng(2)
    pressed: list[int] = []
    with background(s) as url, open_page(url) as page:
        player = PagePlayer(page)
        assert page.locator("#team-panel").is_hidden()
        assert "blind" in page.locator("#agent-panel").inner_text()
        assert "team" not in player.state()  # the team's view is not even sent
        while player.state()["episodes_saved"] < 1:
            action = int(rng.integers(6))
            state = player.press(action_keys(6, "capture", style=int(rng.integers(2)))[action])
            assert state["accepted"]
            pressed.append(action)
    demos = load_demonstrations(tmp_path / "human.h5", s.spec)
    assert demos.num_episodes == 1 and demos.episode_lengths.tolist() == [len(pressed)]
    assert demos.actions["capture_0"].tolist() == pressed
