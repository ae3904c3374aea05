"""Evaluating a team policy: mean steps per episode (the thesis metric) and success rate over fresh episodes.

Evaluation has its own channel (``channel``; default the perfect one), whatever the policy was trained
under, so a team trained clean can be tested noisy and the converse; its draws come from the
controller's own generator.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.experts.base import TeamController
from teamgail.experts.evaluate import EpisodeStats, episode_quota, run_episodes
from teamgail.nn.channel import ChannelConfig, ChannelDraws, draw
from teamgail.nn.comm import AttentionComm
from teamgail.nn.policy import StepOut, TeamPolicy, sample_actions, use_channel


class PolicyController(TeamController):
    """A trained TeamPolicy driven as a team controller (GRU state per copy, zeroed at episode starts)."""

    name = "policy"

    def __init__(
        self, policy: TeamPolicy, num_envs: int, seed: int, greedy: bool = False, channel: ChannelConfig | None = None
    ) -> None:
        super().__init__(policy.spec, num_envs, np.random.default_rng(seed))
        self.policy, self.greedy = policy, greedy
        self.channel = channel or ChannelConfig()
        """The channel the team talks over here (the perfect one unless given)."""
        self.generator = torch.Generator().manual_seed(seed)
        self.h = policy.initial_state(num_envs)
        self.starts = torch.ones(num_envs, dtype=torch.bool)
        self.prev = torch.zeros(num_envs, policy.spec.n_agents, policy.message_dim) if self.channel.delay else None
        """Messages sent at the last step (what a delay-1 channel delivers next; None without delay)."""
        self.last: StepOut | None = None
        """The policy's output at the latest ``act`` (messages included)."""
        self.draws: ChannelDraws | None = None
        """The channel draws of the latest ``act`` (None on the perfect channel)."""

    def reset(self, idx: np.ndarray) -> None:
        """Copies ``idx`` start a new episode: their GRU state is zeroed at the next step."""
        self.starts[torch.as_tensor(idx, dtype=torch.long)] = True

    @torch.no_grad()
    def act(self, obs: Obs) -> np.ndarray:
        """Sampled (or greedy) joint actions [E, N] for observations {class: [E, N_c, O_c]}."""
        ch, o = self.channel, {k: torch.from_numpy(v) for k, v in obs.items()}
        d = None
        if ch.perfect:  # exactly the step of a policy without channel options
            out = self.policy.step(o, self.h, self.starts)
        else:
            d = draw(ch, obs, self.policy.spec, self.policy.message_dim, self.generator)._replace(prev=self.prev)
            with use_channel(self.policy, ch):
                out = self.policy.step(o, self.h, self.starts, d)
        self.h, self.starts, self.last, self.draws = out.h, torch.zeros_like(self.starts), out, d
        self.prev = out.messages if ch.delay else None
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
        self,
        policy: TeamPolicy,
        num_envs: int,
        seed: int,
        episodes: int,
        record: StepRecorder,
        greedy: bool = False,
        channel: ChannelConfig | None = None,
    ) -> None:
        super().__init__(policy, num_envs, seed, greedy, channel)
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
    channel: ChannelConfig | None = None,
) -> EpisodeStats:
    """Play ``episodes`` fresh episodes on ``env`` (reset with ``seed``); the policy is left unchanged.

    ``record``: every evaluated step is also handed to it (``RecordingController``), for analyses;
    ``channel``: the channel the team talks over (None: the perfect one).
    """
    was_training = policy.training
    policy.eval()
    try:
        if record is None:
            ctrl = PolicyController(policy, env.num_envs, seed, greedy, channel)
        else:
            ctrl = RecordingController(policy, env.num_envs, seed, episodes, record, greedy, channel)
        return run_episodes(env, ctrl, episodes, seed)
    finally:
        policy.train(was_training)


class _Tap:
    """A controller proxy that keeps, after every ``act``, copy 0's messages [N, M] or attention weights [N, N]."""

    def __init__(self, ctrl: PolicyController) -> None:
        self.ctrl, self.num_envs = ctrl, ctrl.num_envs
        self.rows: list[np.ndarray] = []

    def reset(self, idx: np.ndarray) -> None:
        self.ctrl.reset(idx)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        actions = self.ctrl.act(obs)
        out, policy = self.ctrl.last, self.ctrl.policy
        assert out is not None
        if isinstance(policy.comm, AttentionComm):
            hear = None if self.ctrl.draws is None else self.ctrl.draws.hear
            values = policy.comm.weights(out.h, out.messages, hear)[0]
        else:
            values = out.messages[0]
        self.rows.append(values.numpy())
        return actions


def message_strips(env: BatchedEnv, ctrl: PolicyController, seed: int) -> tuple[list[GridFrame], list[np.ndarray]]:
    """One episode's frames and, per frame, what each agent sent then: messages [N, M] (attention: the weights
    [N, N] it gave each sender, from the sent messages; the final frame, where nobody acts, is blank)."""
    from teamgail.envs.render import record_episode

    tap = _Tap(ctrl)
    frames = record_episode(env, tap, seed=seed)
    rows = tap.rows[: len(frames) - 1]
    return frames, [*rows, np.zeros_like(rows[0])]
