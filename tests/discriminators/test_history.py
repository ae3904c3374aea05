"""The discriminator's history (``--imitation.disc-history k``): each lag against a naive loop, never across an
episode start, the same however the sequence is cut, the demos' episodes, and the grown spec."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from disc_helpers import TRAINED_KINDS, hetero_spec, random_actions, random_obs

from teamgail.algos.ppo import PPOConfig
from teamgail.data.collect import collect_demonstrations
from teamgail.discriminators import make_discriminator
from teamgail.discriminators.history import demo_history, history_spec, with_history
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experiment.config import ImitationConfig, TrainConfig, resolve
from teamgail.experiment.run import setup_run

T, E = 7, 3


def _sequence(seed: int = 0):
    spec, gen = hetero_spec(), torch.Generator().manual_seed(seed)
    obs, actions = random_obs(spec, (T, E), gen), random_actions(spec, (T, E), gen)
    starts = torch.zeros(T, E, dtype=torch.bool)
    starts[0, 0] = starts[3, 0] = starts[4, 1] = starts[6, 2] = True  # lane 2 begins mid-episode (a tail's job)
    return spec, obs, actions, starts


def _naive(spec, k, obs, actions, starts):
    """Row by row: lag j of (t, e) is (o, onehot a) of t − j when t − j ≥ 0 and no start in (t − j, t], else 0."""
    out = {c.name: torch.zeros(T, E, c.count, c.obs_dim + (k - 1) * (c.obs_dim + c.n_actions)) for c in spec.classes}
    first = 0
    for c in spec.classes:
        for t in range(T):
            for e in range(E):
                row = [obs[c.name][t, e]]
                for j in range(1, k):
                    ok = t - j >= 0 and not bool(starts[t - j + 1 : t + 1, e].any())
                    o = obs[c.name][t - j, e] if ok else torch.zeros_like(obs[c.name][t, e])
                    a = actions[t - j, e, first : first + c.count] if ok else None
                    hot = F.one_hot(a, c.n_actions).float() if ok else torch.zeros(c.count, c.n_actions)
                    row += [o, hot]
                out[c.name][t, e] = torch.cat(row, dim=-1)
        first += c.count
    return out


@pytest.mark.parametrize("k", [2, 3])
def test_each_lag_is_the_step_before_in_the_same_episode_and_zero_across_a_start(k: int) -> None:
    spec, obs, actions, starts = _sequence()
    got, _ = with_history(spec, k, obs, actions, starts)
    want = _naive(spec, k, obs, actions, starts)
    for name in want:
        torch.testing.assert_close(got[name], want[name], rtol=0, atol=0)
    # spot checks of the cases the loop covers: t = 3 starts lane 0 (no past), t = 4 reads t = 3 only
    o = obs["predator"]
    assert torch.equal(got["predator"][3, 0, :, 20:40], torch.zeros(3, 20))
    assert torch.equal(got["predator"][4, 0, :, 20:40], o[3, 0])
    assert got["predator"].shape[-1] == 20 + (k - 1) * (20 + 5)


@pytest.mark.parametrize("cut", [1, 2, 5])
def test_a_sequence_cut_in_two_with_its_tail_carried_equals_it_whole(cut: int) -> None:
    spec, obs, actions, starts = _sequence(1)
    whole, _ = with_history(spec, 3, obs, actions, starts)
    head, tail = with_history(spec, 3, {n: o[:cut] for n, o in obs.items()}, actions[:cut], starts[:cut])
    assert tail.actions.dtype == torch.long and tail.starts.dtype == torch.bool  # what a checkpoint keeps
    rest, _ = with_history(spec, 3, {n: o[cut:] for n, o in obs.items()}, actions[cut:], starts[cut:], tail)
    for name in whole:
        torch.testing.assert_close(torch.cat([head[name], rest[name]]), whole[name], rtol=0, atol=0)
    # without the tail the cut's first steps would lose their past (lane 1 has no start there)
    cold, _ = with_history(spec, 3, {n: o[cut:] for n, o in obs.items()}, actions[cut:], starts[cut:])
    assert not torch.equal(cold["predator"][0, 1], rest["predator"][0, 1])


@pytest.mark.parametrize("kind", TRAINED_KINDS)
def test_the_grown_spec_is_what_a_discriminator_of_the_history_reads(kind: str) -> None:
    spec, obs, actions, starts = _sequence(2)
    grown = history_spec(spec, 3)
    assert [c.obs_dim for c in grown.classes] == [20 + 2 * 25, 2 + 2 * 8]
    assert [(c.name, c.count, c.n_actions) for c in grown.classes] == [
        (c.name, c.count, c.n_actions) for c in spec.classes
    ]
    disc = make_discriminator(kind, grown, 16, torch.Generator().manual_seed(0))
    seen, _ = with_history(spec, 3, obs, actions, starts)
    assert disc(seen, actions).shape == (T, E, spec.n_agents)


def test_the_demos_look_back_within_their_own_episodes_only() -> None:
    env = make_env("pp-5x5", 4, 0)
    demos = collect_demonstrations("pp-5x5", 120, seed=0)
    obs, actions = demo_history(demos, env.spec, 2)
    raw = demos.class_obs(env.spec)["predator"]
    seen = obs["predator"].numpy()
    starts = np.asarray(demos.episode_starts)
    assert len(starts) > 2 and np.all(seen[starts, :, 5:] == 0)  # an episode's first step has no past
    inner = np.setdiff1d(np.arange(len(seen)), starts)
    np.testing.assert_array_equal(seen[inner, :, 5:10], raw[inner - 1])  # the step before, its own episode's
    hot = np.eye(5)[demos.joint_actions()[inner - 1]]
    np.testing.assert_array_equal(seen[inner, :, 10:], hot)
    assert torch.equal(actions, torch.from_numpy(demos.joint_actions()))


def test_a_saved_tail_of_another_length_or_team_is_refused(tmp_path: Path) -> None:
    im = ImitationConfig(demo_steps=200, bc="none", disc_lr=1e-3, absorbing=True, disc_history=3)
    cfg = resolve(TrainConfig(env="pp-5x5", method="ours", num_envs=4, ppo=PPOConfig(rollout_steps=32), imitation=im))
    _, imitation = setup_run(cfg, tmp_path)
    assert imitation is not None
    spec = imitation.policy.spec
    _, actions = random_obs(spec, (2, 4), torch.Generator()), random_actions(spec, (2, 4), torch.Generator())
    good = {
        "obs": {"predator": torch.zeros(2, 4, 3, 5)},
        "actions": actions,
        "starts": torch.zeros(2, 4, dtype=torch.bool),
    }
    state = imitation.state_dict()
    imitation.load_state_dict({**state, "history_tail": good})
    assert imitation.tail is not None and imitation.tail.actions.shape == (2, 4, 3)
    short = {k: (v[:1] if k != "obs" else {"predator": v["predator"][:1]}) for k, v in good.items()}
    wide = {**good, "obs": {"predator": torch.zeros(2, 4, 3, 6)}}
    for bad in (short, wide, {**good, "starts": torch.zeros(2, 4)}):
        with pytest.raises(TeamGailError, match="saved discriminator history"):
            imitation.load_state_dict({**state, "history_tail": bad})
