"""Flight accuracy: what the calibration buys in the air.

A local-level, two-component platform INS (horizontal channels only, spherical Earth of
radius ``R``, no vertical channel) flies the paper's "snake" at constant height:
``V_E = V cos psi, V_N = V sin psi, psi = psi0 + A sin(2 pi t / T0)``. The platform is
held level at a fixed azimuth ``a`` from north (its axes are the ENU axes turned by
``a`` about up: ``C_pn = exp(-a [e3 x])``) by the torque command
``W_p = C_pn omega_in_hat`` computed from the INS's own position and velocity.

Error states (phi-angle formulation, velocity errors compared component by component
in the true and the computed local-level frames, so that the horizontal gravity error
vanishes and Schuler coupling enters through the attitude rates):

- ``dlat, dlon`` (rad), ``dV_E, dV_N`` (m/s), ``phi_E, phi_N, phi_U`` (rad, small
  rotation of the platform, as the INS reads it, from the true ENU frame), then
- the 20 instrument constants of :mod:`mcstudy.errormodel` (Gamma, nu, rho, delta, Df,
  alpha) acting in platform axes through the flight's torque command and specific force.

Equations (``Omega_3 = 2 u sin lat + V_E tan lat / R``)::

    dlat'  = dV_N / R
    dlon'  = dV_E / (R cos lat) + V_E sin lat / (R cos^2 lat) dlat
    dV_E'  = (f x phi)_E + acc_E + Omega_3 dV_N + dOmega_3 V_N
    dV_N'  = (f x phi)_N + acc_N - Omega_3 dV_E - dOmega_3 V_E
    phi'   = -omega_in x phi + d omega_in + gyro
    dOmega_3 = (2 u cos lat + V_E / (R cos^2 lat)) dlat + tan lat / R dV_E
    d omega_in = (-dV_N / R, -u sin lat dlat + dV_E / R,
                  u cos lat dlat + tan lat / R dV_E + V_E / (R cos^2 lat) dlat)
    gyro  = C_np (Gamma W_p + nu + rho x f_p),   W_p = C_pn omega_in,  f_p = C_pn f
    acc   = C_np (delta_1 f_p1 + df_1, delta_2 f_p2 + alpha f_p1 + df_2, 0)

The one-step transition uses a fourth-order Magnus step over the two Gauss nodes of each
step (``expm``), so its error is far below what the validation against the nonlinear
navigation simulation (:func:`simulate_navigation`) can resolve.
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

from . import units
from .errormodel import LAYOUT, N_DYN
from .program import tilt_rad
from .rotation import exp_so3, log_so3, skew

EARTH_RADIUS_M = 6371000.0  #: mean Earth radius, m (spherical Earth)
N_NAV = 7                   #: dlat, dlon, dV_E, dV_N, phi_E, phi_N, phi_U
N_PAR = LAYOUT.n - N_DYN    #: the 20 instrument constants
NAV_LABELS = ("dlat", "dlon", "dV_E", "dV_N", "phi_E", "phi_N", "phi_U")
ATTITUDES_UNCAL = ("gyrocompass", "level-azimuth-prior", "prior")
ATTITUDES_CAL = ("calibration", "gyrocompass")
AZIMUTHS = ("as-calibrated", "north")
PARAM_GROUPS = tuple(g for g in LAYOUT.groups if g != "beta")


@dataclass(frozen=True)
class FlightConfig:
    """The ``[flight]`` section: the snake, the assumptions, the reliability threshold."""

    speed_m_per_s: float = 200.0
    heading_mean_rad: float = np.pi / 4
    heading_amplitude_rad: float = np.pi / 5
    heading_period_s: float = 900.0
    duration_h: float = 1.0
    uncalibrated_attitude: str = "gyrocompass"
    calibrated_attitude: str = "calibration"
    platform_azimuth: str = "as-calibrated"
    reliability_threshold_km: float = 2.0
    step_s: float = 1.0

    @property
    def duration_s(self):
        return self.duration_h * units.HOUR


def snake(cfg, t):
    """True horizontal velocity and its rate of change along the snake.

    Returns ``v`` (n, 2) m/s and ``dv`` (n, 2) m/s^2, east and north.
    """
    t = np.asarray(t, dtype=float)
    w = 2.0 * np.pi / cfg.heading_period_s
    psi = cfg.heading_mean_rad + cfg.heading_amplitude_rad * np.sin(w * t)
    dpsi = cfg.heading_amplitude_rad * w * np.cos(w * t)
    v = cfg.speed_m_per_s * np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    dv = cfg.speed_m_per_s * dpsi[..., None] * np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    return v, dv


def _frame_rates(lat, v_e, v_n, u, r=EARTH_RADIUS_M):
    """``omega_in = omega_ie + omega_en`` and ``Omega = 2 omega_ie + omega_en`` (ENU)."""
    ie = np.stack([np.zeros_like(lat), u * np.cos(lat), u * np.sin(lat)], axis=-1)
    en = np.stack([-v_n / r, v_e / r, v_e * np.tan(lat) / r], axis=-1)
    return ie + en, 2.0 * ie + en


@dataclass(frozen=True)
class Trajectory:
    """The true flight on a time grid (SI): latitude, velocity, specific force (ENU)."""

    times_s: np.ndarray
    lat: np.ndarray
    v: np.ndarray       # (n, 2)
    f: np.ndarray       # (n, 3) specific force, ENU
    omega_in: np.ndarray


def trajectory(cfg, site, t):
    """True latitude, velocity and specific force at times ``t`` (the latitude by
    integrating ``dlat/dt = V_N / R`` in closed form-accurate quadrature)."""
    t = np.asarray(t, dtype=float)
    fine = np.linspace(0.0, t.max() if t.size else 0.0, max(2, int(t.max() / 0.5) + 1))
    v_f, _ = snake(cfg, fine)
    from scipy.integrate import cumulative_simpson
    lat_f = site.latitude_rad + cumulative_simpson(v_f[:, 1] / EARTH_RADIUS_M, x=fine,
                                                   initial=0.0)
    lat = np.interp(t, fine, lat_f)
    v, dv = snake(cfg, t)
    omega_in, big = _frame_rates(lat, v[:, 0], v[:, 1], site.earth_rate_rad_per_s)
    vel = np.concatenate([v, np.zeros((len(t), 1))], axis=1)
    f = np.concatenate([dv, np.zeros((len(t), 1))], axis=1) + np.cross(big, vel)
    f[:, 2] += site.gravity_m_per_s2
    return Trajectory(t, lat, v, f, omega_in)


def platform_rotation(azimuth_rad):
    """``C_pn = exp(-a [e3 x])``: ENU to the axes of a level platform turned by ``a``
    (right-handed about up) from the ENU axes; ``a = 0`` is a north-referenced platform."""
    return exp_so3(np.array([0.0, 0.0, -azimuth_rad]))


def azimuth_of(L):
    """Azimuth angle ``a`` with ``L ~ exp(-a [e3 x])`` (the level part of a frame)."""
    return float(np.arctan2(L[0, 1], L[0, 0]))


def system_matrix(traj, c_pn, u, r=EARTH_RADIUS_M):
    """Continuous error-model matrix along a trajectory, shape (n, 27, 27)."""
    n = len(traj.times_s)
    lat, ve, vn = traj.lat, traj.v[:, 0], traj.v[:, 1]
    a = np.zeros((n, N_NAV + N_PAR, N_NAV + N_PAR))
    c, s, tn = np.cos(lat), np.sin(lat), np.tan(lat)
    om3 = 2 * u * s + ve * tn / r
    dom3_dlat = 2 * u * c + ve / (r * c**2)
    dom3_dve = tn / r
    # position
    a[:, 0, 3] = 1.0 / r
    a[:, 1, 2] = 1.0 / (r * c)
    a[:, 1, 0] = ve * s / (r * c**2)
    # velocity: (f x phi) horizontal
    fx = skew(traj.f)                       # [f x]
    a[:, 2:4, 4:7] = fx[:, :2, :]
    a[:, 2, 3] += om3
    a[:, 2, 0] += dom3_dlat * vn
    a[:, 2, 2] += dom3_dve * vn
    a[:, 3, 2] += -om3
    a[:, 3, 0] += -dom3_dlat * ve
    a[:, 3, 2] += -dom3_dve * ve
    # attitude
    a[:, 4:7, 4:7] = -skew(traj.omega_in)
    a[:, 4, 3] = -1.0 / r
    a[:, 5, 0] = -u * s
    a[:, 5, 2] = 1.0 / r
    a[:, 6, 0] = u * c + ve / (r * c**2)
    a[:, 6, 2] = tn / r
    # instruments, in platform axes, rotated to ENU
    c_np = c_pn.T
    w_p = traj.omega_in @ c_pn.T                     # (n, 3)
    f_p = traj.f @ c_pn.T
    par = N_NAV
    gam, nu, rho = slice(par, par + 9), slice(par + 9, par + 12), slice(par + 12, par + 15)
    bg = np.zeros((n, 3, 9))
    for i in range(3):
        bg[:, i, 3 * i:3 * i + 3] = w_p
    a[:, 4:7, gam] = c_np @ bg
    a[:, 4:7, nu] = c_np
    a[:, 4:7, rho] = c_np @ (-skew(f_p))
    acc = np.zeros((n, 3, 5))                        # d(acc_p)/d(delta, df, alpha)
    acc[:, 0, 0] = f_p[:, 0]
    acc[:, 1, 1] = f_p[:, 1]
    acc[:, 0, 2] = 1.0
    acc[:, 1, 3] = 1.0
    acc[:, 1, 4] = f_p[:, 0]
    a[:, 2:4, par + 15:par + 20] = (c_np @ acc)[:, :2, :]
    return a


@dataclass(frozen=True)
class FlightModel:
    """Transitions of the flight error model from t = 0 to every grid time."""

    times_s: np.ndarray
    phi0: np.ndarray          # (G, 27, 27): Phi(t_g, 0)
    c_pn: np.ndarray
    lat: np.ndarray           # (G,) true latitude at the grid times, rad
    step_s: float


_GAUSS = 0.5 * (1.0 + np.array([-1.0, 1.0]) / np.sqrt(3.0))


def flight_model(cfg, site, azimuth_rad, grid_every_s=60.0):
    """Propagate the error-model transition along the snake (4th-order Magnus steps)."""
    h = cfg.step_s
    n = int(round(cfg.duration_s / h))
    t = np.arange(n + 1) * h
    nodes = (t[:-1, None] + h * _GAUSS[None, :]).ravel()
    c_pn = platform_rotation(azimuth_rad)
    a = system_matrix(trajectory(cfg, site, nodes), c_pn, site.earth_rate_rad_per_s)
    a = a.reshape(n, 2, N_NAV + N_PAR, N_NAV + N_PAR)
    a1, a2 = a[:, 0], a[:, 1]
    omega = 0.5 * h * (a1 + a2) + (np.sqrt(3.0) * h * h / 12.0) * (a2 @ a1 - a1 @ a2)
    steps = scipy.linalg.expm(omega)
    every = max(1, int(round(grid_every_s / h)))
    keep = np.unique(np.r_[np.arange(0, n + 1, every), n])
    out = np.empty((len(keep), N_NAV + N_PAR, N_NAV + N_PAR))
    cur = np.eye(N_NAV + N_PAR)
    j = 0
    for k in range(n + 1):
        if k == keep[j]:
            out[j] = cur
            j += 1
            if j == len(keep):
                break
        cur = steps[k] @ cur
    return FlightModel(t[keep], out, c_pn, trajectory(cfg, site, t[keep]).lat, h)


def gyrocompass_map(site, c_pn):
    """Initial attitude of a stationary leveling and gyrocompassing with the same
    instrument errors, as a linear map of the 20 constants, shape (3, 20).

    Steady state of the error model at rest: ``phi_N = acc_E / g``,
    ``phi_E = -acc_N / g``, ``phi_U = (gyro_E + u sin lat phi_N) / (u cos lat)``.
    """
    lat = site.latitude_rad
    rest = Trajectory(np.zeros(1), np.array([lat]), np.zeros((1, 2)),
                      np.array([[0.0, 0.0, site.gravity_m_per_s2]]),
                      _frame_rates(np.array([lat]), np.zeros(1), np.zeros(1),
                                   site.earth_rate_rad_per_s)[0])
    a = system_matrix(rest, c_pn, site.earth_rate_rad_per_s)[0]
    acc = a[2:4, N_NAV:]            # d(acc_E, acc_N)/d theta
    gyro = a[4:7, N_NAV:]
    g, u = site.gravity_m_per_s2, site.earth_rate_rad_per_s
    m = np.zeros((3, N_PAR))
    m[1] = acc[0] / g
    m[0] = -acc[1] / g
    if u > 0:
        m[2] = (gyro[0] + u * np.sin(lat) * m[1]) / (u * np.cos(lat))
    return m


def initial_covariance(kind, cov23, site, c_pn, beta_sd=None, beta_to_nav=None):
    """Covariance of the 27 flight states at take-off.

    Parameters
    ----------
    kind : str
        ``gyrocompass``, ``level-azimuth-prior``, ``prior`` or ``calibration``.
    cov23 : ndarray, shape (23, 23)
        Covariance of (beta, constants), SI: the prior (uncalibrated) or the
        calibration's posterior (calibrated).
    beta_sd : ndarray, shape (3,)
        Prior sigma of the misalignment, rad (for the ``prior`` kinds).
    beta_to_nav : ndarray, shape (3, 3)
        Maps beta at the end of calibration to ENU attitude (``calibration``).
    """
    n = N_NAV + N_PAR
    t = np.zeros((n, LAYOUT.n))          # x0 = T [beta; theta] (+ independent attitude)
    t[N_NAV:, N_DYN:] = np.eye(N_PAR)
    extra = np.zeros((n, n))
    if kind == "calibration":
        t[4:7, :N_DYN] = beta_to_nav
    else:
        g = gyrocompass_map(site, c_pn)
        if kind == "gyrocompass":
            t[4:7, N_DYN:] = g
        elif kind == "level-azimuth-prior":
            t[4:6, N_DYN:] = g[:2]
            extra[6, 6] = beta_sd[2] ** 2
        elif kind == "prior":
            extra[4:7, 4:7] = np.diag(np.asarray(beta_sd) ** 2)
        else:
            raise ValueError(f"unknown initial attitude {kind!r}")
    return t @ cov23 @ t.T + extra, t


def position_rows(model):
    """Rows mapping the 27 states to (east, north) position error in m at each grid time,
    shape (G, 2, 27)."""
    r = EARTH_RADIUS_M
    sel = np.zeros((len(model.times_s), 2, N_NAV + N_PAR))
    sel[:, 0, 1] = r * np.cos(model.lat)
    sel[:, 1, 0] = r
    return sel @ model.phi0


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


def beta_to_nav(L_end):
    """Map from the calibration's final misalignment beta (``y`` axes) to the take-off
    attitude error (ENU), ``phi = L_end^T beta``.

    The platform is ``C = (E - [beta x]) L_end``. Kept as it is (``as-calibrated``, level)
    the INS reads it through ``C_pn = L_end``, so ``C_np C = E - [(L_end^T beta) x]``; slewed
    by a known rotation to north or to level, beta turns with the platform and the same
    ``phi`` results. The slew's own errors are neglected.
    """
    return np.asarray(L_end).T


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
    az = azimuth_of(L_end) if cfg.platform_azimuth == "as-calibrated" else 0.0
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


def simulate_navigation(cfg, site, c_pn, theta, phi0, t_eval):
    """Nonlinear navigation simulation: true snake, erroneous instruments, the INS
    integrating its own solution (the reference the error model is validated against).

    Parameters
    ----------
    cfg : FlightConfig
    site : mcstudy.earth.Site
    c_pn : ndarray, shape (3, 3)
        Nominal platform attitude (ENU to platform).
    theta : ndarray, shape (20,)
        Instrument constants, SI (Gamma row-major, nu, rho, delta, Df, alpha).
    phi0 : ndarray, shape (3,)
        Initial attitude error, rad (``C_np C_pn_true = exp(-[phi0 x])``).
    t_eval : ndarray
        Output times, s.

    Returns
    -------
    ndarray, shape (len(t_eval), 7)
        ``dlat, dlon`` (rad), ``dV_E, dV_N`` (m/s), ``phi`` (rad, 3) at ``t_eval``.
    """
    r, g, u = EARTH_RADIUS_M, site.gravity_m_per_s2, site.earth_rate_rad_per_s
    ig = np.eye(3) + theta[0:9].reshape(3, 3)
    nu, rho = theta[9:12], theta[12:15]
    d1, d2, df1, df2, al = theta[15:20]
    c_np = c_pn.T

    def rhs(t, y):
        lat, _, lat_h, _, ve_h, vn_h = y[:6]
        c = y[6:].reshape(3, 3)
        v, dv = snake(cfg, np.array([t]))
        ve, vn = v[0]
        om_in, big = _frame_rates(np.array([lat]), np.array([ve]), np.array([vn]), u)
        f_n = np.array([dv[0, 0], dv[0, 1], 0.0]) + np.cross(big[0], [ve, vn, 0.0])
        f_n[2] += g
        f_p = c @ f_n
        meas = np.array([(1 + d1) * f_p[0] + df1, (1 + d2) * f_p[1] + al * f_p[0] + df2, 0.0])
        f_hat = c_np @ meas
        om_h, big_h = _frame_rates(np.array([lat_h]), np.array([ve_h]), np.array([vn_h]), u)
        w_p = c_pn @ om_h[0]
        om_p = ig @ w_p + nu + np.cross(rho, f_p)
        dc = -skew(om_p) @ c + c @ skew(om_in[0])
        return np.concatenate([[vn / r, ve / (r * np.cos(lat)), vn_h / r,
                                ve_h / (r * np.cos(lat_h)), f_hat[0] + big_h[0, 2] * vn_h,
                                f_hat[1] - big_h[0, 2] * ve_h], dc.ravel()])

    v0, _ = snake(cfg, np.array([0.0]))
    c0 = c_pn @ exp_so3(-np.asarray(phi0))
    y0 = np.concatenate([[site.latitude_rad, 0.0, site.latitude_rad, 0.0, v0[0, 0], v0[0, 1]],
                         c0.ravel()])
    sol = solve_ivp(rhs, (0.0, float(np.max(t_eval))), y0, t_eval=t_eval, method="DOP853",
                    rtol=1e-11, atol=1e-13)
    y = sol.y.T
    v, _ = snake(cfg, t_eval)
    out = np.empty((len(t_eval), N_NAV))
    out[:, 0] = y[:, 2] - y[:, 0]
    out[:, 1] = y[:, 3] - y[:, 1]
    out[:, 2] = y[:, 4] - v[:, 0]
    out[:, 3] = y[:, 5] - v[:, 1]
    cs = y[:, 6:].reshape(-1, 3, 3)
    out[:, 4:7] = -log_so3(c_np @ cs)
    return out


def validate(cfg, site, model, prior_sd, draws=3, seed=0):
    """Linear error model against :func:`simulate_navigation` for random prior draws
    (gyrocompass initial attitude). Returns the largest relative difference of the
    position error over the flight, per draw (relative to the largest error)."""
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

    def rms_interval_m(self, level=0.95):
        """Interval of the true RMS from the seeds: the mean square of a 2-D Gaussian
        error is a weighted chi-square, approximated (Satterthwaite) by a chi-square of
        ``nu = n (l1 + l2)^2 / (l1^2 + l2^2)`` degrees of freedom (``l`` the eigenvalues of
        the predicted covariance)."""
        from scipy import stats
        lam = np.linalg.eigvalsh(self.predicted_cov_m2)
        nu = len(self.errors_m) * lam.sum() ** 2 / np.sum(lam ** 2)
        a = (1 - level) / 2
        lo, hi = stats.chi2.ppf([1 - a, a], nu)
        return self.rms_m * np.sqrt(nu / lo), self.rms_m * np.sqrt(nu / hi)

    @property
    def reliability(self):
        return float(np.mean(self.errors_m < self.threshold_m))

    def reliability_interval(self, level=0.95):
        from .consistency import binomial_interval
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
                            "ci": list(e2e.reliability_interval())},
            "ecdf": {"error_km": (srt / km).tolist(),
                     "probability": (np.arange(1, len(srt) + 1) / len(srt)).tolist()}}


def scenario_flight(scenario, cfg=None, grid_every_s=60.0, covariance=None):
    """Flight covariance analysis of a scenario (its ``[flight]``, or ``cfg``, or the
    defaults), from its calibration covariance analysis (``covariance``, a
    :class:`mcstudy.covariance.CovarianceResult` of the same scenario, when the caller
    has it already; computed otherwise)."""
    from .covariance import analyze
    from .program import model_attitude
    cfg = cfg or scenario.flight or FlightConfig()
    ca = covariance or analyze(scenario.site, scenario.sensors, scenario.prior,
                               scenario.program)
    L_end = model_attitude(scenario.program, [scenario.program.duration_s])[0]
    return flight_analysis(cfg, scenario.site, scenario.prior.sd_si, ca.p_final, L_end,
                           grid_every_s), L_end


def scenario_end_to_end(scenario, mc_result):
    """End-to-end flight figures (:func:`end_to_end_dict`) of every estimator of a Monte
    Carlo result of ``scenario``, under its ``[flight]`` (or the defaults)."""
    res, L_end = scenario_flight(scenario)
    return {name: end_to_end_dict(end_to_end(res, mc_result.true_final, s.estimate_final,
                                             scenario.prior.sd_si, L_end, scenario.site))
            for name, s in mc_result.estimators.items()}


PAPER_FIGURES_KM = {"uncalibrated": 30.0, "calibrated": 1.2}  #: the paper's 1-h RMS


def flight_dict(scenario, res, validation=None):
    """The ``mcstudy flight --json`` object (km, s)."""
    km = units.KM
    cfg = res.config
    un, ca = res.uncalibrated, res.calibrated
    doc = {
        "scenario": scenario.name, "duration_s": float(res.model.times_s[-1]),
        "rms_position_km": {"uncalibrated": float(un.rms_position_m[-1] / km),
                            "calibrated": float(ca.rms_position_m[-1] / km)},
        "improvement": res.improvement,
        "series": {"time_s": res.model.times_s.tolist(),
                   "uncalibrated_km": (un.rms_position_m / km).tolist(),
                   "calibrated_km": (ca.rms_position_m / km).tolist()},
        "budget_km": {"uncalibrated": {k: v / km for k, v in un.budget_m.items()},
                      "calibrated": {k: v / km for k, v in ca.budget_m.items()}},
        "assumptions": {"uncalibrated_attitude": cfg.uncalibrated_attitude,
                        "calibrated_attitude": cfg.calibrated_attitude,
                        "platform_azimuth": cfg.platform_azimuth,
                        "platform_azimuth_deg": float(np.degrees(res.azimuth_rad)),
                        "slewed_to_level": res.slewed_to_level,
                        "earth_radius_m": EARTH_RADIUS_M, "step_s": cfg.step_s},
        "per_axis_km": {case: {"east": (c.position_sd_m[:, 0] / km).tolist(),
                               "north": (c.position_sd_m[:, 1] / km).tolist()}
                        for case, c in (("uncalibrated", un), ("calibrated", ca))},
        "velocity_m_per_s": {case: {"east": c.velocity_sd_m_per_s[:, 0].tolist(),
                                    "north": c.velocity_sd_m_per_s[:, 1].tolist()}
                             for case, c in (("uncalibrated", un), ("calibrated", ca))},
        "attitude_mrad": {case: {k: (c.attitude_sd_rad[:, i] * 1e3).tolist()
                                 for i, k in enumerate(("east", "north", "up"))}
                          for case, c in (("uncalibrated", un), ("calibrated", ca))},
        "paper_km": PAPER_FIGURES_KM,
    }
    if validation is not None:
        doc["validation"] = {"draws": len(validation),
                             "max_relative_difference": float(np.max(validation)),
                             "per_draw": validation.tolist()}
    return doc
