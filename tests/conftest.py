"""Shared pytest fixtures."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed generator for tests."""
    return np.random.default_rng(12345)


@pytest.fixture
def killed_at(monkeypatch: pytest.MonkeyPatch) -> Callable[[int], AbstractContextManager[None]]:
    """``with killed_at(n): train(...)``: the n-th PPO iteration inside raises KeyboardInterrupt (a kill mid-run).

    The block must be interrupted (else the test fails); the real iteration is back afterwards.
    """
    from teamgail.experiment import run as run_mod

    @contextmanager
    def kill(n: int) -> Iterator[None]:
        real, calls = run_mod.train_iteration, {"n": 0}

        def dying(learner, *a, **kw):  # type: ignore[no-untyped-def]
            calls["n"] += 1
            if calls["n"] == n:
                raise KeyboardInterrupt("killed")
            return real(learner, *a, **kw)

        monkeypatch.setattr(run_mod, "train_iteration", dying)
        try:
            with pytest.raises(KeyboardInterrupt):
                yield
        finally:
            monkeypatch.setattr(run_mod, "train_iteration", real)

    return kill
