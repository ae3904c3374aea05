"""Fixtures of the discriminator tests (helpers live in ``disc_helpers``)."""

from __future__ import annotations

import pytest
import torch
from disc_helpers import hetero_spec

from teamgail.spaces import TeamSpec

torch.set_num_threads(1)


@pytest.fixture
def hetero() -> TeamSpec:
    """3 sighted predators + 1 blind capture agent with Discrete(6)."""
    return hetero_spec()
