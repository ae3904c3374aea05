"""Reward transforms of discriminator logits: formulas, signs, monotonicity, finiteness when saturated."""

from __future__ import annotations

import pytest
import torch
from disc_helpers import random_actions, random_obs

from teamgail.discriminators import REWARD_KINDS, imitation_reward, make_discriminator, make_reward_fn
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


@pytest.mark.parametrize("kind", REWARD_KINDS)
def test_finite_at_saturation(kind: str) -> None:
    fn = make_reward_fn(kind)
    x = torch.tensor([-1e4, -100.0, 100.0, 1e4], requires_grad=True)
    r = fn(x)
    r.sum().backward()
    assert torch.isfinite(r).all() and torch.isfinite(x.grad).all()


@pytest.mark.parametrize("kind", REWARD_KINDS)
def test_monotone_in_the_logit(kind: str) -> None:
    fn = make_reward_fn(kind)
    wide = torch.linspace(-1e4, 1e4, 2001)
    assert (fn(wide).diff() >= 0).all()
    narrow = torch.linspace(-10, 10, 201)
    assert (fn(narrow).diff() > 0).all()


def test_formulas_and_signs() -> None:
    x = torch.linspace(-8, 8, 33, dtype=torch.float64)
    d = torch.sigmoid(x)
    torch.testing.assert_close(make_reward_fn("log_d")(x), torch.log(d))
    torch.testing.assert_close(make_reward_fn("neg_log_one_minus_d")(x), -torch.log1p(-d))
    torch.testing.assert_close(make_reward_fn("logit")(x), x)
    big = torch.tensor([-1e4, -100.0, 0.0, 100.0, 1e4])
    assert (make_reward_fn("log_d")(big) <= 0).all()
    assert (make_reward_fn("neg_log_one_minus_d")(big) >= 0).all()
    assert make_reward_fn("log_d")(torch.tensor(-1e4)) == -1e4  # linear tail, not -inf
    assert make_reward_fn() is make_reward_fn("log_d")


def test_unknown_kind() -> None:
    with pytest.raises(TeamGailError, match="log_d"):
        make_reward_fn("airl")


def test_imitation_reward_over_a_rollout(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(0)
    disc = make_discriminator("mixed", hetero, hidden=8, generator=gen)
    obs, a = random_obs(hetero, (6, 4), gen), random_actions(hetero, (6, 4), gen)  # [T, E]
    r = imitation_reward(disc, obs, a)
    assert r.shape == (6, 4, hetero.n_agents) and not r.requires_grad and disc.training
    torch.testing.assert_close(r, make_reward_fn("log_d")(disc(obs, a)).detach())
    torch.testing.assert_close(imitation_reward(disc, obs, a, make_reward_fn("logit")), disc(obs, a).detach())
