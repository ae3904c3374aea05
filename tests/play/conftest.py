"""Fixtures of the play tests: a play session on a fresh output file."""

from __future__ import annotations

from pathlib import Path

import pytest

from teamgail.play.command import build_session


@pytest.fixture
def session_factory(tmp_path: Path):  # type: ignore[no-untyped-def]
    def make(
        env_id: str = "pcp-5x5", agent: str = "all", teammates: str = "expert", seed: int = 0, out=None, view="team"
    ):
        return build_session(env_id, Path(out or tmp_path / "human.h5"), agent, teammates, seed, view)

    return make
