"""Behavioural cloning: the loss, gradients through the channel, pretraining, and learning the relay task from demos."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.algos.bc import bc_accuracy, bc_log_probs, bc_loss, bc_pretrain
from teamgail.data.collect import Episode, demonstrations_from_episodes
from teamgail.data.dataset import DemoMeta, Demonstrations
from teamgail.data.samplers import segment_sampler
from teamgail.envs.debug import Relay, make_relay
from teamgail.errors import TeamGailError
from teamgail.nn.policy import TeamPolicy, log_probs

torch.set_num_threads(1)


def relay_demos(env: Relay, rounds: int, seed: int = 0) -> Demonstrations:
    """Whole episodes of the correct relay team: the speaker idles, every listener outputs the speaker's symbol.

    All copies start together and every episode lasts ``horizon`` steps, so each round of ``horizon``
    steps finishes one episode per copy (E·rounds episodes).
    """
    spec, horizon, n = env.spec, env.config.horizon, env.num_envs
    obs = env.reset(seed)
    episodes = []
    for _ in range(rounds):
        rec: list[tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]] = []
        for _ in range(horizon):
            symbol = obs["speaker"][:, 0, 2:].argmax(-1)  # the expert reads the speaker's observation only
            actions = np.zeros((n, spec.n_agents), dtype=np.int64)
            actions[:, 1:] = symbol[:, None]
            res = env.step(actions)
            rec.append((obs, actions, res.reward))
            obs = res.obs
        assert res.done_idx.size == n
        for e in range(n):
            episodes.append(
                Episode(
                    obs={k: np.stack([r[0][k][e] for r in rec]) for k in obs},
                    actions=np.stack([r[1][e] for r in rec]),
                    rewards=np.stack([r[2][e] for r in rec]).astype(np.float32),
                    final_obs={k: v[e] for k, v in res.final_obs.items()},
                    terminated=bool(res.terminated[e]),
                )
            )
    return demonstrations_from_episodes(episodes, DemoMeta.for_spec(spec, "relay-expert", seed))


@torch.no_grad()
def listener_score(policy: TeamPolicy, env: Relay, steps: int, seed: int) -> float:
    """Mean team reward (fraction of listeners outputting the symbol) of the greedy policy over ``steps`` steps."""
    obs, h = env.reset(seed), policy.initial_state(env.num_envs)
    starts = torch.ones(env.num_envs, dtype=torch.bool)
    total = 0.0
    for _ in range(steps):
        out = policy.step({k: torch.from_numpy(v) for k, v in obs.items()}, h, starts)
        res = env.step(out.logits.argmax(-1).numpy())
        total += float(res.reward[:, 0].mean())
        obs, h, starts = res.obs, out.h, torch.from_numpy(res.terminated | res.truncated)
    return total / steps


@pytest.mark.parametrize("comm", ["concat", "attention"])
def test_bc_gradients_reach_the_speakers_encoder(comm: str) -> None:
    env = make_relay(8, seed=0, n_listeners=2, n_symbols=3, horizon=3)
    demos = relay_demos(env, 4)
    policy = TeamPolicy(env.spec, hidden=16, comm=comm, generator=torch.Generator().manual_seed(0))
    s = segment_sampler(demos, env.spec, 4, 6, 16, torch.Generator().manual_seed(0))
    logp, _ = bc_log_probs(policy, s.sample())
    # Only the listeners' log-likelihood: the speaker's encoder gets gradient through its messages alone.
    (-logp[..., 1:].mean()).backward()
    enc = policy.groups["speaker"].sets[0].enc.weight.grad
    assert enc is not None and enc.abs().sum() > 0
    none = TeamPolicy(env.spec, hidden=16, comm="none", generator=torch.Generator().manual_seed(0))
    s.carry(torch.zeros_like(s.h))
    logp, _ = bc_log_probs(none, s.sample())
    (-logp[..., 1:].mean()).backward()
    grad = none.groups["speaker"].sets[0].enc.weight.grad
    assert grad is None or grad.abs().sum() == 0


def test_bc_loss_is_the_mean_negative_log_likelihood_and_carries_states() -> None:
    env = make_relay(4, seed=1, n_listeners=1, n_symbols=2, horizon=5)
    demos = relay_demos(env, 3)
    policy = TeamPolicy(env.spec, hidden=8, comm="concat", generator=torch.Generator().manual_seed(1))
    s = segment_sampler(demos, env.spec, 3, 2, 8, torch.Generator().manual_seed(1))
    state = s.state_dict()
    loss = bc_loss(policy, s)
    seg_state = s.state_dict()
    s.load_state_dict(state)
    seg = s.sample()
    out = policy.unroll(seg.obs, seg.h0, seg.starts)
    assert torch.allclose(loss, -log_probs(out.logits, seg.actions).mean())
    assert torch.allclose(seg_state["h"], out.h_last.detach())  # the lanes' final states are carried on
    assert not seg_state["h"].requires_grad


def test_pretraining_learns_the_relay_only_with_a_channel() -> None:
    env = make_relay(32, seed=2, n_listeners=2, n_symbols=4, horizon=2)
    demos = relay_demos(env, 16)  # 512 episodes, 1024 steps
    scores = {}
    for comm in ("concat", "none"):
        policy = TeamPolicy(env.spec, hidden=32, comm=comm, generator=torch.Generator().manual_seed(2))
        before = [p.detach().clone() for p in policy.parameters()]
        s = segment_sampler(demos, env.spec, 8, 16, 32, torch.Generator().manual_seed(2))
        losses = bc_pretrain(policy, s, epochs=6, lr=3e-3)
        assert len(losses) == 6 and losses[-1] < losses[0]
        assert any(not torch.equal(a, p) for a, p in zip(before, policy.parameters()))
        scores[comm] = listener_score(policy, make_relay(128, seed=3, n_listeners=2, n_symbols=4, horizon=2), 4, 7)
        if comm == "concat":
            acc = bc_accuracy(policy, s, batches=2)
            assert acc[1:].min() > 0.9, acc
    # Chance is 1/4: blind listeners can only beat it through the speaker's messages.
    assert scores["concat"] > 0.9, scores
    assert scores["none"] < 0.4, scores


def test_pretrain_needs_an_epoch() -> None:
    env = make_relay(2, seed=0)
    demos = relay_demos(env, 2)
    policy = TeamPolicy(env.spec, hidden=4, comm="concat")
    with pytest.raises(TeamGailError, match="at least one epoch"):
        bc_pretrain(policy, segment_sampler(demos, env.spec, 2, 2, 4, torch.Generator()), epochs=0)
