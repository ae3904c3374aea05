"""The thesis' discrete communication channel for baselines: a Discrete(V) comm action added to every agent.

Thesis §5.2 (the ``rl`` and ``comm-lfd`` baselines) and ENVS.md §6.4: every agent also emits a
symbol in ``0..V-1`` (V = 26); at the next step each agent observes every other agent's symbol
one-hot, in canonical order, appended to its own flat observation. At an episode start nothing
has been said yet, so the received block is all zeros (unlike the reference wrapper, whose
index 0 was indistinguishable from "no message").

So that policies need no second head, the joint action of an agent is the product
``a' = a_env · V + symbol`` (``Discrete(n_actions · V)``); ``split_actions`` inverts it.
``with_discrete_comm`` picks the wrapper: ``DiscreteComm`` shares the array state of teamgail's
own envs (checkpointable, bit-identical resume); ``StepDiscreteComm`` wraps any env through its
public ``reset``/``step`` (user PettingZoo envs), with the same observations and rewards.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NoReturn, TypeVar

import numpy as np

from teamgail.envs.base import BatchedEnv, GridFrame, Obs, StepResult
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

if TYPE_CHECKING:
    import torch

VOCAB = 26
A = TypeVar("A", np.ndarray, "torch.Tensor")


def split_actions(actions: A, vocab: int = VOCAB) -> tuple[A, A]:
    """Product actions [..., N] -> (env actions [..., N], symbols [..., N]); numpy arrays or torch tensors."""
    return actions // vocab, actions % vocab


def with_discrete_comm(env: BatchedEnv, vocab: int = VOCAB) -> BatchedEnv:
    """``env`` with the Discrete(V) comm action: ``DiscreteComm`` on array-state envs, else ``StepDiscreteComm``."""
    return DiscreteComm(env, vocab) if env.restorable else StepDiscreteComm(env, vocab)


def comm_spec(inner: TeamSpec, vocab: int) -> TeamSpec:
    """``inner`` with each action space ``n_actions × V`` and (N-1)·V received bits after each flat obs."""
    extra = (inner.n_agents - 1) * vocab
    classes = tuple(
        # The received block is appended after the inner flat encoding (documented in docs/datasets.md).
        dataclasses.replace(c, n_actions=c.n_actions * vocab, extra_obs=c.extra_obs + extra)
        for c in inner.classes
    )
    return TeamSpec(inner.env_id + "+comm", classes, inner.grid_size, inner.max_steps)


class _Heard:
    """Appends what every agent heard (the others' last symbols one-hot, canonical order) to its observation."""

    def __init__(self, spec: TeamSpec, n_agents: int, vocab: int) -> None:
        self.spec, self.vocab = spec, vocab
        # others[i]: the canonical indices j != i whose symbols agent i receives, in order.
        others = [[j for j in range(n_agents) if j != i] for i in range(n_agents)]
        self.others = np.array(others, dtype=np.int64).reshape(n_agents, -1)

    def __call__(self, inner: Obs, comm: np.ndarray) -> Obs:
        """inner {class: [n, N_c, O_c]}, comm int [n, N] (-1 = silent) -> {class: [n, N_c, O_c + (N-1)·V]}."""
        heard = comm[:, self.others]  # [n, N, N-1]
        onehot = (heard[..., None] == np.arange(self.vocab)).astype(np.float32)  # silent (-1) -> zeros
        onehot = onehot.reshape(comm.shape[0], comm.shape[1], self.others.shape[1] * self.vocab)  # n may be 0
        return {
            c.name: np.concatenate([inner[c.name], onehot[:, self.spec.class_slices[c.name]]], axis=-1)
            for c in self.spec.classes
        }


class DiscreteComm(BatchedEnv):
    """Wraps a batched env: each agent's action space becomes ``n_actions × V``, its obs gains (N-1)·V one-hot bits.

    The wrapper shares the inner env's state dict (plus ``comm [E, N]``, -1 = silent) so the base
    class's auto-reset and ``get_state``/``set_state`` cover both.
    """

    def __init__(self, inner: BatchedEnv, vocab: int = VOCAB) -> None:
        super().__init__(inner.num_envs)
        self.inner, self.vocab = inner, vocab
        self.spec = comm_spec(inner.spec, vocab)
        self._heard = _Heard(self.spec, inner.spec.n_agents, vocab)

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
        comm = self.state["comm"] if idx is None else self.state["comm"][idx]
        return self._heard(self.inner._observe(idx), comm)

    def frame(self, e: int = 0) -> GridFrame:
        return self.inner.frame(e)


class StepDiscreteComm(BatchedEnv):
    """The same channel over any env's public ``reset``/``step`` (an env whose state is not teamgail's arrays).

    Its own state is only ``comm [E, N]``; like the env it wraps, it cannot be restored from a checkpoint.
    """

    restorable = False

    def __init__(self, inner: BatchedEnv, vocab: int = VOCAB) -> None:
        self.inner, self.vocab = inner, vocab  # before super().__init__, which sets keep_final_frames
        super().__init__(inner.num_envs)
        self.rng = inner.rng
        self.spec = comm_spec(inner.spec, vocab)
        self._heard = _Heard(self.spec, inner.spec.n_agents, vocab)

    @property
    def keep_final_frames(self) -> bool:
        """Passed through to the wrapped env, which draws the frames."""
        return self.inner.keep_final_frames

    @keep_final_frames.setter
    def keep_final_frames(self, value: bool) -> None:
        self.inner.keep_final_frames = value

    @property
    def final_frames(self) -> dict:
        """The wrapped env's frames of the copies that finished in the last ``step``."""
        return self.inner.final_frames

    @final_frames.setter
    def final_frames(self, value: dict) -> None:
        self.inner.final_frames = value

    def reset(self, seed: int | None = None) -> Obs:
        """Reset the wrapped env and silence every channel."""
        obs = self.inner.reset(seed)
        self.rng = self.inner.rng
        self.state = {"comm": np.full((self.num_envs, self.inner.spec.n_agents), -1, dtype=np.int64)}
        return self._heard(obs, self.state["comm"])

    def step(self, actions: np.ndarray) -> StepResult:
        """Step with product actions [E, N]; a finished copy's final obs hears its last symbols, its next obs none."""
        env_actions, symbols = split_actions(self._checked(actions), self.vocab)
        res = self.inner.step(env_actions)
        comm = symbols.astype(np.int64)
        final_obs = self._heard(res.final_obs, comm[res.done_idx])
        comm[res.done_idx] = -1  # a new episode starts silent
        self.state = {"comm": comm}
        return res._replace(obs=self._heard(res.obs, comm), final_obs=final_obs)

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Not possible: the wrapped env's state cannot be written back."""
        raise TeamGailError(f"{self.spec.env_id} wraps an env whose state teamgail cannot restore; reset() it instead.")

    def _no_array_state(self, *args: object) -> NoReturn:
        raise TeamGailError("StepDiscreteComm has no array state; use reset() and step().")

    # The array-state hooks of BatchedEnv: this wrapper works through the wrapped env's reset/step instead.
    _init_state = _transition = _observe = _no_array_state  # type: ignore[assignment]

    def frame(self, e: int = 0) -> GridFrame:
        """The wrapped env's frame of copy e."""
        return self.inner.frame(e)

    def close(self) -> None:
        """Close the wrapped env (its worker processes, if any)."""
        close = getattr(self.inner, "close", None)
        if close is not None:
            close()
