"""ppo_update against a reference loop written from the definitions: GAE every epoch, shuffled segments, Adam.

Both ways the population step differentiates (autograd, and the vmapped torch.func program that
``torch.compile`` compiles, run here uncompiled) must give the reference's parameters, optimiser
state and mean stats; a population member must equal the same run alone.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools

import pytest
import torch
from ppo_helpers import models, random_buffer, reference_update
from torch import nn

from teamgail.algos import minibatches as mb_mod
from teamgail.algos import ppo as ppo_mod
from teamgail.algos import step as step_mod
from teamgail.algos.ppo import PPOConfig, PPOObjective, ppo_update
from teamgail.algos.step import PopulationStep

CFG = PPOConfig(
    gamma=0.9, gae_lambda=0.6, segments_per_minibatch=2, epochs=2, lr=2e-2, max_grad_norm=0.5, entropy_coef=0.02
)
"""4 segments in minibatches of 2 over 2 epochs: 4 steps; a clip that binds; γ ≠ λ."""


@pytest.fixture(params=["autograd", "functional"])
def compiled(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> bool:
    if request.param == "autograd":
        return False
    monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    return True


def _member(seed: int):
    policy, critic = models(seed)
    opt = torch.optim.Adam([*policy.parameters(), *critic.parameters()], lr=CFG.lr, eps=CFG.adam_eps)
    return policy, critic, opt


def _update(members, bufs, seeds, cfg: PPOConfig, compiled: bool):
    objectives = [PPOObjective(p, c, cfg, None) for p, c, _ in members]
    step = PopulationStep(objectives, [o for _, _, o in members], cfg.max_grad_norm, compile=compiled)
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    return ppo_update(step, objectives, bufs, [b.rewards for b in bufs], gens), gens


def _params(member) -> list[torch.Tensor]:
    policy, critic, _ = member
    return [p.detach().clone() for p in [*policy.parameters(), *critic.parameters()]]


def test_one_update_equals_the_reference_loop(compiled: bool) -> None:
    member = _member(0)
    ref = copy.deepcopy(member)
    buf = random_buffer(member[0], 0)
    (stats,), _ = _update([member], [buf], [11], CFG, compiled)
    want = reference_update(*ref[:3], buf, buf.rewards, CFG, torch.Generator().manual_seed(11))
    for p, q in zip(_params(member), _params(ref)):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)
    ref_opt, opt = ref[2], member[2]
    for p, q in zip(opt.param_groups[0]["params"], ref_opt.param_groups[0]["params"]):
        for key in ("exp_avg", "exp_avg_sq", "step"):
            torch.testing.assert_close(opt.state[p][key], ref_opt.state[q][key], rtol=1e-4, atol=1e-8)
    assert stats["ppo_updates"] == want["ppo_updates"] == 4
    for key, value in want.items():
        assert stats[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
    assert want["grad_norm"] > CFG.max_grad_norm  # the clip did bind on average


def test_advantages_are_recomputed_with_the_current_critic_every_epoch(monkeypatch: pytest.MonkeyPatch) -> None:
    member = _member(1)
    buf = random_buffer(member[0], 1)
    seen: list[list[torch.Tensor]] = []
    real = ppo_mod.compute_advantages

    def recording(critic, *args):
        seen.append([p.detach().clone() for p in critic.parameters()])
        return real(critic, *args)

    monkeypatch.setattr(ppo_mod, "compute_advantages", recording)
    cfg = dataclasses.replace(CFG, epochs=3)
    _update([member], [buf], [3], cfg, False)
    assert len(seen) == cfg.epochs
    assert all(not torch.equal(a[0], b[0]) for a, b in itertools.pairwise(seen))  # the critic moved in between


def test_two_identical_updates_are_identical(compiled: bool) -> None:
    a, b = _member(2), _member(2)
    buf = random_buffer(a[0], 2)
    sa, _ = _update([a], [buf], [5], CFG, compiled)
    sb, _ = _update([b], [buf], [5], CFG, compiled)
    assert sa == sb
    assert all(torch.equal(p, q) for p, q in zip(_params(a), _params(b)))
    before = _params(_member(2))
    assert not all(torch.equal(p, q) for p, q in zip(before, _params(a)))  # and it did update


def test_a_population_member_equals_its_run_alone_and_a_stopped_one_stays_put(compiled: bool) -> None:
    cfg = dataclasses.replace(CFG, target_kl=0.05)
    noisy, fresh = _member(4), _member(3)
    alone, ref = copy.deepcopy(fresh), copy.deepcopy(fresh)
    buf_fresh = random_buffer(fresh[0], 3)
    buf_fresh = dataclasses.replace(buf_fresh, logp=_exact_logp(fresh, buf_fresh))  # KL 0 at first: it steps
    buf_noisy = random_buffer(noisy[0], 4)  # behaviour log-probs off by N(0, 0.3²): KL > the target at once
    before_noisy = _params(noisy)
    (s_noisy, s_fresh), gens = _update([noisy, fresh], [buf_noisy, buf_fresh], [8, 7], cfg, compiled)
    (s_alone,), _ = _update([alone], [buf_fresh], [7], cfg, compiled)
    assert s_noisy["ppo_updates"] == 0 and all(torch.equal(p, q) for p, q in zip(before_noisy, _params(noisy)))
    assert not noisy[2].state or all(float(s["step"]) == 0 for s in noisy[2].state.values())
    # A stopped member draws no more permutations than the one of the epoch it stopped in.
    assert torch.equal(gens[0].get_state(), _after_one_perm(8, 4))
    assert s_fresh == pytest.approx(s_alone, rel=1e-5, abs=1e-7)
    for p, q in zip(_params(fresh), _params(alone)):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    # The target was never reached by the fresh member, so it took every step, as the reference does.
    assert s_fresh["ppo_updates"] == 4
    reference_update(*ref, buf_fresh, buf_fresh.rewards, CFG, torch.Generator().manual_seed(7))
    for p, q in zip(_params(fresh), _params(ref)):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)


def test_a_single_minibatch_update_reports_that_steps_stats(compiled: bool) -> None:
    cfg = dataclasses.replace(CFG, epochs=1, segments_per_minibatch=4)  # 4 segments: one step in all
    member = _member(5)
    ref = copy.deepcopy(member)
    buf = random_buffer(member[0], 5)
    (stats,), _ = _update([member], [buf], [2], cfg, compiled)
    want = reference_update(*ref, buf, buf.rewards, cfg, torch.Generator().manual_seed(2))
    assert stats["ppo_updates"] == 1
    for key, value in want.items():
        assert stats[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key


class _Extra:
    """An extra term 2·mean(lin(x)²) on a batch x that changes every call; counts its hand-backs."""

    def __init__(self) -> None:
        self.lin = nn.Linear(3, 2, bias=False)
        self.calls, self.advanced = 0, 0

    def modules(self):
        return {"lin": self.lin}

    def batch(self):
        self.calls += 1
        return torch.arange(6, dtype=torch.float32).reshape(2, 3) / self.calls

    def loss(self, policy, modules, mb, batch):
        value = 2.0 * modules["lin"](batch).pow(2).mean()
        return value, {"_seen": batch.sum()}

    def advance(self, stats) -> None:
        assert "_seen" in stats
        self.advanced += 1


def test_extra_terms_are_drawn_stepped_and_handed_back_once_per_step(compiled: bool) -> None:
    policy, critic = models(6)
    extra = _Extra()
    ref_policy, ref_critic, ref_extra = copy.deepcopy((policy, critic, extra))
    params = [*policy.parameters(), *critic.parameters(), *extra.lin.parameters()]
    ref_params = [*ref_policy.parameters(), *ref_critic.parameters(), *ref_extra.lin.parameters()]
    opt = torch.optim.Adam(params, lr=CFG.lr, eps=CFG.adam_eps)
    ref_opt = torch.optim.Adam(ref_params, lr=CFG.lr, eps=CFG.adam_eps)
    buf = random_buffer(policy, 6)
    objective = PPOObjective(policy, critic, CFG, extra)
    step = PopulationStep([objective], [opt], CFG.max_grad_norm, compile=compiled)
    (stats,) = ppo_update(step, [objective], [buf], [buf.rewards], [torch.Generator().manual_seed(4)])
    want = reference_update(
        ref_policy, ref_critic, ref_opt, buf, buf.rewards, CFG, torch.Generator().manual_seed(4), ref_extra
    )
    assert extra.calls == extra.advanced == 4 and "_seen" not in stats
    for key, value in want.items():
        assert stats[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
    for p, q in zip(params, ref_params):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)


def _exact_logp(member, buf) -> torch.Tensor:
    """The member's own log-probs on the buffer (ratio exactly 1 before any update)."""
    policy = member[0]
    mb_all = mb_mod.minibatch(
        mb_mod.rollout_segments(buf),
        mb_mod.to_segments(buf.rewards, buf.segment_length),
        mb_mod.to_segments(buf.rewards, buf.segment_length),
        torch.arange(buf.h_seg.shape[0] * buf.h_seg.shape[1]),
    )
    with torch.no_grad():
        logits = policy.unroll(mb_all.obs, mb_all.h0, mb_all.starts).logits
        logp = torch.log_softmax(logits, -1).gather(-1, mb_all.actions[..., None])[..., 0]  # [L, S, N]
    seg, n_env = buf.segment_length, buf.actions.shape[1]
    k = buf.actions.shape[0] // seg
    return logp.reshape(seg, k, n_env, -1).transpose(0, 1).reshape(k * seg, n_env, -1)


def _after_one_perm(seed: int, n: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    torch.randperm(n, generator=g)
    return g.get_state()


def test_when_every_member_stops_the_update_ends_with_their_stats(compiled: bool) -> None:
    cfg = dataclasses.replace(CFG, target_kl=1e-6, epochs=3)
    member = _member(9)
    before = _params(member)
    buf = random_buffer(member[0], 9)  # off-policy log-probs: over the target at the first check
    (stats,), gens = _update([member], [buf], [1], cfg, compiled)
    assert stats == {"ppo_updates": 0.0}
    assert all(torch.equal(p, q) for p, q in zip(before, _params(member)))
    assert torch.equal(gens[0].get_state(), _after_one_perm(1, 4))  # later epochs draw nothing


def test_each_members_stats_average_only_the_steps_it_took() -> None:
    from teamgail.algos.ppo import _mean_stats

    on, off = torch.tensor([True, True]), torch.tensor([True, False])
    steps = [
        ({"policy_loss": torch.tensor([1.0, 2.0]), "_bc_h_last": torch.zeros(2)}, on),
        ({"policy_loss": torch.tensor([3.0, 7.0]), "_bc_h_last": torch.zeros(2)}, off),  # member 1 had stopped
    ]
    first, second = _mean_stats(steps, 2)
    assert first == {"policy_loss": 2.0, "ppo_updates": 2.0}
    assert second == {"policy_loss": 2.0, "ppo_updates": 1.0}  # its placeholder 7.0 is left out
    assert _mean_stats([], 2) == [{"ppo_updates": 0.0}, {"ppo_updates": 0.0}]
    never = _mean_stats([({"policy_loss": torch.tensor([1.0, 5.0])}, off)], 2)[1]
    assert never == {"ppo_updates": 0.0}
