"""Robustness to unmodeled instrument errors: the data of the report's section (the
tolerance table, optimism per parameter at a stated level, flight payoff against level,
ignore / consider / estimate side by side), from :mod:`mcstudy.studies.tolerance`.

To rank sources given in different units, each level is expressed as the error it
produces, at the end of the program, in the unit of the constant the filter does model
for it, over that constant's prior sigma (our choice, stated in the report):

- accelerometer-like: the bias change (instability sd, random-walk sd ``c sqrt(T)``,
  trend ``r T``), ``k g^2`` for the quadratic scale factor, and the base tilt or sway
  times ``g``, over the accelerometer bias prior (``accel_bias_mgal``);
- gyro-like: the drift (instability sd, rate random walk ``c sqrt(T)``, angle random
  walk ``c / sqrt(T)``, the mean drift it amounts to over ``T``) over the gyro drift
  prior (``gyro_drift_deg_per_h``);
- the noise level: its excess over the ``[sensors]`` level, as a fraction.

(each source's ``resembles`` and ``change`` in :data:`mcstudy.config.mismatch.REGISTRY`).

``T`` is the program's duration. The least tolerated source is the one whose
consistency limit is the smallest such fraction (and the payoff is lost first to the one
whose payoff limit is).
"""

import numpy as np
import pandas as pd

from mcstudy.config import mismatch
from mcstudy.config.budget import workers
from mcstudy.config.mismatch import FilterConfig
from mcstudy.estimation.suboptimal import analyze_mismatch
from mcstudy.model.errormodel import DF, LAYOUT, NU
from mcstudy.studies.tolerance import shapes_only, tolerance

CURVE_POINTS = 9  #: levels of the payoff curves: 0 .. 2 x the ignoring filter's limit


def prior_fraction(scenario, key, level):
    """A source level as a fraction of the prior of the constant it resembles (module)."""
    if level is None:
        return None
    src = mismatch.source(key)
    if src.kind == "noise":
        return float(level / (scenario.sensors.accel_noise_m_per_s2_per_rthz / src.factor)
                     - 1.0)
    sd = scenario.prior.sd_si
    prior = {"accel_bias": sd[DF][0], "gyro_drift": sd[NU][0]}[src.resembles]
    si = level * src.factor
    return float(src.change(si, scenario.program.duration_s, scenario.site.gravity_m_per_s2)
                 / prior)


def _role_result(clean, key, role, level, model=None):
    filt = FilterConfig() if role == "ignore" else FilterConfig(**{role: (key,)})
    return analyze_mismatch(clean, truth=clean.truth.with_level(key, level), filt=filt,
                            model=model)


def _source_tables(clean, s, model, flight, rms0, payoff_factor):
    """One source's considered / estimated payoff limits (``s`` from :func:`tolerance`
    run without them), its rows of the ``roles`` and ``optimism`` tables at its payoff
    limit, and its payoff curves; a level's analysis is computed once (the curves pass
    through the payoff limit)."""
    from dataclasses import replace

    from mcstudy.studies.tolerance import _role_limits
    if s.key != "accel_noise_mgal_per_rthz":
        s = replace(s, **{name: _role_limits(clean, s.key, role, flight, rms0, payoff_factor,
                                             mismatch.source(s.key).start, model)
                          for name, role in (("considered", "consider"),
                                             ("estimated", "estimate"))})
    opt, curves, roles = [], [], []
    if s.key == "accel_noise_mgal_per_rthz" or s.payoff_limit is None:
        return s, opt, curves, roles
    level, memo = s.payoff_limit, {}

    def result(role, v):
        if (role, v) not in memo:
            memo[role, v] = _role_result(clean, s.key, role, v, model)
        return memo[role, v]
    for role in ("ignore", "consider", "estimate"):
        for v in np.linspace(0.0, 2.0 * level, CURVE_POINTS):
            r = result(role, float(v))
            curves.append({"source": s.key, "unit": s.unit, "filter": role,
                           "level": float(v),
                           "flight_rms_km": flight.rms_m(r.p_true) / 1000.0})
    for role in ("ignore", "consider", "estimate"):
        r = result(role, level)
        roles.append({"source": s.key, "level": level, "unit": s.unit, "filter": role,
                      "expected_anees": r.expected_anees,
                      "max_optimism": float(np.max(r.optimism)),
                      "flight_rms_km": flight.rms_m(r.p_true) / 1000.0})
        if role == "ignore":
            opt += [{"source": s.key, "level": level, "label": lab, "optimism": float(o)}
                    for lab, o in zip(LAYOUT.labels, r.optimism)]
    return s, opt, curves, roles


def robustness_study(scenario, confirm_seeds=None, jobs=1, sources=None, detail="full"):
    """The section's document and tables.

    ``detail="limits"`` computes only the ignoring filter's tolerance (consistency and
    payoff limits, their Monte Carlo confirmation, the sentences): no considered or
    estimated limits, optimism, payoff curves or side-by-side table (their frames are
    empty), about a twentieth of the cost of ``"full"`` on the paper's program.

    The sources' covariance analyses (the considered / estimated limits, the payoff
    curves) run on ``jobs`` threads (the compiled filter pass releases the GIL); the
    results do not depend on ``jobs``.

    Returns
    -------
    doc : dict
        :meth:`ToleranceResult.to_dict` plus ``least_tolerated`` and ``sentences``.
    frames : dict of pandas.DataFrame
        ``tolerance``, ``optimism``, ``payoff_curves``, ``roles``.
    """
    from concurrent.futures import ThreadPoolExecutor
    from dataclasses import replace

    from mcstudy.estimation.covariance import analyze, normalized_model
    from mcstudy.studies.tolerance import _Flight
    clean = replace(scenario, truth=shapes_only(scenario.truth), filter=FilterConfig())
    cov = analyze(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    model = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    flight = _Flight(clean, cov)
    tol = tolerance(scenario, sources, confirm_seeds=confirm_seeds, jobs=jobs, flight=flight,
                    roles=())
    rms0 = flight.rms_m(cov.p_final)                 # as tolerance() computes it
    if detail == "limits":
        done = [(s, [], [], []) for s in tol.sources]
    else:
        with ThreadPoolExecutor(workers(jobs, max(1, len(tol.sources)))) as pool:
            done = list(pool.map(lambda s: _source_tables(clean, s, model, flight, rms0,
                                                          tol.payoff_factor), tol.sources))
    tol = replace(tol, sources=tuple(d[0] for d in done))
    doc = tol.to_dict()
    rows = []
    opt = [r for d in done for r in d[1]]
    curves = [r for d in done for r in d[2]]
    roles = [r for d in done for r in d[3]]
    est = tol.estimator
    for s in tol.sources:
        lim = (s.consistency_limit.get(est) or {}).get("level") if est else None
        m = s.confirmed_by_montecarlo
        rows.append({"source": s.key, "unit": s.unit, "consistency_limit": lim,
                     "limit_over_prior": prior_fraction(scenario, s.key, lim),
                     "payoff_limit": s.payoff_limit,
                     "payoff_over_prior": prior_fraction(scenario, s.key, s.payoff_limit),
                     "considered_payoff_limit": s.considered and s.considered["payoff_limit"],
                     "estimated_payoff_limit": s.estimated and s.estimated["payoff_limit"],
                     "mc_seeds": m and m["seeds"], "mc_anees": m and m["anees"],
                     "mc_predicted_anees": m and m["predicted_anees"],
                     "mc_agrees": m and m["agrees"]})
    table = pd.DataFrame(rows)
    doc["least_tolerated"], doc["sentences"] = _least_tolerated(scenario, table, doc)
    doc["detail"] = detail
    if detail == "limits":               # empty, with their columns: a header-only CSV
        return doc, {"tolerance": table, **{       # the step cache reads back (a bare
            name: pd.DataFrame(columns=cols) for name, cols in EMPTY_COLUMNS.items()}}
    return doc, {"tolerance": table, "optimism": pd.DataFrame(opt),
                 "payoff_curves": pd.DataFrame(curves), "roles": pd.DataFrame(roles)}


#: the columns of the frames ``detail="limits"`` leaves empty (as ``"full"`` fills them)
EMPTY_COLUMNS = {"optimism": ["source", "level", "label", "optimism"],
                 "payoff_curves": ["source", "unit", "filter", "level", "flight_rms_km"],
                 "roles": ["source", "level", "unit", "filter", "expected_anees",
                           "max_optimism", "flight_rms_km"]}


def _least_tolerated(scenario, table, doc):
    """The least tolerated source and one sentence per finding."""
    t = table[table["source"] != "accel_noise_mgal_per_rthz"].dropna(
        subset=["limit_over_prior"]).sort_values("limit_over_prior")
    sentences = []
    least = None
    if len(t):
        a = t.iloc[0]
        nxt = t.iloc[1] if len(t) > 1 else None
        least = {"source": a["source"], "consistency_limit": float(a["consistency_limit"]),
                 "unit": a["unit"], "limit_over_prior": float(a["limit_over_prior"]),
                 "next": None if nxt is None else nxt["source"],
                 "factor_to_next": None if nxt is None else float(
                     nxt["limit_over_prior"] / a["limit_over_prior"])}
        sentences.append(
            f"{scenario.name} tolerates {a['source']} least: its sigmas stay honest only up "
            f"to {a['consistency_limit']:.3g} {a['unit']} ({100 * a['limit_over_prior']:.2g}% "
            f"of the prior of the constant it resembles)"
            + (f", {least['factor_to_next']:.3g} times less than the next least tolerated "
               f"source, {nxt['source']}." if nxt is not None else "."))
        pay = t.dropna(subset=["payoff_over_prior"]).sort_values("payoff_over_prior")
        if len(pay):
            p = pay.iloc[0]
            sentences.append(
                f"Its flight payoff is lost first to {p['source']}: at "
                f"{p['payoff_limit']:.3g} {p['unit']} "
                f"({100 * p['payoff_over_prior']:.2g}% of the same prior) the calibrated "
                f"flight RMS reaches {doc['payoff_factor']:g} times its mismatch-free "
                f"{doc['mismatch_free_flight_rms_km']:.3g} km.")
    n = table[table["source"] == "accel_noise_mgal_per_rthz"]
    if len(n) and n.iloc[0]["consistency_limit"] is not None and not pd.isna(
            n.iloc[0]["consistency_limit"]):
        sentences.append(
            f"The white noise may exceed the assumed level by "
            f"{100 * n.iloc[0]['limit_over_prior']:.2g}% before the Monte Carlo of "
            f"{doc['seeds']} seeds can tell.")
    return least, sentences
