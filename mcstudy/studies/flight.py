"""Flight accuracy: what the calibration buys in the air (covariance analysis, validation and
end-to-end figures).

The flight, the INS flown and its error states and equations are those of the error
model, :mod:`mcstudy.model.flight` (a local-level two-component platform INS on the
paper's "snake", phi-angle error states, the 20 instrument constants of
:mod:`mcstudy.model.errormodel` acting in platform axes). Here it is propagated from the
calibration's posterior (or the prior, uncalibrated), checked against the nonlinear
navigation simulation (:func:`validate`) and evaluated seed by seed after a Monte Carlo
calibration (:func:`scenario_end_to_end`).
"""

from dataclasses import asdict, dataclass

import numpy as np

from mcstudy import units
from mcstudy.config.limits import MAX_VALIDATE_DRAWS  # noqa: F401 - most validate() draws
from mcstudy.config.scenario import FlightConfig
from mcstudy.model.errormodel import LAYOUT, N_DYN
from mcstudy.model.flight import (
    N_PAR,
    FlightModel,
    azimuth_of,
    beta_to_nav,
    flight_model,
    gyrocompass_map,
    initial_covariance,
    position_rows,
    prefetch_flight_model,
)
from mcstudy.model.program import tilt_rad
from mcstudy.physics.earth import EARTH_RADIUS_M


@dataclass(frozen=True)
class FlightCase:
    """Covariance propagation of one case (uncalibrated or calibrated)."""

    times_s: np.ndarray
    position_sd_m: np.ndarray   # (G, 2) east, north
    velocity_sd_m_per_s: np.ndarray  # (G, 2)
    attitude_sd_rad: np.ndarray  # (G, 3)
    budget_m: dict               # group -> RMS horizontal position error at the end (alone)

    @property
    def rms_position_m(self):
        return np.sqrt(np.sum(self.position_sd_m ** 2, axis=1))


def propagate(model, p0, t_map=None, cov23=None):
    """Propagate a take-off covariance; the budget attributes the end error to groups.

    ``t_map`` and ``cov23`` (from :func:`initial_covariance`) let the budget split the
    error by instrument group (each group alone, its own marginal covariance); an
    independent initial-attitude part appears as ``attitude``.
    """
    pos = position_rows(model)
    p = model.phi0 @ p0 @ np.swapaxes(model.phi0, 1, 2)
    d = np.sqrt(np.maximum(np.diagonal(p, axis1=1, axis2=2), 0.0))
    budget = {}
    if t_map is not None:
        m_end = pos[-1] @ t_map               # (2, 23)
        for g in LAYOUT.groups:
            sl = LAYOUT.group_slices[g]
            if not np.any(t_map[:, sl]):
                continue                      # e.g. beta when the attitude is re-aligned
            cg = m_end[:, sl] @ cov23[sl, sl] @ m_end[:, sl].T
            budget[g if g != "beta" else "attitude"] = float(np.sqrt(np.trace(cg)))
        extra = p0 - t_map @ cov23 @ t_map.T
        ce = pos[-1] @ extra @ pos[-1].T
        if np.trace(ce) > 0:
            budget["attitude"] = float(np.sqrt(budget.get("attitude", 0.0) ** 2 + np.trace(ce)))
    r = EARTH_RADIUS_M
    pos_sd = np.stack([d[:, 1] * r * np.cos(model.lat), d[:, 0] * r], axis=1)
    return FlightCase(model.times_s, pos_sd, d[:, 2:4], d[:, 4:7], budget)


@dataclass(frozen=True)
class FlightResult:
    """Uncalibrated and calibrated flight accuracy of a scenario."""

    config: FlightConfig
    azimuth_rad: float
    slewed_to_level: bool
    uncalibrated: FlightCase
    calibrated: FlightCase
    model: FlightModel
    posterior_cov: np.ndarray

    @property
    def improvement(self):
        return float(self.uncalibrated.rms_position_m[-1] / self.calibrated.rms_position_m[-1])




def flight_analysis(cfg, site, prior_sd, posterior_cov, L_end, grid_every_s=60.0):
    """Covariance analysis of the flight, uncalibrated against calibrated.

    Parameters
    ----------
    cfg : FlightConfig
    site : mcstudy.earth.Site
        Take-off at the calibration site.
    prior_sd : ndarray, shape (23,)
        Prior sigmas, SI.
    posterior_cov : ndarray, shape (23, 23)
        The calibration's posterior covariance (beta at the end and the constants), SI.
    L_end : ndarray, shape (3, 3)
        Model attitude at the end of calibration.
    """
    tilt = float(tilt_rad(np.asarray(L_end)))
    az = _platform_azimuth(cfg, L_end)
    model = flight_model(cfg, site, az, grid_every_s)
    c_pn = model.c_pn
    b2n = beta_to_nav(L_end)
    prior_cov = np.diag(np.asarray(prior_sd) ** 2)
    cases = {}
    for name, kind, cov in (("uncalibrated", cfg.uncalibrated_attitude, prior_cov),
                            ("calibrated", cfg.calibrated_attitude, posterior_cov)):
        p0, t_map = initial_covariance(kind, cov, site, c_pn, beta_sd=prior_sd[:N_DYN],
                                       beta_to_nav=b2n)
        cases[name] = propagate(model, p0, t_map, cov)
    return FlightResult(cfg, az, bool(tilt > 1e-6), cases["uncalibrated"],
                        cases["calibrated"], model, np.asarray(posterior_cov))






def validate(cfg, site, model, prior_sd, draws=3, seed=0):
    """Linear error model against :func:`simulate_navigation` for random prior draws
    (gyrocompass initial attitude). Returns the largest relative difference of the
    position error over the flight, per draw (relative to the largest error)."""
    from mcstudy.sim.navigation import simulate_navigation
    if not 0 <= draws <= MAX_VALIDATE_DRAWS:
        raise ValueError(f"validate: draws must lie in 0..{MAX_VALIDATE_DRAWS}, got {draws}")
    rng = np.random.default_rng(seed)
    g = gyrocompass_map(site, model.c_pn)
    rel = []
    for _ in range(draws):
        theta = rng.standard_normal(N_PAR) * np.asarray(prior_sd)[N_DYN:]
        phi0 = g @ theta
        lin = model.phi0 @ np.r_[np.zeros(4), phi0, theta]
        nl = simulate_navigation(cfg, site, model.c_pn, theta, phi0, model.times_s)
        rel.append(float(np.max(np.abs(lin[:, :2] - nl[:, :2])) / np.max(np.abs(nl[:, :2]))))
    return np.array(rel)


@dataclass(frozen=True)
class EndToEnd:
    """Per-seed flight errors after compensating each seed's own estimates."""

    errors_m: np.ndarray          # (n,) horizontal position error at the end
    predicted_m: float            # RMS predicted by the covariance analysis
    predicted_cov_m2: np.ndarray  # (2, 2) its east/north covariance
    threshold_m: float

    @property
    def rms_m(self):
        return float(np.sqrt(np.mean(self.errors_m ** 2)))

    @property
    def dof(self):
        """Degrees of freedom of the seeds' mean square error: a 2-D Gaussian error's
        mean square is a weighted chi-square, approximated (Satterthwaite) by a
        chi-square of ``nu = n (l1 + l2)^2 / (l1^2 + l2^2)`` degrees of freedom (``l`` the
        eigenvalues of the predicted covariance)."""
        from mcstudy.estimation.consistency import satterthwaite
        lam = np.linalg.eigvalsh(self.predicted_cov_m2)
        return satterthwaite(lam.sum(), np.sum(lam ** 2), len(self.errors_m))[1]

    def rms_interval_m(self, level=0.95):
        """Interval of the true RMS from the seeds, from the chi-square of :attr:`dof`
        degrees of freedom."""
        from mcstudy.estimation.consistency import chi2_ppf
        nu = self.dof
        a = (1 - level) / 2
        lo, hi = chi2_ppf([1 - a, a], nu)
        return self.rms_m * np.sqrt(nu / lo), self.rms_m * np.sqrt(nu / hi)

    @property
    def reliability(self):
        return float(np.mean(self.errors_m < self.threshold_m))

    def reliability_interval(self, level=0.95):
        from mcstudy.estimation.consistency import binomial_interval
        return binomial_interval(int(np.sum(self.errors_m < self.threshold_m)),
                                 len(self.errors_m), level)


def end_to_end(result, true_final, estimate_final, prior_sd, L_end, site):
    """Fly every seed with its residual errors (truth minus estimate at the end of
    calibration), in the calibrated case's assumptions.

    Parameters
    ----------
    result : FlightResult
        The covariance analysis (for the model and the prediction).
    true_final, estimate_final : ndarray, shape (n, 23)
        True states and estimates at the end of calibration, SI.
    """
    cfg = result.config
    residual = np.asarray(true_final) - np.asarray(estimate_final)
    p0, t_map = initial_covariance(cfg.calibrated_attitude, result.posterior_cov, site,
                                   result.model.c_pn, beta_sd=np.asarray(prior_sd)[:N_DYN],
                                   beta_to_nav=beta_to_nav(L_end))
    pos_end = position_rows(result.model)[-1]                  # (2, 27)
    err = residual @ (pos_end @ t_map).T
    return EndToEnd(np.linalg.norm(err, axis=1), float(result.calibrated.rms_position_m[-1]),
                    pos_end @ p0 @ pos_end.T, cfg.reliability_threshold_km * units.KM)


def reliability_rates(n, fraction):
    """The reliability interval's ``false_alarm`` (Clopper-Pearson 95 %: it misses the
    true fraction with probability at most 0.05) and ``power``: the probability that it
    excludes a fraction 0.1 away from the true one, taken as the observed (exact,
    :func:`mcstudy.estimation.consistency.binomial_power`)."""
    from mcstudy.estimation.consistency import binomial_power
    return {"false_alarm": 0.05, "power": {"shift_0.1": binomial_power(n, fraction, 0.1)}}


def prediction_power(e2e, ratio=1.1):
    """Probability that ``prediction_inside_ci`` is false when the true RMS is ``ratio``
    (1.1 and 1 / 1.1) times the prediction: ``{"rms_ratio_1.1": p, "rms_ratio_0.909": p}``
    (Satterthwaite chi-square of the interval; its false-alarm rate is 0.05)."""
    from mcstudy.estimation.consistency import chi2_cdf, chi2_ppf, chi2_sf
    nu = e2e.dof
    q_lo, q_hi = chi2_ppf([0.025, 0.975], nu)
    out = {}
    for r in (ratio, 1.0 / ratio):
        # the interval misses the prediction when rms^2 / pred^2 > q_hi / nu or < q_lo / nu
        out[f"rms_ratio_{r:.3g}"] = float(chi2_sf(q_hi / r**2, nu)
                                          + chi2_cdf(q_lo / r**2, nu))
    return out


def end_to_end_dict(e2e):
    """JSON figures of an end-to-end run (km)."""
    km = units.KM
    lo, hi = e2e.rms_interval_m()
    q = [1, 5, 25, 50, 75, 95, 99]
    srt = np.sort(e2e.errors_m)
    return {"rms_position_km": e2e.rms_m / km, "rms_position_ci_km": [lo / km, hi / km],
            "predicted_km": e2e.predicted_m / km,
            "prediction_inside_ci": bool(lo <= e2e.predicted_m <= hi),
            "percentiles_km": {str(p): float(np.percentile(e2e.errors_m, p) / km) for p in q},
            "reliability": {"threshold_km": e2e.threshold_m / km, "fraction": e2e.reliability,
                            "ci": list(e2e.reliability_interval()),
                            **reliability_rates(len(e2e.errors_m), e2e.reliability)},
            "prediction_false_alarm": 0.05, "prediction_power": prediction_power(e2e),
            "ecdf": {"error_km": (srt / km).tolist(),
                     "probability": (np.arange(1, len(srt) + 1) / len(srt)).tolist()}}


def _platform_azimuth(cfg, L_end):
    """The platform azimuth in flight, rad: the calibration's last (``as-calibrated``) or
    north."""
    return azimuth_of(L_end) if cfg.platform_azimuth == "as-calibrated" else 0.0


def _end_attitude(scenario):
    """The model attitude at the end of the calibration program."""
    from mcstudy.model.program import model_attitude
    return model_attitude(scenario.program, [scenario.program.duration_s])[0]


def scenario_flight(scenario, cfg=None, grid_every_s=60.0, covariance=None):
    """Flight covariance analysis of a scenario (its ``[flight]``, or ``cfg``, or the
    defaults), from its calibration covariance analysis (``covariance``, a
    :class:`mcstudy.covariance.CovarianceResult` of the same scenario, when the caller
    has it already; computed otherwise)."""
    from mcstudy.estimation.covariance import analyze
    cfg = cfg or scenario.flight or FlightConfig()
    from mcstudy.io.scenario import check_flight_latitude
    check_flight_latitude(cfg, scenario.site, scenario.source or "<scenario>")
    ca = covariance or analyze(scenario.site, scenario.sensors, scenario.prior,
                               scenario.program)
    L_end = _end_attitude(scenario)
    p_cal = ca.p_final
    if scenario.truth.differs(scenario.sensors) or scenario.filter.consider or \
            scenario.filter.estimate:     # [truth]: the real error covariance, not the claim
        from mcstudy.estimation.suboptimal import analyze_mismatch
        p_cal = analyze_mismatch(scenario, covariance=covariance).p_true
    return flight_analysis(cfg, scenario.site, scenario.prior.sd_si, p_cal, L_end,
                           grid_every_s), L_end


def prefetch_scenario_flight(scenario, cfg=None, grid_every_s=60.0):
    """Start computing the flight model :func:`scenario_flight` will need, on a
    background thread (:func:`mcstudy.model.flight.prefetch_flight_model`); nothing when
    the scenario's flight cannot be analyzed (the analysis itself says why)."""
    cfg = cfg or scenario.flight or FlightConfig()
    try:
        az = _platform_azimuth(cfg, _end_attitude(scenario))
    except Exception:                      # noqa: BLE001
        return
    prefetch_flight_model(cfg, scenario.site, az, grid_every_s)


def scenario_end_to_end(scenario, mc_result):
    """End-to-end flight figures (:func:`end_to_end_dict`) of every estimator of a Monte
    Carlo result of ``scenario``, under its ``[flight]`` (or the defaults)."""
    res, L_end = scenario_flight(scenario)
    return {name: end_to_end_dict(end_to_end(res, mc_result.true_final, s.estimate_final,
                                             scenario.prior.sd_si, L_end, scenario.site))
            for name, s in mc_result.estimators.items()}


PAPER_FIGURES_KM = {"uncalibrated": 30.0, "calibrated": 1.2}  #: the paper's 1-h RMS

#: the two cases of a flight analysis, in document order
CASES = ("uncalibrated", "calibrated")
_AXES = ("east", "north", "up")


@dataclass(frozen=True)
class FlightCaseFigures:
    """One case (uncalibrated or calibrated) of :class:`FlightFigures`, in the units of
    the ``mcstudy flight --json`` document.

    Attributes
    ----------
    rms_position_km : float
        RMS horizontal position error at the end of the flight, km.
    rms_series_km : tuple of float
        The same along the flight, at :attr:`FlightFigures.time_s`, km.
    budget_km : dict
        Instrument group (``attitude`` for the initial attitude) to the RMS horizontal
        position error at the end it causes alone, km.
    position_east_km, position_north_km : tuple of float
        Position error sigma per axis along the flight, km.
    velocity_east_m_per_s, velocity_north_m_per_s : tuple of float
        Velocity error sigma per axis along the flight, m/s.
    attitude_east_mrad, attitude_north_mrad, attitude_up_mrad : tuple of float
        Attitude error sigma per axis along the flight, mrad.
    """

    rms_position_km: float
    rms_series_km: tuple
    budget_km: dict
    position_east_km: tuple
    position_north_km: tuple
    velocity_east_m_per_s: tuple
    velocity_north_m_per_s: tuple
    attitude_east_mrad: tuple
    attitude_north_mrad: tuple
    attitude_up_mrad: tuple

    @classmethod
    def of(cls, case):
        """The figures of a :class:`FlightCase` (SI) in document units."""
        km = units.KM
        rms = case.rms_position_m
        att = case.attitude_sd_rad * 1e3
        return cls(float(rms[-1] / km), tuple((rms / km).tolist()),
                   {k: v / km for k, v in case.budget_m.items()},
                   *(tuple((case.position_sd_m[:, i] / km).tolist()) for i in (0, 1)),
                   *(tuple(case.velocity_sd_m_per_s[:, i].tolist()) for i in (0, 1)),
                   *(tuple(att[:, i].tolist()) for i in (0, 1, 2)))


@dataclass(frozen=True)
class FlightAssumptions:
    """The assumptions of a flight analysis (the document's ``assumptions``).

    Attributes
    ----------
    uncalibrated_attitude, calibrated_attitude : str
        Take-off attitude of each case (``[flight]``).
    platform_azimuth : str
        ``as-calibrated`` or ``north``.
    platform_azimuth_deg : float
        The platform azimuth in flight, deg.
    slewed_to_level : bool
        The program does not end level: the platform is assumed slewed back to level.
    earth_radius_m : float
        Radius of the spherical Earth of the flight model, m.
    step_s : float
        Step of the flight error model, s.
    """

    uncalibrated_attitude: str
    calibrated_attitude: str
    platform_azimuth: str
    platform_azimuth_deg: float
    slewed_to_level: bool
    earth_radius_m: float
    step_s: float

    def attitude(self, case):
        """The take-off attitude of ``case`` (``uncalibrated`` or ``calibrated``)."""
        return getattr(self, f"{case}_attitude")


@dataclass(frozen=True)
class FlightValidation:
    """The linear error model against the nonlinear navigation (the document's
    ``validation``).

    Attributes
    ----------
    per_draw : tuple of float
        Per prior draw, the largest relative difference of the position error [1].
    """

    per_draw: tuple

    @property
    def draws(self):
        """Number of nonlinear flights."""
        return len(self.per_draw)

    @property
    def max_relative_difference(self):
        """Largest relative difference of the position error over the draws [1]."""
        return float(np.max(self.per_draw))


@dataclass(frozen=True)
class FlightFigures:
    """The flight analysis' figures, typed: what ``mcstudy flight --json`` prints
    (:meth:`to_dict`), what the report's flight step holds and reads by attribute, and
    what :meth:`from_dict` rebuilds from that document (the report's cache): the fields
    hold the document's values exactly, so the round trip is lossless.

    Attributes
    ----------
    scenario : str
        The scenario's name.
    duration_s : float
        Flight duration, s.
    improvement : float
        Uncalibrated over calibrated RMS position error at the end [1].
    time_s : tuple of float
        The flight's time grid, s.
    uncalibrated, calibrated : FlightCaseFigures
    assumptions : FlightAssumptions
    paper_km : dict
        The paper's 1-h RMS per case, km (:data:`PAPER_FIGURES_KM`).
    validation : FlightValidation or None
        The error model check, None when not run.
    duration_h : float or None
        Flight duration, h (only in the report's flight step: None elsewhere, and then
        absent from :meth:`to_dict`).
    config_source : str or None
        Where the ``[flight]`` settings came from (only in the report's flight step, as
        ``duration_h``).
    """

    scenario: str
    duration_s: float
    improvement: float
    time_s: tuple
    uncalibrated: FlightCaseFigures
    calibrated: FlightCaseFigures
    assumptions: FlightAssumptions
    paper_km: dict
    validation: FlightValidation | None = None
    duration_h: float | None = None
    config_source: str | None = None

    def case(self, name):
        """The :class:`FlightCaseFigures` of ``name`` (``uncalibrated``, ``calibrated``)."""
        return getattr(self, name)

    @classmethod
    def of(cls, scenario, res, validation=None):
        """The figures of a :class:`FlightResult` of ``scenario`` and its validation (the
        :func:`validate` array, or None)."""
        cfg = res.config
        assumptions = FlightAssumptions(
            cfg.uncalibrated_attitude, cfg.calibrated_attitude, cfg.platform_azimuth,
            float(np.degrees(res.azimuth_rad)), res.slewed_to_level, EARTH_RADIUS_M,
            cfg.step_s)
        val = None if validation is None else FlightValidation(tuple(validation.tolist()))
        return cls(scenario.name, float(res.model.times_s[-1]), res.improvement,
                   tuple(res.model.times_s.tolist()), FlightCaseFigures.of(res.uncalibrated),
                   FlightCaseFigures.of(res.calibrated), assumptions, PAPER_FIGURES_KM, val)

    def to_dict(self):
        """The ``mcstudy flight --json`` document (km, s), plus ``duration_h`` and
        ``config_source`` when set."""
        cases = {c: self.case(c) for c in CASES}
        doc = {
            "scenario": self.scenario, "duration_s": self.duration_s,
            "rms_position_km": {c: f.rms_position_km for c, f in cases.items()},
            "improvement": self.improvement,
            "series": {"time_s": list(self.time_s),
                       **{f"{c}_km": list(f.rms_series_km) for c, f in cases.items()}},
            "budget_km": {c: dict(f.budget_km) for c, f in cases.items()},
            "assumptions": asdict(self.assumptions),
            "per_axis_km": {c: {"east": list(f.position_east_km),
                                "north": list(f.position_north_km)}
                            for c, f in cases.items()},
            "velocity_m_per_s": {c: {"east": list(f.velocity_east_m_per_s),
                                     "north": list(f.velocity_north_m_per_s)}
                                 for c, f in cases.items()},
            "attitude_mrad": {c: {k: list(getattr(f, f"attitude_{k}_mrad")) for k in _AXES}
                              for c, f in cases.items()},
            "paper_km": self.paper_km,
        }
        if self.validation is not None:
            v = self.validation
            doc["validation"] = {"draws": v.draws,
                                 "max_relative_difference": v.max_relative_difference,
                                 "per_draw": list(v.per_draw)}
        if self.duration_h is not None:
            doc["duration_h"] = self.duration_h
        if self.config_source is not None:
            doc["config_source"] = self.config_source
        return doc

    @classmethod
    def from_dict(cls, doc):
        """The figures of a :meth:`to_dict` document (as parsed from its JSON)."""
        def case(c):
            return FlightCaseFigures(
                doc["rms_position_km"][c], tuple(doc["series"][f"{c}_km"]),
                dict(doc["budget_km"][c]),
                *(tuple(doc["per_axis_km"][c][k]) for k in ("east", "north")),
                *(tuple(doc["velocity_m_per_s"][c][k]) for k in ("east", "north")),
                *(tuple(doc["attitude_mrad"][c][k]) for k in _AXES))
        val = doc.get("validation")
        return cls(doc["scenario"], doc["duration_s"], doc["improvement"],
                   tuple(doc["series"]["time_s"]), case("uncalibrated"), case("calibrated"),
                   FlightAssumptions(**doc["assumptions"]), dict(doc["paper_km"]),
                   None if val is None else FlightValidation(tuple(val["per_draw"])),
                   doc.get("duration_h"), doc.get("config_source"))


def flight_dict(scenario, res, validation=None):
    """The ``mcstudy flight --json`` object (km, s): :meth:`FlightFigures.to_dict`."""
    return FlightFigures.of(scenario, res, validation).to_dict()
