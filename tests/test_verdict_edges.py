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
                                rel=1e-9, abs=1e-12)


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


def test_brentq_port_is_scipys_to_the_bit():
    """The Clopper-Pearson intervals' root finder (a port of scipy's brentq.c, so that no
    command imports scipy.optimize for them) returns scipy.optimize.brentq's root bit for
    bit, on the binomial tails it solves and on random smooth functions, and raises
    where scipy raises (no sign change)."""
    from scipy.optimize import brentq
    from scipy.special._ufuncs import _binom_cdf, _binom_sf

    from mcstudy.estimation.consistency import _brentq
    cases = []
    for n in (1, 2, 3, 7, 20, 57, 200, 1000, 10000):
        for k in sorted({1, 2, n // 3, n // 2, n - 1} - {0}):
            for a in (0.025, 0.005, 0.0005):
                cases.append((lambda p, k=k, n=n, a=a: np.clip(_binom_sf(k - 1, n, p), 0, 1)
                              - a, 0.0, 1.0))
                cases.append((lambda p, k=k, n=n, a=a: np.clip(_binom_cdf(k, n, p), 0, 1)
                              - a, 0.0, 1.0))
    cases += [(lambda x: 1.0 - 2.0 * x, 0.0, 1.0),      # an end value of exactly 1
              (lambda x: 2.0 * x - 1.0, 0.0, 1.0),      # and -1
              (lambda x: x - 0.25, 0.25, 1.0),          # a root at an end
              (lambda x: 0.75 - x, 0.0, 0.75),
              (lambda x: (x - 0.5) ** 3, 0.0, 1.0),     # a flat root
              (lambda x: np.tanh(40.0 * (x - 0.3)), 0.0, 1.0)]   # a steep one
    for c in np.random.default_rng(0).standard_normal((300, 4)):
        cases.append((lambda x, c=c: c[0] + c[1] * x + c[2] * x ** 3 + np.sin(5 * c[3] * x),
                      -3.0, 3.0))
    roots = refused = 0
    for f, lo, hi in cases:
        got = []
        for solver in (_brentq, brentq):
            try:
                got.append(solver(f, lo, hi))
            except ValueError as e:          # no sign change, or f is NaN at an end
                got.append("refused")
                assert solver is brentq or "different signs" in str(e)
        assert got[0] == got[1]
        roots += got[0] != "refused"
        refused += got[0] == "refused"
    assert roots > 300 and refused > 10
