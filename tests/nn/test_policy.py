"""TeamPolicy: shapes per comm mode, unroll = repeated step, resets, the differentiable channel, masking."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from teamgail.nn import COMM_MODES, MASK_FILL, TeamPolicy, entropy, log_probs, sample_actions
from teamgail.spaces import TeamSpec

ObsFn = Callable[[TeamSpec, tuple[int, ...], torch.Generator], dict[str, torch.Tensor]]

B, L, H = 4, 6, 16


def make(spec: TeamSpec, comm: str, seed: int = 0, **kw: object) -> TeamPolicy:
    return TeamPolicy(spec, H, comm, generator=torch.Generator().manual_seed(seed), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("comm", COMM_MODES)
@pytest.mark.parametrize("message_dim", [None, 8])
@pytest.mark.parametrize("share", [True, False])
def test_shapes_and_padding(spec: TeamSpec, comm: str, message_dim: int | None, share: bool, random_obs: ObsFn) -> None:
    gen = torch.Generator().manual_seed(1)
    pol = make(spec, comm, message_dim=message_dim, share_within_class=share)
    n, m, a_max = spec.n_agents, message_dim or H, int(spec.n_actions.max())
    out = pol.step(random_obs(spec, (B,), gen), pol.initial_state(B), torch.zeros(B, dtype=torch.bool))
    assert out.logits.shape == (B, n, a_max) and out.h.shape == (B, n, H) and out.messages.shape == (B, n, m)
    seq = pol.unroll(random_obs(spec, (L, B), gen), pol.initial_state(B), torch.zeros(L, B, dtype=torch.bool))
    assert seq.logits.shape == (L, B, n, a_max) and seq.messages.shape == (L, B, n, m)
    assert seq.h_last.shape == (B, n, H)
    for i, k in enumerate(spec.n_actions):
        assert (seq.logits[..., i, k:] == MASK_FILL).all()
        assert (seq.logits[..., i, :k] > MASK_FILL / 2).all()


def test_share_within_class_parameter_count(hetero: TeamSpec) -> None:
    spec = hetero
    shared = sum(p.numel() for p in make(spec, "none").parameters())
    separate = sum(p.numel() for p in make(spec, "none", share_within_class=False).parameters())
    per_predator = sum(p.numel() for p in make(spec, "none").groups["predator"].parameters())
    assert separate == shared + per_predator  # the class of 2 gets a second set, the class of 1 does not


@pytest.mark.parametrize("comm", COMM_MODES)
@pytest.mark.parametrize("share", [True, False])
def test_unroll_equals_repeated_step_with_resets(comm: str, share: bool, hetero: TeamSpec, random_obs: ObsFn) -> None:
    spec = hetero
    gen = torch.Generator().manual_seed(2)
    pol = make(spec, comm, share_within_class=share)
    obs = random_obs(spec, (L, B), gen)
    starts = torch.rand(L, B, generator=gen) < 0.3
    h0 = torch.randn(B, spec.n_agents, H, generator=gen)
    seq = pol.unroll(obs, h0, starts)
    h = h0
    for t in range(L):
        out = pol.step({k: v[t] for k, v in obs.items()}, h, starts[t])
        torch.testing.assert_close(seq.logits[t], out.logits, atol=1e-5, rtol=0)
        torch.testing.assert_close(seq.messages[t], out.messages, atol=1e-5, rtol=0)
        h = out.h
    torch.testing.assert_close(seq.h_last, h, atol=1e-5, rtol=0)


def test_hidden_resets_exactly_at_episode_starts(hetero: TeamSpec, random_obs: ObsFn) -> None:
    spec = hetero
    gen = torch.Generator().manual_seed(3)
    pol = make(spec, "concat")
    obs = random_obs(spec, (L, B), gen)
    h0 = torch.randn(B, spec.n_agents, H, generator=gen)
    starts = torch.zeros(L, B, dtype=torch.bool)
    starts[3, 0] = True  # copy 0 starts an episode at t = 3
    seq = pol.unroll(obs, h0, starts)
    fresh = pol.unroll(
        {k: v[3:] for k, v in obs.items()}, torch.zeros_like(h0), torch.zeros(L - 3, B, dtype=torch.bool)
    )
    no_reset = pol.unroll(obs, h0, torch.zeros(L, B, dtype=torch.bool))
    torch.testing.assert_close(seq.logits[3:, 0], fresh.logits[:, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(seq.logits[:3, 0], no_reset.logits[:3, 0], atol=0, rtol=0)  # not earlier
    assert (seq.logits[3:, 0] - no_reset.logits[3:, 0]).abs().max() > 1e-3  # the reset mattered
    torch.testing.assert_close(seq.logits[:, 1:], no_reset.logits[:, 1:], atol=0, rtol=0)  # other copies untouched
    one = pol.step({k: v[0] for k, v in obs.items()}, h0, torch.ones(B, dtype=torch.bool))
    zero = pol.step({k: v[0] for k, v in obs.items()}, torch.zeros_like(h0), torch.zeros(B, dtype=torch.bool))
    torch.testing.assert_close(one.logits, zero.logits, atol=0, rtol=0)


def _cross_grad(pol: TeamPolicy, spec: TeamSpec, i: int, j: int, random_obs: ObsFn) -> tuple[float, float]:
    """|d log π_j / d o_i| over a 3-step unroll, and |d log π_j / d enc params of i's class set|."""
    gen = torch.Generator().manual_seed(4)
    obs = random_obs(spec, (3, B), gen)
    for v in obs.values():
        v.requires_grad_(True)
    seq = pol.unroll(obs, pol.initial_state(B), torch.zeros(3, B, dtype=torch.bool))
    actions = torch.zeros(3, B, spec.n_agents, dtype=torch.long)
    loss = log_probs(seq.logits, actions)[..., j].sum()
    cls_i = spec.agent_class[i]
    k = i - spec.class_slices[cls_i].start
    group = pol.groups[cls_i]
    enc = group.sets[k if len(group.sets) > 1 else 0].enc.weight
    g_obs, g_enc = torch.autograd.grad(loss, [obs[cls_i], enc], allow_unused=True)
    obs_grad = float(g_obs[..., k, :].abs().sum())
    return obs_grad, 0.0 if g_enc is None else float(g_enc.abs().sum())


@pytest.mark.parametrize("comm", COMM_MODES)
def test_gradient_crosses_agents_exactly_when_communicating(comm: str, hetero: TeamSpec, random_obs: ObsFn) -> None:
    spec = hetero
    # Heterogeneous pair (predator 0 -> capture 2) and, with one parameter set per agent, predator 0 -> predator 1.
    for pol, (i, j) in [(make(spec, comm), (0, 2)), (make(spec, comm, share_within_class=False), (0, 1))]:
        obs_grad, enc_grad = _cross_grad(pol, spec, i, j, random_obs)
        if comm == "none":
            assert obs_grad == 0.0 and enc_grad == 0.0
        else:
            assert obs_grad > 1e-6 and enc_grad > 1e-6


@pytest.mark.parametrize("comm", COMM_MODES)
def test_no_nan_at_saturated_logits(comm: str, hetero: TeamSpec, random_obs: ObsFn) -> None:
    spec = hetero
    pol = make(spec, comm)
    with torch.no_grad():
        for group in pol.groups.values():
            for net in group.sets:
                net.head.weight.mul_(1e4)
                net.head.bias.mul_(1e4)
    gen = torch.Generator().manual_seed(5)
    seq = pol.unroll(random_obs(spec, (L, B), gen), pol.initial_state(B), torch.zeros(L, B, dtype=torch.bool))
    assert seq.logits[..., :5].abs().max() > 100  # really saturated
    actions = sample_actions(seq.logits, gen)
    assert (actions < torch.as_tensor(spec.n_actions)).all()
    lp = log_probs(seq.logits, actions)
    ent = entropy(seq.logits)
    cat = torch.distributions.Categorical(logits=seq.logits)
    probs = torch.softmax(seq.logits, -1)
    assert (probs[..., :2, 5] == 0).all()  # predators' missing 6th action has probability exactly 0
    (lp.sum() + ent.sum() + cat.log_prob(actions).sum() + cat.entropy().sum()).backward()
    for t in (lp, ent, cat.entropy()):
        assert torch.isfinite(t).all()
    assert all(torch.isfinite(p.grad).all() for p in pol.parameters() if p.grad is not None)


def test_sample_actions_follows_the_distribution() -> None:
    logits = torch.log(torch.tensor([0.7, 0.2, 0.1, 0.0]))
    logits = torch.where(torch.isinf(logits), torch.tensor(MASK_FILL), logits)
    draws = sample_actions(logits.expand(20000, 4), torch.Generator().manual_seed(6))
    freq = torch.bincount(draws, minlength=4).float() / 20000
    torch.testing.assert_close(freq, torch.tensor([0.7, 0.2, 0.1, 0.0]), atol=0.015, rtol=0)


def test_generator_makes_initialisation_deterministic(hetero: TeamSpec) -> None:
    spec = hetero
    a, b, c = make(spec, "attention", 7), make(spec, "attention", 7), make(spec, "attention", 8)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    assert any(not torch.equal(pa, pc) for pa, pc in zip(a.parameters(), c.parameters()))
