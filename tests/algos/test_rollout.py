"""Rollouts: segment-start states reproduce the behaviour log-probs (ratio 1), starts, carry, final obs, stats."""

from __future__ import annotations

import pytest
import torch

from teamgail.algos.minibatches import Minibatch, to_segments
from teamgail.algos.ppo import PPOConfig, compute_advantages, ppo_loss
from teamgail.algos.rollout import RolloutBuffer, collect_rollout, start_carry
from teamgail.envs.base import BatchedEnv
from teamgail.envs.debug import make_relay
from teamgail.envs.registry import make_env
from teamgail.nn import COMM_MODES, CentralCritic, TeamPolicy, log_probs

E, STEPS, SEG = 4, 64, 8


def _setup(env: BatchedEnv, comm: str, seed: int = 0) -> tuple[TeamPolicy, torch.Generator]:
    gen = torch.Generator().manual_seed(seed)
    return TeamPolicy(env.spec, 16, comm, generator=gen), gen


def _segment_logp(policy: TeamPolicy, buf: RolloutBuffer) -> tuple[torch.Tensor, torch.Tensor]:
    obs = {k: to_segments(v, SEG) for k, v in buf.obs.items()}
    h0 = buf.h_seg.reshape(-1, *buf.h_seg.shape[2:])
    with torch.no_grad():
        out = policy.unroll(obs, h0, to_segments(buf.starts, SEG))
    return log_probs(out.logits, to_segments(buf.actions, SEG)), to_segments(buf.logp, SEG)


@pytest.mark.parametrize("comm", COMM_MODES)
@pytest.mark.parametrize("env_id", ["pp-5x5", "pcp-5x5"])
def test_stored_segment_states_reproduce_log_probs(comm: str, env_id: str) -> None:
    env = make_env(env_id, E, 0, max_steps=5)  # short episodes: resets inside segments and truncations
    policy, gen = _setup(env, comm)
    carry = start_carry(env, policy, 0)
    for _ in range(2):  # the second rollout starts from a carried, non-zero state
        buf, carry = collect_rollout(env, policy, carry, STEPS, gen, SEG)
        new, old = _segment_logp(policy, buf)
        assert buf.starts[1:].any() and buf.truncated.any()
        assert (new - old).abs().max() < 1e-5
    critic = CentralCritic(env.spec, 16, generator=gen)
    cfg = PPOConfig(rollout_steps=STEPS, segments_per_minibatch=4)
    adv, ret = compute_advantages(critic, buf, buf.rewards, cfg)
    idx = torch.arange(4)
    seg = {k: to_segments(v, SEG)[:, idx] for k, v in buf.obs.items()}
    mb = Minibatch(
        seg,
        to_segments(buf.actions, SEG)[:, idx],
        to_segments(buf.logp, SEG)[:, idx],
        to_segments(adv, SEG)[:, idx],
        to_segments(ret, SEG)[:, idx],
        to_segments(buf.starts, SEG)[:, idx],
        buf.h_seg.reshape(-1, *buf.h_seg.shape[2:])[idx],
        idx,
    )
    _, stats, mb = ppo_loss(policy, critic, mb, cfg)
    assert float(stats["approx_kl"]) < 1e-10 and float(stats["clip_frac"]) == 0.0
    assert mb.out is not None and mb.out.logits.shape[:2] == (SEG, 4)


def test_starts_carry_and_segment_states() -> None:
    env = make_env("pp-5x5", E, 0, max_steps=5)
    policy, gen = _setup(env, "concat")
    carry = start_carry(env, policy, 0)
    buf, carry2 = collect_rollout(env, policy, carry, STEPS, gen, SEG)
    assert buf.starts[0].all()  # a fresh env starts every copy
    torch.testing.assert_close(buf.starts[1:], buf.done[:-1], atol=0, rtol=0)
    torch.testing.assert_close(carry2.starts, buf.done[-1], atol=0, rtol=0)
    # Unrolling segment k from its stored state ends in the stored state of segment k + 1.
    seg_obs = {k: v.reshape(-1, SEG, E, *v.shape[2:]) for k, v in buf.obs.items()}
    seg_starts = buf.starts.reshape(-1, SEG, E)
    with torch.no_grad():
        for k in range(buf.h_seg.shape[0] - 1):
            out = policy.unroll({c: v[k] for c, v in seg_obs.items()}, buf.h_seg[k], seg_starts[k])
            torch.testing.assert_close(out.h_last, buf.h_seg[k + 1], atol=1e-5, rtol=0)
    buf2, _ = collect_rollout(env, policy, carry2, STEPS, gen, SEG)
    torch.testing.assert_close(buf2.h_seg[0], carry2.h, atol=0, rtol=0)
    torch.testing.assert_close(buf2.starts[0], carry2.starts, atol=0, rtol=0)
    assert buf.h_seg.abs().sum() > 0


def test_final_observations_and_episode_stats_of_truncated_episodes() -> None:
    env = make_relay(E, 0, horizon=2, truncate=True)
    policy, gen = _setup(env, "none")
    buf, _ = collect_rollout(env, policy, start_carry(env, policy, 0), STEPS, gen, SEG)
    assert not buf.terminated.any()
    t_idx, e_idx = buf.truncated.nonzero(as_tuple=True)
    assert len(t_idx) == STEPS // 2 and buf.final_actions.shape == (len(t_idx), env.spec.n_agents)
    # The symbol is fixed within an episode, so the final obs equals the obs of the episode's last step.
    torch.testing.assert_close(buf.final_obs["speaker"], buf.obs["speaker"][t_idx, e_idx], atol=0, rtol=0)
    assert (buf.episode_length == 2).all() and buf.episode_length.size == len(t_idx)
    assert buf.last_obs["speaker"].shape == (E, 1, 4) and buf.last_actions.shape == (E, env.spec.n_agents)


def test_bad_rollout_shape_is_a_clear_error() -> None:
    env = make_relay(3, 0)
    policy, gen = _setup(env, "none")
    with pytest.raises(Exception, match="multiple of segment_length"):
        collect_rollout(env, policy, start_carry(env, policy, 0), 64, gen, SEG)
