"""Detection power of the residual verdict: for each model-mismatch source of the
``[truth]`` section, the probability that :func:`mcstudy.studies.records.estimate_record`
rejects a record, as a function of the source's level.

Records are simulated with one source switched on (the scenario's other ``[truth]``
levels off, its shape parameters kept) and estimated with the scenario's filter model,
which knows nothing of the source. Each level uses the same seeds ``0 .. records - 1``
(common random numbers: the curves are smoother than independent draws would give).
The default levels of a source run geometrically from its *consistency limit* to its
*payoff limit* (:func:`mcstudy.studies.tolerance.tolerance`: the level a Monte Carlo of
the scenario's size starts to see in the ANEES, and the level at which the calibrated
flight's RMS position error grows by the payoff factor, 2 by default), so the table
answers "a source large enough to double the flight error is detected in N% of records".

Each rate comes with its Clopper-Pearson 95% interval; level zero gives the verdict's
measured false-alarm rate (at most :data:`mcstudy.studies.residuals.FALSE_ALARM`).
"""

from dataclasses import dataclass, replace

import numpy as np

from mcstudy.config import mismatch
from mcstudy.config.budget import workers
from mcstudy.config.mismatch import FilterConfig
from mcstudy.estimation.consistency import binomial_interval
from mcstudy.studies.records import estimate_record, simulate_record
from mcstudy.studies.residuals import FALSE_ALARM, TESTS

N_LEVELS = 5


@dataclass(frozen=True)
class DetectionResult:
    """Rejection rates per source and level (levels in scenario-file units).

    Attributes
    ----------
    rows : list of dict
        One per (source, level): ``source, unit, level, records, rejected, rate,
        rate_ci``, the rejections per test, and the level over the source's payoff limit.
    limits : dict
        Source -> ``{"consistency": level or None, "payoff": level or None}``.
    """

    scenario: str
    estimator: str
    records: int
    rate_hz: float
    alpha: float
    rows: list
    limits: dict
    payoff_factor: float = 2.0

    def to_dict(self):
        """The ``mcstudy detection`` document, ``--json`` and ``detection.json`` alike:
        the settings, ``limits``, ``rows`` and ``sentences`` (:meth:`sentences`)."""
        return {"scenario": self.scenario, "estimator": self.estimator,
                "records_per_level": self.records, "rate_hz": self.rate_hz,
                "family_false_alarm_rate": self.alpha, "payoff_factor": self.payoff_factor,
                "limits": self.limits, "rows": self.rows, "sentences": self.sentences()}

    def to_frame(self):
        import pandas as pd
        df = pd.DataFrame(self.rows)
        df[["rate_ci_low", "rate_ci_high"]] = pd.DataFrame(df.pop("rate_ci").tolist())
        return df

    def at_payoff_limit(self):
        """Source -> detection rate (and interval) at its payoff limit."""
        return {r["source"]: (r["rate"], r["rate_ci"]) for r in self.rows
                if r.get("of_payoff_limit") is not None
                and abs(r["of_payoff_limit"] - 1.0) < 1e-9}

    def sentences(self):
        """One plain sentence per source at its payoff limit."""
        out = []
        for src, (rate, ci) in self.at_payoff_limit().items():
            lim = self.limits[src]["payoff"]
            out.append(f"{src} = {lim:.3g} {mismatch.source(src).unit} (enough to multiply the "
                       f"calibrated flight's RMS error by {self.payoff_factor:g}) is "
                       f"detected in {100 * rate:.0f}% of records (95% CI "
                       f"{100 * ci[0]:.0f}-{100 * ci[1]:.0f}%)")
        return out

    def payoff_sentences(self):
        """One sentence per source, computed from its row at the payoff limit: "a
        <source> large enough to cost half the flight payoff is detected in N% of records
        (95% interval a-b%)". Half the payoff: at the payoff limit the calibrated flight's
        RMS error is ``payoff_factor`` (2) times its mismatch-free value, so calibration's
        improvement factor (uncalibrated over calibrated RMS) is halved."""
        out = []
        half = "half" if self.payoff_factor == 2.0 else f"1 - 1/{self.payoff_factor:g} of"
        grows = "doubles" if self.payoff_factor == 2.0 else \
            f"grows {self.payoff_factor:g}-fold"
        for src, (rate, ci) in self.at_payoff_limit().items():
            lim = self.limits[src]["payoff"]
            article = "an" if src[0] in "aeiou" else "a"
            out.append(f"{article} {src} large enough to cost {half} the flight payoff "
                       f"({lim:.3g} {mismatch.source(src).unit}, at which the calibrated flight's RMS "
                       f"position error {grows}) is detected in {100 * rate:.0f}% of records "
                       f"(95% interval {100 * ci[0]:.0f}-{100 * ci[1]:.0f}%)")
        return out

    def plot(self):
        """Detection rate against level over the payoff limit, one curve per source."""
        from matplotlib.figure import Figure
        fig = Figure(figsize=(10, 4.5))
        ax = fig.add_subplot()
        for src in dict.fromkeys(r["source"] for r in self.rows if r["source"] != "none"):
            rows = [r for r in self.rows if r["source"] == src
                    and r.get("of_payoff_limit") is not None]
            if not rows:
                continue
            x = [r["of_payoff_limit"] for r in rows]
            y = [r["rate"] for r in rows]
            lo = [r["rate"] - r["rate_ci"][0] for r in rows]
            hi = [r["rate_ci"][1] - r["rate"] for r in rows]
            ax.errorbar(x, y, yerr=[lo, hi], fmt="o-", ms=3, capsize=2, label=src)
        base = [r for r in self.rows if r["source"] == "none"]
        if base:
            ax.axhline(base[0]["rate"], color="k", ls=":", lw=1,
                       label=f"no mismatch: {100 * base[0]['rate']:.0f}% false alarms")
        ax.axvline(1.0, color="0.5", lw=0.8)
        ax.set_xscale("log")
        ax.set(xlabel=f"source level / payoff limit (flight RMS x{self.payoff_factor:g} at 1)",
               ylabel="fraction of records rejected", ylim=(-0.02, 1.02),
               title=f"{self.scenario}: detection power of the residual verdict "
                     f"({self.estimator}, {self.records} records per level)")
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
        return fig


def _clean(scenario):
    from mcstudy.studies.tolerance import shapes_only
    return replace(scenario, truth=shapes_only(scenario.truth), filter=FilterConfig())


def _task(scenario, key, level, records, rate_hz, estimator, alpha):
    """Rejections of one (source, level) over seeds 0..records-1."""
    clean = _clean(scenario)
    truth = clean if key is None else replace(clean, truth=clean.truth.with_level(key, level))
    per_test = dict.fromkeys(TESTS, 0)
    rejected = 0
    for seed in range(records):
        rec = simulate_record(truth, seed, rate_hz=rate_hz)
        est = estimate_record(clean, rec, estimator, force=True, alpha=alpha)
        rejected += not est.consistent
        for t in est.tests:
            per_test[t.name] += not t.passed
    return rejected, per_test


def source_limits(scenario, sources, payoff_factor=2.0):
    """Consistency and payoff limits of the sources (see the module docstring)."""
    from mcstudy.studies.tolerance import tolerance
    tol = tolerance(scenario, sources=sources, payoff_factor=payoff_factor, confirm_seeds=0,
                    roles=())
    est = tol.estimator
    return {s.key: {"consistency": (s.consistency_limit.get(est) or {}).get("level")
                    if est else None, "payoff": s.payoff_limit} for s in tol.sources}


def default_levels(limits, n=N_LEVELS):
    """``n`` levels from the consistency limit to the payoff limit (geometric)."""
    lo, hi = limits.get("consistency"), limits.get("payoff")
    if hi is None:
        return []
    if lo is None or not 0 < lo < hi:
        lo = hi / 100.0
    return list(np.geomspace(lo, hi, n))


def detection_power(scenario, sources=None, levels=None, records=40, rate_hz=None,
                    estimator="iterated", alpha=FALSE_ALARM, payoff_factor=2.0, jobs=1,
                    limits=None):
    """Rejection rate of the residual verdict per source and level.

    Parameters
    ----------
    scenario : Scenario
    sources : sequence of str, optional
        ``[truth]`` source keys (default: all).
    levels : dict, optional
        Source -> levels in scenario-file units (default: :func:`default_levels`).
    records : int
        Records per level (seeds 0..records-1).
    rate_hz : float, optional
        Record rate (default: the filter rate).
    estimator : {"iterated", "linear"}
    alpha : float
        Family-wise false-alarm rate of the verdict.
    jobs : int
        Worker threads (joblib); results do not depend on it.
    limits : dict, optional
        Source -> ``{"consistency": level or None, "payoff": level or None}`` (as
        :func:`source_limits` returns, e.g. from the robustness section's tolerance run):
        used instead of computing them.

    Returns
    -------
    DetectionResult
    """
    from joblib import Parallel, delayed

    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    sources = tuple(mismatch.SOURCES) if sources is None else tuple(sources)
    need = [k for k in sources if not (levels and k in levels)]
    given, limits = dict(limits or {}), {}
    need = [k for k in need if k not in given]
    tasks = 1 + sum(len((levels or {}).get(k) or ()) if (levels or {}).get(k) is not None
                    else N_LEVELS for k in sources)
    check_budget(scenario, what="mcstudy detection", parts=[
        budget.tolerance(scenario, len(need), "limits", key="sources"),
        budget.records(scenario, records, rate_hz, tasks, jobs, key="records",
                       rate_key="rate_hz")])
    limits = source_limits(scenario, need, payoff_factor) if need else {}
    limits.update({k: given[k] for k in sources if k in given})
    limits.update({k: {"consistency": None, "payoff": None} for k in sources
                   if k not in limits})
    plan = [(None, 0.0)]
    for key in sources:
        lv = (levels or {}).get(key) if levels else None
        for v in (default_levels(limits[key]) if lv is None else lv):
            plan.append((key, float(v)))
    run = delayed(_task)
    n_jobs = workers(jobs, len(plan))
    out = (Parallel(n_jobs=n_jobs, backend="threading")(    # the kernels release the GIL
        run(scenario, k, v, records, rate_hz, estimator, alpha) for k, v in plan) if n_jobs > 1 else
           [_task(scenario, k, v, records, rate_hz, estimator, alpha) for k, v in plan])
    rows = []
    for (key, level), (rej, per) in zip(plan, out):
        pay = limits.get(key, {}).get("payoff") if key else None
        rows.append({"source": key or "none", "unit": mismatch.source(key).unit if key else "",
                     "level": level, "of_payoff_limit": level / pay if pay else None,
                     "records": records, "rejected": int(rej), "rate": rej / records,
                     "rate_ci": list(binomial_interval(rej, records)),
                     "rejected_by_test": per})
    return DetectionResult(scenario.name, estimator, records,
                           rate_hz or 1.0 / scenario.sensors.step_s, alpha, rows,
                           limits, float(payoff_factor))
