"""The expert registry: Table 2 verdicts at their tolerances, and one clear error for envs without a built-in expert."""

from __future__ import annotations

import pytest

from teamgail.errors import TeamGailError
from teamgail.experts.registry import (
    TABLE2_MEAN_TOLERANCE,
    TABLE2_STD_TOLERANCE,
    THESIS_TABLE2,
    expert_factory,
    has_expert,
    table2_verdict,
)


@pytest.mark.parametrize("env_id", list(THESIS_TABLE2))
def test_table2_verdict_at_the_tolerances(env_id: str) -> None:
    mean, std = THESIS_TABLE2[env_id]
    inside = 0.99 * TABLE2_MEAN_TOLERANCE, 0.99 * TABLE2_STD_TOLERANCE
    assert table2_verdict(env_id, mean * (1 + inside[0]), std * (1 - inside[1])).startswith("matches")
    assert table2_verdict(env_id, mean * (1 + 1.01 * TABLE2_MEAN_TOLERANCE), std).startswith("does not match")
    assert table2_verdict(env_id, mean, std * (1 + 1.01 * TABLE2_STD_TOLERANCE)).startswith("does not match")


def test_user_envs_have_no_built_in_expert_and_the_error_says_what_to_pass() -> None:
    env = "examples.speaker_listener:make_env"
    assert has_expert("pcp-5x5") and not has_expert(env)
    with pytest.raises(TeamGailError, match=r"no built-in expert.*--expert.*--demos"):
        expert_factory(env)
    with pytest.raises(TeamGailError, match="unknown env id 'pp-7x7'"):
        expert_factory("pp-7x7")
    factory = expert_factory(env, "examples.speaker_listener:SpeakerListenerExpert")
    assert callable(factory)
