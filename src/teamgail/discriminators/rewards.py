"""Imitation rewards from discriminator logits (DESIGN "Losses"; thesis Algorithm 1 line 5: r_i = log D_i).

With D = sigmoid(ℓ) and the expert-high convention every transform is written with softplus so it
stays finite at any saturation (the reference's ``log(sigmoid(ℓ))`` gave -inf, then NaN):

- ``log_d`` (default): r = log D = -softplus(-ℓ) ≤ 0, a per-step cost — aligned with "finish fast";
- ``neg_log_one_minus_d``: r = -log(1 - D) = softplus(ℓ) ≥ 0, a per-step bonus (survival bias);
- ``logit``: r = ℓ = log D - log(1 - D) (the AIRL-style reward), unbounded both ways.

All are non-decreasing in ℓ. The return-std scaling is ``teamgail.algos.normalize.ReturnNormalizer``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from teamgail.discriminators.base import Discriminator
from teamgail.errors import TeamGailError

RewardTransform = Callable[[Tensor], Tensor]
"""logits [...] (expert high) -> rewards [...]."""


def log_d(logits: Tensor) -> Tensor:
    """r = log D = log sigmoid(ℓ) = -softplus(-ℓ) (≤ 0)."""
    return -F.softplus(-logits)


def neg_log_one_minus_d(logits: Tensor) -> Tensor:
    """r = -log(1 - D) = -log sigmoid(-ℓ) = softplus(ℓ) (≥ 0)."""
    return F.softplus(logits)


def logit(logits: Tensor) -> Tensor:
    """r = ℓ (the raw logit)."""
    return logits


_TRANSFORMS: dict[str, RewardTransform] = {"log_d": log_d, "neg_log_one_minus_d": neg_log_one_minus_d, "logit": logit}
REWARD_KINDS = tuple(_TRANSFORMS)


def make_reward_fn(kind: str = "log_d") -> RewardTransform:
    """The reward transform called ``kind`` (one of REWARD_KINDS)."""
    if kind not in _TRANSFORMS:
        raise TeamGailError(f"unknown reward kind {kind!r}; choose one of {', '.join(REWARD_KINDS)}.")
    return _TRANSFORMS[kind]


@torch.no_grad()
def imitation_reward(
    disc: Discriminator, obs: dict[str, Tensor], actions: Tensor, transform: RewardTransform = log_d
) -> Tensor:
    """Per-agent rewards of transitions, no grad: obs {class: [..., N_c, O_c]}, actions [..., N] -> [..., N].

    Works on a whole rollout at once (lead dims [T, E]); eval mode so no training-only behaviour leaks in.
    """
    if not disc.logits_expert_is_high:
        raise TeamGailError("the reward transforms assume a discriminator whose logits are high for the expert.")
    was_training = disc.training
    disc.eval()
    try:
        return transform(disc(obs, actions))
    finally:
        disc.train(was_training)
