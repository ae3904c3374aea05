"""Relay: a tiny batched test env that is solvable only with communication (a speaker sees a symbol, listeners act).

Each episode draws a symbol s in {0..K-1}. The ``speaker`` observes it (one-hot, after the usual
2 ``pos`` entries, which are 0); its actions (2) do nothing. The ``listener`` agents are blind
(they observe ``pos`` = 0 only) and must output s. Every agent gets the team reward: the fraction
of listeners that chose s. Without a channel a listener's best is chance (1/K); with one it is 1.
Episodes last ``horizon`` steps and then terminate (or, with ``truncate``, hit the time limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.errors import TeamGailError
from teamgail.spaces import AgentClass, TeamSpec


@dataclass(frozen=True)
class RelayConfig:
    """One Relay setting."""

    n_listeners: int = 1
    """Blind agents that must output the symbol."""
    n_symbols: int = 2
    """K, size of the symbol set (and of the listeners' action space)."""
    horizon: int = 1
    """Steps per episode (the symbol stays fixed within an episode)."""
    truncate: bool = False
    """End episodes by the time limit (truncation, bootstrapped) instead of termination."""


class Relay(BatchedEnv):
    """E copies of Relay; state: ``symbol [E]``, ``t [E]``."""

    def __init__(self, config: RelayConfig, num_envs: int = 1, seed: int | None = None, env_id: str = "relay") -> None:
        super().__init__(num_envs, seed)
        if config.n_listeners < 1 or config.n_symbols < 2 or config.horizon < 1:
            raise TeamGailError("Relay needs n_listeners >= 1, n_symbols >= 2 and horizon >= 1.")
        self.config = config
        channels = tuple(f"symbol_{k}" for k in range(config.n_symbols))
        speaker = AgentClass("speaker", 1, 2, 0, channels)
        listener = AgentClass("listener", config.n_listeners, config.n_symbols, None)
        # grid_size 0: not a grid world. An episode reaching the horizon terminates unless ``truncate``.
        self.spec = TeamSpec(env_id, (speaker, listener), 0, config.horizon)

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        return {
            "symbol": self.rng.integers(0, self.config.n_symbols, size=n),
            "t": np.zeros(n, dtype=np.int64),
        }

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.state
        correct = (actions[:, 1:] == s["symbol"][:, None]).mean(axis=1).astype(np.float32)  # [E]
        reward = np.repeat(correct[:, None], self.spec.n_agents, axis=1)
        terminated = np.zeros_like(s["t"], dtype=bool) if self.config.truncate else s["t"] >= self.config.horizon
        return reward, terminated

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        symbol = self.state["symbol"] if idx is None else self.state["symbol"][idx]
        n, k = symbol.shape[0], self.config.n_symbols
        speaker = np.zeros((n, 1, 2 + k), dtype=np.float32)
        speaker[np.arange(n), 0, 2 + symbol] = 1.0
        listener = np.zeros((n, self.config.n_listeners, 2), dtype=np.float32)
        return {"speaker": speaker, "listener": listener}

    def frame(self, e: int = 0) -> GridFrame:
        agents = [(name, 0, 0) for name in self.spec.agent_class]
        return GridFrame(0, agents, {}, int(self.state["t"][e]))


def make_relay(num_envs: int = 1, seed: int | None = None, **config: int | bool) -> Relay:
    """E copies of Relay with ``RelayConfig`` fields from ``config``."""
    return Relay(RelayConfig(**config), num_envs=num_envs, seed=seed)  # type: ignore[arg-type]
