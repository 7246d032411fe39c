"""Filter-consistency statistics: NEES, chi-square bands, confidence intervals.

For a consistent estimator the normalized estimation error squared
``NEES = e^T P^-1 e`` of each seed is chi-square with ``n`` (state dimension) degrees of
freedom, so ``n_seeds * ANEES`` is chi-square with ``n_seeds * n`` degrees of freedom
(Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and
Navigation", sec. 5.4). The same holds per parameter group with the group's marginal
covariance, and per parameter for the normalized error ``e_i / sigma_i``.
"""

import math

import numpy as np

LEVEL = 0.95  #: two-sided probability of the bands and intervals


# The chi-square quantiles and tails come from scipy.special, exactly as scipy.stats.chi2
# computes them (``ppf = 2 gammaincinv(k / 2, q)``, ``cdf = chdtr``, ``sf = chdtrc``; the
# same bits, tests/test_consistency.py), and so do the binomial figures below, so a Monte
# Carlo run does not import scipy.stats (most of a command's start-up otherwise).
def chi2_ppf(q, k):
    """``scipy.stats.chi2.ppf(q, k)`` for ``0 < q < 1``, ``k > 0``."""
    from scipy.special import gammaincinv
    return 2 * gammaincinv(np.asarray(k) / 2, np.asarray(q, dtype=float))


def chi2_cdf(x, k):
    """``scipy.stats.chi2.cdf(x, k)`` for ``x >= 0``, ``k > 0``."""
    from scipy.special import chdtr
    return chdtr(np.asarray(k), np.asarray(x, dtype=float))


def chi2_sf(x, k):
    """``scipy.stats.chi2.sf(x, k)`` for ``x >= 0``, ``k > 0``."""
    from scipy.special import chdtrc
    return chdtrc(np.asarray(k), np.asarray(x, dtype=float))


def satterthwaite(sum_w, sum_w2, n):
    """``(g, nu)``: the scaled chi-square ``g chi2(nu)`` with the mean and variance of a
    sum of ``n`` independent copies of ``sum_i w_i chi2(1)`` (Satterthwaite), from the
    weights' sum and sum of squares: ``g = sum w^2 / sum w``, ``nu = n (sum w)^2 /
    sum w^2``. Exact when the weights are equal or one of them is alone."""
    return sum_w2 / sum_w, n * sum_w ** 2 / sum_w2


def weighted_chi2_sf(x, weights, dof):
    """``P(sum_i w_i chi2_i(dof) > x)`` for independent chi-squares of ``dof`` degrees of
    freedom each and weights ``w_i >= 0``, not all zero (zero weights add nothing): Imhof's (1961)
    inversion of the characteristic function,
    ``1/2 + (1/pi) int_0^inf sin(theta(u)) / (u rho(u)) du`` with
    ``theta = sum_i (dof/2) atan(w_i u) - x u / 2`` and
    ``rho = prod_i (1 + w_i^2 u^2)^(dof/4)``, integrated by ``scipy.integrate.quad``.
    Measured against closed forms: an absolute error below 1e-15 for 23 equal weights
    and 20 or 100 degrees of freedom, 1.5e-12 for one weight and 20, and below 4e-11
    for three weights of 2 degrees of freedom each (the integrand then falls as
    ``u^-4`` only). Far in the upper tail the oscillation outruns ``quad`` (three weights
    of 2 dof: 1e-9 at ``x`` = 70 times the largest weight, 2e-3 at 15,000 times, where
    the tail is below 1e-100), so the result is clipped to ``[0, 1]``."""
    from scipy.integrate import quad
    w = np.asarray(weights, dtype=float)
    w = w[w > 0]
    scale = w.max()                      # (on the scale of the largest weight, the
    w, counts = np.unique(w / scale, return_counts=True)   # integrand's mass is near
    x = x / scale                                             # u = 1 for quad)
    half = 0.5 * dof                     # equal weights enter once, times their count
    if len(w) <= 8:                      # a few terms: scalar math is ~10x numpy's cost
        terms = [(float(a), float(m) * half) for a, m in zip(w, counts)]

        def f(u):
            theta, log_rho = -0.5 * x * u, 0.0
            for a, h in terms:
                theta += h * math.atan(a * u)
                log_rho += h * math.log1p((a * u) ** 2)
            return math.sin(theta) * math.exp(-0.5 * log_rho) / u
    else:
        h = half * counts

        def f(u):
            theta = np.dot(h, np.arctan(w * u)) - 0.5 * x * u
            return np.sin(theta) * np.exp(-0.5 * np.dot(h, np.log1p((w * u) ** 2))) / u
    value = quad(f, 0.0, np.inf, limit=1000, epsabs=1e-13, epsrel=1e-10, full_output=1)[0]
    return min(1.0, max(0.0, 0.5 + value / np.pi))


def nees(err, cov):
    """Normalized estimation error squared.

    Parameters
    ----------
    err : ndarray, shape (..., n)
        Estimate minus truth.
    cov : ndarray, shape (..., n, n)
        Estimator covariance (broadcast against ``err``).

    Returns
    -------
    ndarray, shape (...)
    """
    cov = np.broadcast_to(cov, err.shape + err.shape[-1:])
    sol = np.linalg.solve(cov, err[..., None])[..., 0]
    return np.sum(err * sol, axis=-1)


def group_nees(err, cov, slices):
    """NEES restricted to each group (marginal covariance), shape (..., n_groups)."""
    cov = np.broadcast_to(cov, err.shape + err.shape[-1:])
    return np.stack([nees(err[..., s], cov[..., s, s]) for s in slices], axis=-1)


def anees_band(n_seeds, dof, level=LEVEL):
    """Two-sided ``level`` band of the average NEES of ``n_seeds`` seeds with ``dof`` each."""
    a = (1.0 - level) / 2.0
    lo, hi = chi2_ppf([a, 1.0 - a], n_seeds * dof)
    return float(lo / n_seeds), float(hi / n_seeds)


def rms_ratio_interval(rms_ratio, n_seeds, level=LEVEL):
    """Confidence interval of the true error-to-sigma ratio from an observed RMS ratio.

    ``n * rms_ratio^2 / ratio_true^2`` is chi-square with ``n`` degrees of freedom, so
    ``ratio_true`` lies in ``rms_ratio * sqrt(n / chi2_{n, 1-a}) .. rms_ratio * sqrt(n /
    chi2_{n, a})`` with probability ``level``.
    """
    a = (1.0 - level) / 2.0
    lo, hi = chi2_ppf([1.0 - a, a], n_seeds)
    r = np.asarray(rms_ratio, dtype=float)
    return r * np.sqrt(n_seeds / lo), r * np.sqrt(n_seeds / hi)


def binomial_interval(successes, n, level=LEVEL):
    """Clopper-Pearson interval of a proportion (exact, conservative: it misses the true
    proportion with probability at most ``1 - level``, its false-alarm rate).

    The limits are the roots in ``[0, 1]`` of the binomial tails ``P(X >= k; p) = a`` and
    ``P(X <= k; p) = a``, ``a = (1 - level) / 2``, by ``scipy.optimize.brentq``: the
    recipe of ``scipy.stats.binomtest(k, n).proportion_ci(level, method="exact")``, with
    the tails as regularized incomplete beta functions: ``P(X >= k) = I_p(k, n - k + 1)``
    by ``betainc`` (scipy.stats' own, so the lower limit is its bit for bit) and
    ``P(X <= k) = 1 - I_p(k + 1, n - k)`` by ``betaincc``, which evaluates in extended
    precision (the upper limit then differs from scipy.stats' by at most 3e-16).
    """
    from scipy.optimize import brentq
    from scipy.special import betainc, betaincc
    k, n = int(successes), int(n)
    alpha = (1 - level) / 2
    low = 0.0 if k == 0 else brentq(lambda p: betainc(k, n - k + 1, p) - alpha, 0, 1)
    high = 1.0 if k == n else brentq(lambda p: betaincc(k + 1, n - k, p) - alpha, 0, 1)
    return float(low), float(high)


def _binomial_mass(counts, n, p):
    """``P(X in counts)`` for ``X`` binomial of ``n`` trials and success probability
    ``p``, ``counts`` a bool array over ``0..n``: each run of consecutive counts as a
    difference of the tails on its side of the mean (a run that reaches 0 or ``n`` is
    one tail), the tails by ``betaincc`` and ``betainc``."""
    from scipy.special import betainc, betaincc

    def at_most(j):                      # P(X <= j)
        return 1.0 if j >= n else 0.0 if j < 0 else float(betaincc(j + 1, n - j, p))

    def at_least(j):                     # P(X >= j)
        return 1.0 if j <= 0 else 0.0 if j > n else float(betainc(j, n - j + 1, p))

    edges = np.flatnonzero(np.diff(np.concatenate(([0], counts.astype(np.int8), [0]))))
    total = 0.0
    for first, last in zip(edges[::2].tolist(), (edges[1::2] - 1).tolist()):
        if first == 0 or (last < n and first + last < 2 * n * p):
            total += at_most(last) - at_most(first - 1)
        else:
            total += at_least(first) - at_least(last + 1)
    return total


def verdict(anees, band):
    """True when the ANEES lies inside its band (two-sided: too small fails too).

    With the band of :func:`anees_band` at ``level`` the false-alarm rate is ``1 - level``
    (:func:`band_false_alarm`); the power against a NEES inflation is
    :func:`band_power`.
    """
    return bool(band[0] <= anees <= band[1])


# --- false-alarm rates, power, effect sizes and family-wise verdicts ------------------

#: practical equivalence margin of the NEES inflation factor: sigmas right within 5 %
#: (true error variance between 0.95^2 and 1.05^2 of the stated one)
EQUIVALENCE_MARGIN = (0.9025, 1.1025)
#: the alternatives every verdict states its power against: the true error covariance is
#: this factor times the estimator's (NEES inflated by 10 %, or deflated by 10 %)
ALTERNATIVES = (0.9, 1.1)


def band_false_alarm(level=LEVEL):
    """False-alarm rate of :func:`verdict` with the band of ``level``: ``1 - level``, exact
    for a consistent linear-Gaussian estimator (``n_seeds * ANEES`` is then chi-square)."""
    return round(1.0 - level, 12)


def band_power(n_seeds, dof, inflation, level=LEVEL, band=None):
    """Probability that the ANEES leaves its band when the true error covariance is
    ``inflation`` times the estimator's.

    Then ``n_seeds * ANEES / inflation`` is chi-square with ``n_seeds * dof`` degrees of
    freedom, so the power is exact (for Gaussian errors):
    ``P(chi2 < N lo / c) + P(chi2 > N hi / c)``.

    Parameters
    ----------
    n_seeds, dof : int
    inflation : float or array_like
        NEES inflation factor of the alternative (1: the null, power = false-alarm rate).
    level : float
        Two-sided probability of the band (ignored when ``band`` is given).
    band : (float, float) or None
        The band, default :func:`anees_band`.
    """
    lo, hi = band if band is not None else anees_band(n_seeds, dof, level)
    c = np.asarray(inflation, dtype=float)
    k = n_seeds * dof
    p = chi2_cdf(n_seeds * lo / c, k) + chi2_sf(n_seeds * hi / c, k)
    return p if p.ndim else float(p)


def power_dict(n_seeds, dof, level=LEVEL, band=None, alternatives=ALTERNATIVES):
    """``{"inflation_0.9": p, "inflation_1.1": p}``: :func:`band_power` at each of the
    stated alternatives (the ``power`` key of the JSON documents)."""
    return {f"inflation_{c:g}": band_power(n_seeds, dof, c, level, band) for c in alternatives}


def anees_pvalue(anees, n_seeds, dof):
    """Two-sided p-value of an ANEES under consistency (``2 min(F, 1 - F)`` of the
    chi-square of ``n_seeds * dof`` degrees of freedom)."""
    k = n_seeds * dof
    x = n_seeds * float(anees)
    return float(min(1.0, 2.0 * min(chi2_cdf(x, k), chi2_sf(x, k))))


def inflation_interval(anees, n_seeds, dof, level=LEVEL):
    """Confidence interval of the NEES inflation factor ``c`` (true error covariance over
    the estimator's) from an observed ANEES: ``N ANEES / c`` is chi-square with ``N dof``
    degrees of freedom, so ``c`` lies in ``[N ANEES / chi2_{1-a}, N ANEES / chi2_a]``
    with probability ``level`` (exact for Gaussian errors; the point estimate is
    ``ANEES / dof``)."""
    a = (1.0 - level) / 2.0
    lo, hi = chi2_ppf([1.0 - a, a], n_seeds * dof)
    x = n_seeds * float(anees)
    return float(x / lo), float(x / hi)


def equivalence(anees, n_seeds, dof, margin=EQUIVALENCE_MARGIN, alpha=0.05):
    """Equivalence verdict (two one-sided tests, TOST): the inflation factor is shown to
    lie inside ``margin`` when its ``1 - 2 alpha`` interval does.

    False-alarm rate (equivalence claimed while the true factor is outside the margin) at
    most ``alpha``, exactly ``alpha`` at a margin's edge.

    Returns
    -------
    dict
        ``equivalent``, ``margin``, ``alpha``, ``interval`` (the ``1 - 2 alpha`` one),
        ``false_alarm`` (= ``alpha``) and ``power`` (probability of showing equivalence
        when the estimator is exactly consistent, factor 1).
    """
    lo, hi = inflation_interval(anees, n_seeds, dof, level=1.0 - 2.0 * alpha)
    k = n_seeds * dof
    # equivalent iff c_lo <= N A / chi2_{1-alpha} and N A / chi2_{alpha} <= c_hi
    q_hi, q_lo = chi2_ppf([1.0 - alpha, alpha], k)
    a_lo, a_hi = margin[0] * q_hi / n_seeds, margin[1] * q_lo / n_seeds
    power = (float(chi2_cdf(n_seeds * a_hi, k) - chi2_cdf(n_seeds * a_lo, k))
             if a_hi > a_lo else 0.0)
    return {"equivalent": bool(margin[0] <= lo and hi <= margin[1]), "margin": list(margin),
            "alpha": float(alpha), "interval": [lo, hi], "false_alarm": float(alpha),
            "power": power}


def holm(pvalues, alpha):
    """Holm's step-down procedure: which hypotheses are rejected at family-wise rate
    ``alpha`` (for any dependence between the tests; uniformly more powerful than
    Bonferroni). Returns a bool array, True where rejected."""
    p = np.asarray(pvalues, dtype=float)
    order = np.argsort(p, kind="stable")
    m = len(p)
    reject = np.zeros(m, dtype=bool)
    for rank, i in enumerate(order):
        if p[i] > alpha / (m - rank):
            break
        reject[i] = True
    return reject


def joint_verdict(anees, group_anees, n_seeds, dof, group_dofs, alpha=1.0 - LEVEL):
    """Family-wise verdict of the overall ANEES and every group's (Holm at ``alpha``).

    The family's false-alarm rate (some test rejects although the estimator is
    consistent) is at most ``alpha`` whatever the correlation between the groups; its
    power against a uniform inflation ``c`` is at least that of the overall test alone at
    ``alpha / (1 + n_groups)`` (Holm's first step), stated as ``power``.

    Returns
    -------
    dict
        ``consistent``, ``method``, ``false_alarm``, ``p_values`` (overall first, then the
        groups, in order), ``rejected`` (same order) and ``power``.
    """
    p = [anees_pvalue(anees, n_seeds, dof)] + [
        anees_pvalue(a, n_seeds, d) for a, d in zip(group_anees, group_dofs)]
    rej = holm(p, alpha)
    m = len(p)
    return {"consistent": bool(not rej.any()), "method": "holm",
            "false_alarm": round(float(alpha), 12),
            "p_values": p, "rejected": [bool(r) for r in rej],
            "power": power_dict(n_seeds, dof, level=1.0 - alpha / m)}


def binomial_power(n, p, shift=0.1, level=LEVEL):
    """Probability that the Clopper-Pearson interval of ``n`` trials of true proportion
    ``p`` excludes ``p - shift`` and ``p + shift`` (whichever lies in [0, 1]; the smaller
    probability of the two): the interval's power to tell a proportion ``shift`` away.
    Exact: the binomial probability of the counts whose interval excludes it (the
    intervals' limits are beta quantiles, ``betaincinv``)."""
    from scipy.special import betaincinv
    n = int(n)
    k = np.arange(n + 1)
    a = (1.0 - level) / 2.0
    lo = np.where(k == 0, 0.0, betaincinv(np.maximum(k, 1), n - k + 1, a))
    hi = np.where(k == n, 1.0, betaincinv(k + 1, np.maximum(n - k, 1), 1.0 - a))
    out = []
    for q in (p - shift, p + shift):
        if 0.0 <= q <= 1.0:
            out.append(_binomial_mass((q < lo) | (q > hi), n, p))
    return min(out) if out else 0.0
