"""Estimators run on simulated measurements, batched over seeds.

- ``linear``: the paper's Kalman filter, linearized about the program. Its gains are the
  same for every seed, so they come from one covariance pass
  (:func:`mcstudy.kalman.covariance_pass`) and the state update runs for all seeds of a
  batch in one compiled loop.
- ``iterated``: a Gauss-Newton (iterated, maximum a posteriori) smoother over the whole
  record, relinearizing the nonlinear model of :mod:`mcstudy.truth` about its own
  estimate. It minimizes ``|x0|^2_{P0} + sum_k |z_k - h_k(x0)|^2_R`` over the initial
  misalignment and the 20 constants; each iteration integrates the model along the
  current estimate together with the sensitivity ``Sigma_k = d eps_k / d x0`` of the
  platform attitude error ``eps`` (a small rotation in platform axes, ``deps/dt =
  -omega_z x eps + B(t) dtheta + rho x (f_z x eps)``) and accumulates the normal
  equations. Its covariance is the Laplace (Gauss-Newton) one,
  ``(P0^-1 + J^T R^-1 J)^-1`` at the final estimate; its estimate and covariance at
  intermediate grid times are the smoothed ones (they use the whole record).

Why a batch smoother rather than an EKF: with the paper's priors the azimuth error stays
near 0.01 rad for the first hour, so an EKF linearized about a still-poor estimate keeps
second-order errors of tens of mGal in its innovations while it learns; the smoother
relinearizes the whole record about the final, accurate estimate, which removes them.

Everything is in prior-normalized coordinates (states divided by their prior sigma).
Each seed is processed by the same compiled code independently of its batch, so results
are bit-identical for any batching.
"""

from dataclasses import dataclass

import numba
import numpy as np

from mcstudy.estimation.gauss_newton import gn_batch_kernel
from mcstudy.estimation.kalman import covariance_pass
from mcstudy.model.errormodel import LAYOUT, N_DYN


@dataclass(frozen=True)
class Estimates:
    """Estimates of one estimator at the grid steps, prior-normalized.

    Attributes
    ----------
    estimator : str
    steps : ndarray of int, shape (G,)
        Grid steps k of the estimates (state at t_k).
    x : ndarray, shape (S, G, 23)
        Estimated states (beta at t_k and the constants) over prior sigma.
    cov : ndarray, shape (S or 1, G, 23, 23)
        Estimator covariance in normalized coordinates (leading 1: same for all seeds).
    iterations : ndarray of int, shape (S,)
        Iterations used per seed (1 for ``linear``).
    converged : ndarray of bool, shape (S,)
    """

    estimator: str
    steps: np.ndarray
    x: np.ndarray
    cov: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


def grid_steps(n_steps, every):
    """Grid steps 0, every, 2 every, ..., and always the last step N."""
    return np.unique(np.r_[np.arange(0, n_steps + 1, max(1, int(every))), n_steps])


# --- linear ----------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True)
def _linear_filter_kernel(phi_dyn, h, gains, z, record, est, inp, has_input):
    """The filter's state update for a batch of seeds sharing one model and its gains,
    seeds in the innermost axis (``x[i, s]``) so the inner loops vectorize; each seed
    sees the operations of a seed run alone, in the same order."""
    n_steps, p_dyn, n = phi_dyn.shape
    m = h.shape[1]
    S = z.shape[0]
    x = np.zeros((n, S))
    xb = np.empty((p_dyn, S))
    innov = np.empty((m, S))
    acc = np.empty(S)
    r = 0
    if record[0]:
        for s in range(S):
            for i in range(n):
                est[s, 0, i] = 0.0
        r = 1
    for k in range(n_steps):
        for a in range(p_dyn):
            for s in range(S):
                xb[a, s] = 0.0
            for j in range(n):
                c = phi_dyn[k, a, j]
                for s in range(S):
                    xb[a, s] += c * x[j, s]
        if has_input:
            for a in range(p_dyn):
                for s in range(S):
                    xb[a, s] += inp[s, k, a]
        for a in range(p_dyn):
            for s in range(S):
                x[a, s] = xb[a, s]
        for c in range(m):
            for s in range(S):
                acc[s] = 0.0
            for j in range(n):
                hc = h[k, c, j]
                for s in range(S):
                    acc[s] += hc * x[j, s]
            for s in range(S):
                innov[c, s] = z[s, k, c] - acc[s]
        for i in range(n):
            for s in range(S):
                acc[s] = 0.0
            for c in range(m):
                g = gains[k, i, c]
                for s in range(S):
                    acc[s] += g * innov[c, s]
            for s in range(S):
                x[i, s] += acc[s]
        if record[k + 1]:
            for s in range(S):
                for i in range(n):
                    est[s, r, i] = x[i, s]
            r += 1


@dataclass(frozen=True)
class LinearFilter:
    """The paper's filter prepared once for a scenario: gains and grid covariances."""

    model: object
    steps: np.ndarray
    gains: np.ndarray
    cov: np.ndarray


def prepare_linear(model, steps):
    """Run the covariance pass of a normalized model and keep what the filter needs.

    Parameters
    ----------
    model : mcstudy.covariance.NormalizedModel
    steps : ndarray of int
        Grid steps (0..N) at which estimates and covariances are wanted.
    """
    steps = np.asarray(steps)
    cp = covariance_pass(model.phi_dyn, model.h, model.r, np.eye(LAYOUT.n),
                         grid_steps=steps[steps > 0])
    cov = np.concatenate([np.eye(LAYOUT.n)[None]] * int(steps[0] == 0) + [cp.p_grid])
    return LinearFilter(model, steps, cp.gains, cov[None])


def closed_loop_model(model, u):
    """One seed's linear model with the closed loop's known input ``u`` (N, 3), rad/s.

    The correction reaches the platform through the gyros, ``(E + Gamma) u``: the input
    ``B_u u`` enters beta, and ``B_u Gamma u`` adds ``u`` to the torque command that
    multiplies Gamma. Returns the normalized ``phi_dyn`` and the normalized input
    (N, 3) added to beta after each prediction.
    """
    sd = model.prior_sd
    b_u = model.disc.b_u
    phi = model.phi_dyn.copy()
    for i in range(3):                 # Gamma_ij multiplies u_j in rate component i
        cols = slice(3 + 3 * i, 6 + 3 * i)
        phi[:, :, cols] += (b_u[:, :, i:i + 1] * u[:, None, :]) * sd[None, None, cols] \
            / sd[None, :N_DYN, None]
    inp = np.einsum("kai,ki->ka", b_u, u) / sd[None, :N_DYN]
    return phi, inp


def run_linear(prepared, z, u=None):
    """Estimates of the linear filter for a batch of measurement records (S, N, 2).

    With closed-loop corrections ``u`` (S, N, 3) the model depends on each seed's known
    input through Gamma, so every seed gets its own covariance pass (Joseph form).
    """
    m = prepared.model
    n = m.phi_dyn.shape[0]
    mask = np.zeros(n + 1, dtype=np.bool_)
    mask[prepared.steps] = True
    S = z.shape[0]
    est = np.empty((S, len(prepared.steps), LAYOUT.n))
    z = np.ascontiguousarray(z)
    if u is None:
        _linear_filter_kernel(m.phi_dyn, m.h, prepared.gains, z, mask, est,
                              np.zeros((1, 1, N_DYN)), False)
        cov = prepared.cov
    else:
        cov = np.empty((S, len(prepared.steps), LAYOUT.n, LAYOUT.n))
        steps = prepared.steps
        for s in range(S):
            phi, inp = closed_loop_model(m, u[s])
            cp = covariance_pass(phi, m.h, m.r, np.eye(LAYOUT.n), grid_steps=steps[steps > 0])
            cov[s] = np.concatenate([np.eye(LAYOUT.n)[None]] * int(steps[0] == 0) + [cp.p_grid])
            _linear_filter_kernel(np.ascontiguousarray(phi), m.h, cp.gains, z[s:s + 1], mask,
                                  est[s:s + 1], np.ascontiguousarray(inp[None]), True)
    return Estimates("linear", prepared.steps, est, cov,
                     np.ones(S, dtype=int), np.ones(S, dtype=bool))


# --- iterated (Gauss-Newton smoother) ----------------------------------------------------

def run_iterated(inputs, prior_sd, noise_var, z, steps, max_iter=8, tol=1e-4, u=None):
    """Gauss-Newton smoother estimates for a batch of measurement records.

    Parameters
    ----------
    inputs : mcstudy.truth.TruthInputs
    prior_sd : ndarray, shape (23,)
        Prior sigmas, SI.
    noise_var : ndarray, shape (2,)
        Per-sample measurement noise variances, (m/s^2)^2.
    z : ndarray, shape (S, N, 2)
        Measurements, m/s^2.
    steps : ndarray of int
        Grid steps for the (smoothed) estimates.
    max_iter : int
        Iteration limit.
    tol : float
        Converged when every component of the last step is below ``tol`` posterior
        sigmas.
    u : ndarray, shape (S, N, 3), optional
        Closed-loop rate corrections (known inputs, from the measurements), rad/s.

    Returns
    -------
    Estimates
    """
    steps = np.asarray(steps)
    n_steps = z.shape[1]
    mask = np.zeros(n_steps + 1, dtype=np.bool_)
    mask[steps] = True
    S, G, n = z.shape[0], len(steps), LAYOUT.n
    est = np.empty((S, G, n))
    cov0 = np.empty((S, n, n))
    sens = np.empty((S, G, 3, 18))
    iters = np.empty(S, dtype=np.int64)
    conv = np.empty(S, dtype=np.bool_)
    gn_batch_kernel(inputs.w_nodes, inputs.g_nodes, inputs.g_steps, inputs.m_steps,
                    inputs.f_y, inputs.step_s, np.asarray(prior_sd, dtype=float),
                    np.asarray(noise_var, dtype=float), np.ascontiguousarray(z), mask,
                    int(max_iter), float(tol), est, cov0, sens, iters, conv,
                    np.zeros((1, 1, 3)) if u is None else np.ascontiguousarray(u),
                    u is not None)
    return Estimates("iterated", steps, est, grid_covariance(sens, cov0), iters, conv)


def grid_covariance(sens, cov0):
    """Covariance at the grid, ``T_k P0 T_k^T`` with ``T_k = [[sens_k, 0], [0, I]]``,
    shape (S, G, 23, 23), from the sensitivities ``sens`` (S, G, 3, 18) and the initial
    covariances ``cov0`` (S, 23, 23).

    Computed by blocks: ``T_k``'s identity rows copy ``P0``'s entries and only the three
    misalignment rows are products. These are the entries of the full product
    ``T @ P0 @ T^T`` (the full product's extra terms are exact zeros): the copied block
    bit for bit when ``P0`` is finite, the product blocks within the round-off of their
    sums, whose order depends on the BLAS kernel (tests/test_kernels.py), at a quarter of
    its cost.
    """
    S, G = sens.shape[:2]
    n = cov0.shape[-1]
    cov = np.empty((S, G, n, n))
    cov[:, :, N_DYN:, N_DYN:] = cov0[:, None, N_DYN:, N_DYN:]
    top = sens @ cov0[:, None, :18, :]                   # (T_k P0)[:3], (S, G, 3, 23)
    cov[:, :, :N_DYN, N_DYN:] = top[..., N_DYN:]
    cov[:, :, N_DYN:, :N_DYN] = np.swapaxes(top[..., N_DYN:], -1, -2)
    cov[:, :, :N_DYN, :N_DYN] = top[..., :18] @ np.swapaxes(sens, -1, -2)
    return cov
