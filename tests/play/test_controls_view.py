"""Controls map keys to actions per class; the page's views decode exactly what the observations hold."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs.registry import ENVS, make_env
from teamgail.play.controls import class_controls, key_action
from teamgail.play.view import agent_view, decode_cell, team_view


@pytest.mark.parametrize("env_id", ["pp-5x5", "pcp-5x5", "fc-5x5"])
def test_every_action_has_keys_and_other_keys_are_ignored(env_id: str) -> None:
    for cls in make_env(env_id).spec.classes:
        controls = class_controls(cls)
        assert [c.action for c in controls] == list(range(cls.n_actions))
        for c in controls:
            for key in c.keys:
                assert key_action(cls, key) == c.action
                if len(key) == 1:
                    assert key_action(cls, key.upper()) == c.action  # Shift or Caps Lock held
        for key in ("q", "1", "Shift", "Tab", "", "ArrowUpArrowUp", "Escape"):
            assert key_action(cls, key) is None
    # the sixth action exists only where the class has one, named for the task
    spec = make_env(env_id).spec
    names = {c.name: {k.name for k in class_controls(c)} for c in spec.classes}
    if env_id.startswith("pcp"):
        assert "capture" in names["capture"] and "capture" not in names["predator"]
        assert key_action(spec.cls("predator"), "Enter") is None
    if env_id.startswith("fc"):
        assert "extinguish" in names["action"]


@pytest.mark.parametrize("env_id", list(ENVS))
def test_views_match_the_simulator(env_id: str) -> None:
    env = make_env(env_id, 1, seed=4)
    spec = env.spec
    obs = env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(12):
        one = {c: v[0] for c, v in obs.items()}
        frame = env.frame(0)
        team = team_view(spec, one)
        assert [(a["class"], a["x"], a["y"]) for a in team["agents"]] == frame.agents
        for i, a in enumerate(spec.agent_ids):
            own = agent_view(spec, one, i)
            cls = spec.cls(spec.agent_class[i])
            assert own["id"] == a and len(own["obs"]) == cls.obs_dim
            assert (own["x"], own["y"]) == frame.agents[i][1:]
            if cls.blind:  # a blind agent's whole observation is its position
                assert own["window"] is None and len(own["obs"]) == 2
            else:
                assert len(own["window"]) == cls.window**2
        # a target is in the team view exactly when a sighted agent's window covers it
        sighted = [(x, y, spec.cls(c).vision) for c, x, y in frame.agents if not spec.cls(c).blind]
        for name in ("prey", "fire"):
            for tx, ty in frame.targets.get(name, []):
                covered = any(abs(tx - x) <= v and abs(ty - y) <= v for x, y, v in sighted)
                assert covered == ([tx, ty] in team["targets"].get(name, [])), (name, tx, ty)
        actions = (rng.random((1, spec.n_agents)) * spec.n_actions).astype(np.int64)
        obs = env.step(actions).obs


def test_decode_cell_inverts_the_position_encoding() -> None:
    for size in (5, 10, 20):
        for x in range(size):
            pos = np.array([x, size - 1 - x], dtype=np.float32) * np.float32(2.0 / (size - 1)) - 1.0
            assert decode_cell(pos, size) == (x, size - 1 - x)
