"""Shared settings for the algorithm tests (one thread: the machine is shared)."""

from __future__ import annotations

import torch

torch.set_num_threads(1)
