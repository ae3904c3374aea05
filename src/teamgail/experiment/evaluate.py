"""Evaluating a team policy: mean steps per episode (the thesis metric) and success rate over fresh episodes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from teamgail.envs.base import BatchedEnv, Obs
from teamgail.experts.base import TeamController
from teamgail.experts.evaluate import EpisodeStats, episode_quota, run_episodes
from teamgail.nn.policy import StepOut, TeamPolicy, sample_actions


class PolicyController(TeamController):
    """A trained TeamPolicy driven as a team controller (GRU state per copy, zeroed at episode starts)."""

    name = "policy"

    def __init__(self, policy: TeamPolicy, num_envs: int, seed: int, greedy: bool = False) -> None:
        super().__init__(policy.spec, num_envs, np.random.default_rng(seed))
        self.policy, self.greedy = policy, greedy
        self.generator = torch.Generator().manual_seed(seed)
        self.h = policy.initial_state(num_envs)
        self.starts = torch.ones(num_envs, dtype=torch.bool)
        self.last: StepOut | None = None
        """The policy's output at the latest ``act`` (messages included)."""

    def reset(self, idx: np.ndarray) -> None:
        """Copies ``idx`` start a new episode: their GRU state is zeroed at the next step."""
        self.starts[torch.as_tensor(idx, dtype=torch.long)] = True

    @torch.no_grad()
    def act(self, obs: Obs) -> np.ndarray:
        """Sampled (or greedy) joint actions [E, N] for observations {class: [E, N_c, O_c]}."""
        out = self.policy.step({k: torch.from_numpy(v) for k, v in obs.items()}, self.h, self.starts)
        self.h, self.starts, self.last = out.h, torch.zeros_like(self.starts), out
        if self.greedy:
            return out.logits.argmax(-1).numpy()
        return sample_actions(out.logits, self.generator).numpy()  # the rollout's sampler


StepRecorder = Callable[[Obs, np.ndarray, StepOut, np.ndarray, np.ndarray], None]
"""``record(obs, actions [E, N], out, episode [E], rows)``: one step; ``rows`` int [R] are the copies to keep."""


class RecordingController(PolicyController):
    """A PolicyController that hands every step it plays to ``record``, for analyses of what a team does.

    Driven by ``run_episodes(env, ctrl, episodes, seed)``: each copy's episodes get ids in the order they
    start, and a copy's steps past its quota of episodes (which ``run_episodes`` discards) are not passed
    on, so the recorded steps are exactly those of the ``episodes`` evaluated episodes.
    """

    def __init__(
        self, policy: TeamPolicy, num_envs: int, seed: int, episodes: int, record: StepRecorder, greedy: bool = False
    ) -> None:
        super().__init__(policy, num_envs, seed, greedy)
        self.record, self.quota = record, episode_quota(episodes, num_envs)
        self.count = np.full(num_envs, -1)  # episodes each copy has started, minus one
        self.episode = np.full(num_envs, -1)
        self._next = 0

    def reset(self, idx: np.ndarray) -> None:
        """Copies ``idx`` start new episodes, with fresh ids."""
        super().reset(idx)
        idx = np.asarray(idx, dtype=np.int64)
        self.count[idx] += 1
        self.episode[idx] = self._next + np.arange(idx.size)
        self._next += idx.size

    def act(self, obs: Obs) -> np.ndarray:
        """The policy's joint actions [E, N]; the step is recorded for the copies still within their quota."""
        actions = super().act(obs)
        rows = np.flatnonzero(self.count < self.quota)
        if rows.size:
            assert self.last is not None
            self.record(obs, actions, self.last, self.episode.copy(), rows)
        return actions


def evaluate_policy(
    policy: TeamPolicy,
    env: BatchedEnv,
    episodes: int,
    seed: int,
    greedy: bool = False,
    record: StepRecorder | None = None,
) -> EpisodeStats:
    """Play ``episodes`` fresh episodes on ``env`` (reset with ``seed``); the policy is left unchanged.

    ``record``: every evaluated step is also handed to it (``RecordingController``), for analyses.
    """
    was_training = policy.training
    policy.eval()
    try:
        if record is None:
            ctrl = PolicyController(policy, env.num_envs, seed, greedy)
        else:
            ctrl = RecordingController(policy, env.num_envs, seed, episodes, record, greedy)
        return run_episodes(env, ctrl, episodes, seed)
    finally:
        policy.train(was_training)
