"""The seeds a run accepts: the one range every generator it seeds (numpy, torch, the envs) takes."""

from __future__ import annotations

from teamgail.errors import TeamGailError

SEED_LIMIT = 2**32
"""Seeds are in [0, SEED_LIMIT): numpy refuses negative seeds, torch those of 2**64 and more."""


def check_seed(seed: int, name: str = "--seed") -> None:
    """A seed every generator accepts (``name``: the flag or config field the error names)."""
    if not 0 <= seed < SEED_LIMIT:
        raise TeamGailError(f"{name} must be an integer in [0, 2**32), got {seed}.")
