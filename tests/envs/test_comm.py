"""The discrete comm-action wrapper of the baselines (thesis §5.2, ENVS.md §6.4)."""

from __future__ import annotations

import numpy as np
import pytest

from teamgail.envs.comm import VOCAB, DiscreteComm, StepDiscreteComm, split_actions, with_discrete_comm
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError


@pytest.mark.parametrize("env_id", ["pp-5x5", "pcp-5x5", "fc-5x5"])
def test_spec_and_shapes(env_id: str) -> None:
    inner = make_env(env_id, num_envs=4, seed=0)
    env = DiscreteComm(inner)
    n = inner.spec.n_agents
    for c_in, c in zip(inner.spec.classes, env.spec.classes):
        assert c.n_actions == c_in.n_actions * VOCAB
        assert c.obs_dim == c_in.obs_dim + (n - 1) * VOCAB
    obs = env.reset(1)
    for c in env.spec.classes:
        assert obs[c.name].shape == (4, c.count, c.obs_dim)
        # Nothing has been said at an episode start.
        assert not obs[c.name][..., -(n - 1) * VOCAB :].any()


def test_symbols_heard_next_step_by_the_others_only() -> None:
    env = DiscreteComm(make_env("pcp-5x5", num_envs=2, seed=0))
    env.reset(3)
    n = env.spec.n_agents
    symbols = np.array([[3, 7, 25], [0, 1, 2]])
    stay = np.full((2, n), 4)
    res = env.step(stay * VOCAB + symbols)
    heard = {c.name: res.obs[c.name][..., -(n - 1) * VOCAB :] for c in env.spec.classes}
    joint = np.concatenate([heard[c.name] for c in env.spec.classes], axis=1).reshape(2, n, n - 1, VOCAB)
    for e in range(2):
        for i in range(n):
            others = [j for j in range(n) if j != i]
            assert [int(np.argmax(joint[e, i, k])) for k in range(n - 1)] == [symbols[e, j] for j in others]
            assert joint[e, i].sum() == n - 1


def test_env_part_matches_the_inner_env() -> None:
    """Same seed and the env part of the actions give the inner env's trajectory and rewards."""
    plain, wrapped = make_env("pp-5x5", num_envs=8, seed=0), DiscreteComm(make_env("pp-5x5", num_envs=8, seed=0))
    o_plain, o_wrapped = plain.reset(5), wrapped.reset(5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        np.testing.assert_array_equal(o_wrapped["predator"][..., : o_plain["predator"].shape[-1]], o_plain["predator"])
        a = rng.integers(0, 5 * VOCAB, size=(8, 3))
        env_a, _ = split_actions(a)
        r1, r2 = plain.step(env_a), wrapped.step(a)
        np.testing.assert_array_equal(r1.reward, r2.reward)
        np.testing.assert_array_equal(r1.terminated, r2.terminated)
        np.testing.assert_array_equal(r1.truncated, r2.truncated)
        # Copies that just reset hear nothing.
        assert not r2.obs["predator"][r2.done_idx][..., -2 * VOCAB :].any()
        o_plain, o_wrapped = r1.obs, r2.obs


class _PublicOnly:
    """A built-in env seen only through reset/step (what a user env offers): not restorable, no array hooks."""

    restorable = False

    def __init__(self, env) -> None:  # type: ignore[no-untyped-def]
        self.env = env

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.env, name)


@pytest.mark.parametrize("env_id", ["pcp-5x5", "fc-5x5"])
def test_step_wrapper_equals_the_array_state_wrapper(env_id: str) -> None:
    """StepDiscreteComm (user envs) gives exactly DiscreteComm's observations, rewards and episode ends."""
    a = DiscreteComm(make_env(env_id, num_envs=6, seed=0))
    b = with_discrete_comm(_PublicOnly(make_env(env_id, num_envs=6, seed=0)))  # type: ignore[arg-type]
    assert isinstance(b, StepDiscreteComm) and b.spec == a.spec
    obs_a, obs_b = a.reset(5), b.reset(5)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(200):
        for k in obs_a:
            np.testing.assert_array_equal(obs_a[k], obs_b[k])
        actions = rng.integers(0, a.spec.n_actions, size=(6, a.spec.n_agents))
        ra, rb = a.step(actions), b.step(actions)
        for field in ("reward", "terminated", "truncated", "done_idx", "episode_length", "success"):
            np.testing.assert_array_equal(getattr(ra, field), getattr(rb, field))
        for k in ra.final_obs:
            np.testing.assert_array_equal(ra.final_obs[k], rb.final_obs[k])
        obs_a, obs_b, ends = ra.obs, rb.obs, ends + ra.done_idx.size
    assert ends > 5  # episode ends (final obs hearing the last symbols, fresh ones silent) were compared
    with pytest.raises(TeamGailError, match="out of range"):
        b.step(np.full((6, a.spec.n_agents), 10**6))


def test_split_actions_inverts_the_product_on_arrays_and_tensors() -> None:
    import torch

    env_a, symbols = np.arange(5).reshape(5, 1) * np.ones((1, 3), dtype=np.int64), np.array([0, 7, VOCAB - 1])
    product = env_a * VOCAB + symbols  # [5, 3]
    for joint in (product, torch.from_numpy(product)):
        got_env, got_sym = split_actions(joint)
        assert type(got_env) is type(joint)
        np.testing.assert_array_equal(np.asarray(got_env), env_a)
        np.testing.assert_array_equal(np.asarray(got_sym), np.broadcast_to(symbols, (5, 3)))
