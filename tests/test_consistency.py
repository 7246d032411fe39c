"""Consistency statistics against closed forms and simulated chi-square samples."""

import numpy as np
import pytest
from scipy import stats

from stats_check import assert_rate, assert_rate_at_most

from mcstudy.estimation.consistency import (
    EQUIVALENCE_MARGIN,
    anees_band,
    anees_pvalue,
    band_false_alarm,
    band_power,
    binomial_interval,
    binomial_power,
    equivalence,
    group_nees,
    holm,
    inflation_interval,
    joint_verdict,
    nees,
    power_dict,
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


def test_correlated_covariance_nees_uses_the_whole_matrix():
    """Exact: two strongly correlated states, an error against the correlation. The NEES
    is 2 / (1 - 0.99) = 200; the diagonal alone would say 2."""
    cov = np.array([[1.0, 0.99], [0.99, 1.0]])
    assert nees(np.array([1.0, -1.0]), cov) == pytest.approx(200.0, rel=1e-12)
    assert nees(np.array([1.0, 1.0]), cov) == pytest.approx(2.0 / 1.99, rel=1e-12)
    g = group_nees(np.array([[1.0, -1.0, 2.0]]), np.diag([1.0, 1.0, 4.0]) + np.pad(
        cov - np.eye(2), ((0, 1), (0, 1))), (slice(0, 2), slice(2, 3)))
    np.testing.assert_allclose(g, [[200.0, 1.0]], rtol=1e-12)


def test_band_is_two_sided_an_over_conservative_filter_fails():
    """Exact: sigmas 10 % too large make the ANEES about 0.83 dof; that is outside the
    band (as is 1.2 dof, too optimistic), and the power of both is what band_power says."""
    lo, hi = anees_band(200, 23)
    assert not verdict(0.83 * 23, (lo, hi)) and not verdict(1.2 * 23, (lo, hi))
    assert verdict(lo, (lo, hi)) and verdict(hi, (lo, hi))
    assert not verdict(np.nextafter(lo, 0), (lo, hi)) and not verdict(np.nextafter(hi, 99),
                                                                       (lo, hi))
    assert band_false_alarm() == 0.05 and band_false_alarm(0.999) == pytest.approx(1e-3)
    assert band_power(200, 23, 1.0) == pytest.approx(0.05, rel=1e-9)


def test_band_false_alarm_and_power_by_simulation():
    """Each stated rate against 4000 simulated studies of 50 seeds (chi-square NEES of 23
    dof, times the inflation factor). Each check accepts the count's central 99.9 % under
    the stated rate (false-alarm rate of the test 1e-3 per rate; five rates: 5e-3)."""
    rng = np.random.default_rng(1)
    n_seeds, trials = 50, 4000
    base = rng.chisquare(23, size=(trials, n_seeds)).mean(axis=1)
    band = anees_band(n_seeds, 23)
    for c in (1.0, 0.9, 1.05, 1.1, 1.15):
        outside = int(np.sum(~((base * c >= band[0]) & (base * c <= band[1]))))
        assert_rate(outside, trials, band_power(n_seeds, 23, c), what=f"inflation {c}")
    pw = power_dict(n_seeds, 23)
    assert set(pw) == {"inflation_0.9", "inflation_1.1"}
    assert pw["inflation_1.1"] == band_power(n_seeds, 23, 1.1)


def test_group_band_false_alarm_by_simulation():
    """Group bands of 1, 2, 3 and 9 dof: each leaves its 95 % band 5 % of the time
    (4000 studies of 60 seeds; test false-alarm rate 1e-3 per group)."""
    rng = np.random.default_rng(8)
    for d in (1, 2, 3, 9):
        a = rng.chisquare(d, size=(4000, 60)).mean(axis=1)
        lo, hi = anees_band(60, d)
        assert_rate(int(np.sum((a < lo) | (a > hi))), 4000, 0.05, what=f"dof {d}")


def test_rms_ratio_interval_covers_the_truth():
    """Coverage 95 % over 4000 simulated studies (test false-alarm rate 1e-3)."""
    rng = np.random.default_rng(2)
    n = 40
    x = rng.standard_normal((4000, n)) * 1.3          # true ratio 1.3
    lo, hi = rms_ratio_interval(np.sqrt(np.mean(x**2, axis=1)), n)
    assert_rate(int(np.sum((lo > 1.3) | (hi < 1.3))), 4000, 0.05, what="non-coverage")
    lo, hi = rms_ratio_interval(1.0, 100)
    assert lo < 1.0 < hi
    assert lo == pytest.approx(np.sqrt(100 / stats.chi2.ppf(0.975, 100)))


def test_inflation_interval_coverage_and_closed_form():
    """The inflation factor's 95 % interval covers the true factor 95 % of the time
    (4000 studies of 30 seeds at factor 1.07; test false-alarm rate 1e-3)."""
    lo, hi = inflation_interval(23.0, 200, 23)
    assert lo == pytest.approx(4600 / stats.chi2.ppf(0.975, 4600), rel=1e-12)
    assert hi == pytest.approx(4600 / stats.chi2.ppf(0.025, 4600), rel=1e-12)
    rng = np.random.default_rng(3)
    a = 1.07 * rng.chisquare(23, size=(4000, 30)).mean(axis=1)
    miss = sum(not (lo <= 1.07 <= hi) for lo, hi in (inflation_interval(x, 30, 23) for x in a))
    assert_rate(miss, 4000, 0.05, what="non-coverage")


def test_equivalence_false_alarm_at_the_margin_and_power_at_one():
    """TOST: at a margin's edge equivalence is claimed at most 5 % of the time; at factor 1
    with the rate equivalence() states as its power (4000 studies of 200 seeds each;
    test false-alarm rate 1e-3 per check)."""
    rng = np.random.default_rng(4)
    base = rng.chisquare(23 * 200, size=4000) / 200           # ANEES of 200 seeds
    for edge in EQUIVALENCE_MARGIN:
        claimed = sum(equivalence(edge * a, 200, 23)["equivalent"] for a in base)
        assert_rate(claimed, 4000, 0.05, what=f"equivalence at {edge}")
    eq = equivalence(23.0, 200, 23)
    claimed = sum(equivalence(a, 200, 23)["equivalent"] for a in base)
    assert_rate(claimed, 4000, eq["power"], what="equivalence power")
    assert eq["equivalent"] and eq["false_alarm"] == 0.05 and eq["margin"] == [0.9025, 1.1025]
    assert not equivalence(23.0, 10, 23)["equivalent"]         # too few seeds to show it
    assert not equivalence(1.2 * 23, 5000, 23)["equivalent"]


def test_pvalue_and_holm_are_exact():
    lo, hi = anees_band(60, 23)
    assert anees_pvalue(lo, 60, 23) == pytest.approx(0.05, rel=1e-9)
    assert anees_pvalue(hi, 60, 23) == pytest.approx(0.05, rel=1e-9)
    assert anees_pvalue(stats.chi2.median(60 * 23) / 60, 60, 23) == pytest.approx(1.0)
    # Holm at 0.05 over 4: thresholds 0.0125, 0.05/3, 0.025, 0.05 in increasing order
    np.testing.assert_array_equal(holm([0.012, 0.03, 0.016, 0.9], 0.05),
                                  [True, False, True, False])
    np.testing.assert_array_equal(holm([0.02, 0.001, 0.2, 0.3], 0.05),
                                  [False, True, False, False])
    np.testing.assert_array_equal(holm([0.01, 0.015, 0.024, 0.04], 0.05), [True] * 4)


def test_joint_verdict_family_wise_rate_by_simulation():
    """The overall and 7 group verdicts of a consistent estimator with strongly
    correlated groups reject jointly at most 5 % of the time (2000 simulated studies of
    20 seeds; test false-alarm rate 1e-3); the uncorrected family rejects far more."""
    rng = np.random.default_rng(5)
    sizes = (3, 9, 3, 3, 2, 2, 1)
    edges = np.cumsum((0,) + sizes)
    slices = tuple(slice(a, b) for a, b in zip(edges[:-1], edges[1:]))
    a = rng.standard_normal((23, 23))
    cov = a @ a.T / 23 + 0.1 * np.eye(23)
    chol = np.linalg.cholesky(cov)
    joint = naive = 0
    e = rng.standard_normal((2000, 20, 23)) @ chol.T
    totals, all_groups = nees(e, cov).mean(axis=1), group_nees(e, cov, slices).mean(axis=1)
    for total, groups in zip(totals, all_groups):
        j = joint_verdict(total, groups, 20, 23, sizes)
        joint += not j["consistent"]
        naive += not all(verdict(x, anees_band(20, d)) for x, d in zip(
            [total, *groups], (23, *sizes)))
    assert_rate_at_most(joint, 2000, 0.05, what="Holm family-wise rate")
    assert naive > 0.2 * 2000                       # the uncorrected family: about 30 %
    assert len(j["p_values"]) == 8 and j["method"] == "holm" and j["false_alarm"] == 0.05


def test_binomial_interval_coverage_and_power():
    """Clopper-Pearson: at most 5 % non-coverage (exact, summed over the binomial), and
    by simulation; its stated power against a proportion 0.1 away by simulation too
    (test false-alarm rate 1e-3 each)."""
    lo, hi = binomial_interval(95, 100)
    assert 0.88 < lo < 0.89 and 0.98 < hi < 0.99
    assert lo == pytest.approx(stats.beta.ppf(0.025, 95, 6), rel=1e-9)
    assert hi == pytest.approx(stats.beta.ppf(0.975, 96, 5), rel=1e-9)
    n, p = 120, 0.8
    k = np.arange(n + 1)
    ci = [binomial_interval(x, n) for x in k]
    miss = np.array([not (a <= p <= b) for a, b in ci])
    assert float(np.sum(stats.binom.pmf(k, n, p)[miss])) <= 0.05
    rng = np.random.default_rng(6)
    draws = rng.binomial(n, p, size=4000)
    assert_rate_at_most(int(np.sum(miss[draws])), 4000, 0.05, what="non-coverage")
    far = np.array([not (a <= p - 0.1 <= b) for a, b in ci])
    assert_rate(int(np.sum(far[draws])), 4000, float(np.sum(stats.binom.pmf(k, n, p)[far])),
                what="power")
    assert binomial_power(n, p) == binomial_power(n, p, 0.1)      # the documented default
    assert binomial_power(n, p, 0.1) == pytest.approx(min(
        float(np.sum(stats.binom.pmf(k, n, p)[far])),
        float(np.sum(stats.binom.pmf(k, n, p)[[not (a <= p + 0.1 <= b) for a, b in ci]]))))


@pytest.mark.parametrize("n, p, shift", [(5, 0.5, 0.3), (12, 0.05, 0.1), (12, 0.95, 0.1),
                                         (30, 0.7, 0.2), (8, 0.5, 0.6), (1, 0.0, 0.5),
                                         (10, 0.3, 0.3), (10, 0.7, 0.3), (10, 0.6, 0.6),
                                         (10, 0.4, 0.6)])
def test_binomial_power_and_interval_exact_at_small_n(n, p, shift):
    """Exact: binomial_power is the binomial sum over every count k = 0..n of the
    Clopper-Pearson interval of k (its edges at k = 0 and k = n included) excluding
    p - shift or p + shift, the smaller of the two (0 when neither lies in [0, 1]); the
    interval at another level is the beta quantiles of that level."""
    k = np.arange(n + 1)
    ci = [binomial_interval(x, n) for x in k]
    pmf = stats.binom.pmf(k, n, p)
    sides = [float(np.sum(pmf[[not (a <= q <= b) for a, b in ci]]))
             for q in (p - shift, p + shift) if 0.0 <= q <= 1.0]
    assert binomial_power(n, p, shift) == pytest.approx(min(sides) if sides else 0.0,
                                                        rel=1e-9, abs=1e-15)
    lo, hi = binomial_interval(max(1, n // 2), n, level=0.999)
    assert lo == pytest.approx(stats.beta.ppf(0.0005, max(1, n // 2), n - max(1, n // 2) + 1),
                               rel=1e-9)
    assert binomial_interval(0, n)[0] == 0.0 and binomial_interval(n, n)[1] == 1.0


def test_equivalence_region_power_and_document_exact():
    """Exact: equivalence holds for an ANEES inside [m0 chi2_{1-a} / N, m1 chi2_a / N]
    (the TOST region) and not a hair outside; its stated power is the chi-square
    probability of that region; with too few seeds the region is empty (power 0)."""
    n, d = 60, 23
    k = n * d
    q_hi, q_lo = stats.chi2.ppf([0.95, 0.05], k)
    a_lo, a_hi = 0.9025 * q_hi / n, 1.1025 * q_lo / n
    assert a_lo < 23 < a_hi
    for a, want in ((a_lo * (1 + 1e-9), True), (a_hi * (1 - 1e-9), True),
                    (a_lo * (1 - 1e-9), False), (a_hi * (1 + 1e-9), False)):
        assert equivalence(a, n, d)["equivalent"] is want, a
    eq = equivalence(23.0, n, d)
    assert eq == {"equivalent": True, "margin": [0.9025, 1.1025], "alpha": 0.05,
                  "interval": list(inflation_interval(23.0, n, d, level=0.9)),
                  "false_alarm": 0.05,
                  "power": pytest.approx(stats.chi2.cdf(n * a_hi, k) - stats.chi2.cdf(n * a_lo, k),
                                         rel=1e-12)}
    assert 0.5 < eq["power"] < 0.99
    few = equivalence(23.0, 5, d)
    assert few["power"] == 0.0 and not few["equivalent"]


def test_holm_threshold_is_inclusive_and_power_statements_exact():
    """Exact: Holm rejects a p-value equal to its threshold alpha / (m - rank); the joint
    verdict's power is the overall band's at 1 - alpha / 8; band_power with an explicit
    band and with an array of factors."""
    np.testing.assert_array_equal(holm([0.0125, 0.9], 0.025), [True, False])
    np.testing.assert_array_equal(holm([0.0125, 0.025], 0.025), [True, True])
    np.testing.assert_array_equal(holm([0.3, 0.3], 0.025), [False, False])
    j = joint_verdict(23.0, (3, 9, 3, 3, 2, 2, 1), 100, 23, (3, 9, 3, 3, 2, 2, 1), alpha=0.04)
    assert j["power"] == pytest.approx(power_dict(100, 23, level=1 - 0.04 / 8), rel=1e-12)
    assert j["false_alarm"] == 0.04 and j["rejected"] == [False] * 8 and j["consistent"]
    band = (22.0, 24.0)
    assert band_power(100, 23, 1.0, band=band) == pytest.approx(
        stats.chi2.cdf(2200, 2300) + stats.chi2.sf(2400, 2300), rel=1e-12)
    assert power_dict(100, 23, band=band)["inflation_1.1"] == pytest.approx(
        band_power(100, 23, 1.1, band=band), rel=1e-12)
    arr = band_power(100, 23, [0.9, 1.0, 1.1])
    assert isinstance(arr, np.ndarray) and arr.shape == (3,)
    assert arr[1] == pytest.approx(0.05, rel=1e-9)
    assert isinstance(band_power(100, 23, 1.1), float)


def test_special_function_figures_are_scipy_stats_bit_for_bit():
    """The chi-square and Clopper-Pearson figures computed from scipy.special (so that a
    Monte Carlo run does not import scipy.stats) are scipy.stats' own: the chi-square
    quantiles and tails and the lower Clopper-Pearson limit to the last bit, the upper
    limit (its binomial tail by ``betaincc``, in extended precision) within 3e-16."""
    from mcstudy.estimation import consistency as c

    def same(a, b):
        return np.asarray(a, dtype=float).tobytes() == np.asarray(b, dtype=float).tobytes()

    rng = np.random.default_rng(3)
    q = np.r_[rng.uniform(0.0, 1.0, 50), 0.025, 0.975, 0.05, 0.95, 0.5, 1e-12, 1 - 1e-12]
    for k in (1, 2, 3, 8, 23, 46, 230, 4600, 230000, 7.3, 123.456):
        assert same(c.chi2_ppf(q, k), stats.chi2.ppf(q, k)), k
        assert same(c.chi2_ppf(0.975, k), stats.chi2.ppf(0.975, k)), k
        x = np.r_[rng.uniform(0.0, 3.0 * k, 50), 0.0]
        assert same(c.chi2_cdf(x, k), stats.chi2.cdf(x, k)), k
        assert same(c.chi2_sf(x, k), stats.chi2.sf(x, k)), k
        assert same(c.chi2_cdf(float(x[0]), k), stats.chi2.cdf(float(x[0]), k)), k
    for n in (1, 2, 7, 40, 200, 1000):
        for s in sorted({0, 1, n // 3, n // 2, n - 1, n}):
            ci = stats.binomtest(s, n).proportion_ci(confidence_level=0.95, method="exact")
            lo, hi = c.binomial_interval(s, n)
            assert lo == float(ci.low) and type(lo) is float, (s, n)
            assert abs(hi - ci.high) <= 3e-16 and type(hi) is float, (s, n)
            assert (hi == 1.0) == (s == n)


@pytest.mark.parametrize("n,p", [(0, 0.5), (1, 0.3), (7, 0.0), (7, 1.0), (40, 0.5),
                                 (200, 0.07), (1000, 0.93)])
def test_binomial_mass_is_the_sum_of_the_pmf_over_any_counts(n, p):
    """``_binomial_mass`` (runs of counts as tail differences) is the sum of scipy.stats'
    binomial pmf over the counts, for the two tails, one run inside and random sets with
    many runs on either side of the mean, to 1e-12 relative (or 1e-15 absolute)."""
    from mcstudy.estimation.consistency import _binomial_mass
    k = np.arange(n + 1)
    pmf = stats.binom.pmf(k, n, p)
    rng = np.random.default_rng(n)
    masks = [k <= n // 3, k >= n - n // 4, (k <= n // 5) | (k > n // 2),
             (k > n // 4) & (k < n // 2), np.ones(n + 1, bool), np.zeros(n + 1, bool)]
    masks += [rng.random(n + 1) < 0.3 for _ in range(5)]
    for mask in masks:
        assert _binomial_mass(mask, n, p) == pytest.approx(pmf[mask].sum(), rel=1e-12,
                                                            abs=1e-15)


@pytest.mark.parametrize("n,p,first,last", [(200, 0.1, 60, 80), (200, 0.1, 60, 200),
                                              (200, 0.5, 20, 40), (200, 0.5, 140, 155),
                                              (200, 0.5, 0, 40), (200, 0.5, 170, 200)])
def test_binomial_mass_of_a_far_tail_run_keeps_its_digits(n, p, first, last):
    """A run of counts far in a tail (probability 1e-25 to 1e-8) is the difference of the
    tails on its own side of the mean, never of two tails near 1: the sum of scipy.stats'
    pmf to 1e-10 relative, with no absolute allowance."""
    from mcstudy.estimation.consistency import _binomial_mass
    k = np.arange(n + 1)
    mask = (k >= first) & (k <= last)
    want = stats.binom.pmf(k[mask], n, p).sum()
    assert want < 1e-7
    assert _binomial_mass(mask, n, p) == pytest.approx(want, rel=1e-10, abs=0.0)


@pytest.mark.parametrize("distinct", [3, 10])
def test_weighted_chi2_sf_counts_equal_weights(distinct):
    """``sum_i w_i chi2_i(1)`` with every weight twice is ``sum_i w_i chi2_i(2)`` over the
    distinct weights, whose tail is the closed form ``sum_i c_i exp(-x / (2 w_i))``,
    ``c_i = prod_{j != i} w_i / (w_i - w_j)``: for a few weights (scalar arithmetic) and for
    many (numpy's), each weight counted with its multiplicity."""
    from mcstudy.estimation.consistency import weighted_chi2_sf
    lam = np.linspace(1.0, 0.4, distinct) ** 2
    mean = 2 * lam.sum()

    def sf(x):
        return sum(np.prod([a / (a - b) for b in lam if b != a]) * np.exp(-x / (2 * a))
                   for a in lam)
    for x in (0.3 * mean, mean, 3.0 * mean):
        assert weighted_chi2_sf(x, np.repeat(lam, 2)[::-1], 1) == pytest.approx(sf(x),
                                                                                abs=1e-9)


def test_weighted_chi2_sf_is_a_probability_far_in_the_tails():
    """Far in the upper tail quad's error exceeds the tail itself (three weights of 2
    dof at x = 45000: -2e-3 unclipped); the result stays in [0, 1], and it is 1 at 0."""
    from mcstudy.estimation.consistency import weighted_chi2_sf
    for x in (200.0, 1000.0, 5000.0, 45000.0):
        assert 0.0 <= weighted_chi2_sf(x, [3.0, 1.0, 0.5], 2) < 1e-6
    assert weighted_chi2_sf(0.0, [3.0, 1.0, 0.5], 2) == 1.0
