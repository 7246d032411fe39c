"""Typed results of the studies: what the Python API (:mod:`mcstudy`) returns.

Each result is a frozen dataclass holding the engine's own objects (SI inside) and offers

- ``to_dict()``: exactly the document the matching ``mcstudy COMMAND --json`` prints (the
  command line produces its JSON through this method, so there is one path);
- ``to_frame()``: a tidy :class:`pandas.DataFrame` in scenario-file units, one column per
  quantity, a ``label`` column where rows are parameters;
- ``plot(ax=None)``: the natural picture, on ``ax`` or on a new pyplot figure.
  matplotlib is imported only there, and the backend is never changed.
"""

import copy
from dataclasses import dataclass

import numpy as np

from mcstudy import units
from mcstudy.config.scenario import Scenario
from mcstudy.estimation.covariance import CovarianceResult
from mcstudy.model.errormodel import LAYOUT
from mcstudy.studies.analysis import (
    AnalysisFigures,
    parameter_frame,
    ratio_history_frame,
)

__all__ = ["AnalysisStudy", "DesignStudy", "FlightStudy", "MonteCarloStudy",
           "ObservabilityStudy", "SchemesStudy", "SweepStudy"]


def _axes(ax):
    """``ax``, or the axes of a new pyplot figure when ``ax`` is None."""
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt
    _, ax = plt.subplots(figsize=(8, 4.5))
    return ax


@dataclass(frozen=True, eq=False)
class AnalysisStudy:
    """Covariance analysis of a calibration program (``mcstudy analyze``).

    Attributes
    ----------
    scenario : Scenario
    covariance : mcstudy.estimation.covariance.CovarianceResult
        The filter's covariance pass (SI).

    Examples
    --------
    >>> res = mcstudy.analyze("scenarios/paper.toml")            # doctest: +SKIP
    >>> res.to_frame().query("ratio > 0.9")["label"].tolist()     # doctest: +SKIP
    >>> res.plot()                                                # doctest: +SKIP
    """

    scenario: Scenario
    covariance: CovarianceResult
    mismatch: object = None     # issue 15: MismatchResult (true_sd, optimism, ANEES)

    @property
    def figures(self):
        """The figures of the ``mcstudy analyze --json`` document, typed
        (:class:`mcstudy.studies.analysis.AnalysisFigures`)."""
        return AnalysisFigures.of(self.scenario, self.covariance, self.mismatch)

    def to_dict(self) -> dict:
        """The ``mcstudy analyze --json`` document."""
        return self.figures.to_dict()

    def to_frame(self):
        """23 rows: ``label, group, unit, prior_sd, posterior_sd, ratio`` (file units)."""
        return parameter_frame(self.covariance)

    def history_frame(self, every_s: float = 60.0):
        """Tidy posterior/prior sigma history: ``time_s, label, ratio, time_h, group``."""
        return ratio_history_frame(self.covariance, every_s)

    def plot(self, ax=None):
        """Posterior/prior sigma of every parameter against time (log scale), dashed lines
        at the segment boundaries. Returns the Axes."""
        ax = _axes(ax)
        t_h = self.covariance.times_s / units.HOUR
        for i, lbl in enumerate(LAYOUT.labels):
            ax.plot(t_h, self.covariance.ratio_history[:, i], lw=1, label=lbl)
        for b in list(self.covariance.segment_boundaries_s)[1:-1]:
            ax.axvline(b / units.HOUR, color="0.4", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("time [h]")
        ax.set_ylabel("filter sigma / prior sigma [1]")
        ax.set_title(f"Covariance analysis of {self.scenario.name}")
        ax.legend(ncol=2, fontsize="x-small", loc="lower left")
        return ax


@dataclass(frozen=True, eq=False)
class MonteCarloStudy:
    """A Monte Carlo run with its consistency statistics (``mcstudy run``).

    Attributes
    ----------
    scenario : Scenario
    result : mcstudy.studies.montecarlo.MonteCarloResult
        Per-estimator statistics on the time grid (SI).
    flight : dict or None
        Per estimator, the end-to-end flight figures of every seed
        (:func:`mcstudy.studies.flight.scenario_end_to_end`), when they were computed.

    Examples
    --------
    >>> mc = mcstudy.run_montecarlo(sc, seeds=20, estimators=["linear"])   # doctest: +SKIP
    >>> mc.to_frame().groupby("group")["rms_over_sd"].max()               # doctest: +SKIP
    >>> mc.plot()                                                         # doctest: +SKIP
    """

    scenario: Scenario
    result: object
    flight: dict | None = None

    def to_dict(self) -> dict:
        """The ``mcstudy run`` document, ``summary.json`` and ``--json`` alike (with
        ``mismatch`` when the scenario's truth differs from the filter's model: the
        ``[truth]`` and ``[filter]`` settings and the expected ANEES of the
        suboptimal-filter analysis)."""
        from mcstudy.studies.montecarlo import summary_dict
        doc = summary_dict(self.result, self.flight)
        sc = self.scenario
        if sc.truth.differs(sc.sensors) or sc.filter.consider or sc.filter.estimate:
            from mcstudy.estimation.suboptimal import analyze_mismatch
            doc["mismatch"] = {"truth": sc.truth.to_dict(),
                               "active": list(sc.truth.active_processes),
                               "consider": list(sc.filter.consider),
                               "estimate": list(sc.filter.estimate),
                               "expected_anees": analyze_mismatch(sc).expected_anees}
        return doc

    def to_frame(self):
        """One row per estimator and parameter at the final time (file units):
        ``estimator, group, label, unit, mean_error, rms_error, mean_sd, rms_over_sd,
        rms_over_sd_ci_low, rms_over_sd_ci_high``."""
        from mcstudy.studies.tables import montecarlo_parameter_frame
        return montecarlo_parameter_frame(self.to_dict())

    def nees_frame(self):
        """ANEES of every estimator on the time grid with its 95 % band:
        ``estimator, time_s, anees, band_low, band_high``."""
        import pandas as pd

        from mcstudy.estimation.consistency import anees_band
        frames = []
        for name, s in self.result.estimators.items():
            lo, hi = anees_band(s.n_seeds, LAYOUT.n)
            frames.append(pd.DataFrame({"estimator": name, "time_s": self.result.times_s,
                                        "anees": s.anees, "band_low": lo, "band_high": hi}))
        return pd.concat(frames, ignore_index=True)

    def plot(self, ax=None):
        """ANEES of every estimator against time, with the 95 % band of a consistent
        estimator shaded. Returns the Axes."""
        ax = _axes(ax)
        t_h = self.result.times_s / units.HOUR
        band = None
        for name, s in self.result.estimators.items():
            ax.plot(t_h, s.anees, label=name)
            band = s.band()
        if band is not None:
            ax.axhspan(band[0], band[1], color="0.85", label="95% band")
        ax.set_yscale("log")
        ax.set_xlabel("time [h]")
        ax.set_ylabel("ANEES [1]")
        ax.set_title(f"Consistency, {self.scenario.name}: {self.result.config.seeds} seeds, "
                     f"{self.result.config.truth} truth")
        ax.legend()
        return ax


@dataclass(frozen=True, eq=False)
class ObservabilityStudy:
    """The three observability views of a program (``mcstudy observability``).

    Attributes
    ----------
    scenario : Scenario
    result : mcstudy.studies.observability.ObservabilityResult
        Covariance, information and (when given) Monte Carlo views.
    structural : mcstudy.studies.observability.ObservabilityResult
        The same program with Earth rotation switched off.
    mc_estimator : str or None
        Estimator of the Monte Carlo view, and ``mc_seeds`` its seed count.
    notes : tuple of str
        Why a Monte Carlo view was left out (for example, a saved run of another
        version of the scenario); not part of :meth:`to_dict`.

    Examples
    --------
    >>> obs = mcstudy.observability(sc, montecarlo=mc)                    # doctest: +SKIP
    >>> obs.to_frame()[["label", "verdict", "verdict_montecarlo"]]        # doctest: +SKIP
    """

    scenario: Scenario
    result: object
    structural: object
    mc_estimator: str | None = None
    mc_seeds: int | None = None
    notes: tuple = ()

    @property
    def figures(self):
        """The figures of the ``mcstudy observability --json`` document, typed
        (:class:`mcstudy.studies.observability.ObservabilityFigures`)."""
        from mcstudy.studies.observability import ObservabilityFigures
        return ObservabilityFigures.of(self.scenario, self.result, self.structural,
                                       self.mc_estimator, self.mc_seeds,
                                       scheme=self.scenario.calibration.scheme)

    def to_dict(self) -> dict:
        """The ``mcstudy observability --json`` document."""
        return self.figures.to_dict()

    def to_frame(self):
        """One row per parameter: ``label, group, ratio, verdict, verdict_information,
        mc_ratio, mc_ratio_ci_low, mc_ratio_ci_high, verdict_montecarlo, views_agree,
        below_half_prior_s, below_tenth_prior_s, earth_rate_off_ratio,
        earth_rate_off_verdict`` (times in s, NaN/None where absent)."""
        import pandas as pd
        rows = []
        figures = self.figures
        off = {p.label: p for p in figures.earth_rate_off.parameters}
        for p in figures.parameters:
            ci = p.mc_ratio_ci or (np.nan, np.nan)
            rows.append({
                "label": p.label, "group": LAYOUT.group_of(p.label),
                "ratio": p.ratio, "verdict": p.verdict,
                "verdict_information": p.verdict_information,
                "mc_ratio": np.nan if p.mc_ratio is None else p.mc_ratio,
                "mc_ratio_ci_low": ci[0], "mc_ratio_ci_high": ci[1],
                "verdict_montecarlo": p.verdict_montecarlo, "views_agree": p.views_agree,
                "below_half_prior_s": np.nan if p.below_half_prior_s is None
                else p.below_half_prior_s,
                "below_tenth_prior_s": np.nan if p.below_tenth_prior_s is None
                else p.below_tenth_prior_s,
                "earth_rate_off_ratio": off[p.label].ratio,
                "earth_rate_off_verdict": off[p.label].verdict})
        return pd.DataFrame(rows)

    def plot(self, ax=None):
        """Posterior/prior sigma per parameter (bars, log scale), the Monte Carlo ratio
        when there is one (dots), and the verdict thresholds. Returns the Axes."""
        from mcstudy.studies.observability import THRESHOLDS
        ax = _axes(ax)
        x = np.arange(LAYOUT.n)
        ax.bar(x, self.result.ratio, color="C0", label="covariance")
        if self.result.mc_ratio is not None:
            ax.plot(x, self.result.mc_ratio, "o", color="C3",
                    label=f"Monte Carlo ({self.mc_estimator}, {self.mc_seeds} seeds)")
        for level in THRESHOLDS:
            ax.axhline(level, color="0.5", ls=":", lw=0.8)
        ax.set_xticks(x, LAYOUT.labels, rotation=90)
        ax.set_yscale("log")
        ax.set_ylabel("posterior / prior sigma [1]")
        ax.set_title(f"Observability of {self.scenario.name} (dotted: 0.5 and 0.9)")
        ax.legend()
        return ax


_CASES = ("uncalibrated", "calibrated")


@dataclass(frozen=True, eq=False)
class FlightStudy:
    """What the calibration buys in flight, by covariance analysis (``mcstudy flight``).

    Attributes
    ----------
    scenario : Scenario
    result : mcstudy.studies.flight.FlightResult
        Uncalibrated and calibrated cases (SI).
    L_end : numpy.ndarray, shape (3, 3)
        Model attitude at the end of the calibration.
    validation : numpy.ndarray or None
        Per nonlinear draw, the largest relative difference of the position error
        between the linear error model and the navigation simulation.

    Examples
    --------
    >>> fl = mcstudy.flight(sc, validate=0)                               # doctest: +SKIP
    >>> fl.to_frame().groupby("case")["rms_position_km"].last()           # doctest: +SKIP
    """

    scenario: Scenario
    result: object
    L_end: np.ndarray
    validation: np.ndarray | None = None

    @property
    def figures(self):
        """The figures of the ``mcstudy flight --json`` document, typed
        (:class:`mcstudy.studies.flight.FlightFigures`, document units)."""
        from mcstudy.studies.flight import FlightFigures
        return FlightFigures.of(self.scenario, self.result, self.validation)

    def to_dict(self) -> dict:
        """The ``mcstudy flight --json`` document (:attr:`figures`, as a dict)."""
        return self.figures.to_dict()

    def to_frame(self):
        """One row per case and time: ``case, time_s, rms_position_km, position_east_km,
        position_north_km, velocity_east_m_per_s, velocity_north_m_per_s,
        attitude_east_mrad, attitude_north_mrad, attitude_up_mrad``."""
        import pandas as pd
        frames = []
        for case in _CASES:
            c = getattr(self.result, case)
            frames.append(pd.DataFrame({
                "case": case, "time_s": c.times_s,
                "rms_position_km": c.rms_position_m / units.KM,
                "position_east_km": c.position_sd_m[:, 0] / units.KM,
                "position_north_km": c.position_sd_m[:, 1] / units.KM,
                "velocity_east_m_per_s": c.velocity_sd_m_per_s[:, 0],
                "velocity_north_m_per_s": c.velocity_sd_m_per_s[:, 1],
                "attitude_east_mrad": c.attitude_sd_rad[:, 0] * 1e3,
                "attitude_north_mrad": c.attitude_sd_rad[:, 1] * 1e3,
                "attitude_up_mrad": c.attitude_sd_rad[:, 2] * 1e3}))
        return pd.concat(frames, ignore_index=True)

    def plot(self, ax=None):
        """RMS horizontal position error against flight time, uncalibrated and
        calibrated (log scale). Returns the Axes."""
        ax = _axes(ax)
        for case in _CASES:
            c = getattr(self.result, case)
            ax.plot(c.times_s / units.HOUR, c.rms_position_m / units.KM, label=case)
        ax.set_yscale("log")
        ax.set_xlabel("flight time [h]")
        ax.set_ylabel("RMS horizontal position error [km]")
        ax.set_title(f"Flight after calibration, {self.scenario.name} "
                     f"({self.result.improvement:.1f}x better calibrated)")
        ax.legend()
        return ax


@dataclass(frozen=True, eq=False)
class SweepStudy:
    """A sensitivity study over a grid of scenarios (``mcstudy sweep``).

    Attributes
    ----------
    scenario : Scenario
        The scenario the grid was built from.
    result : mcstudy.studies.sweep.SweepResult
        Axes, the points (axis values and their figures in km, deg, s) and how many of
        them were computed in this run (the rest came from the cache).

    Examples
    --------
    >>> sw = mcstudy.sweep(sc, tilt_deg=[10, 20, 45])                     # doctest: +SKIP
    >>> sw.to_frame().pivot_table(index="label", columns="tilt_deg", values="ratio")  # doctest: +SKIP
    """

    scenario: Scenario
    result: object

    @property
    def axes(self) -> dict:
        """Axis name to its values."""
        return self.result.axes

    @property
    def figures(self):
        """The figures of the ``mcstudy sweep --json`` document, typed
        (:class:`mcstudy.studies.sweep.SweepFigures`)."""
        from mcstudy.studies.sweep import SweepFigures
        return SweepFigures.of(self.scenario.name, self.result)

    def to_dict(self) -> dict:
        """The ``mcstudy sweep --json`` document."""
        return self.figures.to_dict()

    def to_frame(self):
        """One row per grid point and parameter: the axes, ``max_tilt_deg, duration_s,
        end_tilt_deg, slewed_to_level, flight_uncalibrated_km, flight_calibrated_km``
        (Monte Carlo columns when run), ``label, group, ratio``."""
        from mcstudy.studies.sweep import sweep_frame
        return sweep_frame(self.figures)

    def plot(self, ax=None):
        """Flight RMS, uncalibrated and calibrated, against the first axis (one line per
        value of a second axis, if any). Returns the Axes."""
        ax = _axes(ax)
        names = list(self.axes)
        first = names[0]
        groups = {}
        for p in self.figures.points:
            key = tuple(p.values[n] for n in names[1:])
            groups.setdefault(key, []).append(p)
        for key, pts in groups.items():
            tag = ", ".join(f"{n}={v}" for n, v in zip(names[1:], key))
            x = [p.values[first] for p in pts]
            for case, style in zip(_CASES, ("--", "-")):
                ax.plot(x, [p.flight_km.case(case) for p in pts], style, marker="o",
                        label=f"{case} {tag}".strip())
        ax.set_yscale("log")
        ax.set_xlabel(first)
        ax.set_ylabel("RMS horizontal position error at the end [km]")
        ax.set_title(f"Sweep of {self.scenario.name}: flight payoff")
        ax.legend(fontsize="small")
        return ax


@dataclass(frozen=True, eq=False)
class DesignStudy:
    """A program search under constraints (``mcstudy design``).

    Attributes
    ----------
    scenario : Scenario
        The scenario whose program is the baseline.
    constraints : mcstudy.studies.design.Constraints
    search : mcstudy.studies.design.DesignResult
    best : Scenario
        The scenario with the best program (as loaded back from its TOML text).
    baseline_point, best_point : dict
        :func:`mcstudy.studies.sweep.evaluate_point` of both (km, deg, s).
    scenario_file : str or None
        Where the best scenario was written (None: not written).
    montecarlo : dict or None
        The Monte Carlo confirmation of the best (``montecarlo`` of :meth:`to_dict`).

    Examples
    --------
    >>> d = mcstudy.design(sc, budget=20, seeds=0)                        # doctest: +SKIP
    >>> d.search.best_km, d.search.baseline_km                            # doctest: +SKIP
    """

    scenario: Scenario
    constraints: object
    search: object
    best: Scenario
    baseline_point: dict
    best_point: dict
    scenario_file: str | None = None
    montecarlo: dict | None = None

    def to_dict(self) -> dict:
        """The ``mcstudy design --json`` document."""
        c, res = self.constraints, self.search
        doc = {"scenario": self.scenario.name, "constraints": {
            "duration_s": c.duration_s,
            "max_rate_deg_per_h": c.max_rate_rad_per_s / units.DEG_PER_H,
            "max_tilt_deg": float(np.degrees(c.max_tilt_rad)), "ends_level": True},
            "objective": "calibrated 1-h flight RMS, km (covariance analysis)",
            "evaluated": res.evaluated, "scenario_file": self.scenario_file,
            "baseline": {**self.baseline_point, "objective_km": res.baseline_km,
                         "feasible": res.baseline_feasible},
            "best": {**self.best_point, "objective_km": res.best_km,
                     "is_baseline": res.best_blocks == "baseline",
                     "program": [{"rate_vector_deg_per_h": [v / units.DEG_PER_H
                                                            for v in sg.rate_rad_per_s],
                                  "duration_s": sg.duration_s}
                                 for sg in res.best_program.segments]}}
        if self.montecarlo is not None:
            doc["montecarlo"] = copy.deepcopy(self.montecarlo)
        return doc

    def to_frame(self):
        """23 rows: ``label, group, baseline_ratio, best_ratio`` (posterior/prior sigma)."""
        import pandas as pd
        return pd.DataFrame({
            "label": LAYOUT.labels, "group": [LAYOUT.group_of(lbl) for lbl in LAYOUT.labels],
            "baseline_ratio": [self.baseline_point["ratios"][lbl] for lbl in LAYOUT.labels],
            "best_ratio": [self.best_point["ratios"][lbl] for lbl in LAYOUT.labels]})

    def plot(self, ax=None):
        """The search: objective of every evaluated program in order, its running best
        and the baseline's. Returns the Axes."""
        ax = _axes(ax)
        km = np.array([h[0] for h in self.search.history], dtype=float)
        ok = km < 1e8
        n = np.arange(1, len(km) + 1)
        ax.plot(n[ok], km[ok], ".", color="0.5", label="evaluated")
        ax.plot(n, np.minimum.accumulate(np.where(ok, km, np.inf)), color="C0",
                label="best so far")
        ax.axhline(self.search.baseline_km, color="C3", ls="--",
                   label=f"{self.scenario.name}'s program")
        ax.set_xlabel("evaluation")
        ax.set_ylabel("calibrated 1-h flight RMS [km]")
        ax.set_title("Program search")
        ax.legend()
        return ax


@dataclass(frozen=True, eq=False)
class SchemesStudy:
    """Open loop against closed loop on one program (``mcstudy compare-schemes``).

    Attributes
    ----------
    scenario : Scenario
    doc : dict
        The comparison (:func:`mcstudy.studies.schemes.compare_schemes`): per scheme the
        ratios, linearization residuals (mGal) and ANEES, the loop and the information
        difference.

    Examples
    --------
    >>> cs = mcstudy.compare_schemes(sc, seeds=50)                        # doctest: +SKIP
    >>> cs.to_frame().sort_values("relative_difference").tail(3)          # doctest: +SKIP
    """

    scenario: Scenario
    doc: dict

    @property
    def figures(self):
        """The figures of the ``mcstudy compare-schemes --json`` document, typed
        (:class:`mcstudy.studies.schemes.SchemesFigures`)."""
        from mcstudy.studies.schemes import SchemesFigures
        return SchemesFigures.of(self.doc)

    def to_dict(self) -> dict:
        """The ``mcstudy compare-schemes --json`` document."""
        return self.figures.to_dict()

    def to_frame(self):
        """23 rows: ``label, open_loop_ratio, closed_loop_ratio, relative_difference,
        open_loop_ratio_iterated, closed_loop_ratio_iterated,
        covariance_analysis_ratio``."""
        import pandas as pd
        fig = self.figures
        o, c = fig.schemes.open_loop, fig.schemes.closed_loop
        cov = fig.information.covariance_analysis_ratios
        df = pd.DataFrame({"label": list(LAYOUT.labels),
                           "open_loop_ratio": [o.ratios[k] for k in LAYOUT.labels],
                           "closed_loop_ratio": [c.ratios[k] for k in LAYOUT.labels]})
        df["relative_difference"] = df["closed_loop_ratio"] / df["open_loop_ratio"] - 1
        df["open_loop_ratio_iterated"] = [o.ratios_iterated[k] for k in LAYOUT.labels]
        df["closed_loop_ratio_iterated"] = [c.ratios_iterated[k] for k in LAYOUT.labels]
        df["covariance_analysis_ratio"] = [cov[k] for k in LAYOUT.labels]
        return df

    def plot(self, ax=None):
        """Posterior/prior sigma per parameter under both schemes (the linear filter's
        mean sigma; log scale). Returns the Axes."""
        ax = _axes(ax)
        df = self.to_frame()
        x = np.arange(len(df))
        ax.bar(x - 0.2, df["open_loop_ratio"], 0.4, label="open loop")
        ax.bar(x + 0.2, df["closed_loop_ratio"], 0.4, label="closed loop")
        ax.set_xticks(x, df["label"], rotation=90)
        ax.set_yscale("log")
        ax.set_ylabel("posterior / prior sigma [1]")
        ax.set_title(f"Open against closed loop, {self.scenario.name}, "
                     f"{self.figures.seeds} seeds")
        ax.legend()
        return ax
