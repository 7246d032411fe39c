"""Exact checks of the verdict recipes at the edges a mutation test found untested:
the Clopper-Pearson power at one success or one failure, the smallest seed count of the
gate, and the scalar type of the band power (a 0-d array is not JSON)."""

import json

import numpy as np
import pytest
from scipy import stats

from mcstudy.estimation.consistency import ALTERNATIVES, LEVEL, band_power, binomial_power
from mcstudy.estimation.gate import ALPHA, seeds_for_power


def _binomial_power_by_scipy_stats(n, p, shift, level):
    a = (1.0 - level) / 2.0
    k = np.arange(n + 1)
    lo = np.array([0.0 if j == 0 else stats.beta.ppf(a, j, n - j + 1) for j in k])
    hi = np.array([1.0 if j == n else stats.beta.ppf(1.0 - a, j + 1, n - j) for j in k])
    pmf = stats.binom.pmf(k, n, p)
    out = [pmf[(q < lo) | (q > hi)].sum() for q in (p - shift, p + shift) if 0.0 <= q <= 1.0]
    return min(out)


@pytest.mark.parametrize("n,p,shift", [(7, 0.6, 0.59), (7, 0.4, 0.59), (40, 0.5, 0.1),
                                       (20, 0.105, 0.1)])
def test_binomial_power_matches_scipy_stats_also_at_one_success_or_failure(n, p, shift):
    """With n=7 and a single alternative at 0.01 (or 0.99) inside [0, 1] the power turns
    on the interval of k=1 (lower end) or k=n-1 (upper end), where the recipe's guards
    for k=0 and k=n must not touch the beta parameters (a wrong guard moves the power
    from 0.981 to 0.998)."""
    got = binomial_power(n, p, shift, LEVEL)
    assert got == pytest.approx(_binomial_power_by_scipy_stats(n, p, shift, LEVEL),
                                rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("dof", [1, 23, 10_000, 1_000_000])
def test_seeds_for_power_is_the_smallest_count(dof):
    n = seeds_for_power(dof)

    def worst(s):
        return min(band_power(s, dof, c, 1.0 - ALPHA / 2.0) for c in ALTERNATIVES)

    assert worst(n) >= 0.9
    assert n == 2 or worst(n - 1) < 0.9
    if dof >= 10_000:
        assert n == 2                  # 2 x 10^4 dof resolve a 10% inflation already


def test_band_power_of_a_scalar_is_a_float():
    got = band_power(60, 23, 1.1)
    assert type(got) is float
    json.dumps(got)
    assert band_power(60, 23, np.array([0.9, 1.1])).shape == (2,)

