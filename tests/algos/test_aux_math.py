"""The auxiliary terms added to L_PPO (thesis §4.3-4.5): λ1·L_R on the minibatch's own forward pass + λ2·L_BC."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ppo_helpers import SPEC, gather_minibatch, models, naive_gae, random_actions, random_buffer, random_obs
from torch import nn

from teamgail.algos.imitation import AuxTerms
from teamgail.algos.ppo import PPOConfig, ppo_loss
from teamgail.data.samplers import SegmentSampler
from teamgail.nn.reverse import make_reverse, reconstruction_loss

HIDDEN = 8


def _setup(seed: int = 0):
    policy, critic = models(seed, HIDDEN)
    buf = random_buffer(policy, seed)
    adv, ret = naive_gae(buf, critic, buf.rewards, 0.99, 0.5)
    mb = ppo_loss(policy, critic, gather_minibatch(buf, adv, ret, torch.tensor([1, 2])), PPOConfig())[2]
    gen = torch.Generator().manual_seed(seed + 1)
    t = 30
    demo_obs = {c: v for c, v in random_obs((t,), gen).items()}
    sampler = SegmentSampler(
        demo_obs, random_actions((t,), gen), np.array([0, 12]), np.array([12, 18]), 4, 3, HIDDEN, gen
    )
    reverse = make_reverse("concat", SPEC, HIDDEN, 16, torch.Generator().manual_seed(seed + 2))
    return policy, mb, sampler, reverse


def _bc_reference(policy, seg) -> tuple[torch.Tensor, torch.Tensor]:
    out = policy.unroll(seg.obs, seg.h0, seg.starts)
    logp = torch.log_softmax(out.logits, -1).gather(-1, seg.actions[..., None])[..., 0]
    return -logp.mean(), out.h_last


def test_the_loss_is_lambda1_reconstruction_plus_lambda2_bc() -> None:
    policy, mb, sampler, reverse = _setup()
    terms = AuxTerms(reverse, 0.3, sampler, 0.7)
    modules = nn.ModuleDict(terms.modules())
    assert set(modules) == {"reverse"}
    weights, seg = terms.batch()
    assert weights.tolist() == pytest.approx([0.3, 0.7]) and seg is not None
    loss, stats = terms.loss(policy, modules, mb, (weights, seg))
    rec = reconstruction_loss(reverse, mb.out.logits, mb.out.messages)
    bc, h_last = _bc_reference(policy, seg)
    assert float(loss.detach()) == pytest.approx(float(0.3 * rec + 0.7 * bc), rel=1e-6)
    assert float(stats["rec_loss"]) == pytest.approx(float(rec)) and float(stats["bc_loss"]) == pytest.approx(float(bc))
    assert not stats["rec_loss"].requires_grad and not stats["bc_loss"].requires_grad
    torch.testing.assert_close(stats["_bc_h_last"], h_last.detach())
    assert not stats["_bc_h_last"].requires_grad  # handed back as data, not a path into this step's graph
    # λ1 scales the reverse model's gradient; both terms reach the policy.
    params = list(reverse.parameters())
    got = torch.autograd.grad(loss, params, retain_graph=True)
    want = torch.autograd.grad(0.3 * reconstruction_loss(reverse, mb.out.logits, mb.out.messages), params)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-8)
    enc = policy.groups["a"].sets[0].enc.weight
    (g_enc,) = torch.autograd.grad(loss, [enc])
    (g_bc,) = torch.autograd.grad(0.7 * _bc_reference(policy, seg)[0], [enc])
    assert not torch.allclose(g_enc, g_bc)  # L_R adds its own share (through the rollout's forward pass)
    # advance carries the BC lanes' states on (truncated BPTT over the demos).
    terms.advance(stats)
    torch.testing.assert_close(sampler.h, h_last.detach())
    assert torch.equal(sampler.sample().h0, sampler.h)


def test_a_zero_weight_drops_its_term_and_its_data() -> None:
    policy, mb, sampler, reverse = _setup(1)
    queue_pos = sampler.queue_pos
    rec_only = AuxTerms(reverse, 0.5, sampler, 0.0)
    weights, seg = rec_only.batch()
    assert seg is None and sampler.queue_pos == queue_pos  # no demo segments drawn
    loss, stats = rec_only.loss(policy, nn.ModuleDict(rec_only.modules()), mb, (weights, seg))
    want = 0.5 * reconstruction_loss(reverse, mb.out.logits, mb.out.messages)
    assert float(loss.detach()) == pytest.approx(float(want), rel=1e-6) and set(stats) == {"rec_loss"}
    rec_only.advance(stats)
    assert torch.equal(sampler.h, torch.zeros_like(sampler.h))
    bc_only = AuxTerms(reverse, 0.0, sampler, 0.4)
    assert bc_only.modules() == {}  # the reverse model is not trained without λ1
    weights, seg = bc_only.batch()
    loss, stats = bc_only.loss(policy, nn.ModuleDict(bc_only.modules()), mb, (weights, seg))
    assert float(loss.detach()) == pytest.approx(0.4 * float(_bc_reference(policy, seg)[0]), rel=1e-6)
    assert "rec_loss" not in stats
    assert AuxTerms(None, 0.5, None, 0.0).modules() == {}
