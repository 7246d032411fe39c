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

import numba
import numpy as np

from mcstudy.model.errormodel import ALPHA, BETA, DELTA, DF, GAMMA, NU, RHO, step_times
from mcstudy.model.program import commanded, earth_attitude
from mcstudy.physics.rotation import exp_so3, log_so3
from mcstudy.sim.batched import loop_update_batch, truth_batch_kernel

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
    gravity : float
        Magnitude of gravity, m/s^2 (the closed loop's tilt scale).
    """

    times_s: np.ndarray
    step_s: float
    w_nodes: np.ndarray
    g_nodes: np.ndarray
    g_steps: np.ndarray
    m_steps: np.ndarray
    f_y: np.ndarray
    gravity: float = 9.81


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
        m_steps=L @ X, f_y=f_y, gravity=float(site.gravity_m_per_s2))


@dataclass(frozen=True)
class TruthRecord:
    """Output of :func:`simulate_nonlinear` and :func:`simulate_linear`.

    Attributes
    ----------
    z : ndarray, shape (S, N, 2)
        Filter measurements at t_1..t_N, m/s^2.
    beta : ndarray, shape (S, len(steps), 3)
        True misalignment at the recorded steps, rad.
    params : ndarray, shape (S, 23)
        True parameters (beta at t_0 and the constants), SI.
    steps : ndarray of int
        Grid steps k (times t_k) at which ``beta`` is recorded.
    u : ndarray, shape (S, N, 3) or None
        Closed-loop rate correction applied over each step (from t_k to t_{k+1}), rad/s,
        in platform axes; None for the open-loop scheme.
    """

    z: np.ndarray
    beta: np.ndarray
    params: np.ndarray
    steps: np.ndarray
    u: np.ndarray = None

    def states(self, k):
        """True 23-state vectors at recorded grid step k (beta at t_k), shape (S, 23)."""
        where = np.flatnonzero(self.steps == k)
        if where.size == 0:
            raise IndexError(f"step {k} was not recorded")
        x = self.params.copy()
        x[:, BETA] = self.beta[:, where[0]]
        return x

    def all_states(self):
        """True states at every recorded step, shape (S, len(steps), 23)."""
        x = np.repeat(self.params[:, None, :], len(self.steps), axis=1)
        x[:, :, BETA] = self.beta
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


def simulate_nonlinear_reference(inputs, params, noise, loop_gains=None, accel_err=None,
                                 gyro_err=None):
    """Readable numpy version of :func:`simulate_nonlinear` (all steps recorded).

    Vectorized over seeds, looping over time in Python: the reference the compiled
    kernel is tested against.

    Parameters
    ----------
    inputs : TruthInputs
    params : ndarray, shape (S, 23)
        True parameters, SI (beta is the initial misalignment, rad).
    noise : ndarray, shape (S, N, 2)
        Accelerometer noise samples at t_1..t_N, m/s^2 (zeros for a noise-free run).
    loop_gains, accel_err, gyro_err
        As :func:`simulate_nonlinear`.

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
    gains = np.zeros(3) if loop_gains is None else np.asarray(loop_gains, dtype=float)
    closed = bool(np.any(gains != 0))
    u = np.zeros((S, 3))                                     # rate correction, rad/s
    integ = np.zeros((S, 2))                                 # tilt integrals, rad s
    u_rec = np.zeros((S, n, 3))
    ci = exp_so3(-params[:, BETA])                           # C_i(0) = C(0) = exp(-[b0 x])
    z = np.empty((S, n, 2))
    beta = np.empty((S, n + 1, 3))
    beta[:, 0] = params[:, BETA]
    for k in range(n):
        u_rec[:, k] = u
        drift = nu if gyro_err is None else nu + gyro_err[:, k]
        base = np.einsum("sij,sqj->sqi", ig, inputs.w_nodes[k][None] + u[:, None]) \
            + drift[:, None, :]
        f_n = np.einsum("sij,qj->sqi", ci, inputs.g_nodes[k])  # f_z with C_i at t_{k-1}
        c = _cross(base, f_n)                                 # advanced to the nodes,
        f_n = f_n - tau * c + (0.5 * tau * tau) * _cross(base, c)  # to second order
        w = base + _cross(rho[:, None, :], f_n)
        theta = c1 * (w[:, 0] + w[:, 1]) + c2 * _cross(w[:, 0], w[:, 1])
        ci = exp_so3(-theta) @ ci
        f_z = ci @ inputs.g_steps[k + 1]
        z[:, k] = accelerometers(f_z, params) + noise[:, k] - inputs.f_y[k + 1, :2]
        if accel_err is not None:
            z[:, k] += accel_err[:, k]
        beta[:, k + 1] = -log_so3(ci @ inputs.m_steps[k + 1].T)
        if closed:                      # tilt from the levelling accelerometers
            e = np.stack([z[:, k, 1], -z[:, k, 0]], axis=-1) / inputs.gravity
            integ += e * h
            u = np.stack([-(gains[0] * e[:, 0] + gains[1] * integ[:, 0]),
                          -(gains[0] * e[:, 1] + gains[1] * integ[:, 1]),
                          gains[2] * integ[:, 0]], axis=-1)
    return TruthRecord(z=z, beta=beta, params=params, steps=np.arange(n + 1),
                       u=u_rec if closed else None)


@numba.njit(cache=True, nogil=True)
def _linear_kernel(phi_dyn, h, params, noise, record, z, beta, b_u, gains, gravity, step_s,
                   u_out, accel_err, gyro_err):
    """The linear truth for a batch of seeds, seeds in the innermost axis of the state
    (``x[j, s]``) so the inner loops run over seeds and vectorize. Every seed sees the
    same operations in the same order as alone, so its result does not depend on the
    batch. ``accel_err`` (N, 2, S) and ``gyro_err`` (N, 3, S), seeds innermost as well:
    optional additive errors (shape (0, 0, 0): none); a gyro rate error reaches beta
    through ``b_u``."""
    n_steps, p_dyn, n = phi_dyn.shape
    S = params.shape[0]
    x = np.empty((n, S))
    xb = np.empty((p_dyn, S))
    acc = np.empty(S)
    u = np.zeros((3, S))
    integ = np.zeros((2, S))
    rate = np.zeros((3, S))
    closed = gains[0] != 0.0 or gains[1] != 0.0 or gains[2] != 0.0
    has_acc, has_gyro = accel_err.shape[0] > 0, gyro_err.shape[0] > 0
    for i in range(n):
        for s in range(S):
            x[i, s] = params[s, i]
    r = 0
    if record[0]:
        for s in range(S):
            for a in range(p_dyn):
                beta[s, 0, a] = x[a, s]
        r = 1
    for k in range(n_steps):
        for a in range(p_dyn):          # xb = phi_k x (the dynamic rows)
            for s in range(S):
                xb[a, s] = 0.0
            for j in range(n):
                c = phi_dyn[k, a, j]
                for s in range(S):
                    xb[a, s] += c * x[j, s]
        if closed:
            for s in range(S):
                for i in range(3):
                    u_out[s, k, i] = u[i, s]
            for i in range(3):       # the correction through the gyros: (E + Gamma) u
                for s in range(S):
                    rate[i, s] = u[i, s] + (x[3 + 3 * i, s] * u[0, s] + x[4 + 3 * i, s]
                                            * u[1, s] + x[5 + 3 * i, s] * u[2, s])
            for a in range(p_dyn):
                for i in range(3):
                    c = b_u[k, a, i]
                    for s in range(S):
                        xb[a, s] += c * rate[i, s]
        if has_gyro:
            for a in range(p_dyn):
                for i in range(3):
                    c = b_u[k, a, i]
                    for s in range(S):
                        xb[a, s] += c * gyro_err[k, i, s]
        for a in range(p_dyn):
            for s in range(S):
                x[a, s] = xb[a, s]
        for c in range(2):
            for s in range(S):
                acc[s] = 0.0
            for j in range(n):
                hc = h[k, c, j]
                for s in range(S):
                    acc[s] += hc * x[j, s]
            for s in range(S):
                z[s, k, c] = acc[s] + noise[s, k, c]
            if has_acc:
                for s in range(S):
                    z[s, k, c] += accel_err[k, c, s]
        if closed:
            loop_update_batch(z, k, integ, gains, gravity, step_s, u)
        if record[k + 1]:
            for s in range(S):
                for a in range(p_dyn):
                    beta[s, r, a] = x[a, s]
            r += 1


def _record_mask(n_steps, record_steps):
    steps = np.arange(n_steps + 1) if record_steps is None else np.unique(record_steps)
    mask = np.zeros(n_steps + 1, dtype=np.bool_)
    mask[steps] = True
    return steps, mask


def _seeds_last(a, S, n, k):
    """An optional per-seed input (S, n, k) as a contiguous (n, k, S) array (no copy when
    it is a view of one, as :func:`mcstudy.sim.processes.draw_truth_errors` returns),
    or (0, 0, 0) for none."""
    if a is None:
        return np.zeros((0, 0, 0))
    a = np.asarray(a, dtype=float)
    if a.shape != (S, n, k):
        raise ValueError(f"expected shape {(S, n, k)}, got {a.shape}")
    return np.ascontiguousarray(a.transpose(1, 2, 0))


def simulate_linear(disc, params, noise, record_steps=None, loop_gains=None, gravity=9.81,
                    accel_err=None, gyro_err=None):
    """Simulate the linear model itself as the truth (the control case).

    Parameters
    ----------
    disc : mcstudy.errormodel.Discretization
        SI discretization.
    params : ndarray, shape (S, 23)
    noise : ndarray, shape (S, N, 2)
    record_steps : array_like of int, optional
        Grid steps at which to record beta (default: all).
    loop_gains : array_like, shape (3,), optional
        Closed-loop gains (see :func:`simulate_nonlinear`); the loop acts on the linear
        measurements and its correction enters through ``disc.b_u`` and ``(E + Gamma)``.
    gravity : float
        The loop's tilt scale, m/s^2.
    accel_err, gyro_err : ndarray, optional
        Additive errors as in :func:`simulate_nonlinear`.

    Returns
    -------
    TruthRecord
    """
    params = np.ascontiguousarray(params, dtype=float)
    S, n = params.shape[0], disc.steps
    steps, mask = _record_mask(n, record_steps)
    z = np.empty((S, n, 2))
    beta = np.empty((S, len(steps), 3))
    gains = np.zeros(3) if loop_gains is None else np.asarray(loop_gains, dtype=float)
    closed = bool(np.any(gains != 0))
    u = np.zeros((S, n, 3) if closed else (1, 1, 3))
    _linear_kernel(np.ascontiguousarray(disc.phi_dyn), np.ascontiguousarray(disc.h), params,
                   np.ascontiguousarray(noise, dtype=float), mask, z, beta,
                   np.ascontiguousarray(disc.b_u), gains, float(gravity), float(
                       disc.times_s[1] - disc.times_s[0]), u, _seeds_last(accel_err, S, n, 2),
                   _seeds_last(gyro_err, S, n, 3))
    return TruthRecord(z=z, beta=beta, params=params, steps=steps, u=u if closed else None)


def _optional(a, S, n, k):
    """An optional per-seed input as a contiguous (S, n, k) array, or (0, 0, k) for none."""
    if a is None:
        return np.zeros((0, 0, k))
    a = np.ascontiguousarray(a, dtype=float)
    if a.shape != (S, n, k):
        raise ValueError(f"expected shape {(S, n, k)}, got {a.shape}")
    return a


def simulate_nonlinear(inputs, params, noise, record_steps=None, loop_gains=None,
                       accel_err=None, gyro_err=None):
    """Simulate the nonlinear truth for a batch of seeds (compiled).

    The seeds of the batch are integrated together, seeds in the innermost axis
    (:func:`mcstudy.sim.batched.truth_batch_kernel`), each by the operations it would see
    alone, so a seed's result does not depend on which or how many other seeds share the
    batch; a single seed is a batch of one.

    Parameters
    ----------
    inputs : TruthInputs
    params : ndarray, shape (S, 23)
        True parameters, SI (beta is the initial misalignment, rad).
    noise : ndarray, shape (S, N, 2)
        Accelerometer noise samples at t_1..t_N, m/s^2 (zeros for a noise-free run).
    record_steps : array_like of int, optional
        Grid steps at which to record the true beta (default: all, t_0..t_N).
    loop_gains : array_like, shape (3,), optional
        Closed-loop gains ``(k1, k2, c)`` (:meth:`mcstudy.loop.LoopConfig.gains`); None
        or zeros: open loop.
    accel_err : ndarray, shape (S, N, 2), optional
        Additive accelerometer errors at t_1..t_N, m/s^2 (on top of ``noise``).
    gyro_err : ndarray, shape (S, N, 3), optional
        Additive gyro rate errors over each step (t_k to t_{k+1}), rad/s, platform axes.

    Returns
    -------
    TruthRecord
    """
    params = np.ascontiguousarray(params, dtype=float)
    S, n = params.shape[0], len(inputs.times_s) - 1
    steps, mask = _record_mask(n, record_steps)
    z = np.empty((S, n, 2))
    beta = np.empty((S, len(steps), 3))
    gains = np.zeros(3) if loop_gains is None else np.asarray(loop_gains, dtype=float)
    closed = bool(np.any(gains != 0))
    u = np.zeros((S, n, 3) if closed else (1, 1, 3))
    truth_batch_kernel(inputs.w_nodes, inputs.g_nodes, inputs.g_steps, inputs.m_steps, inputs.f_y,
           inputs.step_s, params, np.ascontiguousarray(noise, dtype=float), mask, z, beta,
           gains, inputs.gravity, u, _optional(accel_err, S, n, 2),
           _optional(gyro_err, S, n, 3))
    return TruthRecord(z=z, beta=beta, params=params, steps=steps, u=u if closed else None)
