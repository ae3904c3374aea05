"""The GAIL glue: reward from the current discriminator, the discriminator hook, the extra loss terms, GAIL on relay."""

from __future__ import annotations

import copy
import dataclasses
import math
import statistics

import pytest
import torch
from test_bc import relay_demos
from torch import nn

from teamgail.algos import PPOConfig, collect_rollout, make_learner, ppo_loss, start_carry, train_iteration
from teamgail.algos.bc import bc_loss
from teamgail.algos.imitation import Imitation
from teamgail.algos.minibatches import Minibatch, to_segments
from teamgail.data.collect import collect_demonstrations
from teamgail.data.samplers import demo_sampler, segment_sampler
from teamgail.discriminators import DiscriminatorTrainer, discriminator_loss, make_discriminator
from teamgail.discriminators.absorbing import AbsorbingState, absorbing_share
from teamgail.discriminators.rewards import log_d
from teamgail.envs.debug import make_relay
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy
from teamgail.nn.reverse import make_reverse, reconstruction_loss

torch.set_num_threads(1)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def pcp() -> dict:
    """A pcp-5x5 rollout of a random-init policy and 600 expert demo steps."""
    env = make_env("pcp-5x5", 16, seed=0)
    policy = TeamPolicy(env.spec, hidden=16, comm="concat", generator=_gen(0))
    buf, _ = collect_rollout(env, policy, start_carry(env, policy, 0), 512, _gen(1))
    demos = collect_demonstrations("pcp-5x5", 600, seed=0, num_envs=8)
    return {"env": env, "policy": policy, "buf": buf, "demos": demos}


def _imitation(pcp: dict, kind: str = "mixed", lr: float = 1e-3, **kw) -> Imitation:
    spec = pcp["env"].spec
    trainer = DiscriminatorTrainer(make_discriminator(kind, spec, 32, _gen(2)), lr)
    expert = None if kind == "control" else demo_sampler(pcp["demos"], spec, _gen(3))
    return Imitation(pcp["policy"], trainer, expert, _gen(4), **kw)


@torch.no_grad()
def _pool_loss(im: Imitation, pcp: dict) -> float:
    """L_D over the whole rollout and all demos (the run's data)."""
    buf, demos, spec = pcp["buf"], pcp["demos"], pcp["env"].spec
    disc = im.trainer.disc
    expert = disc(
        {k: torch.from_numpy(v) for k, v in demos.class_obs(spec).items()}, torch.from_numpy(demos.joint_actions())
    )
    return float(discriminator_loss(expert, disc(buf.obs, buf.actions)))


@pytest.mark.parametrize("kind", ["local", "central", "mixed"])
def test_discriminator_hook_reduces_the_loss_on_the_runs_data(pcp: dict, kind: str) -> None:
    im = _imitation(pcp, kind)
    before = _pool_loss(im, pcp)
    for _ in range(16):
        stats = im.fit_reward(pcp["buf"])
    assert stats["disc_steps"] == 512 // 128
    after = _pool_loss(im, pcp)
    assert after < before - 0.05, (before, after)


def test_rewards_come_from_the_current_discriminator_without_grad(pcp: dict) -> None:
    im = _imitation(pcp)
    buf = pcp["buf"]
    r = im.reward_fn(buf)
    assert r.shape == buf.actions.shape and not r.requires_grad and bool((r <= 0).all())
    with torch.no_grad():
        assert torch.allclose(r, log_d(im.trainer.disc(buf.obs, buf.actions)))
    im.fit_reward(buf)  # the discriminator changes, so do the rewards
    assert not torch.allclose(r, im.reward_fn(buf))


def test_control_discriminator_never_changes_and_needs_no_demos(pcp: dict) -> None:
    im = _imitation(pcp, "control")
    before = [p.clone() for p in im.trainer.disc.parameters()]
    stats = im.fit_reward(pcp["buf"])
    assert stats["disc_steps"] == 0
    assert all(torch.equal(a, b) for a, b in zip(before, im.trainer.disc.parameters()))
    with pytest.raises(TeamGailError, match="needs demonstrations"):
        Imitation(
            pcp["policy"], DiscriminatorTrainer(make_discriminator("mixed", pcp["env"].spec), 1e-3), None, _gen(0)
        )


def _minibatch(pcp: dict, policy: TeamPolicy, critic: CentralCritic) -> Minibatch:
    buf = pcp["buf"]
    idx = torch.arange(4)
    seg = lambda x: to_segments(x, 8)[:, idx]  # noqa: E731
    mb = Minibatch(
        obs={k: seg(v) for k, v in buf.obs.items()},
        actions=seg(buf.actions),
        old_logp=seg(buf.logp),
        advantages=seg(buf.rewards),
        returns=seg(buf.rewards),
        starts=seg(buf.starts),
        h0=buf.h_seg.reshape(-1, *buf.h_seg.shape[2:])[idx],
        segments=idx,
    )
    return ppo_loss(policy, critic, mb, PPOConfig())[2]


@pytest.mark.parametrize("bc_weight", [0.0, 0.5])
def test_extra_loss_is_weighted_reconstruction_plus_online_bc(pcp: dict, bc_weight: float) -> None:
    spec, policy = pcp["env"].spec, pcp["policy"]
    reverse = make_reverse("concat", spec, 16, 16, _gen(5))
    bc = segment_sampler(pcp["demos"], spec, 8, 4, 16, _gen(6))
    im = _imitation(pcp, reverse=reverse, rec_weight=0.1, bc=bc, bc_weight=bc_weight)
    mb = _minibatch(pcp, policy, CentralCritic(spec, 16, generator=_gen(7)))
    state = bc.state_dict()
    terms = im.hooks()["extra_loss"]
    assert terms is not None and set(terms.modules()) == {"reverse"}
    batch = terms.batch()
    got, stats = terms.loss(policy, nn.ModuleDict(terms.modules()), mb, batch)
    terms.advance(stats)
    after = bc.state_dict()
    bc.load_state_dict(state)
    want = 0.1 * reconstruction_loss(reverse, mb.out.logits, mb.out.messages)
    if bc_weight > 0:
        want = want + bc_weight * bc_loss(policy, bc)
        assert {"rec_loss", "bc_loss"} <= set(stats)
        assert not torch.equal(after["h"], state["h"])  # the BC lanes' GRU states were carried on
    else:  # no BC term: the demo segments are not even drawn
        assert batch[1] is None
        assert after["queue_pos"] == state["queue_pos"] and torch.equal(after["h"], state["h"])
        assert set(stats) == {"rec_loss"}
    assert torch.allclose(got, want)
    got.backward()  # L_R and L_BC reach the policy and the reverse model
    assert all(p.grad is not None for p in reverse.parameters())
    assert policy.groups["predator"].sets[0].enc.weight.grad.abs().sum() > 0
    policy.zero_grad(set_to_none=True)


def test_hooks_skip_the_extra_loss_without_weights(pcp: dict) -> None:
    assert _imitation(pcp).hooks()["extra_loss"] is None
    with pytest.raises(TeamGailError, match="reverse model"):
        _imitation(pcp, rec_weight=0.1)
    with pytest.raises(TeamGailError, match="segment sampler"):
        _imitation(pcp, bc_weight=0.1)


def test_state_round_trip_resumes_the_discriminator_exactly(pcp: dict) -> None:
    a = _imitation(pcp)
    a.fit_reward(pcp["buf"])
    state = copy.deepcopy(a.state_dict())  # a state_dict aliases the live tensors; a checkpoint is a copy
    a.fit_reward(pcp["buf"])
    b = _imitation(pcp)
    b.load_state_dict(state)
    b.fit_reward(pcp["buf"])
    assert all(torch.equal(x, y) for x, y in zip(a.trainer.disc.parameters(), b.trainer.disc.parameters()))


def test_absorbing_states_add_the_terminal_reward_and_learn_from_episode_ends(pcp: dict) -> None:
    # A random-init policy ends no episode in 32 steps: mark every copy's step 7 terminated instead.
    terminated = torch.zeros_like(pcp["buf"].terminated)
    terminated[7] = True
    buf, n_agents = dataclasses.replace(pcp["buf"], terminated=terminated), pcp["env"].spec.n_agents
    share = absorbing_share(pcp["demos"].terminated)
    make = lambda: _imitation(pcp, absorbing=AbsorbingState(n_agents, 1e-2, 0.99), expert_absorbing_share=share)  # noqa: E731
    plain, im = _imitation(pcp), make()  # the same initial discriminator
    extra = im.reward_fn(buf) - plain.reward_fn(buf)
    want = buf.terminated.unsqueeze(-1).float() * (0.99 / 0.01 * math.log(0.5))  # logit 0 at the start
    assert torch.allclose(extra, want.expand_as(extra), atol=1e-4)
    stats = im.fit_reward(buf)
    # The expert ends its episodes sooner than a random policy, so s_a is scored expert-like.
    assert share > stats["absorbing_share_policy"] > 0 and stats["absorbing_logit"] > 0
    state = copy.deepcopy(im.state_dict())
    im.fit_reward(buf)
    resumed = make()
    resumed.load_state_dict(state)
    resumed.fit_reward(buf)
    assert torch.equal(im.absorbing.logit, resumed.absorbing.logit)
    with pytest.raises(TeamGailError, match="lacks absorbing"):
        resumed.load_state_dict(plain.state_dict())
    old = {k: v for k, v in plain.state_dict().items() if k != "absorbing"}  # a checkpoint from before the switch
    _imitation(pcp).load_state_dict(copy.deepcopy(old))


def test_gail_learns_the_relay_task() -> None:
    """GAIL alone (mixed discriminator reward, no BC): the blind listener well above chance (1/2) in ~3 s.

    Measured over seeds 0-7 with this setup: 0.81-0.94 after 12 iterations, ≥ 0.99 after 18.
    """
    env = make_relay(64, seed=0, n_listeners=1, n_symbols=2, horizon=1)
    demos = relay_demos(make_relay(16, seed=1, n_listeners=1, n_symbols=2, horizon=1), 32)
    policy = TeamPolicy(env.spec, 32, "concat", generator=_gen(0))
    learner = make_learner(env, policy, CentralCritic(env.spec, 32, generator=_gen(0)), PPOConfig(512, 8, 16), 0)
    # A fast discriminator (lr 3e-3, 8 steps of 64 per iteration): at 1e-3 / 128 only some seeds learn in time.
    trainer = DiscriminatorTrainer(make_discriminator("mixed", env.spec, 32, _gen(1)), 3e-3)
    im = Imitation(policy, trainer, demo_sampler(demos, env.spec, _gen(2)), _gen(3), disc_batch=64)
    history = [train_iteration(learner, **im.hooks())["env_reward"] for _ in range(15)]
    assert statistics.fmean(history[:2]) < 0.65
    assert statistics.fmean(history[-3:]) > 0.8, history


def _shifted(buf, k: int):  # type: ignore[no-untyped-def]
    """The rollout with every observation shifted by k: a distinct rollout of the same shapes."""
    return dataclasses.replace(buf, obs={c: v + k for c, v in buf.obs.items()})


def test_the_replay_pools_the_last_rollouts_for_the_policy_side_and_resumes_them(pcp: dict) -> None:
    bufs = [_shifted(pcp["buf"], k) for k in range(4)]
    im = _imitation(pcp, disc_replay=3)
    for buf in bufs:
        im.fit_reward(buf)
    assert [o for o, _ in im.replay] == [b.obs for b in bufs[1:]]  # the last three, oldest first
    side = im._policy_side(bufs[3])  # a fifth call keeps bufs[2:] and this one again
    n = bufs[0].num_steps
    assert side.size == 3 * n
    for c in pcp["buf"].obs:  # the pool is those rollouts' transitions, in order
        want = torch.cat([b.obs[c].flatten(0, 1) for b in (bufs[2], bufs[3], bufs[3])])
        torch.testing.assert_close(side.obs[c], want)
    # The replay travels in the checkpoint: a fresh Imitation restored from it pools the same rollouts.
    again = _imitation(pcp, disc_replay=3)
    again.load_state_dict(copy.deepcopy(im.state_dict()))
    assert all(torch.equal(a[1], b[1]) for a, b in zip(again.replay, im.replay)) and len(again.replay) == 3
    with pytest.raises(TeamGailError, match="keeps 3 rollouts, this run 2"):
        _imitation(pcp, disc_replay=2).load_state_dict(im.state_dict())
    with pytest.raises(TeamGailError, match="disc_replay"):
        _imitation(pcp, disc_replay=0)


def test_without_replay_the_policy_side_is_the_fresh_rollout_alone(pcp: dict) -> None:
    im = _imitation(pcp)
    side = im._policy_side(pcp["buf"])
    assert side.size == pcp["buf"].num_steps and im.replay == [] and im.state_dict()["replay"] == []
