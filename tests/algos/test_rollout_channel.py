"""A constrained channel in training: PPO replays the rollout's draws (ratio 1), populations and resumes stay exact."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch

from teamgail.algos import step as step_mod
from teamgail.algos.minibatches import minibatch, rollout_segments, to_segments
from teamgail.algos.ppo import PPOConfig, compute_advantages, ppo_loss
from teamgail.algos.rollout import collect_rollout, start_carry
from teamgail.cli import main
from teamgail.envs.registry import make_env
from teamgail.experiment import population as pop
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig
from teamgail.nn import CentralCritic, TeamPolicy, log_probs
from teamgail.nn.channel import ChannelConfig

torch.set_num_threads(1)

E, STEPS, SEG = 4, 64, 8
EVERYTHING = ChannelConfig(noise=0.3, drop=0.3, bits=2, range=1, delay=1)
CHANNELS = [ChannelConfig(noise=0.5), ChannelConfig(drop=0.5), ChannelConfig(bits=1), ChannelConfig(range=1)]
CHANNELS += [ChannelConfig(delay=1), EVERYTHING]


def _replay(comm: str, channel: ChannelConfig, drop_draws: bool = False) -> tuple[float, float]:
    """(max |log π_new - log π_old| over every segment, approx KL) of a second rollout's PPO re-run, no update."""
    env = make_env("pcp-5x5", E, 0, max_steps=5)  # short episodes: resets inside segments, truncations
    gen = torch.Generator().manual_seed(0)
    policy = TeamPolicy(env.spec, 16, comm, generator=gen, channel=channel)
    carry = start_carry(env, policy, 0)
    for _ in range(2):  # the second starts from a carried GRU state and carried messages
        buf, carry = collect_rollout(env, policy, carry, STEPS, gen, SEG)
    assert buf.starts[1:].any() and buf.truncated.any()
    critic = CentralCritic(env.spec, 16, generator=gen)
    cfg = PPOConfig(rollout_steps=STEPS, segments_per_minibatch=32)
    adv, ret = compute_advantages(critic, buf, buf.rewards, cfg)
    seg = rollout_segments(buf)
    mb = minibatch(seg, to_segments(adv, SEG), to_segments(ret, SEG), torch.arange(seg["h0"].shape[0]))
    if drop_draws:  # resampling instead of replaying: what the stored draws are for
        fresh = collect_rollout(env, policy, carry, STEPS, gen, SEG)[0]
        mb = mb._replace(channel=minibatch(rollout_segments(fresh), mb.advantages, mb.returns, mb.segments).channel)
    with torch.no_grad():
        _, stats, mb = ppo_loss(policy, critic, mb, cfg)
    assert mb.out is not None
    gap = (log_probs(mb.out.logits, mb.actions) - mb.old_logp).abs().max()
    return float(gap), float(stats["approx_kl"])


@pytest.mark.parametrize("comm", ["concat", "attention"])
@pytest.mark.parametrize("channel", CHANNELS, ids=lambda c: c.describe())
def test_ppo_replays_the_rollout_channel_so_the_ratio_is_one(comm: str, channel: ChannelConfig) -> None:
    gap, kl = _replay(comm, channel)
    assert gap < 1e-5 and kl < 1e-10


@pytest.mark.parametrize("comm", ["concat", "attention"])
def test_resampled_draws_would_move_the_ratio(comm: str) -> None:
    gap, _ = _replay(comm, ChannelConfig(noise=0.5, drop=0.5), drop_draws=True)
    assert gap > 1e-2


def test_the_perfect_channel_stores_nothing_and_draws_nothing() -> None:
    env = make_env("pcp-5x5", E, 0)
    gens = [torch.Generator().manual_seed(3) for _ in range(2)]
    bufs = []
    for gen, channel in zip(gens, (None, ChannelConfig())):
        policy = TeamPolicy(env.spec, 16, "concat", generator=torch.Generator().manual_seed(0), channel=channel)
        bufs.append(collect_rollout(env, policy, start_carry(env, policy, 0), STEPS, gen, SEG)[0])
    assert bufs[0].channel_draws() == (None, None, None)
    assert torch.equal(bufs[0].actions, bufs[1].actions) and torch.equal(bufs[0].logp, bufs[1].logp)
    assert torch.equal(gens[0].get_state(), gens[1].get_state())


TINY = TrainConfig(
    env="pcp-5x5",
    method="ours",
    iterations=2,
    num_envs=4,
    eval_every=2,
    eval_episodes=2,
    checkpoint_every=1,
    model=ModelConfig(hidden=8, critic_hidden=8, comm="attention"),
    ppo=PPOConfig(rollout_steps=32, segment_length=4, segments_per_minibatch=4, epochs=1),
    imitation=ImitationConfig(demo_steps=100, disc_lr=1e-3, disc_batch=16),
    channel=EVERYTHING,
    eval_channel=ChannelConfig(noise=0.5, range=2),
)


def _same_run(a: Path, b: Path) -> None:
    ra, rb = (run_mod.MetricsFile.read(d / "metrics.csv") for d in (a, b))
    assert ra and len(ra) == len(rb)
    for x, y in zip(ra, rb):
        for k in x:
            if x[k] and not k.startswith(run_mod.TIMING_PREFIX):
                assert float(x[k]) == pytest.approx(float(y[k]), rel=1e-4, abs=1e-6, nan_ok=True), k
    pa, pb = (torch.load(d / "checkpoint.pt", weights_only=True)["policy"] for d in (a, b))
    for name in pa:
        torch.testing.assert_close(pa[name], pb[name], rtol=1e-4, atol=1e-5, msg=name)


def test_population_members_equal_their_single_runs_under_a_constrained_channel(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The vmapped program that --compile compiles, run uncompiled (the same traced function) to stay fast."""
    monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    members = [dataclasses.replace(TINY, seed=s, compile=True) for s in (0, 1)]
    pop.train_population(members, tmp_path / "pop")
    monkeypatch.undo()
    for s in (0, 1):
        run_mod.train(dataclasses.replace(TINY, seed=s), run_dir=tmp_path / f"single-{s}")
        _same_run(tmp_path / "pop" / f"seed-{s}", tmp_path / f"single-{s}")


def test_a_killed_run_on_a_delayed_noisy_channel_resumes_exactly(tmp_path: Path) -> None:
    full = dataclasses.replace(TINY, iterations=3, eval_every=1)
    run_mod.train(full, run_dir=tmp_path / "full")
    run_mod.train(dataclasses.replace(full, iterations=1), run_dir=tmp_path / "crash")
    main(["train", "--resume", str(tmp_path / "crash"), "--iterations", "3", "--no-progress"])
    _same_run(tmp_path / "full", tmp_path / "crash")
    shutil.rmtree(tmp_path / "full")


def test_an_epochs_minibatches_are_the_slices_of_its_shuffle_for_every_member_and_field() -> None:
    from teamgail.algos.minibatches import epoch_minibatches
    from teamgail.algos.step import member_slice

    env = make_env("pcp-5x5", E, 0, max_steps=5)
    gen = torch.Generator().manual_seed(1)
    policy = TeamPolicy(env.spec, 16, "concat", generator=gen, channel=EVERYTHING)  # noise, masks and delay drawn
    carry = start_carry(env, policy, 0)
    bufs = []
    for _ in range(2):  # two members' rollouts
        buf, carry = collect_rollout(env, policy, carry, STEPS, gen, SEG)
        bufs.append(buf)
    segs = [rollout_segments(b) for b in bufs]
    cuts = [(to_segments(b.rewards * (k + 1), SEG), to_segments(b.rewards - k, SEG)) for k, b in enumerate(bufs)]
    n_seg = segs[0]["h0"].shape[0]
    b = 5  # does not divide S: a last, shorter minibatch
    assert n_seg % b
    perms = [torch.randperm(n_seg, generator=gen) for _ in bufs]
    dealt = epoch_minibatches(segs, cuts, perms, b)
    assert len(dealt) == -(-n_seg // b)
    for j, mbs in enumerate(dealt):
        for k in range(2):
            got = member_slice(mbs, k)
            want = minibatch(segs[k], *cuts[k], perms[k][j * b : (j + 1) * b])
            assert got.channel is not None and want.channel is not None
            assert all(x is not None for x in want.channel)
            for name, x, y in [*zip(want._fields, got, want)][:8]:
                if isinstance(y, dict):
                    assert all(torch.equal(x[c], y[c]) for c in y), name
                else:
                    assert torch.equal(x, y), name
            for x, y in zip(got.channel, want.channel):
                assert torch.equal(x, y)
