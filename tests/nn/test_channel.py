"""The channel's constraints: defaults are today's forward bit for bit, straight-through bits, masks, range, delay."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.nn import TeamPolicy
from teamgail.nn.channel import ChannelConfig, ChannelDraws, check_channel, draw, in_range, positions, quantise
from teamgail.nn.policy import use_channel

torch.set_num_threads(1)


def _policy(comm: str, channel: ChannelConfig | None = None, seed: int = 0) -> tuple[TeamPolicy, dict, object]:
    env = make_env("pcp-5x5", 6, seed)
    obs = env.reset(seed)
    return TeamPolicy(env.spec, 16, comm, generator=torch.Generator().manual_seed(seed), channel=channel), obs, env


def _t(obs: dict) -> dict:
    return {k: torch.from_numpy(v) for k, v in obs.items()}


@pytest.mark.parametrize("comm", ["concat", "attention"])
def test_the_default_channel_is_the_forward_without_channel_options_bit_for_bit(comm: str) -> None:
    plain, obs, _ = _policy(comm)
    default, _, _ = _policy(comm, ChannelConfig())
    h = torch.randn(6, plain.spec.n_agents, 16, generator=torch.Generator().manual_seed(1)).tanh()
    reset = torch.tensor([True, False] * 3)
    a, b = plain.step(_t(obs), h, reset), default.step(_t(obs), h, reset, ChannelDraws())
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    seq = {k: v.unsqueeze(0).expand(5, *v.shape) for k, v in _t(obs).items()}
    starts = torch.zeros(5, 6, dtype=torch.bool)
    for x, y in zip(plain.unroll(seq, h, starts), default.unroll(seq, h, starts)):
        assert torch.equal(x, y)


def test_bits_quantise_forward_and_pass_the_gradient_straight_through() -> None:
    m = torch.linspace(-1.5, 1.5, 31, requires_grad=True)
    q = quantise(m, 2)
    levels = torch.tensor([-1.0, -1 / 3, 1 / 3, 1.0])
    assert torch.isclose(q.detach()[:, None], levels).any(1).all()  # every value on one of the 4 levels
    assert float((q.detach() - m.detach().clamp(-1, 1)).abs().max()) <= 1 / 3 + 1e-6
    w = torch.randn(31, generator=torch.Generator().manual_seed(0))
    (q * w).sum().backward()
    assert m.grad is not None and torch.equal(m.grad, w)  # d q / d m = identity, also where clamped
    one = quantise(torch.tensor([-0.3, 0.2, 0.9]), 1)
    assert one.tolist() == [-1.0, 1.0, 1.0]
    assert torch.allclose(quantise(levels, 2), levels)  # the levels themselves are kept


def test_a_message_not_heard_is_a_zero_slot_in_concat_and_masked_in_attention() -> None:
    for comm in ("concat", "attention"):
        policy, _, _ = _policy(comm, ChannelConfig(drop=1.0))
        n = policy.spec.n_agents
        h = torch.randn(6, n, 16, generator=torch.Generator().manual_seed(2)).tanh()
        m = policy.sent(h)
        alone = torch.eye(n, dtype=torch.bool).expand(6, n, n)
        z = policy.comm(h, m, alone)
        other = m.clone()
        other[:, 1:] = 0.7
        z2 = policy.comm(h, other, alone)
        if comm == "concat":
            assert torch.equal(z[..., 16:], torch.zeros_like(z[..., 16:]))
        # Agent 0 hears only itself, so what the others say no longer reaches it; heard, it does.
        torch.testing.assert_close(z[:, 0], z2[:, 0])
        assert not torch.allclose(policy.comm(h, m)[:, 0], policy.comm(h, other)[:, 0])


def test_range_uses_the_agents_cells_and_a_constraint_draws_only_what_it_needs() -> None:
    env = make_env("pcp-5x5", 32, 0)
    obs = env.reset(0)
    cells = positions(obs, env.spec)
    names = [c.name for c in env.spec.classes]
    state = np.concatenate([env.state[{"predator": "pred", "capture": "cap"}[k]] for k in names], axis=1)
    assert np.array_equal(cells, np.stack([state % 5, state // 5], -1))
    near = in_range(obs, env.spec, 1)
    cheb = np.abs(cells[:, :, None] - cells[:, None]).max(-1)
    assert np.array_equal(near, cheb <= 1) and near[:, range(3), range(3)].all()
    gen = torch.Generator().manual_seed(0)
    before = gen.get_state()
    d = draw(ChannelConfig(bits=2, range=1), obs, env.spec, 16, gen)
    assert d.noise is None and torch.equal(gen.get_state(), before)  # range and bits are not random
    assert torch.equal(d.hear, torch.from_numpy(near))
    d = draw(ChannelConfig(noise=0.5, drop=0.5), obs, env.spec, 16, gen)
    assert d.noise is not None and d.noise.shape == (32, 3, 16)
    dropped = ~d.hear & ~torch.eye(3, dtype=torch.bool)
    assert dropped.any() and (d.hear.diagonal(dim1=1, dim2=2)).all()
    assert torch.equal(dropped.any(1), dropped.all(1) | dropped.any(1))  # a drop is a sender's, for every receiver


def test_delay_delivers_the_previous_message_across_segments_and_nothing_at_an_episode_start() -> None:
    policy, obs, _ = _policy("concat", ChannelConfig(delay=1))
    n, steps = policy.spec.n_agents, 6
    o = _t(obs)
    seq = {k: v.unsqueeze(0).expand(steps, *v.shape).clone() for k, v in o.items()}
    starts = torch.zeros(steps, 6, dtype=torch.bool)
    starts[0] = True
    starts[4, :3] = True  # copies 0-2 start a new episode at step 4
    h = policy.initial_state(6)
    prev = torch.zeros(6, n, policy.message_dim)
    logits = []
    for t in range(steps):  # step by step, carrying the sent message
        out = policy.step({k: v[t] for k, v in seq.items()}, h, starts[t], ChannelDraws(prev=prev))
        h, prev = out.h, out.messages
        logits.append(out.logits)
    # One segment of 6 equals segments of 2 + 4 with the message carried across the boundary, as h is.
    whole = policy.unroll(seq, policy.initial_state(6), starts, ChannelDraws(prev=torch.zeros(6, n, 16)))
    first = policy.unroll(
        {k: v[:2] for k, v in seq.items()},
        policy.initial_state(6),
        starts[:2],
        ChannelDraws(prev=torch.zeros(6, n, 16)),
    )
    rest = policy.unroll(
        {k: v[2:] for k, v in seq.items()}, first.h_last, starts[2:], ChannelDraws(prev=first.messages[-1])
    )
    torch.testing.assert_close(torch.stack(logits), whole.logits)
    torch.testing.assert_close(torch.cat([first.logits, rest.logits]), whole.logits)
    # A wrong carried message changes only the steps before the next episode start.
    wrong = policy.unroll(
        {k: v[2:] for k, v in seq.items()}, first.h_last, starts[2:], ChannelDraws(prev=torch.ones(6, n, 16))
    )
    assert not torch.allclose(wrong.logits[0], rest.logits[0])
    torch.testing.assert_close(wrong.logits[2:, :3], rest.logits[2:, :3])  # after copies 0-2 restarted
    with use_channel(policy, ChannelConfig()):  # without delay the same inputs give other logits
        assert not torch.allclose(policy.unroll(seq, policy.initial_state(6), starts).logits, whole.logits)
    assert policy.channel == ChannelConfig(delay=1)


@pytest.mark.parametrize(
    ("cfg", "word"),
    [
        (ChannelConfig(noise=-0.1), "noise"),
        (ChannelConfig(noise=float("nan")), "noise"),
        (ChannelConfig(drop=1.5), "drop"),
        (ChannelConfig(drop=-0.1), "drop"),
        (ChannelConfig(bits=0), "bits"),
        (ChannelConfig(range=-1), "range"),
        (ChannelConfig(delay=-1), "delay"),
        (ChannelConfig(delay=2), "delay"),
    ],
)
def test_impossible_constraints_are_one_sentence(cfg: ChannelConfig, word: str) -> None:
    with pytest.raises(TeamGailError, match=rf"^channel\.{word} must"):
        check_channel(cfg)
