"""The training methods as data: what each learns from, its discriminator, its channel and BC (thesis §5.2).

Config resolution, validation and the builder consult this table instead of branching on method
names, so a method's behaviour is stated once, here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from teamgail.errors import TeamGailError

Channel = Literal["differentiable", "discrete"]


@dataclass(frozen=True)
class MethodSpec:
    """One training method."""

    name: str
    reward: Literal["env", "discriminator"]
    """What PPO maximises: the env's own reward (rl) or the discriminator's imitation reward."""
    trains_discriminator: bool
    """The discriminator learns from demonstrations (False for rl, which has none, and the control's fixed one)."""
    needs_demos: bool
    """Demonstrations are part of the method (rl uses them only when BC is switched on)."""
    discriminator: Literal["local", "central", "mixed"] | None
    """Default discriminator kind (None: no discriminator)."""
    fixed_discriminator: bool
    """Only the default kind is allowed (the control's untrained mixed discriminator)."""
    channels: tuple[Channel, ...]
    """How the team may talk; the first is the default (discrete: a Discrete(26) comm action in the env)."""
    comm_network: Literal["required", "none", "any"]
    """The differentiable comm network: the method is defined by it, has none, or may have either."""
    reconstruction: bool
    """λ1 defaults to the preset's (False: 0, no reverse model)."""
    preset_bc: bool
    """imitation.bc defaults to the preset's (False: none)."""


METHODS: dict[str, MethodSpec] = {
    # The RL baseline "learns to communicate through the environment" (§5.2): the discrete channel by default.
    "rl": MethodSpec(
        "rl", "env", trains_discriminator=False, needs_demos=False, discriminator=None, fixed_discriminator=False,
        channels=("discrete", "differentiable"), comm_network="any", reconstruction=False, preset_bc=False,
    ),
    "ours": MethodSpec(
        "ours", "discriminator", trains_discriminator=True, needs_demos=True, fixed_discriminator=False,
        discriminator="mixed", channels=("differentiable",), comm_network="required",
        reconstruction=True, preset_bc=True,
    ),
    "nocomm-lfd": MethodSpec(
        "nocomm-lfd", "discriminator", trains_discriminator=True, needs_demos=True, fixed_discriminator=False,
        discriminator="local", channels=("differentiable",), comm_network="none",
        reconstruction=False, preset_bc=True,
    ),
    # comm-lfd's local discriminator is the reference code's choice; the thesis does not name one.
    "comm-lfd": MethodSpec(
        "comm-lfd", "discriminator", trains_discriminator=True, needs_demos=True, fixed_discriminator=False,
        discriminator="local", channels=("discrete",), comm_network="none",
        reconstruction=False, preset_bc=True,
    ),
    # The control: ours with a discriminator that never trains, and no demonstrations at all.
    "control": MethodSpec(
        "control", "discriminator", trains_discriminator=False, needs_demos=False, discriminator="mixed",
        fixed_discriminator=True, channels=("differentiable",), comm_network="any", reconstruction=True,
        preset_bc=False,
    ),
}  # fmt: skip


def method_spec(name: str) -> MethodSpec:
    """The spec of method ``name`` (one sentence naming the choices when it is unknown)."""
    if name not in METHODS:
        raise TeamGailError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}.")
    return METHODS[name]


def methods_with_channel(channel: str) -> list[str]:
    """The methods that may talk through ``channel``."""
    return [m.name for m in METHODS.values() if channel in m.channels]
