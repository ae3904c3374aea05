"""RecordingController: exactly the evaluated episodes' steps are recorded, each under its own episode id."""

from __future__ import annotations

import numpy as np
import torch

from teamgail.experiment.build import build_env, build_policy
from teamgail.experiment.config import TrainConfig, resolve
from teamgail.experiment.evaluate import PolicyController, RecordingController
from teamgail.experts.evaluate import run_episodes

torch.set_num_threads(1)


def test_the_recorded_steps_are_those_of_the_evaluated_episodes() -> None:
    cfg = resolve(TrainConfig(env="pcp-5x5", method="ours"))
    env = build_env(cfg, 4, 0)
    policy = build_policy(cfg, env, torch.Generator().manual_seed(0))
    episodes: list[np.ndarray] = []
    shapes: set[tuple[int, ...]] = set()

    def record(obs, actions, out, episode, rows):  # type: ignore[no-untyped-def]
        assert actions.shape == (4, env.spec.n_agents) and episode.shape == (4,)
        shapes.add(tuple(out.messages.shape))
        episodes.append(episode[rows])

    stats = run_episodes(env, RecordingController(policy, 4, 7, 10, record), 10, seed=3)
    ids = np.concatenate(episodes)
    # 10 episodes over 4 copies (quotas 3, 3, 2, 2): each evaluated episode's steps, no step beyond them.
    assert len(np.unique(ids)) == 10 and ids.size == stats.lengths.sum()
    assert sorted(np.bincount(ids)[np.unique(ids)]) == sorted(stats.lengths.tolist())
    assert shapes == {(4, env.spec.n_agents, policy.message_dim)}
    # Recording changes nothing about the play: the same seeds give the same episodes without it.
    plain = run_episodes(env, PolicyController(policy, 4, 7), 10, seed=3)
    assert np.array_equal(plain.lengths, stats.lengths)
