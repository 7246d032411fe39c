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

from dataclasses import dataclass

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
from mcstudy.studies.document import Cases, Document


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
CASES = Cases.NAMES


@dataclass(frozen=True)
class FlightSeries(Document):
    """RMS horizontal position error along the flight (the document's ``series``).

    Attributes
    ----------
    time_s : tuple of float
        The flight's time grid, s.
    uncalibrated_km, calibrated_km : tuple of float
        Each case's RMS horizontal position error at ``time_s``, km.
    """

    time_s: tuple
    uncalibrated_km: tuple
    calibrated_km: tuple


@dataclass(frozen=True)
class EastNorth(Document):
    """A horizontal sigma along the flight, per axis (east, north), in the unit of the
    field holding it."""

    east: tuple
    north: tuple


@dataclass(frozen=True)
class EastNorthUp(Document):
    """An attitude sigma along the flight, per axis (east, north, up), in the unit of the
    field holding it."""

    east: tuple
    north: tuple
    up: tuple


@dataclass(frozen=True)
class FlightAssumptions(Document):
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
        return Cases(self.uncalibrated_attitude, self.calibrated_attitude).case(case)


@dataclass(frozen=True)
class FlightValidation(Document):
    """The linear error model against the nonlinear navigation (the document's
    ``validation``).

    Attributes
    ----------
    draws : int
        Number of nonlinear flights (prior draws).
    max_relative_difference : float
        Largest relative difference of the position error over the draws [1].
    per_draw : tuple of float
        The same per draw [1].
    """

    draws: int
    max_relative_difference: float
    per_draw: tuple


@dataclass(frozen=True)
class FlightFigures(Document):
    """The flight analysis' figures, typed: the ``mcstudy flight --json`` document and
    the report's flight step (a :class:`~mcstudy.studies.document.Document`).

    Attributes
    ----------
    scenario : str
        The scenario's name.
    duration_s : float
        Flight duration, s.
    rms_position_km : Cases of float
        RMS horizontal position error at the end of the flight, km.
    improvement : float
        Uncalibrated over calibrated RMS position error at the end [1].
    series : FlightSeries
        The RMS horizontal position error along the flight, km.
    budget_km : Cases of dict
        Instrument group (``attitude`` for the initial attitude) to the RMS horizontal
        position error at the end it causes alone, km.
    assumptions : FlightAssumptions
    per_axis_km : Cases of EastNorth
        Position error sigma per axis along the flight, km.
    velocity_m_per_s : Cases of EastNorth
        Velocity error sigma per axis along the flight, m/s.
    attitude_mrad : Cases of EastNorthUp
        Attitude error sigma per axis along the flight, mrad.
    paper_km : Cases of float
        The paper's 1-h RMS, km (:data:`PAPER_FIGURES_KM`).
    validation : FlightValidation or None
        The error model check, None when not run.
    duration_h : float or None
        Flight duration, h (only in the report's flight step: None elsewhere, and then
        absent from the document).
    config_source : str or None
        Where the ``[flight]`` settings came from (only in the report's flight step, as
        ``duration_h``).
    """

    scenario: str
    duration_s: float
    rms_position_km: Cases[float]
    improvement: float
    series: FlightSeries
    budget_km: Cases[dict]
    assumptions: FlightAssumptions
    per_axis_km: Cases[EastNorth]
    velocity_m_per_s: Cases[EastNorth]
    attitude_mrad: Cases[EastNorthUp]
    paper_km: Cases[float]
    validation: FlightValidation | None = None
    duration_h: float | None = None
    config_source: str | None = None

    @classmethod
    def of(cls, scenario, res, validation=None):
        """The figures of a :class:`FlightResult` of ``scenario`` and its validation (the
        :func:`validate` array, or None)."""
        km = units.KM
        cfg = res.config
        un, ca = res.uncalibrated, res.calibrated

        def per_case(func):
            return Cases(func(un), func(ca))

        def along(a):
            return tuple(a.tolist())

        assumptions = FlightAssumptions(
            cfg.uncalibrated_attitude, cfg.calibrated_attitude, cfg.platform_azimuth,
            float(np.degrees(res.azimuth_rad)), res.slewed_to_level, EARTH_RADIUS_M,
            cfg.step_s)
        val = None if validation is None else FlightValidation(
            len(validation), float(np.max(validation)), along(validation))
        return cls(
            scenario.name, float(res.model.times_s[-1]),
            per_case(lambda c: float(c.rms_position_m[-1] / km)), res.improvement,
            FlightSeries(along(res.model.times_s), along(un.rms_position_m / km),
                         along(ca.rms_position_m / km)),
            per_case(lambda c: {k: v / km for k, v in c.budget_m.items()}), assumptions,
            per_case(lambda c: EastNorth(*(along(c.position_sd_m[:, i] / km)
                                           for i in (0, 1)))),
            per_case(lambda c: EastNorth(*(along(c.velocity_sd_m_per_s[:, i])
                                           for i in (0, 1)))),
            per_case(lambda c: EastNorthUp(*(along(c.attitude_sd_rad[:, i] * 1e3)
                                             for i in (0, 1, 2)))),
            Cases(**PAPER_FIGURES_KM), val)


def flight_dict(scenario, res, validation=None):
    """The ``mcstudy flight --json`` object (km, s): :class:`FlightFigures`, as a dict."""
    return FlightFigures.of(scenario, res, validation).to_dict()
