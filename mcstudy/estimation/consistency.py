"""Filter-consistency statistics: NEES, chi-square bands, confidence intervals.

For a consistent estimator the normalized estimation error squared
``NEES = e^T P^-1 e`` of each seed is chi-square with ``n`` (state dimension) degrees of
freedom, so ``n_seeds * ANEES`` is chi-square with ``n_seeds * n`` degrees of freedom
(Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and
Navigation", sec. 5.4). The same holds per parameter group with the group's marginal
covariance, and per parameter for the normalized error ``e_i / sigma_i``.
"""

import numpy as np
from scipy import stats

LEVEL = 0.95  #: two-sided probability of the bands and intervals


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
    lo, hi = stats.chi2.ppf([a, 1.0 - a], n_seeds * dof)
    return float(lo / n_seeds), float(hi / n_seeds)


def rms_ratio_interval(rms_ratio, n_seeds, level=LEVEL):
    """Confidence interval of the true error-to-sigma ratio from an observed RMS ratio.

    ``n * rms_ratio^2 / ratio_true^2`` is chi-square with ``n`` degrees of freedom, so
    ``ratio_true`` lies in ``rms_ratio * sqrt(n / chi2_{n, 1-a}) .. rms_ratio * sqrt(n /
    chi2_{n, a})`` with probability ``level``.
    """
    a = (1.0 - level) / 2.0
    lo, hi = stats.chi2.ppf([1.0 - a, a], n_seeds)
    r = np.asarray(rms_ratio, dtype=float)
    return r * np.sqrt(n_seeds / lo), r * np.sqrt(n_seeds / hi)


def binomial_interval(successes, n, level=LEVEL):
    """Clopper-Pearson interval of a proportion (exact, conservative)."""
    res = stats.binomtest(int(successes), int(n)).proportion_ci(confidence_level=level,
                                                                method="exact")
    return float(res.low), float(res.high)


def verdict(anees, band):
    """True when the ANEES lies inside its band."""
    return bool(band[0] <= anees <= band[1])
