"""Run a team controller over batched copies for a fixed number of episodes and summarise lengths and returns."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teamgail.envs.base import BatchedEnv
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.spaces import TeamSpec


@dataclass(frozen=True)
class EpisodeStats:
    """Finished episodes of one evaluation, in the order they finished."""

    lengths: np.ndarray
    """int64 [M]: steps per episode (the thesis' metric, capped episodes included)."""
    success: np.ndarray
    """bool [M]: whether each episode terminated rather than being truncated at the horizon."""
    returns: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """float64 [M, N]: each agent's undiscounted sum of the env's own reward over each episode (canonical order)."""

    @property
    def episodes(self) -> int:
        """Number of episodes M."""
        return int(self.lengths.size)

    @property
    def mean(self) -> float:
        """Mean episode length."""
        return float(self.lengths.mean())

    @property
    def std(self) -> float:
        """Across-episode standard deviation of the length (population form, as Table 2 reports it)."""
        return float(self.lengths.std())

    @property
    def sem(self) -> float:
        """Standard error of the mean length (sample std / sqrt(M))."""
        if self.episodes < 2:
            return float("nan")
        return float(self.lengths.std(ddof=1) / np.sqrt(self.episodes))

    @property
    def team_return(self) -> np.ndarray:
        """float64 [M]: each episode's team return, the sum of its agents' returns."""
        return self.returns.sum(axis=1) if self.returns.size else np.full(self.episodes, np.nan)

    @property
    def mean_return(self) -> float:
        """Mean team return per episode (NaN when no returns were recorded)."""
        return float(self.team_return.mean())

    @property
    def agent_returns(self) -> np.ndarray:
        """float64 [N]: each agent's mean return per episode."""
        return self.returns.mean(axis=0)

    @property
    def success_rate(self) -> float:
        """Fraction of episodes that terminated before the horizon."""
        return float(self.success.mean())

    def __str__(self) -> str:
        return (
            f"{self.mean:.3f} ± {self.std:.3f} (sem {self.sem:.3f}, {self.episodes} episodes, "
            f"success {self.success_rate:.3f})"
        )


def episode_quota(episodes: int, num_envs: int) -> np.ndarray:
    """Episodes each copy runs, as even as possible: int [E] summing to ``episodes``."""
    base, extra = divmod(episodes, num_envs)
    return base + (np.arange(num_envs) < extra)


def run_episodes(
    env: BatchedEnv, controller: TeamController, episodes: int, seed: int, progress: bool = False
) -> EpisodeStats:
    """Run the control loop until ``episodes`` fresh episodes have finished.

    Each copy runs a fixed quota of consecutive episodes from ``env.reset(seed)`` (``episode_quota``)
    and whatever it plays after its quota is discarded. Taking "the first M episodes to finish" instead
    would favour short episodes, because long ones are still running when the count is reached.
    """
    if episodes < 1:
        raise TeamGailError(f"episodes must be at least 1, got {episodes}.")
    if controller.num_envs != env.num_envs:
        raise TeamGailError(f"controller has {controller.num_envs} copies but the env has {env.num_envs}.")
    quota = episode_quota(episodes, env.num_envs)
    done_count = np.zeros(env.num_envs, dtype=np.int64)
    lengths: list[np.ndarray] = []
    success: list[np.ndarray] = []
    returns: list[np.ndarray] = []
    running = np.zeros((env.num_envs, env.spec.n_agents))  # each copy's return so far in its episode
    bar = None
    if progress:
        from teamgail.progress import progress_bar

        bar = progress_bar(episodes, env.spec.env_id, "ep")
    obs = env.reset(seed)
    controller.reset(np.arange(env.num_envs))
    while (done_count < quota).any():
        res = env.step(controller.act(obs))
        controller.reset(res.done_idx)
        obs = res.obs
        running += res.reward
        keep = done_count[res.done_idx] < quota[res.done_idx]
        done_count[res.done_idx] += 1
        lengths.append(res.episode_length[keep])
        success.append(res.success[keep])
        returns.append(running[res.done_idx][keep])
        running[res.done_idx] = 0.0
        if bar is not None:
            bar.update(int(keep.sum()))
    if bar is not None:
        bar.close()
    return EpisodeStats(
        np.concatenate(lengths).astype(np.int64), np.concatenate(success).astype(bool), np.concatenate(returns)
    )


def evaluate_expert(
    env_id: str,
    episodes: int,
    seed: int,
    num_envs: int = 64,
    progress: bool = False,
    factory: Callable[[TeamSpec, int, np.random.Generator], TeamController] | None = None,
) -> EpisodeStats:
    """Episode statistics of the expert of ``env_id`` (or ``factory``'s controller) over ``episodes`` episodes."""
    from teamgail.experts.registry import expert_factory

    num_envs = max(1, min(num_envs, episodes))
    env = make_env(env_id, num_envs, seed)
    # The controller's stream is independent of the env's: both derive from ``seed``.
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    controller = (factory or expert_factory(env_id))(env.spec, num_envs, rng)
    return run_episodes(env, controller, episodes, seed, progress)
