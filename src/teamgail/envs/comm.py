"""The thesis' discrete communication channel for baselines: a Discrete(V) comm action added to every agent.

Thesis §5.2 (the ``rl`` and ``comm-lfd`` baselines) and ENVS.md §6.4: every agent also emits a
symbol in ``0..V-1`` (V = 26); at the next step each agent observes every other agent's symbol
one-hot, in canonical order, appended to its own flat observation. At an episode start nothing
has been said yet, so the received block is all zeros (unlike the reference wrapper, whose
index 0 was indistinguishable from "no message").

So that policies need no second head, the joint action of an agent is the product
``a' = a_env · V + symbol`` (``Discrete(n_actions · V)``); ``split_actions`` inverts it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.spaces import TeamSpec

VOCAB = 26


def split_actions(actions: np.ndarray, vocab: int = VOCAB) -> tuple[np.ndarray, np.ndarray]:
    """Product actions [..., N] -> (env actions [..., N], symbols [..., N])."""
    return actions // vocab, actions % vocab


class DiscreteComm(BatchedEnv):
    """Wraps a batched env: each agent's action space becomes ``n_actions × V``, its obs gains (N-1)·V one-hot bits.

    The wrapper shares the inner env's state dict (plus ``comm [E, N]``, -1 = silent) so the base
    class's auto-reset and ``get_state``/``set_state`` cover both.
    """

    def __init__(self, inner: BatchedEnv, vocab: int = VOCAB) -> None:
        super().__init__(inner.num_envs)
        self.inner, self.vocab = inner, vocab
        extra = (inner.spec.n_agents - 1) * vocab
        classes = tuple(
            # The received block is appended after the inner flat encoding (documented in docs/datasets.md).
            dataclasses.replace(c, n_actions=c.n_actions * vocab, extra_obs=c.extra_obs + extra)
            for c in inner.spec.classes
        )
        self.spec = TeamSpec(inner.spec.env_id + "+comm", classes, inner.spec.grid_size, inner.spec.max_steps)
        n = inner.spec.n_agents
        # others[i]: the canonical indices j != i whose symbols agent i receives, in order.
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, -1)

    def reset(self, seed: int | None = None) -> Obs:
        """Reset the inner env (same generator) and silence every channel."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.inner.rng = self.rng
        self.state = self._init_state(self.num_envs)
        self.inner.state = self.state
        return self._observe()

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Replace the shared state (inner keys plus ``comm``)."""
        super().set_state(state)
        self.inner.state = self.state

    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        state = self.inner._init_state(n)
        state["comm"] = np.full((n, self.inner.spec.n_agents), -1, dtype=np.int64)
        return state

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        env_actions, symbols = split_actions(actions, self.vocab)
        reward, terminated = self.inner._transition(env_actions)
        self.state["comm"] = symbols
        return reward, terminated

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        inner = self.inner._observe(idx)
        comm = self.state["comm"] if idx is None else self.state["comm"][idx]
        heard = comm[:, self._others]  # [n, N, N-1]
        onehot = (heard[..., None] == np.arange(self.vocab)).astype(np.float32)  # silent (-1) -> zeros
        onehot = onehot.reshape(comm.shape[0], comm.shape[1], -1)
        return {
            c.name: np.concatenate([inner[c.name], onehot[:, self.spec.class_slices[c.name]]], axis=-1)
            for c in self.spec.classes
        }

    def frame(self, e: int = 0) -> GridFrame:
        return self.inner.frame(e)
