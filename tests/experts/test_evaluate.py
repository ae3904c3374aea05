"""run_episodes / evaluate_expert: exact episode counts, unbiased counting across copies, and the statistics."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.errors import TeamGailError
from teamgail.experts.base import RandomController
from teamgail.experts.evaluate import EpisodeStats, episode_quota, evaluate_expert, run_episodes
from teamgail.spaces import AgentClass, TeamSpec


class CoinLengthEnv(BatchedEnv):
    """Each episode lasts 1 or ``long`` steps with probability 1/2, whatever the actions (a counting fixture)."""

    def __init__(self, num_envs: int, seed: int | None = None, long: int = 9) -> None:
        super().__init__(num_envs, seed)
        self.long = long
        self.spec = TeamSpec("coin", (AgentClass("a", 1, 5, None),), 0, 100)

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        length = np.where(self.rng.random(n) < 0.5, 1, self.long)
        return {"t": np.zeros(n, dtype=np.int64), "length": length}

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(actions.shape, np.float32), self.state["t"] >= self.state["length"]

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        n = self.num_envs if idx is None else len(idx)
        return {"a": np.zeros((n, 1, 2), dtype=np.float32)}

    def frame(self, e: int = 0) -> GridFrame:
        return GridFrame(0, [])


def _run(num_envs: int, episodes: int, seed: int, long: int = 9) -> EpisodeStats:
    env = CoinLengthEnv(num_envs, long=long)
    return run_episodes(env, RandomController(env.spec, num_envs, np.random.default_rng(0)), episodes, seed)


def test_quota_even_and_exact() -> None:
    for episodes, e in ((10, 3), (2000, 64), (5, 8)):
        q = episode_quota(episodes, e)
        assert q.sum() == episodes and q.max() - q.min() <= 1


@pytest.mark.parametrize(("num_envs", "episodes"), [(1, 300), (7, 600), (64, 600), (64, 128)])
def test_exact_count_and_unbiased_mean(num_envs: int, episodes: int) -> None:
    stats = _run(num_envs, episodes, seed=3, long=31)
    assert stats.episodes == episodes
    assert set(np.unique(stats.lengths)) <= {1, 31}
    # Mean 16 if every episode counts once. Keeping whichever 128 episodes finish first across 64
    # copies would instead be dominated by the 1-step episodes (mean near 4).
    assert abs(stats.mean - 16.0) < 4 * stats.sem


def test_single_copy_keeps_the_episode_sequence() -> None:
    # With one copy the result is exactly the first M episodes of the env's own sequence.
    a = _run(1, 50, seed=9).lengths
    b = _run(1, 80, seed=9).lengths
    np.testing.assert_array_equal(a, b[:50])


def test_stats_properties() -> None:
    lengths = np.array([3, 5, 8, 8])
    s = EpisodeStats(lengths, np.array([True, True, False, True]))
    assert s.mean == pytest.approx(6.0)
    assert s.std == pytest.approx(np.std(lengths))
    assert s.sem == pytest.approx(np.std(lengths, ddof=1) / 2)
    assert s.success_rate == pytest.approx(0.75)
    assert "6.000" in str(s)


def test_errors() -> None:
    env = CoinLengthEnv(4)
    with pytest.raises(TeamGailError):
        run_episodes(env, RandomController(env.spec, 4, np.random.default_rng(0)), 0, 0)
    with pytest.raises(TeamGailError):
        run_episodes(env, RandomController(env.spec, 3, np.random.default_rng(0)), 10, 0)


def test_evaluate_expert_counts_and_progress(capsys: pytest.CaptureFixture[str]) -> None:
    stats = evaluate_expert("pp-5x5", 30, seed=0, num_envs=64, progress=True)
    assert stats.episodes == 30 and stats.success.dtype == bool and stats.lengths.dtype == np.int64
    assert (stats.lengths >= 1).all() and (stats.lengths <= 20).all()
    again = evaluate_expert("pp-5x5", 30, seed=0, num_envs=64)
    np.testing.assert_array_equal(stats.lengths, again.lengths)


class StepCountRewardEnv(CoinLengthEnv):
    """CoinLengthEnv whose one agent earns the step number t at each step, so an episode of L steps returns L(L+1)/2."""

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, terminated = super()._transition(actions)
        return self.state["t"][:, None].astype(np.float32), terminated


@pytest.mark.parametrize("num_envs", [1, 5])
def test_returns_are_each_episodes_own_reward_sum(num_envs: int) -> None:
    env = StepCountRewardEnv(num_envs, long=6)
    stats = run_episodes(env, RandomController(env.spec, num_envs, np.random.default_rng(0)), 40, seed=2)
    expected = stats.lengths * (stats.lengths + 1) / 2  # no reward leaks across episodes or copies
    assert stats.returns.shape == (40, 1)
    np.testing.assert_allclose(stats.returns[:, 0], expected)
    np.testing.assert_allclose(stats.team_return, expected)
    assert stats.mean_return == pytest.approx(expected.mean())
    np.testing.assert_allclose(stats.agent_returns, [expected.mean()])
