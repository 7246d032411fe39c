"""Exact acceptance regions for tests of statistical claims (false-alarm rate 1e-3).

A simulated count of events of probability ``p`` in ``n`` independent trials is checked
against the binomial distribution itself, so the test's own false-alarm rate is stated
and exact: at most ``fa`` (split evenly over the two tails) when the claim holds.
"""

from scipy import stats

FA = 1e-3  #: false-alarm rate of every statistical test of the suite


def binomial_region(n, p, fa=FA):
    """Counts ``lo..hi`` holding at least ``1 - fa`` of Binomial(n, p)."""
    lo = int(stats.binom.ppf(fa / 2, n, p))
    hi = int(stats.binom.isf(fa / 2, n, p))
    # ppf/isf bracket the tails conservatively: P(k < lo) + P(k > hi) <= fa
    return lo, hi


def assert_rate(k, n, p, fa=FA, what="rate"):
    """The count ``k`` of ``n`` is compatible with probability ``p`` (two-sided)."""
    lo, hi = binomial_region(n, p, fa)
    assert lo <= k <= hi, f"{what}: {k}/{n} = {k / n:.4f}, expected {p:.4f} " \
                          f"(accepting {lo}..{hi}, false-alarm rate {fa:g})"


def assert_rate_at_most(k, n, p, fa=FA, what="rate"):
    """The count ``k`` of ``n`` is compatible with a probability of at most ``p``."""
    hi = int(stats.binom.isf(fa, n, p))
    assert k <= hi, f"{what}: {k}/{n} = {k / n:.4f} > {p:.4f} (accepting <= {hi}, " \
                    f"false-alarm rate {fa:g})"


def assert_rate_at_least(k, n, p, fa=FA, what="rate"):
    """The count ``k`` of ``n`` is compatible with a probability of at least ``p``."""
    lo = int(stats.binom.ppf(fa, n, p))
    assert k >= lo, f"{what}: {k}/{n} = {k / n:.4f} < {p:.4f} (accepting >= {lo}, " \
                    f"false-alarm rate {fa:g})"


def clopper_pearson(k, n, fa=FA):
    """Exact two-sided interval of a proportion from ``k`` events in ``n`` trials (scipy's
    Clopper-Pearson, ``binomtest(...).proportion_ci``): it covers the true rate with
    probability at least ``1 - fa``, and each end errs with probability at most ``fa / 2``."""
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=1.0 - fa,
                                                        method="exact")
    return float(ci.low), float(ci.high)


def _describe(k, n, p, ci, fa, what):
    return (f"{what}: {k}/{n} = {k / n:.4f}, {100 * (1 - fa):g}% Clopper-Pearson interval "
            f"[{ci[0]:.4f}, {ci[1]:.4f}], stated {p:.4g}")


def assert_interval_contains(k, n, p, fa=FA, what="rate"):
    """The exact interval of ``k`` of ``n`` contains the stated probability ``p``: this
    check fails with probability at most ``fa`` when the rate is ``p``."""
    ci = clopper_pearson(k, n, fa)
    assert ci[0] <= p <= ci[1], _describe(k, n, p, ci, fa, what)


def assert_interval_not_above(k, n, p, fa=FA, what="rate"):
    """The exact interval of ``k`` of ``n`` does not lie above the stated rate ``p`` (a
    false-alarm claim "at most p"): fails with probability at most ``fa / 2`` when the
    rate is at most ``p``."""
    ci = clopper_pearson(k, n, fa)
    assert ci[0] <= p, _describe(k, n, p, ci, fa, what)


def assert_interval_not_below(k, n, p, fa=FA, what="rate"):
    """The exact interval of ``k`` of ``n`` does not lie below the stated rate ``p`` (a
    power claim "at least p"): fails with probability at most ``fa / 2`` when the rate is
    at least ``p``."""
    ci = clopper_pearson(k, n, fa)
    assert ci[1] >= p, _describe(k, n, p, ci, fa, what)
