"""Which torch device a run's update steps use: the one place that decides it (checked before a run writes anything)."""

from __future__ import annotations

from typing import Literal

import torch

from teamgail.errors import TeamGailError

Device = Literal["auto", "cpu", "cuda"]
"""A ``--device`` value."""
DEVICES: tuple[Device, ...] = ("auto", "cpu", "cuda")
"""``--device`` choices: auto is the accelerator when torch sees one, else the CPU."""


def check_device(device: str) -> str:
    """The torch device (``cpu`` or ``cuda``) a run's PPO and discriminator steps take for ``--device`` ``device``;
    TeamGailError for one it cannot use. The simulators, rollouts and evaluations run on the CPU either way."""
    if device not in DEVICES:
        raise TeamGailError(f"device must be one of {', '.join(DEVICES)}, got {device!r}.")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise TeamGailError("--device cuda needs an accelerator, and torch sees none here; use --device cpu or auto.")
    return device
