"""Discriminators of team transitions (logits, expert high), their shared trainer and imitation rewards (§4.2).

Kinds (``make_discriminator``): ``local`` D_i(o_i, a_i), ``central`` D(o, a), ``mixed``
D_i(o, a_i), and ``control`` — a mixed discriminator that is never trained (``trainable``
False; needs no demonstrations), the ``control`` method, measuring what the per-step cost of
an untrained ``log D`` reward (the termination bias of GAIL on variable-horizon tasks) achieves alone.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from teamgail.discriminators.base import (
    Discriminator,
    DiscriminatorLoss,
    DiscriminatorTrainer,
    Sampler,
    Transitions,
    discriminator_loss,
    steps_per_rollout,
)
from teamgail.discriminators.central import CentralDiscriminator, central_features
from teamgail.discriminators.local import LocalDiscriminator
from teamgail.discriminators.mixed import MixedDiscriminator, mixed_features, mixed_index
from teamgail.discriminators.rewards import REWARD_KINDS, imitation_reward, make_reward_fn
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

DISCRIMINATOR_KINDS = ("local", "central", "mixed", "control")

_CLASSES: dict[str, Callable[[TeamSpec, int, torch.Generator | None], Discriminator]] = {
    "local": LocalDiscriminator,
    "central": CentralDiscriminator,
    "mixed": MixedDiscriminator,
    "control": MixedDiscriminator,
}


def make_discriminator(
    kind: str, spec: TeamSpec, hidden: int = 64, generator: torch.Generator | None = None
) -> Discriminator:
    """The discriminator called ``kind`` (one of DISCRIMINATOR_KINDS) for ``spec``, initialised from ``generator``."""
    if kind not in _CLASSES:
        raise TeamGailError(f"unknown discriminator kind {kind!r}; choose one of {', '.join(DISCRIMINATOR_KINDS)}.")
    disc = _CLASSES[kind](spec, hidden, generator)
    if kind == "control":
        disc.trainable = False
        disc.requires_grad_(False)
    return disc


__all__ = [
    "DISCRIMINATOR_KINDS",
    "REWARD_KINDS",
    "CentralDiscriminator",
    "Discriminator",
    "DiscriminatorLoss",
    "DiscriminatorTrainer",
    "LocalDiscriminator",
    "MixedDiscriminator",
    "Sampler",
    "Transitions",
    "central_features",
    "discriminator_loss",
    "imitation_reward",
    "make_discriminator",
    "make_reward_fn",
    "mixed_features",
    "mixed_index",
    "steps_per_rollout",
]
