"""Nonlinear truth: the platform's real attitude and its accelerometers, over many seeds.

Seeds are the leading axis of every per-seed array. The platform (frame ``z``) turns at

    omega_z = (E + Gamma) W_y + nu + rho x f_z,   f_z = C f_x,

its absolute rate in its own axes. Rather than ``dC/dt = -[(omega_z - C omega_x) x] C``
we integrate the attitude relative to inertial space, ``C_i = C X`` (``X`` the Earth
rotation, closed form), ``dC_i/dt = -[omega_z x] C_i``, by a fourth-order Magnus
(rotation-vector) step over the two Gauss-Legendre nodes of each filter step:

    theta = h/2 (w1 + w2) + sqrt(3) h^2 / 12 (w1 x w2),   C_i <- exp(-[theta x]) C_i,

which keeps ``C_i`` orthogonal to round-off and is fourth order in the step. The small
dependence of ``omega_z`` on ``C`` (debalance, ``rho x f_z``) is evaluated at the nodes
with ``f_z`` advanced from the start of the step to second order in ``omega h``. Against
an 8th-order Runge-Kutta reference at 900 deg/h with ten times the paper's errors the
measurements agree to 1e-11 m/s^2 (tests/test_truth.py).

Accelerometers: ``f1' = (1 + delta_1) f_z1 + df_1 + n1``,
``f2' = (1 + delta_2) f_z2 + alpha f_z1 + df_2 + n2``; measurement ``z = f' - f_y[:2]``.
The true misalignment is the rotation vector ``beta`` with ``C L^T = exp(-[beta x])``.
"""

from dataclasses import dataclass

import numpy as np

from .errormodel import ALPHA, BETA, DELTA, DF, GAMMA, NU, RHO, step_times
from .program import commanded, earth_attitude
from .rotation import exp_so3, log_so3

_GAUSS2 = 0.5 * (1.0 + np.array([-1.0, 1.0]) / np.sqrt(3.0))  # node positions in a step


@dataclass(frozen=True)
class TruthInputs:
    """Seed-independent quantities of the truth on the filter grid (SI).

    Attributes
    ----------
    times_s : ndarray, shape (N + 1,)
    step_s : float
    w_nodes : ndarray, shape (N, 2, 3)
        Torque command at the two Gauss nodes of each step, rad/s.
    g_nodes : ndarray, shape (N, 2, 3)
        Specific force at rest in inertial axes at the nodes, m/s^2.
    g_steps : ndarray, shape (N + 1, 3)
        The same at the grid times.
    m_steps : ndarray, shape (N + 1, 3, 3)
        Model frame attitude relative to inertial space ``M = L X`` at the grid times.
    f_y : ndarray, shape (N + 1, 3)
        Specific force in ``y`` axes at the grid times, m/s^2.
    """

    times_s: np.ndarray
    step_s: float
    w_nodes: np.ndarray
    g_nodes: np.ndarray
    g_steps: np.ndarray
    m_steps: np.ndarray
    f_y: np.ndarray


def truth_inputs(site, program, step_s):
    """Precompute :class:`TruthInputs` for a program on the grid of ``step_s``."""
    t = step_times(program, step_s)
    L, _, f_y = commanded(program, site, t)
    X = earth_attitude(site, t)
    nodes = t[:-1, None] + step_s * _GAUSS2[None, :]
    _, w_n, _ = commanded(program, site, nodes.ravel())
    g_n = np.swapaxes(earth_attitude(site, nodes.ravel()), -1, -2) @ site.f_x
    return TruthInputs(
        times_s=t, step_s=float(step_s), w_nodes=w_n.reshape(-1, 2, 3),
        g_nodes=g_n.reshape(-1, 2, 3), g_steps=np.swapaxes(X, -1, -2) @ site.f_x,
        m_steps=L @ X, f_y=f_y)


@dataclass(frozen=True)
class TruthRecord:
    """Output of :func:`simulate_nonlinear` and :func:`simulate_linear`.

    Attributes
    ----------
    z : ndarray, shape (S, N, 2)
        Filter measurements at t_1..t_N, m/s^2.
    beta : ndarray, shape (S, N + 1, 3)
        True misalignment at t_0..t_N, rad.
    params : ndarray, shape (S, 23)
        True parameters (beta at t_0 and the constants), SI.
    """

    z: np.ndarray
    beta: np.ndarray
    params: np.ndarray

    def states(self, k):
        """True 23-state vectors at grid step k (beta at t_k, constants), shape (S, 23)."""
        x = self.params.copy()
        x[:, BETA] = self.beta[:, k]
        return x


def draw_parameters(prior_sd, rng, size):
    """Draw true parameters from the zero-mean independent normal prior.

    Parameters
    ----------
    prior_sd : array_like, shape (23,)
        One-sigma values, SI.
    rng : numpy.random.Generator
    size : int
        Number of draws.

    Returns
    -------
    ndarray, shape (size, 23), SI
    """
    return rng.standard_normal((size, len(prior_sd))) * np.asarray(prior_sd)


def _cross(a, b):
    """Cross product over the last axis (faster than ``np.cross`` on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def accelerometers(f_z, params):
    """Noise-free accelerometer outputs ``(f1', f2')`` for specific force ``f_z`` (S, 3)."""
    d, df, al = params[:, DELTA], params[:, DF], params[:, ALPHA][:, 0]
    f1 = (1.0 + d[:, 0]) * f_z[:, 0] + df[:, 0]
    f2 = (1.0 + d[:, 1]) * f_z[:, 1] + al * f_z[:, 0] + df[:, 1]
    return np.stack([f1, f2], axis=-1)


def simulate_nonlinear(inputs, params, noise):
    """Simulate the nonlinear truth for a batch of seeds.

    Parameters
    ----------
    inputs : TruthInputs
    params : ndarray, shape (S, 23)
        True parameters, SI (beta is the initial misalignment, rad).
    noise : ndarray, shape (S, N, 2)
        Accelerometer noise samples at t_1..t_N, m/s^2 (zeros for a noise-free run).

    Returns
    -------
    TruthRecord
    """
    params = np.asarray(params, dtype=float)
    S, n = params.shape[0], len(inputs.times_s) - 1
    ig = np.eye(3) + params[:, GAMMA].reshape(S, 3, 3)
    nu, rho = params[:, NU], params[:, RHO]
    h = inputs.step_s
    tau = (h * _GAUSS2)[None, :, None]                       # (1, 2, 1)
    c1, c2 = 0.5 * h, np.sqrt(3.0) * h * h / 12.0
    ci = exp_so3(-params[:, BETA])                           # C_i(0) = C(0) = exp(-[b0 x])
    z = np.empty((S, n, 2))
    beta = np.empty((S, n + 1, 3))
    beta[:, 0] = params[:, BETA]
    for k in range(n):
        base = np.einsum("sij,qj->sqi", ig, inputs.w_nodes[k]) + nu[:, None, :]
        f_n = np.einsum("sij,qj->sqi", ci, inputs.g_nodes[k])  # f_z with C_i at t_{k-1}
        c = _cross(base, f_n)                                 # advanced to the nodes,
        f_n = f_n - tau * c + (0.5 * tau * tau) * _cross(base, c)  # to second order
        w = base + _cross(rho[:, None, :], f_n)
        theta = c1 * (w[:, 0] + w[:, 1]) + c2 * _cross(w[:, 0], w[:, 1])
        ci = exp_so3(-theta) @ ci
        f_z = ci @ inputs.g_steps[k + 1]
        z[:, k] = accelerometers(f_z, params) + noise[:, k] - inputs.f_y[k + 1, :2]
        beta[:, k + 1] = -log_so3(ci @ inputs.m_steps[k + 1].T)
    return TruthRecord(z=z, beta=beta, params=params)


def simulate_linear(disc, params, noise):
    """Simulate the linear model itself as the truth (the control case).

    Parameters
    ----------
    disc : mcstudy.errormodel.Discretization
        SI discretization.
    params : ndarray, shape (S, 23)
    noise : ndarray, shape (S, N, 2)

    Returns
    -------
    TruthRecord
    """
    x = np.array(params, dtype=float)
    S, n = x.shape[0], disc.steps
    z = np.empty((S, n, 2))
    beta = np.empty((S, n + 1, 3))
    beta[:, 0] = x[:, BETA]
    for k in range(n):
        x[:, BETA] = x @ disc.phi_dyn[k].T
        z[:, k] = x @ disc.h[k].T + noise[:, k]
        beta[:, k + 1] = x[:, BETA]
    return TruthRecord(z=z, beta=beta, params=np.asarray(params, dtype=float))
