"""Checkpointable samplers: random team transitions (discriminator) and carried-state demo segments (BC, thesis §4.4).

- ``TransitionSampler``: batches of whole-team transitions (o, a) drawn without replacement from a
  pool by walking shuffled permutations (a fresh one when a pass is used up). The expert side of
  the discriminator samples demonstrations this way, the policy side a rollout (DESIGN step 3).
- ``SegmentSampler``: demonstrations as B parallel *lanes*; each lane plays whole episodes one
  after another (episodes dealt from a shuffled queue) and every batch is the next L steps of every
  lane, ``[L, B]`` time-major like PPO's segments. An episode start inside a segment is flagged in
  ``starts`` (the policy zeroes the GRU state there); across segments the lane's final GRU state is
  carried, detached (truncated BPTT, thesis §4.1/§4.4, DESIGN "BC"), through ``carry``.

Both keep their full state (permutation, positions, carried hidden states, generator) in
``state_dict`` as tensors and ints, so a resumed run draws exactly the batches an uninterrupted one would.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from teamgail.data.dataset import Demonstrations
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


class TeamBatch(NamedTuple):
    """A batch of whole-team transitions; ``disc(*batch)`` works since it is a (obs, actions) tuple."""

    obs: dict[str, Tensor]
    """{class: [B, N_c, O_c]} observations the actions were taken on."""
    actions: Tensor
    """long [B, N] joint actions in canonical agent order."""


class TransitionSampler:
    """Batches of transitions from a pool, each transition once per pass (shuffled passes, never a partial repeat)."""

    def __init__(self, obs: dict[str, Tensor], actions: Tensor, generator: torch.Generator) -> None:
        """obs {class: [..., N_c, O_c]}, actions long [..., N] (any lead dims, flattened into the pool)."""
        n_agents = actions.shape[-1]
        self.actions = actions.reshape(-1, n_agents)
        self.obs = {k: v.reshape(-1, *v.shape[-2:]) for k, v in obs.items()}
        self.size = int(self.actions.shape[0])
        if self.size == 0:
            raise TeamGailError("a transition sampler needs at least one transition; the pool is empty.")
        for k, v in self.obs.items():
            if v.shape[0] != self.size:
                raise TeamGailError(f"observations of class {k!r} hold {v.shape[0]} transitions, actions {self.size}.")
        self.generator = generator
        self.perm = torch.randperm(self.size, generator=generator)
        self.pos = 0

    def __call__(self, batch: int) -> TeamBatch:
        """The next ``batch`` transitions: obs {class: [batch, N_c, O_c]}, actions long [batch, N]."""
        parts, need = [], batch
        while need > 0:
            if self.pos >= self.size:
                self.perm, self.pos = torch.randperm(self.size, generator=self.generator), 0
            take = self.perm[self.pos : self.pos + need]
            self.pos += int(take.numel())
            parts.append(take)
            need -= int(take.numel())
        idx = torch.cat(parts)
        return TeamBatch({k: v[idx] for k, v in self.obs.items()}, self.actions[idx])

    def state_dict(self) -> dict[str, Any]:
        """Permutation, position and generator state (tensors and ints only)."""
        return {"perm": self.perm.clone(), "pos": self.pos, "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict`` of a sampler over the same pool."""
        if int(state["perm"].numel()) != self.size:
            raise TeamGailError(f"sampler state is for a pool of {state['perm'].numel()} transitions, not {self.size}.")
        self.perm, self.pos = state["perm"].clone(), int(state["pos"])
        self.generator.set_state(state["generator"])


def demo_tensors(demos: Demonstrations, spec: TeamSpec) -> tuple[dict[str, Tensor], Tensor]:
    """Demos as tensors: obs {class: float32 [T, N_c, O_c]}, actions long [T, N] (checked against ``spec``)."""
    obs = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in demos.class_obs(spec).items()}
    return obs, torch.from_numpy(demos.joint_actions())


def demo_sampler(demos: Demonstrations, spec: TeamSpec, generator: torch.Generator) -> TransitionSampler:
    """The expert side of the discriminator: random demonstrated team transitions."""
    return TransitionSampler(*demo_tensors(demos, spec), generator)


class DemoSegments(NamedTuple):
    """B demo segments of L whole-team steps, time-major (the layout of PPO's ``Minibatch``)."""

    obs: dict[str, Tensor]
    """{class: [L, B, N_c, O_c]}."""
    actions: Tensor
    """long [L, B, N] demonstrated actions."""
    starts: Tensor
    """bool [L, B]: the step is the first of an episode (the GRU state is zeroed there)."""
    h0: Tensor
    """[B, N, H] carried, detached GRU states of the lanes at the segment start."""
    steps: Tensor
    """long [L, B] indices of the steps into the demonstrations (for tests and diagnostics)."""


class SegmentSampler:
    """B lanes walking whole demo episodes; ``sample`` gives their next L steps, ``carry`` stores their GRU states."""

    def __init__(
        self,
        obs: dict[str, Tensor],
        actions: Tensor,
        episode_starts: np.ndarray,
        episode_lengths: np.ndarray,
        segment_length: int,
        batch: int,
        hidden: int,
        generator: torch.Generator,
    ) -> None:
        """obs {class: [T, N_c, O_c]}, actions long [T, N]; episode k is steps [starts[k], starts[k] + lengths[k])."""
        if segment_length < 1 or batch < 1 or hidden < 1:
            raise TeamGailError("a segment sampler needs positive segment_length, batch and hidden sizes.")
        self.obs, self.actions = obs, actions
        self.ep_start = np.asarray(episode_starts, dtype=np.int64)
        self.ep_len = np.asarray(episode_lengths, dtype=np.int64)
        if self.ep_start.size == 0 or int(self.ep_len.sum()) != actions.shape[0]:
            raise TeamGailError("the episodes given to the segment sampler do not tile its steps.")
        self.length, self.batch = segment_length, batch
        self.generator = generator
        self.queue = torch.randperm(self.ep_start.size, generator=generator)  # the order episodes are dealt in
        self.queue_pos = 0
        self.lane_ep = np.full(batch, -1, dtype=np.int64)  # current episode of each lane (-1: none yet)
        self.lane_pos = np.zeros(batch, dtype=np.int64)  # steps of it already played
        self.h = torch.zeros(batch, actions.shape[1], hidden)

    @property
    def num_steps(self) -> int:
        """T, demonstrated transitions."""
        return int(self.actions.shape[0])

    @property
    def batches_per_epoch(self) -> int:
        """Batches that play about T steps (one pass over the demonstrations)."""
        return math.ceil(self.num_steps / (self.length * self.batch))

    def _next_episode(self) -> int:
        if self.queue_pos >= self.queue.numel():
            self.queue, self.queue_pos = torch.randperm(self.ep_start.size, generator=self.generator), 0
        self.queue_pos += 1
        return int(self.queue[self.queue_pos - 1])

    def sample(self) -> DemoSegments:
        """The lanes' next L steps; h0 are the states given to the last ``carry`` (zeros at first)."""
        L, B = self.length, self.batch
        idx = np.empty((L, B), dtype=np.int64)
        starts = np.zeros((L, B), dtype=bool)
        for b in range(B):
            t = 0
            while t < L:
                ep = self.lane_ep[b]
                if ep < 0 or self.lane_pos[b] >= self.ep_len[ep]:
                    ep = self.lane_ep[b] = self._next_episode()
                    self.lane_pos[b] = 0
                pos = int(self.lane_pos[b])
                starts[t, b] = pos == 0
                take = min(L - t, int(self.ep_len[ep]) - pos)
                idx[t : t + take, b] = self.ep_start[ep] + pos + np.arange(take)
                self.lane_pos[b] += take
                t += take
        steps = torch.from_numpy(idx)
        return DemoSegments(
            obs={k: v[steps] for k, v in self.obs.items()},
            actions=self.actions[steps],
            starts=torch.from_numpy(starts),
            h0=self.h,
            steps=steps,
        )

    def carry(self, h_last: Tensor) -> None:
        """Store the lanes' GRU states [B, N, H] after the last sampled segment (detached: truncated BPTT)."""
        if h_last.shape != self.h.shape:
            raise TeamGailError(f"carried GRU states have shape {list(h_last.shape)}, expected {list(self.h.shape)}.")
        self.h = h_last.detach().clone()

    def state_dict(self) -> dict[str, Any]:
        """Queue, lane positions, carried states and generator state (tensors and ints only)."""
        return {
            "queue": self.queue.clone(),
            "queue_pos": self.queue_pos,
            "lane_ep": torch.from_numpy(self.lane_ep.copy()),
            "lane_pos": torch.from_numpy(self.lane_pos.copy()),
            "h": self.h.clone(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict`` of a sampler over the same demonstrations and sizes."""
        if state["h"].shape != self.h.shape or int(state["queue"].numel()) != self.ep_start.size:
            raise TeamGailError("segment sampler state does not match these demonstrations or batch sizes.")
        self.queue, self.queue_pos = state["queue"].clone(), int(state["queue_pos"])
        self.lane_ep = state["lane_ep"].numpy().copy()
        self.lane_pos = state["lane_pos"].numpy().copy()
        self.h = state["h"].clone()
        self.generator.set_state(state["generator"])


def segment_sampler(
    demos: Demonstrations, spec: TeamSpec, segment_length: int, batch: int, hidden: int, generator: torch.Generator
) -> SegmentSampler:
    """A ``SegmentSampler`` over demonstrations checked against ``spec`` (B = ``batch`` lanes, GRU width ``hidden``)."""
    obs, actions = demo_tensors(demos, spec)
    return SegmentSampler(
        obs, actions, demos.episode_starts, demos.episode_lengths, segment_length, batch, hidden, generator
    )
