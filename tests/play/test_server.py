"""The web server: one player at a time, junk ignored, a reopened tab continues the episode, the page is offline."""

from __future__ import annotations

import json
import re

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from teamgail.play.server import BUSY_CODE, STATIC, background


def _ws(url: str) -> str:
    return url.replace("http://", "ws://") + "ws"


def test_one_player_at_a_time_and_junk_is_ignored(session_factory) -> None:
    s = session_factory(agent="capture_0", seed=2)
    with background(s) as url, connect(_ws(url)) as first:
        state = json.loads(first.recv())
        assert state["type"] == "state" and state["turn"] == "capture_0" and state["step"] == 0
        with connect(_ws(url)) as second:
            busy = json.loads(second.recv())
            assert busy["type"] == "busy" and "one player at a time" in busy["message"]
            with pytest.raises(ConnectionClosed) as closed:
                second.recv()
            assert closed.value.rcvd is not None and closed.value.rcvd.code == BUSY_CODE
        for junk in ("not json", json.dumps([1, 2]), json.dumps({"key": 5}), json.dumps({"key": "q"})):
            first.send(junk)
            reply = json.loads(first.recv())
            assert reply["accepted"] is False and reply["step"] == 0
        first.send(json.dumps({"key": "ArrowUp"}))
        reply = json.loads(first.recv())
        assert reply["accepted"] is True and reply["step"] == 1
    assert s.steps_act[0][s.spec.agent_ids.index("capture_0")] == 0  # ArrowUp is action 0 (up)


def test_a_reopened_tab_continues_the_episode(session_factory) -> None:
    s = session_factory(agent="all", seed=3)
    with background(s) as url:
        with connect(_ws(url)) as tab:
            json.loads(tab.recv())
            for key in ("d", "d", "s"):  # one step of the three agents
                tab.send(json.dumps({"key": key}))
                json.loads(tab.recv())
        with connect(_ws(url)) as again:  # the first tab was closed: the next one may play
            state = json.loads(again.recv())
            assert state["type"] == "state" and state["step"] == 1 and state["turn"] == s.spec.agent_ids[0]


def test_the_page_loads_nothing_from_outside() -> None:
    for path in STATIC.iterdir():
        text = path.read_text()
        assert not re.search(r"(src|href)=\"(https?:)?//", text), path
        assert "http://" not in text and "https://" not in text, path
