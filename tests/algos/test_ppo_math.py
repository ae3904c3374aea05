"""The PPO loss term by term: the clipped surrogate, per-agent advantage normalisation, the value loss, GAE wiring.

Every expected value is computed here from the definition (thesis §4.5; Schulman et al. 2017), so
a wrong sign, a dropped clamp, normalisation over the wrong axes or a mis-wired GAE call fails.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from ppo_helpers import SPEC, gather_minibatch, models, naive_gae, random_buffer, reference_loss
from torch import nn

from teamgail.algos import minibatches as mb_mod
from teamgail.algos.minibatches import Minibatch, to_segments
from teamgail.algos.ppo import (
    PPOConfig,
    PPOObjective,
    compute_advantages,
    normalize_per_agent,
    ppo_loss,
)
from teamgail.algos.returns import gae

CFG = PPOConfig(gamma=0.9, gae_lambda=0.6, segments_per_minibatch=2, entropy_coef=0.05, value_coef=0.7)
"""γ ≠ λ and a nonzero entropy weight, so swapping them or dropping a term changes the numbers."""


def _minibatch(seed: int = 0) -> tuple:
    policy, critic = models(seed)
    buf = random_buffer(policy, seed)
    adv, ret = naive_gae(buf, critic, buf.rewards, CFG.gamma, CFG.gae_lambda)
    return policy, critic, gather_minibatch(buf, adv, ret, torch.tensor([3, 0, 2]))


def test_defaults_are_the_thesis_hyperparameters() -> None:
    # Appendix A, Table 1 (easy settings where it differs by difficulty).
    cfg = PPOConfig()
    assert cfg.rollout_steps == 4096
    assert cfg.segment_length == 8
    assert cfg.batch_segments == 8 and cfg.segments_per_minibatch is None  # 8 easy; presets set 32
    assert cfg.epochs == 3
    assert cfg.clip == 0.2
    assert cfg.gamma == 0.99
    assert cfg.gae_lambda == 0.5
    assert 1e-4 <= cfg.lr <= 1e-3
    assert cfg.max_grad_norm == 5.0
    assert cfg.entropy_coef == 0.0  # the thesis uses no entropy bonus
    # The project's own documented choices (not in the table): PPO's usual value weight, Adam ε, reward scaling.
    assert (cfg.value_coef, cfg.adam_eps, cfg.normalize_rewards, cfg.target_kl) == (0.5, 1e-5, True, None)
    assert PPOConfig(segments_per_minibatch=32).batch_segments == 32
    with pytest.raises(dataclasses.FrozenInstanceError):  # one config is shared by a run's objective and update
        cfg.clip = 0.3  # type: ignore[misc]
    # GAE's own defaults are the same γ and λ.
    gen = torch.Generator().manual_seed(0)
    r, v, nv = (torch.randn(5, 2, 3, generator=gen) for _ in range(3))
    term, trunc = torch.rand(5, 2, generator=gen) < 0.3, torch.rand(5, 2, generator=gen) < 0.3
    for got, want in zip(gae(r, v, nv, term, trunc), gae(r, v, nv, term, trunc, 0.99, 0.5)):
        assert torch.equal(got, want)


def _with_ratios(mb: Minibatch, policy, ratios: torch.Tensor, adv: torch.Tensor) -> Minibatch:
    """``mb`` whose behaviour log-probs make the current policy's ratios exactly ``ratios`` [L, B, N]."""
    with torch.no_grad():
        logits = policy.unroll(mb.obs, mb.h0, mb.starts).logits
        logp = torch.log_softmax(logits, -1).gather(-1, mb.actions[..., None])[..., 0]
    return mb._replace(old_logp=logp - torch.log(ratios), advantages=adv)


def _normalised(adv: torch.Tensor) -> torch.Tensor:
    a = adv.numpy().reshape(-1, adv.shape[-1]).astype(np.float64)
    return torch.from_numpy((adv.numpy() - a.mean(0)) / (a.std(0, ddof=1) + 1e-8)).float()


@pytest.mark.parametrize("ratio", [0.5, 0.75, 0.95, 1.0, 1.1, 1.25, 1.6])
def test_clipped_surrogate_value_and_gradient_for_both_signs_of_the_advantage(ratio: float) -> None:
    policy, critic, mb = _minibatch()
    gen = torch.Generator().manual_seed(1)
    adv = torch.randn(mb.advantages.shape, generator=gen) * torch.tensor([1.0, 10.0, 0.1])
    ratios = torch.full(adv.shape, ratio)
    mb = _with_ratios(mb, policy, ratios, adv)
    old = mb.old_logp.clone().requires_grad_(True)
    loss, stats, _ = ppo_loss(policy, critic, mb._replace(old_logp=old), CFG)
    (g_old,) = torch.autograd.grad(loss, old)
    a = _normalised(adv)
    eps = CFG.clip
    # L_clip = -mean(min(r A, clip(r, 1-ε, 1+ε) A)): clipped (no gradient) iff A > 0, r > 1+ε or A < 0, r < 1-ε.
    clipped_r = min(max(ratio, 1 - eps), 1 + eps)
    want = -torch.minimum(ratio * a, clipped_r * a).mean()
    assert float(stats["policy_loss"]) == pytest.approx(float(want), rel=1e-5, abs=1e-6)
    active = ~(((a > 0) & (ratio > 1 + eps)) | ((a < 0) & (ratio < 1 - eps)))
    # d(-r A)/d(old log-prob) = +r A / n, as r = exp(logp - old).
    want_grad = torch.where(active, ratio * a / a.numel(), torch.zeros(()))
    torch.testing.assert_close(g_old, want_grad, rtol=1e-4, atol=1e-7)
    outside = abs(ratio - 1) > eps
    assert float(stats["clip_frac"]) == pytest.approx(1.0 if outside else 0.0)
    assert float(stats["approx_kl"]) == pytest.approx(ratio - 1 - math.log(ratio), rel=1e-4, abs=1e-7)


def test_loss_gradients_and_stats_equal_the_reference_on_mixed_ratios() -> None:
    policy, critic, mb = _minibatch(2)
    loss, stats, out_mb = ppo_loss(policy, critic, mb, CFG)
    params = [*policy.parameters(), *critic.parameters()]
    grads = torch.autograd.grad(loss, params)
    ref_loss, ref_stats = reference_loss(policy, critic, mb, CFG)
    ref_grads = torch.autograd.grad(ref_loss, params)
    assert float(loss.detach()) == pytest.approx(float(ref_loss.detach()), rel=1e-5)
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-7)
    for key, v in ref_stats.items():
        assert float(stats[key]) == pytest.approx(float(v), rel=1e-5, abs=1e-7), key
    assert 0.0 < float(stats["clip_frac"]) < 1.0  # the noise put ratios on both sides of the clip
    assert not any(v.requires_grad for v in stats.values())  # stats are detached: they hold no graph
    # The minibatch comes back with the forward pass the extra terms reuse.
    assert out_mb.out is not None and out_mb.out.logits.shape == (*mb.actions.shape, 4)


def test_value_loss_is_the_mse_to_the_returns_and_only_it_reaches_the_critic() -> None:
    policy, critic, mb = _minibatch(3)
    loss, stats, _ = ppo_loss(policy, critic, mb, CFG)
    with torch.no_grad():
        want = ((critic(mb.obs, mb.actions) - mb.returns) ** 2).mean()
    assert float(stats["value_loss"]) == pytest.approx(float(want), rel=1e-6)
    critic_params = list(critic.parameters())
    got = torch.autograd.grad(loss, critic_params)
    mse = ((critic(mb.obs, mb.actions) - mb.returns) ** 2).mean()
    want_grads = torch.autograd.grad(CFG.value_coef * mse, critic_params)
    assert all(float(g.abs().sum()) > 0 for g in got)  # the critic is trained, not detached
    for g, w in zip(got, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-8)
    # The policy's gradient does not depend on the returns (value targets reach the critic only).
    grads_a = torch.autograd.grad(ppo_loss(policy, critic, mb, CFG)[0], list(policy.parameters()))
    moved = mb._replace(returns=mb.returns + 5.0)
    grads_b = torch.autograd.grad(ppo_loss(policy, critic, moved, CFG)[0], list(policy.parameters()))
    for a, b in zip(grads_a, grads_b):
        torch.testing.assert_close(a, b)


def test_entropy_term_and_stat() -> None:
    policy, critic, mb = _minibatch(4)
    _, stats, out_mb = ppo_loss(policy, critic, mb, CFG)
    logits = out_mb.out.logits.detach()
    p = torch.softmax(logits, -1)
    want = -(p * torch.log_softmax(logits, -1)).sum(-1).mean()
    assert float(stats["entropy"]) == pytest.approx(float(want), rel=1e-6)
    # The bonus: d loss / d θ_policy changes by -c_ent · d H / d θ when the coefficient is switched on.
    params = list(policy.parameters())
    with_bonus = torch.autograd.grad(ppo_loss(policy, critic, mb, CFG)[0], params)
    without = torch.autograd.grad(ppo_loss(policy, critic, mb, dataclasses.replace(CFG, entropy_coef=0.0))[0], params)
    out = policy.unroll(mb.obs, mb.h0, mb.starts)
    logp = torch.log_softmax(out.logits, -1)
    ent_grad = torch.autograd.grad(-(logp.exp() * logp).sum(-1).mean(), params, allow_unused=True)
    for a, b, e in zip(with_bonus, without, ent_grad):
        torch.testing.assert_close(
            a - b, -CFG.entropy_coef * (torch.zeros_like(a) if e is None else e), atol=1e-7, rtol=1e-4
        )


def test_normalize_per_agent_standardises_each_agent_over_the_minibatch() -> None:
    gen = torch.Generator().manual_seed(0)
    for shape in [(2, 3, 4), (8, 2, 3), (1, 5, 2), (5, 1, 2), (1, 2, 3)]:  # L < B, L > B, either 1, two samples
        adv = (
            torch.randn(shape, generator=gen, dtype=torch.float64)
            * torch.tensor([1.0, 100.0, 0.01, 3.0][: shape[2]], dtype=torch.float64)
            + 7.0
        )
        got = normalize_per_agent(adv)
        torch.testing.assert_close(got, _normalised(adv).double(), rtol=1e-6, atol=1e-6)
        flat = got.reshape(-1, shape[2])
        torch.testing.assert_close(flat.mean(0), torch.zeros(shape[2], dtype=torch.float64), atol=1e-9, rtol=0)
        torch.testing.assert_close(flat.std(0), torch.ones(shape[2], dtype=torch.float64), atol=1e-4, rtol=0)
    # Scaling one agent's advantages leaves every agent's normalised values unchanged.
    adv = torch.randn(4, 2, 3, generator=gen)
    scaled = adv * torch.tensor([1.0, 50.0, 1.0])
    torch.testing.assert_close(normalize_per_agent(scaled), normalize_per_agent(adv), rtol=1e-4, atol=1e-5)


def test_normalize_per_agent_with_one_sample_or_a_constant_is_zero_not_nan() -> None:
    one = normalize_per_agent(torch.tensor([[[3.0, -2.0, 0.5]]]))  # L = B = 1: centred, std taken as 1
    assert torch.equal(one, torch.zeros(1, 1, 3))
    const = normalize_per_agent(torch.full((4, 2, 2), 5.0))
    assert torch.equal(const, torch.zeros(4, 2, 2))
    half = torch.cat([torch.full((3, 2, 1), -1.0), torch.randn(3, 2, 1)], dim=-1)
    out = normalize_per_agent(half)
    assert torch.equal(out[..., 0], torch.zeros(3, 2)) and torch.isfinite(out).all()


def test_compute_advantages_wires_the_current_critic_into_gae() -> None:
    policy, critic = models(5)
    buf = random_buffer(policy, 5)
    rewards = torch.randn(buf.rewards.shape, generator=torch.Generator().manual_seed(9))
    adv, ret = compute_advantages(critic, buf, rewards, CFG)
    want_adv, want_ret = naive_gae(buf, critic, rewards, CFG.gamma, CFG.gae_lambda)
    torch.testing.assert_close(adv, want_adv, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ret, want_ret, rtol=1e-5, atol=1e-6)
    assert not adv.requires_grad and not ret.requires_grad  # targets, not paths into the critic
    # Swapping the roles of γ and λ, or of termination and truncation, would change these numbers.
    other = naive_gae(buf, critic, rewards, CFG.gae_lambda, CFG.gamma)[0]
    assert not torch.allclose(adv, other, atol=1e-3)


def test_segments_are_cut_copy_by_copy_in_k_e_order() -> None:
    t_len, n_env, seg = 12, 3, 4
    x = torch.arange(t_len * n_env * 2).reshape(t_len, n_env, 2)
    got = to_segments(x, seg)
    assert got.shape == (seg, (t_len // seg) * n_env, 2)
    for k in range(t_len // seg):
        for e in range(n_env):
            assert torch.equal(got[:, k * n_env + e], x[k * seg : (k + 1) * seg, e])


def test_minibatches_gather_the_same_segments_as_the_reference() -> None:
    policy, critic = models(6)
    buf = random_buffer(policy, 6)
    adv, ret = naive_gae(buf, critic, buf.rewards, CFG.gamma, CFG.gae_lambda)
    idx = torch.tensor([2, 1])
    seg = buf.segment_length
    got = mb_mod.minibatch(mb_mod.rollout_segments(buf), to_segments(adv, seg), to_segments(ret, seg), idx)
    want = gather_minibatch(buf, adv, ret, idx)
    for name in ("actions", "old_logp", "advantages", "returns", "starts", "h0", "segments"):
        assert torch.equal(getattr(got, name), getattr(want, name)), name
    assert all(torch.equal(got.obs[c], want.obs[c]) for c in want.obs)


class _Extra:
    """An extra loss term of 3·Σw² with its own module."""

    def __init__(self) -> None:
        self.lin = nn.Linear(2, 1)

    def modules(self):
        return {"lin": self.lin}

    def batch(self):
        return None

    def loss(self, policy, modules, mb, batch):
        assert mb.out is not None  # it sees the PPO forward pass
        value = 3.0 * modules["lin"].weight.pow(2).sum()
        return value, {"mine": value.detach()}

    def advance(self, stats) -> None:
        pass


def test_objective_adds_the_extra_terms_and_holds_each_parameter_once() -> None:
    policy, critic, mb = _minibatch(7)
    extra = _Extra()
    objective = PPOObjective(policy, critic, CFG, extra)
    loss, stats = objective(mb, None)
    base, base_stats, _ = ppo_loss(policy, critic, mb, CFG)
    want_extra = 3.0 * float(extra.lin.weight.pow(2).sum())
    assert float(loss.detach()) == pytest.approx(float(base.detach()) + want_extra, rel=1e-6)
    assert float(stats["extra_loss"]) == pytest.approx(want_extra) and "mine" in stats
    assert not stats["extra_loss"].requires_grad
    assert float(stats["policy_loss"]) == pytest.approx(float(base_stats["policy_loss"]))
    ids = [id(p) for p in objective.parameters()]
    want_ids = {id(p) for m in (policy, critic, extra.lin) for p in m.parameters()}
    assert len(ids) == len(set(ids)) and set(ids) == want_ids
    plain_loss, plain_stats = PPOObjective(policy, critic, CFG, None)(mb, None)
    assert float(plain_loss.detach()) == pytest.approx(float(base.detach())) and "extra_loss" not in plain_stats
    assert SPEC.n_agents == 3
