"""Tolerance to unmodeled instrument errors: for each ``[truth]`` source, the largest
level at which the calibration's sigmas stay honest and its flight payoff survives.

For a source ``key`` at level ``L`` (scenario-file units; the scenario's other
``[truth]`` settings, e.g. correlation times, kept):

- **consistency limit**: the largest ``L`` at which the expected ANEES of the 23
  parameters, ``trace(P_filter^-1 P_true(L))`` (:mod:`mcstudy.estimation.suboptimal`),
  stays inside the 95% band of the scenario's Monte Carlo (``[montecarlo] seeds``): the
  level a Monte Carlo run of that size starts to detect. The covariance analysis is the
  first-order one, so it speaks for the estimator that is consistent without mismatch
  under the scenario's truth (``iterated`` for the nonlinear truth, ``linear`` for the
  linear one); the other gets ``null`` (it is inconsistent already at level zero).
  For the noise level the band's lower edge gives a lower limit too.
- **payoff limit**: the largest ``L`` at which the calibrated flight's RMS position
  error at the end (computed from the real error covariance) stays within
  ``payoff_factor`` times its mismatch-free value.
- the same limits when the filter **considers** the source (Schmidt-Kalman) and when it
  **estimates** it (augmented states): then the sigmas are honest at every level (the
  consistency limit is ``null``: none up to the searched bound) and the payoff limit
  comes from the filter's own, larger covariance.

When the filter ignores the source its gains do not depend on ``L``, so ``P_true(L)``
is exactly quadratic in ``L`` (:func:`mcstudy.estimation.suboptimal.ignore_decomposition`)
and the roots are found on it by ``scipy.optimize.brentq``; with consider/estimate each
evaluation is a covariance pass. Each consistency limit is confirmed by a Monte Carlo run
at the limit: its ANEES should agree with the predicted one (99.9% normal interval of
the mean of NEES, ``sd = sqrt(2 trace(M^2) / n)``, ``M = P_filter^-1 P_true``).
"""

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import brentq

from mcstudy.config import mismatch
from mcstudy.config.mismatch import FilterConfig
from mcstudy.config.scenario import FlightConfig
from mcstudy.estimation.consistency import (
    anees_band,
    chi2_ppf,
    satterthwaite,
    weighted_chi2_sf,
)
from mcstudy.estimation.covariance import analyze, normalized_model
from mcstudy.estimation.suboptimal import analyze_mismatch, ignore_decomposition
from mcstudy.model.errormodel import N_DYN
from mcstudy.model.flight import beta_to_nav, initial_covariance, position_rows
from mcstudy.studies.flight import scenario_flight

#: Starting level of the bracket search per source (scenario-file units; None: the
#: ``[sensors]`` noise level): each source's ``start`` in
#: :data:`mcstudy.config.mismatch.REGISTRY`.
START = {s.key: s.start for s in mismatch.REGISTRY}
SEARCH_DECADES = 8  #: the bracket grows by 2x up to START * 10**SEARCH_DECADES
PAYOFF_FACTOR = 2.0


def _upper_root(f, start, limit_factor=10.0 ** SEARCH_DECADES):
    """Largest ``L`` with ``f(L) <= 0`` for ``f`` increasing from ``f(0) < 0`` (None
    when ``f`` stays <= 0 up to ``start * limit_factor``)."""
    lo, hi = 0.0, start
    while f(hi) <= 0.0:
        lo, hi = hi, 2.0 * hi
        if hi > start * limit_factor:
            return None
    return float(brentq(f, lo, hi, xtol=1e-10 * hi, rtol=1e-10))


class _Flight:
    """The calibrated flight's RMS position error at the end for a calibration
    covariance (the flight model built once)."""

    def __init__(self, scenario, covariance):
        res, L_end = scenario_flight(scenario, scenario.flight or FlightConfig(),
                                     covariance=covariance)
        self.res, self.scenario = res, scenario
        self.b2n = beta_to_nav(L_end)
        self.pos = position_rows(res.model)[-1]

    def rms_m(self, p23):
        sc = self.scenario
        p0, _ = initial_covariance(self.res.config.calibrated_attitude, p23, sc.site,
                                   self.res.model.c_pn, beta_sd=sc.prior.sd_si[:N_DYN],
                                   beta_to_nav=self.b2n)
        return float(np.sqrt(np.trace(self.pos @ p0 @ self.pos.T)))


@dataclass(frozen=True)
class SourceTolerance:
    """The limits of one source (levels in scenario-file units; None: no limit found
    up to :data:`SEARCH_DECADES` decades above :data:`START`, or not applicable)."""

    key: str
    unit: str
    consistency_limit: dict
    payoff_limit: float
    considered: dict
    estimated: dict
    confirmed_by_montecarlo: dict
    lower_consistency_limit: float = None

    def to_dict(self):
        d = {"key": self.key, "unit": self.unit, "consistency_limit": self.consistency_limit,
             "payoff_limit": self.payoff_limit, "considered": self.considered,
             "estimated": self.estimated,
             "confirmed_by_montecarlo": self.confirmed_by_montecarlo}
        if self.key == "accel_noise_mgal_per_rthz":
            d["lower_consistency_limit"] = self.lower_consistency_limit
        return d


@dataclass(frozen=True)
class ToleranceResult:
    scenario: str
    band: tuple
    seeds: int
    payoff_factor: float
    flight_rms_km: float
    estimator: str
    sources: tuple

    def to_dict(self):
        return {"scenario": self.scenario, "anees_band": list(self.band), "seeds": self.seeds,
                "payoff_factor": self.payoff_factor,
                "mismatch_free_flight_rms_km": self.flight_rms_km,
                "consistent_estimator": self.estimator,
                "sources": [s.to_dict() for s in self.sources]}


def shapes_only(truth):
    """``truth`` with every level off and its shape parameters kept."""
    return type(truth)(**{f: getattr(truth, f) for f, _ in mismatch.SHAPES.values()})


def _trace_nees(pf_inv, p):
    return float(np.trace(pf_inv @ p))


def _role_limits(scenario, key, role, flight, rms0, factor, start, model):
    """Consistency and payoff limits when the filter considers or estimates ``key``."""
    filt = FilterConfig(**{role: (key,)})
    base = scenario.truth

    def res(level):
        return analyze_mismatch(scenario, truth=base.with_level(key, level), filt=filt,
                                model=model)

    def payoff(level):
        return flight.rms_m(res(level).p_true) - factor * rms0
    pay = _upper_root(payoff, start, 10.0 ** 4)
    at = res(pay if pay is not None else start)
    return {"consistency_limit": None, "payoff_limit": pay,
            "expected_anees_at_payoff_limit": at.expected_anees,
            "searched_up_to": start * 10.0 ** 4}


def tolerance(scenario, sources=None, payoff_factor=PAYOFF_FACTOR, confirm_seeds=None,
              jobs=1, roles=("considered", "estimated"), flight=None):
    """Tolerance of a scenario's program and estimator to each source.

    Parameters
    ----------
    scenario : Scenario
    sources : sequence of str, optional
        Source keys (default: all of :data:`mcstudy.config.mismatch.REGISTRY`).
    payoff_factor : float
        The flight RMS may grow to this multiple of its mismatch-free value.
    confirm_seeds : int, optional
        Seeds of the confirming Monte Carlo runs (default: ``[montecarlo] seeds``; 0
        skips them).
    jobs : int
        Worker processes of the Monte Carlo runs.
    roles : tuple of str
        Which of ``considered`` and ``estimated`` to compute.
    flight : _Flight, optional
        The scenario's flight model when the caller has built it.

    Returns
    -------
    ToleranceResult
    """
    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    sources = tuple(mismatch.SOURCES) if sources is None else tuple(sources)
    check_budget(scenario, what="mcstudy tolerance", parts=budget.tolerance(
        scenario, len(sources), "full" if roles else "limits",
        scenario.montecarlo.seeds if confirm_seeds is None else confirm_seeds, jobs,
        key="sources", seeds_key="confirm_seeds"))
    mc = scenario.montecarlo
    band = anees_band(mc.seeds, 23)
    expected = mc.expected()
    estimator = expected[0] if expected else None
    base_truth = shapes_only(scenario.truth)
    clean = replace(scenario, truth=base_truth, filter=FilterConfig())
    cov = analyze(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    model = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    flight = flight or _Flight(clean, cov)
    rms0 = flight.rms_m(cov.p_final)
    pf = cov.p_final / np.outer(cov.prior_sd, cov.prior_sd)
    pf_inv = np.linalg.inv(pf)
    s2 = np.outer(cov.prior_sd, cov.prior_sd)
    procs = [k for k in sources if k in mismatch.PROCESS_KEYS]
    dec = ignore_decomposition(clean, procs, truth=base_truth, covariance=cov)
    noise0 = scenario.sensors.accel_noise_m_per_s2_per_rthz / mismatch.source(
        "accel_noise_mgal_per_rthz").factor
    out = []
    for key in sources:
        src = mismatch.source(key)
        is_noise = src.kind == "noise"
        start = noise0 if is_noise else src.start

        def p_true(level, key=key, is_noise=is_noise):
            if is_noise:
                return dec.p_true(noise_ratio=level / noise0)
            return dec.p_true({key: level})

        def anees(level, p_true=p_true):
            return _trace_nees(pf_inv, p_true(level) / s2)
        limit = _upper_root(lambda v: anees(v) - band[1], start)
        lower = None
        if is_noise:
            lower = float(brentq(lambda v: anees(v) - band[0], 1e-12 * noise0, noise0)) \
                if anees(1e-12 * noise0) < band[0] else None
        payoff = _upper_root(lambda v: flight.rms_m(p_true(v)) - payoff_factor * rms0,
                             start)
        cons = {name: ({"level": limit, "expected_anees_at_limit": (
            anees(limit) if limit is not None else None)} if name == estimator else None)
            for name in mc.estimators}
        confirm = _confirm(scenario, key, limit, estimator, confirm_seeds, pf_inv,
                           p_true, s2, jobs) if limit is not None else None
        if is_noise:
            considered = estimated = None
        else:
            considered = (_role_limits(clean, key, "consider", flight, rms0, payoff_factor,
                                       start, model) if "considered" in roles else None)
            estimated = (_role_limits(clean, key, "estimate", flight, rms0, payoff_factor,
                                      start, model) if "estimated" in roles else None)
        out.append(SourceTolerance(key, src.unit, cons, payoff, considered,
                                   estimated, confirm, lower))
    return ToleranceResult(scenario.name, band, mc.seeds, float(payoff_factor),
                           rms0 / 1000.0, estimator, tuple(out))


def predicted_anees_interval(m, seeds, false_alarm=1e-3):
    """Two-sided interval of the ANEES of ``seeds`` seeds whose NEES matrix products are
    ``m = P_filter^-1 P_true`` (prior-normalized), of probability ``1 - false_alarm``,
    ``false_alarm / 2`` in each tail.

    ``seeds x ANEES`` is ``sum_i lambda_i chi2(seeds)`` over the eigenvalues of ``m``
    (real and >= 0: ``m`` is similar to ``P_filter^-1/2 P_true P_filter^-1/2``). Its
    quantiles are exact, from its distribution function
    (:func:`~mcstudy.estimation.consistency.weighted_chi2_sf`), found by ``brentq`` from
    the scaled chi-square of the same mean and variance
    (:func:`~mcstudy.estimation.consistency.satterthwaite`). That approximation alone let
    through 1.05e-3 for the eigenvalues of tests/test_mismatch.py's tolerance run, and
    the normal interval before it 1.2e-3 to 3.9e-3, instead of 1e-3.
    """
    lam = np.clip(np.linalg.eigvals(m).real, 0.0, None)
    g, nu = satterthwaite(float(np.trace(m)), float(np.trace(m @ m)), seeds)

    def quantile(p):                      # the x with P(seeds x ANEES > x) = p
        x0 = float(g * chi2_ppf(1.0 - p, nu))
        lo, hi = 0.5 * x0, 2.0 * x0
        while weighted_chi2_sf(lo, lam, seeds) < p:
            lo *= 0.5
        while weighted_chi2_sf(hi, lam, seeds) > p:
            hi *= 2.0
        return brentq(lambda x: weighted_chi2_sf(x, lam, seeds) - p, lo, hi,
                      xtol=1e-13 * x0, rtol=1e-12)
    return quantile(1.0 - false_alarm / 2) / seeds, quantile(false_alarm / 2) / seeds


def _confirm(scenario, key, level, estimator, seeds, pf_inv, p_true, s2, jobs):
    """A Monte Carlo run with the source at ``level`` (the rest of ``[truth]`` off)."""
    from mcstudy.studies.montecarlo import run_montecarlo
    seeds = scenario.montecarlo.seeds if seeds is None else int(seeds)
    if seeds == 0 or estimator is None:
        return None
    sc = replace(scenario, truth=shapes_only(scenario.truth).with_level(key, level),
                 filter=FilterConfig())
    cfg = replace(scenario.montecarlo, seeds=seeds, estimators=(estimator,))
    res = run_montecarlo(sc, cfg, jobs=jobs).estimators[estimator]
    m = pf_inv @ (p_true(level) / s2)
    pred = float(np.trace(m))
    lo, hi = predicted_anees_interval(m, seeds)
    return {"level": level, "estimator": estimator, "seeds": seeds, "truth": cfg.truth,
            "anees": res.anees_final, "predicted_anees": pred,
            "interval_999": [lo, hi], "agrees": bool(lo <= res.anees_final <= hi),
            "inside_band": bool(anees_band(seeds, 23)[0] <= res.anees_final
                                <= anees_band(seeds, 23)[1])}
