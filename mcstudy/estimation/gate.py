"""The CI consistency gate (``mcstudy check``): one family-wise verdict per estimator
from the overall NEES and every group's, over the whole time grid.

Family (weighted Bonferroni, family-wise false-alarm rate at most ``alpha`` for any
dependence between its members):

- the **overall** test, given ``alpha / 2``: the NEES averaged over seeds *and* over the
  grid times ``T = mean_{i,g} NEES_{i,g}`` against the band of ``chi2(N n) / N``;
- one test per **group** (7 groups), each given ``alpha / 2 / 7``: the group's NEES
  averaged the same way against the band of ``chi2(N d) / N`` (``d`` the group's
  dimension);
- **divergence**: a seed whose final NEES exceeds the chi-square quantile of 1 - 1e-12
  (or is non-finite, or did not converge) fails the gate; false-alarm rate ``N 1e-12``.

Why the band of ``chi2(N n) / N`` holds for the time average although the times are
correlated (effective degrees of freedom): for a consistent estimator each seed's
``NEES_g`` is chi-square with ``n`` degrees of freedom at every grid time, so the seed's
time average ``T_i`` has mean ``n`` and variance ``(1/G^2) sum_gh cov(NEES_g, NEES_h) <=
2 n`` (Cauchy-Schwarz), with equality when the times are perfectly correlated. The
effective number of degrees of freedom ``2 N n^2 / (N var T_i)`` is therefore at least
``N n``, and the band of ``chi2(N n) / N`` is exact for perfectly correlated times
(the smoother: its smoothed errors at every time are one linear map of the same
initial-state error, so its NEES is the same at every time in the linear model) and
conservative otherwise (the linear filter): the false-alarm rate is at most the nominal
one. Both statements are checked by simulation (tests/test_gate.py).

Power against a uniform NEES inflation ``c`` (the true error covariance is ``c`` times
the estimator's): at least that of the overall test alone at ``alpha / 2``, i.e.
:func:`mcstudy.estimation.consistency.band_power` of ``N`` seeds and ``n`` dof at level
``1 - alpha / 2`` (exact for perfectly correlated times, a lower bound otherwise: the
time average's smaller variance moves more of its mass beyond the band edge).
"""

from dataclasses import dataclass

import numpy as np

from mcstudy.config.limits import GATE_FALSE_ALARM
from mcstudy.estimation.consistency import (
    ALTERNATIVES,
    EQUIVALENCE_MARGIN,
    anees_band,
    band_power,
    equivalence,
    inflation_interval,
)

#: the gate's default family-wise false-alarm rate
ALPHA = GATE_FALSE_ALARM


@dataclass(frozen=True)
class GateResult:
    """The gate's verdict for one estimator (see the module docstring).

    Attributes
    ----------
    passed : bool
    alpha : float
        Family-wise false-alarm rate.
    n_seeds, dof : int
    inflation : float
        Overall NEES inflation factor, time-averaged NEES over ``dof``.
    inflation_ci : (float, float)
        Its 95 % confidence interval (exact for the smoother, conservative otherwise).
    overall : dict
        ``statistic`` (the time-averaged ANEES), ``band``, ``inside``, ``alpha``.
    groups : dict
        Per group: ``dof``, ``statistic``, ``band``, ``inside``, ``alpha``, ``inflation``,
        ``inflation_ci``.
    diverged : int
    power : dict
        ``inflation_0.9`` and ``inflation_1.1``: power against those alternatives.
    equivalence : dict
        TOST of the overall inflation factor against
        :data:`mcstudy.estimation.consistency.EQUIVALENCE_MARGIN`.
    """

    passed: bool
    alpha: float
    n_seeds: int
    dof: int
    inflation: float
    inflation_ci: tuple
    overall: dict
    groups: dict
    diverged: int
    power: dict
    equivalence: dict

    def to_dict(self):
        """JSON-ready dict (the ``gate`` object of ``mcstudy check``/``run --json``)."""
        return {"passed": self.passed, "false_alarm": self.alpha, "power": dict(self.power),
                "method": "weighted Bonferroni: overall alpha/2, each group alpha/2/7; "
                          "time-averaged NEES, chi2(N dof)/N band",
                "n_seeds": self.n_seeds, "dof": self.dof, "inflation": self.inflation,
                "inflation_ci": list(self.inflation_ci), "overall": dict(self.overall),
                "groups": {g: dict(v) for g, v in self.groups.items()},
                "diverged": self.diverged, "equivalence": dict(self.equivalence)}


def gate(anees_grid, group_anees_grid, n_seeds, dof, group_dofs, group_names,
         diverged=0, alpha=ALPHA):
    """Family-wise consistency gate of one estimator.

    Parameters
    ----------
    anees_grid : array_like, shape (G,)
        ANEES (mean over seeds) at each grid time.
    group_anees_grid : array_like, shape (G, n_groups)
        Each group's ANEES at each grid time.
    n_seeds, dof : int
    group_dofs : sequence of int
    group_names : sequence of str
    diverged : int
        Diverged seeds (any fails the gate).
    alpha : float
        Family-wise false-alarm rate.

    Returns
    -------
    GateResult
    """
    anees_grid = np.asarray(anees_grid, dtype=float)
    group_anees_grid = np.asarray(group_anees_grid, dtype=float)
    a_overall = alpha / 2.0
    a_group = alpha / 2.0 / len(group_dofs)
    t = float(np.mean(anees_grid))
    band = anees_band(n_seeds, dof, 1.0 - a_overall)
    inside = bool(band[0] <= t <= band[1])
    overall = {"statistic": t, "band": list(band), "inside": inside, "alpha": a_overall,
               "dof": int(dof)}
    groups = {}
    all_in = inside
    for j, (g, d) in enumerate(zip(group_names, group_dofs)):
        tg = float(np.mean(group_anees_grid[:, j]))
        gb = anees_band(n_seeds, d, 1.0 - a_group)
        gin = bool(gb[0] <= tg <= gb[1])
        all_in &= gin
        groups[g] = {"dof": int(d), "statistic": tg, "band": list(gb), "inside": gin,
                     "alpha": a_group, "inflation": tg / d,
                     "inflation_ci": list(inflation_interval(tg, n_seeds, d))}
    power = {f"inflation_{c:g}": band_power(n_seeds, dof, c, 1.0 - a_overall)
             for c in ALTERNATIVES}
    return GateResult(
        passed=bool(all_in and diverged == 0), alpha=float(alpha), n_seeds=int(n_seeds),
        dof=int(dof), inflation=t / dof, inflation_ci=inflation_interval(t, n_seeds, dof),
        overall=overall, groups=groups, diverged=int(diverged), power=power,
        equivalence=equivalence(t, n_seeds, dof, EQUIVALENCE_MARGIN))


def seeds_for_power(dof, power=0.9, alpha=ALPHA, alternatives=ALTERNATIVES):
    """Smallest number of seeds whose gate has at least ``power`` against every
    alternative inflation factor (the overall test at ``alpha / 2``)."""
    n = 2
    while min(band_power(n, dof, c, 1.0 - alpha / 2.0) for c in alternatives) < power:
        n += 1
    return n
