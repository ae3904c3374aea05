"""One play session: whose turn it is, the keys people press turned into env steps, and finished episodes saved."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from teamgail.data.collect import Episode
from teamgail.envs.base import BatchedEnv, Obs
from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.play.controls import class_controls, key_action, key_label
from teamgail.play.store import EpisodeStore
from teamgail.play.view import agent_view, team_view

View = Literal["team", "agent"]
"""team: the page shows the team's joint view and the played agent's own; agent: only the agent's own."""


class PlaySession:
    """A single-copy env played by people for the agents ``played`` (canonical indices), teammates for the rest.

    Each step, the played agents choose in turn (one key each, in canonical order); once all have
    chosen, the teammates' controller acts for the others and the env steps. A finished episode is
    appended to ``store`` at once and the next one starts; nothing of an unfinished episode is saved.
    """

    def __init__(
        self,
        env: BatchedEnv,
        played: Sequence[int],
        teammates: TeamController | None,
        store: EpisodeStore,
        seed: int,
        view: View = "team",
    ) -> None:
        if env.num_envs != 1:
            raise TeamGailError(f"a play session steps one env copy, got {env.num_envs}.")
        if not played:
            raise TeamGailError("a play session needs at least one played agent.")
        if teammates is None and len(played) < env.spec.n_agents:
            raise TeamGailError("agents that nobody plays need teammates (expert, random or a run).")
        self.env, self.spec, self.store, self.view = env, env.spec, store, view
        self.played = tuple(int(i) for i in played)
        self.teammates = teammates
        self.obs: Obs = env.reset(seed=seed)
        if teammates is not None:
            teammates.reset(np.arange(1))
        self.pending: dict[int, int] = {}
        self._new_episode()
        self.episodes_saved = 0
        self.last_episode: dict[str, Any] | None = None
        self.message = ""

    def _new_episode(self) -> None:
        self.steps_obs: list[dict[str, np.ndarray]] = []
        self.steps_act: list[np.ndarray] = []
        self.steps_rew: list[np.ndarray] = []
        self.score = 0.0
        self.explored: set[tuple[int, int]] = set()

    @property
    def turn(self) -> int:
        """Canonical index of the agent whose key is awaited."""
        return self.played[len(self.pending)]

    def press(self, key: str) -> bool:
        """Apply one key press; False (and nothing changes) when it is not a control of the agent on turn."""
        agent = self.turn
        action = key_action(self.spec.cls(self.spec.agent_class[agent]), key)
        if action is None:
            return False
        self.pending[agent] = action
        if len(self.pending) == len(self.played):
            self._step()
        return True

    def _step(self) -> None:
        """Everyone's action for this step, one env step, and the episode saved if it ended."""
        if self.teammates is not None:
            joint = np.asarray(self.teammates.act(self.obs), dtype=np.int64).copy()
        else:
            joint = np.zeros((1, self.spec.n_agents), dtype=np.int64)
        for agent, action in self.pending.items():
            joint[0, agent] = action
        self.pending = {}
        res = self.env.step(joint)
        self.steps_obs.append({c: v[0].copy() for c, v in self.obs.items()})
        self.steps_act.append(joint[0].copy())
        self.steps_rew.append(np.asarray(res.reward[0], dtype=np.float32).copy())
        self.score += float(res.reward[0].sum())
        self.message = ""
        if res.done_idx.size:
            self._finish({c: v[0] for c, v in res.final_obs.items()}, bool(res.terminated[0]))
            if self.teammates is not None:
                self.teammates.reset(res.done_idx)
        self.obs = res.obs

    def _finish(self, final_obs: dict[str, np.ndarray], terminated: bool) -> None:
        episode = Episode(
            obs={c: np.stack([o[c] for o in self.steps_obs]) for c in final_obs},
            actions=np.stack(self.steps_act),
            rewards=np.stack(self.steps_rew),
            final_obs=final_obs,
            terminated=terminated,
        )
        self.last_episode = {"length": episode.length, "score": round(self.score, 3), "success": terminated}
        try:
            total = self.store.append(episode, time.time())
        except TeamGailError as err:  # e.g. disk full: say so on the page; the file keeps what it had
            self.message = f"episode not saved: {err}"
        else:
            self.episodes_saved += 1
            how = "done" if terminated else "time limit"
            self.message = f"episode saved ({episode.length} steps, {how}); {self.store.path} holds {total}."
        self._new_episode()

    def state(self) -> dict[str, Any]:
        """Everything the page draws, as plain JSON (the team view only in team view mode)."""
        spec = self.spec
        obs = {c: v[0] for c, v in self.obs.items()}
        agent = self.turn
        own = agent_view(spec, obs, agent)
        team = team_view(spec, obs)
        self.explored.update((x, y) for x, y in team["seen"])
        cls = spec.cls(spec.agent_class[agent])
        state: dict[str, Any] = {
            "env": spec.env_id,
            "size": spec.grid_size,
            "max_steps": spec.max_steps,
            "view": self.view,
            "turn": own["id"],
            "played": [spec.agent_ids[i] for i in self.played],
            "chosen": [spec.agent_ids[i] for i in self.pending],
            "step": len(self.steps_act),
            "episode": self.episodes_saved + 1,
            "episodes_saved": self.episodes_saved,
            "file": str(self.store.path),
            "score": round(self.score, 3),
            "last_episode": self.last_episode,
            "message": self.message,
            "agent": own,
            "controls": [
                {"action": c.action, "name": c.name, "keys": [key_label(k) for k in c.keys]}
                for c in class_controls(cls)
            ],
            # What a blind agent's teammates tell it: the targets the sighted agents see right now.
            "reports": team["reports"] if cls.blind else [],
        }
        if self.view == "team":
            team["explored"] = sorted([x, y] for x, y in self.explored)
            team["observations"] = {c: v.tolist() for c, v in obs.items()}
            state["team"] = team
        return state
