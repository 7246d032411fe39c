"""Nonlinear navigation simulation of the flight: the reference the flight error model
(:mod:`mcstudy.model.flight`) is validated against."""

import numpy as np
from scipy.integrate import solve_ivp

from mcstudy.model.flight import N_NAV, _frame_rates, snake
from mcstudy.physics.earth import EARTH_RADIUS_M
from mcstudy.physics.rotation import exp_so3, log_so3, skew


#: Right-hand-side evaluations per second of flight beyond which the integration is
#: stopped (DOP853 needs about 0.1 per s on the snake; a collapse of the step means the
#: problem left the model's range, e.g. at a pole).
MAX_EVALUATIONS_PER_S = 200.0
MIN_EVALUATIONS = 10000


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

    limit = [MAX_EVALUATIONS_PER_S * float(np.max(t_eval)) + MIN_EVALUATIONS]

    def rhs(t, y):
        limit[0] -= 1
        if limit[0] < 0:
            raise FloatingPointError(f"nonlinear navigation check: the integrator's step "
                                     f"collapsed at t = {t:.6g} s (latitude "
                                     f"{np.degrees(y[0]):.4g} deg)")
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

