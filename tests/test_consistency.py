"""Consistency statistics against closed forms and simulated chi-square samples."""

import numpy as np
import pytest
from scipy import stats

from mcstudy.estimation.consistency import (
    anees_band,
    binomial_interval,
    group_nees,
    nees,
    rms_ratio_interval,
    verdict,
)


def test_nees_is_mahalanobis_distance():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((4, 4))
    cov = a @ a.T + np.eye(4)
    e = rng.standard_normal((10, 4))
    ref = np.array([x @ np.linalg.inv(cov) @ x for x in e])
    np.testing.assert_allclose(nees(e, cov), ref, rtol=1e-12)
    g = group_nees(e, cov, (slice(0, 1), slice(1, 4)))
    np.testing.assert_allclose(g[:, 0], e[:, 0] ** 2 / cov[0, 0], rtol=1e-12)
    np.testing.assert_allclose(g[:, 1], nees(e[:, 1:], cov[1:, 1:]), rtol=1e-12)


def test_anees_band_matches_the_documented_example():
    # 200 seeds x 23 states: the example band [22.1, 23.9]
    lo, hi = anees_band(200, 23)
    assert lo == pytest.approx(22.07, abs=0.01) and hi == pytest.approx(23.95, abs=0.01)
    assert verdict(23.0, (lo, hi)) and not verdict(123.4, (lo, hi))


def test_band_coverage_on_simulated_consistent_errors():
    """95 % of ANEES values of a consistent estimator fall in the band: over 2000
    simulated studies of 50 seeds the coverage is 0.95 +- 0.012 (3 sigma)."""
    rng = np.random.default_rng(1)
    lo, hi = anees_band(50, 23)
    anees = rng.chisquare(23, size=(2000, 50)).mean(axis=1)
    cover = np.mean((anees >= lo) & (anees <= hi))
    assert abs(cover - 0.95) < 0.012


def test_rms_ratio_interval_covers_the_truth():
    rng = np.random.default_rng(2)
    n, hits = 40, 0
    for _ in range(2000):
        x = rng.standard_normal(n) * 1.3          # true ratio 1.3
        lo, hi = rms_ratio_interval(np.sqrt(np.mean(x**2)), n)
        hits += lo <= 1.3 <= hi
    assert abs(hits / 2000 - 0.95) < 0.015
    lo, hi = rms_ratio_interval(1.0, 100)
    assert lo < 1.0 < hi
    assert lo == pytest.approx(np.sqrt(100 / stats.chi2.ppf(0.975, 100)))


def test_binomial_interval():
    lo, hi = binomial_interval(95, 100)
    assert lo < 0.95 < hi and 0.88 < lo < 0.9 and 0.98 < hi < 0.99
