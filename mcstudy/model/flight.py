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

import threading
from dataclasses import dataclass

import numpy as np

from mcstudy.model.errormodel import LAYOUT, N_DYN
from mcstudy.physics.earth import EARTH_RADIUS_M
from mcstudy.physics.rotation import exp_so3, skew

N_NAV = 7                   #: dlat, dlon, dV_E, dV_N, phi_E, phi_N, phi_U


N_PAR = LAYOUT.n - N_DYN    #: the 20 instrument constants


NAV_LABELS = ("dlat", "dlon", "dV_E", "dV_N", "phi_E", "phi_N", "phi_U")


PARAM_GROUPS = tuple(g for g in LAYOUT.groups if g != "beta")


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


def cumulative_simpson(y, x):
    """``scipy.integrate.cumulative_simpson(y, x=x, initial=0.0)`` for 1-D ``y`` and
    strictly increasing ``x`` of the same length, the same operations in the same order
    (so the same bits; scipy 1.17's ``_cumulatively_sum_simpson_integrals`` with its
    unequal-interval formula, BSD-3-Clause), without importing ``scipy.integrate``
    (0.17 s, most of what a 10-seed ``mcstudy run`` spends on the flight otherwise).
    Fewer than three points go to scipy."""
    y, x = np.asarray(y, dtype=float), np.asarray(x, dtype=float)
    if y.shape[-1] < 3 or y.ndim != 1 or x.shape != y.shape:
        from scipy.integrate import cumulative_simpson as scipy_cumulative_simpson
        return scipy_cumulative_simpson(y, x=x, initial=0.0)
    dx = np.diff(x)
    if np.any(dx <= 0):
        raise ValueError("Input x must be strictly increasing.")

    def halves(y, dx):                  # Simpson integrals over the h1 intervals
        x21, x32 = dx[:-1], dx[1:]
        f1, f2, f3 = y[:-2], y[1:-1], y[2:]
        x31 = x21 + x32
        x21_x31 = x21 / x31
        x21_x32 = x21 / x32
        x21x21_x31x32 = x21_x31 * x21_x32
        coeff1 = 3 - x21_x31
        coeff2 = 3 + x21x21_x31x32 + x21_x31
        coeff3 = -x21x21_x31x32
        return x21 / 6 * (coeff1 * f1 + coeff2 * f2 + coeff3 * f3)

    h1 = halves(y, dx)
    h2 = np.flip(halves(np.flip(y), np.flip(dx)))
    sub = np.empty(len(h1) + 1)
    sub[:-1:2] = h1[::2]
    sub[1::2] = h2[::2]
    sub[-1] = h2[-1]
    res = np.cumsum(sub)
    res += 0.0
    return np.concatenate(([0.0], res))


def trajectory(cfg, site, t):
    """True latitude, velocity and specific force at times ``t`` (the latitude by
    integrating ``dlat/dt = V_N / R`` in closed form-accurate quadrature)."""
    t = np.asarray(t, dtype=float)
    fine = np.linspace(0.0, t.max() if t.size else 0.0, max(2, int(t.max() / 0.5) + 1))
    v_f, _ = snake(cfg, fine)
    lat_f = site.latitude_rad + cumulative_simpson(v_f[:, 1] / EARTH_RADIUS_M, fine)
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


_MODELS = {}            # inputs -> FlightModel: the last few models of this process
_MODELS_KEPT = 4
_MODELS_LOCK = threading.Lock()
_PENDING = {}           # inputs -> the thread computing them (prefetch_flight_model)


def _model_key(cfg, site, azimuth_rad, grid_every_s):
    return (cfg.speed_m_per_s, cfg.heading_mean_rad, cfg.heading_amplitude_rad,
            cfg.heading_period_s, cfg.duration_s, cfg.step_s, site, float(azimuth_rad),
            float(grid_every_s))


def flight_model(cfg, site, azimuth_rad, grid_every_s=60.0):
    """Propagate the error-model transition along the snake (4th-order Magnus steps).

    The model depends on the trajectory, the site, the platform azimuth and the grid
    only (not on the attitude assumptions), so the last few models of this process are
    remembered by those inputs and shared (their arrays are read-only): the variants of a
    flight analysis, which differ in the assumptions only, compute one. A model that
    :func:`prefetch_flight_model` is computing is waited for, not computed twice.
    """
    key = _model_key(cfg, site, azimuth_rad, grid_every_s)
    with _MODELS_LOCK:
        model, pending = _MODELS.get(key), _PENDING.get(key)
    if model is None and pending is not None and pending is not threading.current_thread():
        pending.join()
        with _MODELS_LOCK:
            model = _MODELS.get(key)
    if model is None:               # (also when the prefetch failed: its error is raised here)
        model = _flight_model(cfg, site, azimuth_rad, grid_every_s)
        for a in (model.times_s, model.phi0, model.c_pn, model.lat):
            a.setflags(write=False)
        with _MODELS_LOCK:        # analyses of a sweep may run on threads
            _MODELS[key] = model
            while len(_MODELS) > _MODELS_KEPT:
                _MODELS.pop(next(iter(_MODELS)), None)
    return model


def prefetch_flight_model(cfg, site, azimuth_rad, grid_every_s=60.0):
    """Start computing :func:`flight_model` on a background thread, so that a caller who
    needs it later (``mcstudy run``'s end-to-end flight figures, after the Monte Carlo)
    finds it ready: its work is numpy's and BLAS's, which release the GIL, so it runs
    beside the compiled kernels' loading and the seeds' work. The same numbers as
    computed in line. Does nothing when the model is known or under way."""
    key = _model_key(cfg, site, azimuth_rad, grid_every_s)

    def compute():
        try:
            flight_model(cfg, site, azimuth_rad, grid_every_s)
        except Exception:  # noqa: BLE001, S110  (the caller computes it again and raises)
            pass
        finally:
            with _MODELS_LOCK:
                _PENDING.pop(key, None)

    with _MODELS_LOCK:
        if key in _MODELS or key in _PENDING:
            return
        thread = threading.Thread(target=compute, name="mcstudy-flight-model", daemon=True)
        _PENDING[key] = thread
    thread.start()


def _flight_model(cfg, site, azimuth_rad, grid_every_s):
    import scipy.linalg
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


def beta_to_nav(L_end):
    """Map from the calibration's final misalignment beta (``y`` axes) to the take-off
    attitude error (ENU), ``phi = L_end^T beta``.

    The platform is ``C = (E - [beta x]) L_end``. Kept as it is (``as-calibrated``, level)
    the INS reads it through ``C_pn = L_end``, so ``C_np C = E - [(L_end^T beta) x]``; slewed
    by a known rotation to north or to level, beta turns with the platform and the same
    ``phi`` results. The slew's own errors are neglected.
    """
    return np.asarray(L_end).T

