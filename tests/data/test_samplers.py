"""Samplers: transition passes, whole-episode lanes, carried GRU states equal a full unroll, exact state round trips."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from teamgail.data.collect import collect_demonstrations
from teamgail.data.samplers import SegmentSampler, TransitionSampler, demo_sampler, segment_sampler
from teamgail.errors import TeamGailError
from teamgail.nn.policy import TeamPolicy
from teamgail.spaces import AgentClass, TeamSpec

torch.set_num_threads(1)

LENGTHS = np.array([3, 5, 1, 7, 2, 4, 6], dtype=np.int64)


def _spec() -> TeamSpec:
    """2 sighted agents (O = 3, 3 actions) + 1 blind agent (O = 2, 4 actions)."""
    return TeamSpec("toy", (AgentClass("a", 2, 3, 0, ("x",)), AgentClass("b", 1, 4, None)), 0, 10)


def _pool(spec: TeamSpec, t: int, seed: int = 0) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """obs {class: [T, N_c, O_c]} whose first entry holds the step index, random valid actions [T, N]."""
    g = torch.Generator().manual_seed(seed)
    obs = {c.name: torch.randn(t, c.count, c.obs_dim, generator=g) for c in spec.classes}
    for v in obs.values():
        v[..., 0] = torch.arange(t, dtype=torch.float32)[:, None]
    actions = (torch.rand(t, spec.n_agents, generator=g) * torch.as_tensor(spec.n_actions)).long()
    return obs, actions


def _segments(spec: TeamSpec, length: int = 4, batch: int = 2, hidden: int = 8, seed: int = 0) -> SegmentSampler:
    obs, actions = _pool(spec, int(LENGTHS.sum()))
    starts = np.concatenate([[0], np.cumsum(LENGTHS)[:-1]])
    return SegmentSampler(obs, actions, starts, LENGTHS, length, batch, hidden, torch.Generator().manual_seed(seed))


def test_transition_sampler_visits_each_transition_once_per_pass() -> None:
    spec = _spec()
    obs, actions = _pool(spec, 10)
    s = TransitionSampler(obs, actions, torch.Generator().manual_seed(0))
    seen = []
    for _ in range(2):
        b = s(5)
        assert b.obs["a"].shape == (5, 2, 3) and b.obs["b"].shape == (5, 1, 2) and b.actions.shape == (5, 3)
        idx = b.obs["b"][:, 0, 0].long()
        assert torch.equal(b.actions, actions[idx]) and torch.equal(b.obs["a"], obs["a"][idx])
        seen.append(idx)
    assert sorted(torch.cat(seen).tolist()) == list(range(10))
    # A batch crossing the end of a pass finishes it, then starts a fresh permutation.
    b = s(13)
    assert len(set(b.obs["b"][:10, 0, 0].long().tolist())) == 10


def test_a_rollout_shaped_pool_flattens_time_and_copies() -> None:
    spec = _spec()
    obs, actions = _pool(spec, 12)
    buf = type("Buf", (), {"obs": {k: v.reshape(4, 3, *v.shape[1:]) for k, v in obs.items()}})()
    buf.actions = actions.reshape(4, 3, -1)
    b = TransitionSampler(buf.obs, buf.actions, torch.Generator().manual_seed(1))(12)
    idx = b.obs["a"][:, 0, 0].long()
    assert sorted(idx.tolist()) == list(range(12)) and torch.equal(b.actions, actions[idx])
    with pytest.raises(TeamGailError, match="empty"):
        TransitionSampler({"a": torch.zeros(0, 2, 3)}, torch.zeros(0, 3, dtype=torch.long), torch.Generator())


def test_transition_sampler_state_round_trip() -> None:
    spec = _spec()
    obs, actions = _pool(spec, 30)
    a = TransitionSampler(obs, actions, torch.Generator().manual_seed(0))
    a(7)
    state = a.state_dict()
    want = [a(11).actions for _ in range(4)]  # crosses pass boundaries: the generator state matters too
    b = TransitionSampler(obs, actions, torch.Generator().manual_seed(99))
    b.load_state_dict(state)
    assert all(torch.equal(w, b(11).actions) for w in want)


def _lane_streams(s: SegmentSampler, batches: int) -> tuple[np.ndarray, np.ndarray]:
    steps, starts = zip(*[(seg.steps.numpy(), seg.starts.numpy()) for seg in (s.sample() for _ in range(batches))])
    return np.concatenate(steps).T, np.concatenate(starts).T  # [B, batches·L] per lane


def test_segment_lanes_play_whole_episodes_in_order() -> None:
    s = _segments(_spec(), length=4, batch=2)
    steps, starts = _lane_streams(s, 10)
    ep_of = np.repeat(np.arange(LENGTHS.size), LENGTHS)
    first = np.concatenate([[0], np.cumsum(LENGTHS)[:-1]])
    dealt = []
    for lane_steps, lane_starts in zip(steps, starts):
        # Starts are flagged exactly where a lane begins an episode, and each episode is played whole, in order.
        assert np.array_equal(lane_starts, np.isin(lane_steps, first))
        chunks = np.split(lane_steps, np.flatnonzero(lane_starts)[1:])
        for k, chunk in enumerate(chunks):
            ep = ep_of[chunk[0]]
            assert chunk[0] == first[ep] and np.array_equal(chunk, np.arange(chunk[0], chunk[0] + chunk.size))
            assert chunk.size == LENGTHS[ep] or k == len(chunks) - 1  # only the lane's current episode is partial
            dealt.append(ep)
    # The queue deals every episode once per pass (a permutation) before reshuffling: counts differ by ≤ 1.
    counts = np.bincount(dealt, minlength=LENGTHS.size)
    assert counts.min() >= 2 and counts.max() - counts.min() <= 1
    assert s.batches_per_epoch == int(np.ceil(LENGTHS.sum() / 8))


@pytest.mark.parametrize("comm", ["concat", "attention"])
def test_carried_hidden_states_equal_a_full_unroll(comm: str) -> None:
    spec = _spec()
    policy = TeamPolicy(spec, hidden=8, comm=comm, generator=torch.Generator().manual_seed(3))
    s = _segments(spec, length=4, batch=3)
    logits, steps, starts = [], [], []
    with torch.no_grad():
        for _ in range(6):
            seg = s.sample()
            out = policy.unroll(seg.obs, seg.h0, seg.starts)
            s.carry(out.h_last)
            logits.append(out.logits)
            steps.append(seg.steps)
            starts.append(seg.starts)
        lg, st, sts = torch.cat(logits), torch.cat(steps), torch.cat(starts)  # [24, B, ...]
        full = policy.unroll({k: v[st] for k, v in s.obs.items()}, policy.initial_state(3), sts)
        assert torch.allclose(lg, full.logits, atol=1e-5)
        # The same as unrolling every episode alone from a zero state (the reset at episode starts works).
        for b in range(3):
            bounds = [*torch.nonzero(sts[:, b]).flatten().tolist(), len(st)]
            for lo, hi in itertools.pairwise(bounds):
                ep_obs = {k: v[st[lo:hi, b]][:, None] for k, v in s.obs.items()}
                alone = policy.unroll(ep_obs, policy.initial_state(1), (torch.arange(hi - lo) == 0)[:, None])
                assert torch.allclose(lg[lo:hi, b], alone.logits[:, 0], atol=1e-5)
        # Sensitivity: a mid-episode segment started from zeros instead of the carried state differs.
        mid = next(k for k in range(1, 6) if not starts[k][0, 0])
        seg_obs = {k: v[steps[mid]] for k, v in s.obs.items()}
        cold = policy.unroll(seg_obs, policy.initial_state(3), starts[mid])
        assert not torch.allclose(cold.logits[0, 0], logits[mid][0, 0], atol=1e-4)


def test_segment_sampler_state_round_trip() -> None:
    spec = _spec()
    a = _segments(spec, batch=2)
    a.sample()
    a.carry(torch.randn(2, 3, 8))
    state = a.state_dict()
    want = []
    for _ in range(8):
        seg = a.sample()
        want.append((seg.steps, seg.h0))
        a.carry(seg.h0 + 1.0)
    b = _segments(spec, batch=2, seed=42)
    b.load_state_dict(state)
    for steps, h0 in want:
        seg = b.sample()
        assert torch.equal(seg.steps, steps) and torch.equal(seg.h0, h0)
        b.carry(seg.h0 + 1.0)
    with pytest.raises(TeamGailError, match="does not match"):
        _segments(spec, batch=3).load_state_dict(state)


def test_samplers_over_real_demonstrations() -> None:
    demos = collect_demonstrations("pcp-5x5", 120, seed=0, num_envs=4)
    from teamgail.envs.registry import make_env

    spec = make_env("pcp-5x5").spec
    obs = demos.class_obs(spec)
    t = demo_sampler(demos, spec, torch.Generator().manual_seed(0))(demos.num_steps)
    assert t.actions.shape == (demos.num_steps, spec.n_agents)
    s = segment_sampler(demos, spec, 8, 4, 16, torch.Generator().manual_seed(0))
    seg = s.sample()
    idx = seg.steps.numpy()
    for name, v in obs.items():
        assert np.array_equal(seg.obs[name].numpy(), v[idx])
    assert np.array_equal(seg.actions.numpy(), demos.joint_actions()[idx])
    assert np.array_equal(seg.starts.numpy(), np.isin(idx, demos.episode_starts))
    assert seg.h0.shape == (4, spec.n_agents, 16)
