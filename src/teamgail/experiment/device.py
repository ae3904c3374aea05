"""Which torch device a run may use: the one place that decides it (checked before a run writes anything)."""

from __future__ import annotations

from teamgail.errors import TeamGailError


def check_device(device: str) -> str:
    """The torch device a run trains on for ``--device`` ``device``; TeamGailError for one it cannot use.

    Rollouts and PPO keep their tensors on the CPU, so only ``cpu`` runs for now.
    """
    if device != "cpu":
        raise TeamGailError(
            f"device {device!r} is not supported yet (rollouts and PPO keep their tensors on the CPU); "
            "use --device cpu."
        )
    return device
