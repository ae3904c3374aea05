"""Bootstrap CIs and the IQM against naive loops, scipy, and their coverage on known distributions."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from scipy import stats as sps

from teamgail.analysis.stats import bootstrap_ci, iqm


def _naive_bootstrap(x: np.ndarray, rng: np.random.Generator, n_boot: int, level: float) -> tuple[float, float]:
    """One resample at a time, percentile interval by sorting (the textbook recipe)."""
    means = []
    for _ in range(n_boot):
        idx = rng.integers(0, len(x), size=len(x))
        means.append(sum(x[i] for i in idx) / len(x))
    means = np.sort(np.array(means))
    return float(np.quantile(means, (1 - level) / 2)), float(np.quantile(means, (1 + level) / 2))


def test_matches_the_naive_loop_draw_for_draw() -> None:
    x = np.array([12.0, 9.5, 17.25, 8.0, 11.0])
    ci = bootstrap_ci(x, np.random.default_rng(7), n_boot=2000)
    lo, hi = _naive_bootstrap(x, np.random.default_rng(7), 2000, 0.95)
    assert ci.estimate == pytest.approx(x.mean())
    assert float(ci.low) == pytest.approx(lo, abs=1e-12)
    assert float(ci.high) == pytest.approx(hi, abs=1e-12)


def test_curves_resampled_per_seed_and_pointwise_like_separate_calls() -> None:
    """A [S, K] curve block equals K scalar bootstraps that share the same seed resamples."""
    rng = np.random.default_rng(0)
    curves = rng.normal(10, 3, size=(3, 6))
    ci = bootstrap_ci(curves, np.random.default_rng(1), n_boot=500)
    idx = np.random.default_rng(1).integers(0, 3, size=(500, 3))
    for k in range(6):
        boots = curves[idx, k].mean(axis=1)
        assert ci.low[k] == pytest.approx(np.quantile(boots, 0.025))
        assert ci.high[k] == pytest.approx(np.quantile(boots, 0.975))
    assert np.all(ci.low <= ci.estimate) and np.all(ci.estimate <= ci.high)
    # The band never leaves the range of the seeds' values (a resampled mean is a mean of seed values).
    assert np.all(ci.low >= curves.min(0) - 1e-12) and np.all(ci.high <= curves.max(0) + 1e-12)


def test_close_to_scipy_percentile_bootstrap() -> None:
    x = np.random.default_rng(3).exponential(2.0, size=40)
    ours = bootstrap_ci(x, np.random.default_rng(0), n_boot=20000)
    # scipy renamed random_state to rng in 1.15
    key = "rng" if "rng" in inspect.signature(sps.bootstrap).parameters else "random_state"
    kw = {key: np.random.default_rng(1)}
    ref = sps.bootstrap((x,), np.mean, n_resamples=20000, method="percentile", **kw)
    width = ref.confidence_interval.high - ref.confidence_interval.low
    assert abs(float(ours.low) - ref.confidence_interval.low) < 0.05 * width
    assert abs(float(ours.high) - ref.confidence_interval.high) < 0.05 * width


def test_coverage_near_nominal_for_normal_samples() -> None:
    """Over many data sets of 30 normal samples the 95% interval holds the true mean ~93–96% of the time."""
    rng = np.random.default_rng(11)
    data = rng.normal(5.0, 2.0, size=(400, 30))
    hits = 0
    for x in data:
        ci = bootstrap_ci(x, rng, n_boot=1000)
        hits += int(ci.low <= 5.0 <= ci.high)
    assert 0.90 <= hits / len(data) <= 0.98


def test_degenerate_cases() -> None:
    one = bootstrap_ci(np.array([[3.0, 4.0]]), np.random.default_rng(0))
    np.testing.assert_array_equal(one.low, [3.0, 4.0])
    np.testing.assert_array_equal(one.high, [3.0, 4.0])
    same = bootstrap_ci(np.full(3, 8.5), np.random.default_rng(0))
    assert same.low == same.high == same.estimate == 8.5
    with pytest.raises(ValueError):
        bootstrap_ci(np.array([]), np.random.default_rng(0))
    with pytest.raises(ValueError):
        bootstrap_ci(np.ones(3), np.random.default_rng(0), level=1.5)


def test_iqm_against_a_naive_trim() -> None:
    x = np.array([1.0, 100.0, 3.0, 4.0, 5.0, 6.0, -50.0, 8.0])  # 8 values: drop 2 each side
    assert float(iqm(x)) == pytest.approx(np.mean(np.sort(x)[2:6]))
    block = np.random.default_rng(0).normal(size=(12, 4))
    for k in range(4):
        assert iqm(block)[k] == pytest.approx(np.mean(np.sort(block[:, k])[3:9]))
    # As a bootstrap statistic: robust to one wild seed where the mean is not.
    seeds = np.array([10.0, 10.5, 11.0, 9.5, 400.0])
    assert float(bootstrap_ci(seeds, np.random.default_rng(0), statistic=iqm).estimate) < 12
