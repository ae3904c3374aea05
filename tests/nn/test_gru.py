"""The policy's written-out GRU step equals ``torch.nn.GRUCell`` with the same weights, alone and inside the policy."""

from __future__ import annotations

import pytest
import torch

from teamgail.nn import policy as policy_mod
from teamgail.nn.policy import MASK_FILL, TeamPolicy
from teamgail.spaces import AgentClass, TeamSpec

SPEC = TeamSpec("t", (AgentClass("a", 2, 3, None, extra_obs=2), AgentClass("b", 1, 5, None)), 5, 20)


def _randomise(module: torch.nn.Module, seed: int) -> None:
    """Every parameter (biases included) drawn at random, so a term dropped anywhere changes the output."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.7)


@pytest.mark.parametrize("lead", [(5,), (4, 3), (2, 3, 2)])
def test_written_out_step_equals_gru_cell(lead: tuple[int, ...]) -> None:
    net = policy_mod._ClassNet(obs_dim=4, hidden=6, message_dim=None, head_in=6, n_actions=3)
    _randomise(net, 0)
    gen = torch.Generator().manual_seed(1)
    x, h = torch.randn(*lead, 6, generator=gen), torch.randn(*lead, 6, generator=gen)
    got = policy_mod._recur(net, x, h)
    want = net.gru(x.reshape(-1, 6), h.reshape(-1, 6)).reshape(*lead, 6)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    gi = policy_mod._gates_in(net, x)
    torch.testing.assert_close(policy_mod._recur_gates(net, gi, h), want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("share", [True, False])
@pytest.mark.parametrize("message_dim", [None, 2])
def test_policy_step_agent_by_agent(share: bool, message_dim: int | None) -> None:
    """h_i = GRUCell(ReLU(W_enc o_i), h_i·(1 - reset)), m_i = h_i or P h_i, logits_i = W_head [h_i, m_j≠i]."""
    policy = TeamPolicy(SPEC, hidden=6, comm="concat", message_dim=message_dim, share_within_class=share)
    _randomise(policy, 2)
    gen = torch.Generator().manual_seed(3)
    batch = 4
    obs = {c.name: torch.randn(batch, c.count, c.obs_dim, generator=gen) for c in SPEC.classes}
    h = torch.randn(batch, 3, 6, generator=gen)
    reset = torch.tensor([False, True, False, True])
    out = policy.step(obs, h, reset)
    nets, o_of = [], []
    for c in SPEC.classes:
        for k in range(c.count):
            nets.append(policy.groups[c.name].sets[0 if share else k])
            o_of.append(obs[c.name][:, k])
    h_in = h * (~reset).float()[:, None, None]
    want_h = torch.stack([n.gru(torch.relu(n.enc(o)), h_in[:, i]) for i, (n, o) in enumerate(zip(nets, o_of))], 1)
    torch.testing.assert_close(out.h, want_h, rtol=1e-5, atol=1e-6)
    want_m = torch.stack([want_h[:, i] if n.proj is None else n.proj(want_h[:, i]) for i, n in enumerate(nets)], 1)
    torch.testing.assert_close(out.messages, want_m, rtol=1e-5, atol=1e-6)
    n_actions = [3, 3, 5]
    for i, n in enumerate(nets):
        z = torch.cat([want_h[:, i], *[want_m[:, j] for j in range(3) if j != i]], -1)
        logits = n.head(z)
        torch.testing.assert_close(out.logits[:, i, : n_actions[i]], logits, rtol=1e-5, atol=1e-5)
        assert torch.all(out.logits[:, i, n_actions[i] :] == MASK_FILL)
    torch.testing.assert_close(out.h[reset], policy.step(obs, torch.zeros_like(h), reset).h[reset])


def test_initialisation_follows_pytorchs_default_schemes() -> None:
    """Linear and GRU weights uniform in ±1/√fan (the bound nearly reached), attention biases 0, LayerNorm 1 and 0."""
    policy = TeamPolicy(SPEC, hidden=64, comm="attention", generator=torch.Generator().manual_seed(4))
    net = policy.groups["a"].sets[0]
    for p, fan in [(net.enc.weight, 4), (net.enc.bias, 4), (net.head.weight, 64), (net.head.bias, 64)]:
        bound = 1 / fan**0.5
        assert float(p.abs().max()) <= bound
        if p.numel() >= 64:  # enough draws to come near both ends of the interval
            assert float(p.max()) > 0.8 * bound and float(p.min()) < -0.8 * bound
    for p in net.gru.parameters():
        assert float(p.abs().max()) <= 1 / 8 and float(p.max()) > 0.8 / 8 and float(p.min()) < -0.8 / 8  # 1/√64
    attn = policy.comm.attn
    limit = (6 / (64 + 3 * 64)) ** 0.5  # xavier on the packed [3H, H] input projection
    assert 0.8 * limit < float(attn.in_proj_weight.abs().max()) <= limit
    assert torch.equal(attn.in_proj_bias, torch.zeros_like(attn.in_proj_bias))
    assert torch.equal(policy.comm.norm.weight, torch.ones(64)) and torch.equal(policy.comm.norm.bias, torch.zeros(64))
    assert policy.comm_mode == "attention" and TeamPolicy(SPEC).hidden == 64  # Appendix A: 64 (easy)
    entropy = policy_mod.entropy(logits := torch.randn(4, 3, 5))
    torch.testing.assert_close(entropy, -(logits.softmax(-1) * logits.log_softmax(-1)).sum(-1))
    a = TeamPolicy(SPEC, hidden=8, generator=torch.Generator().manual_seed(5))
    b = TeamPolicy(SPEC, hidden=8, generator=torch.Generator().manual_seed(5))
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))


def test_init_refuses_a_module_it_does_not_know() -> None:
    with pytest.raises(TypeError, match="Conv1d"):
        policy_mod.init_parameters(torch.nn.Sequential(torch.nn.Conv1d(2, 2, 3)), torch.Generator())
    policy_mod.init_parameters(torch.nn.Sequential(torch.nn.ReLU()), torch.Generator())  # no parameters: fine


def test_log_probs_and_sampling_use_the_action_axis_and_only_the_given_generator() -> None:
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(4, 3, 2, 5, generator=gen)
    actions = torch.randint(0, 5, (4, 3, 2), generator=gen)
    want = torch.log_softmax(logits, -1).gather(-1, actions[..., None])[..., 0]
    torch.testing.assert_close(policy_mod.log_probs(logits, actions), want)
    torch.manual_seed(1)
    a = policy_mod.sample_actions(logits, torch.Generator().manual_seed(5))
    torch.manual_seed(2)  # the global RNG plays no part
    b = policy_mod.sample_actions(logits, torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and a.shape == (4, 3, 2)
