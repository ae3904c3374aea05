"""Across-seed statistics of the figures: percentile-bootstrap confidence intervals of the mean, and the IQM.

The thesis' figures shade "bootstrapped 95% confidence intervals for the mean across 3 independent
seeds" (Figs. 2–6). With S seeds the percentile bootstrap resamples S values with replacement
``n_boot`` times and takes the (2.5%, 97.5%) quantiles of the resampled means — the seaborn default
the thesis' plots most likely used. With 3 seeds there are only 10 distinct resamples, so the band
is coarse; it is what the thesis shows, not a strong guarantee. The generator is always passed in.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

Statistic = Callable[..., np.ndarray]
"""A reduction ``f(x, axis=k) -> array`` (np.mean, iqm, ...)."""


class Interval(NamedTuple):
    """A point estimate with its confidence interval, each of the samples' trailing shape [...]."""

    estimate: np.ndarray
    """The statistic of the samples themselves."""
    low: np.ndarray
    """Lower bound of the interval."""
    high: np.ndarray
    """Upper bound of the interval."""


def iqm(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Interquartile mean along ``axis``: the mean of the middle 50% (scipy's trim_mean, 25% cut per side)."""
    from scipy.stats import trim_mean

    return np.asarray(trim_mean(np.asarray(x, dtype=np.float64), 0.25, axis=axis))


def bootstrap_ci(
    samples: np.ndarray,
    rng: np.random.Generator,
    n_boot: int = 10_000,
    level: float = 0.95,
    statistic: Statistic = np.mean,
) -> Interval:
    """Percentile-bootstrap interval of ``statistic`` over axis 0 of ``samples`` [S, ...] (S seeds).

    Each resample draws S row indices with replacement (``rng.integers(0, S, size=(n_boot, S))``), so
    a curve [S, K] is resampled whole per seed, keeping each seed's points together. S = 1 gives a
    zero-width interval (nothing to resample).
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 0 or x.shape[0] == 0:
        raise ValueError("bootstrap_ci needs samples of shape [S, ...] with S >= 1.")
    if not 0 < level < 1 or n_boot < 1:
        raise ValueError(f"level must lie in (0, 1) and n_boot be positive, got {level}, {n_boot}.")
    estimate = np.asarray(statistic(x, axis=0))
    s = x.shape[0]
    if s == 1:
        return Interval(estimate, estimate.copy(), estimate.copy())
    idx = rng.integers(0, s, size=(n_boot, s))  # [B, S]
    boots = np.asarray(statistic(x[idx], axis=1))  # [B, ...]
    low, high = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return Interval(estimate, low, high)
