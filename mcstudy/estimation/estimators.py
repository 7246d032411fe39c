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

from mcstudy.estimation.gauss_newton import gn_step, shared_gradients
from mcstudy.estimation.kalman import covariance_pass
from mcstudy.model.errormodel import LAYOUT, N_DYN
from mcstudy.sim.batched import exp_neg_into, log_into
from mcstudy.sim.truth import attitude_step, gyro_matrix_into, step_workspace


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

@numba.njit(cache=True, nogil=True)
def _gn_pass(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z_s, x_si, record,
             Y, g, beta_rec, sens_rec, u_s, closed, rows, pred, keep):
    """One relinearization pass for one seed: normal equations about ``x_si``.

    Fills ``Y`` (23 x 23) and ``g`` (23) with ``J^T R^-1 J`` and ``J^T R^-1 (z - h(x))``
    in normalized coordinates, and at recorded steps the model's beta and its
    sensitivity to the normalized initial state. With ``keep``, the Jacobian rows and
    the predicted measurements of every step go to ``rows`` (steps, 2, 23) and ``pred``
    (steps, 2) (:func:`mcstudy.estimation.gauss_newton.shared_gradients`).
    """
    n_steps = w_nodes.shape[0]
    n = sd.shape[0]
    zero3 = np.zeros(3)
    tau, c1, c2, ci, rot, wq, fq, work, ig = step_workspace(step_s)
    gyro_matrix_into(x_si, ig)
    nu, rho = x_si[12:15], x_si[15:18]
    d1, d2, df1, df2, al = x_si[18], x_si[19], x_si[20], x_si[21], x_si[22]
    exp_neg_into(x_si[0:3], ci)
    # Sigma = d eps / d x0_normalized, 3 x 18 (beta0, Gamma, nu, rho; the rest do not move)
    sig = np.zeros((3, 18))
    b0 = x_si[0:3]
    half = np.zeros((3, 3))  # -1/2 [b0 x]: d eps0 / d beta0 = I - [b0 x] / 2
    half[0, 1], half[0, 2], half[1, 2] = 0.5 * b0[2], -0.5 * b0[1], 0.5 * b0[0]
    half[1, 0], half[2, 0], half[2, 1] = -0.5 * b0[2], 0.5 * b0[1], -0.5 * b0[0]
    for i in range(3):
        for j in range(3):
            sig[i, j] = ((1.0 if i == j else 0.0) + half[i, j]) * sd[j]
    new = np.empty((3, 18))
    bq = np.zeros((3, 18))
    phq = np.empty((3, 3))
    fz = np.empty(3)
    a = np.zeros((2, 3))
    jac = np.zeros((2, n))
    bn = np.empty(3)
    Y[:, :] = 0.0
    g[:] = 0.0
    rec = 0
    if record[0]:
        beta_rec[0] = b0
        for i in range(3):             # d beta_0 / d x0_normalized: the prior sigma itself
            for j in range(18):
                sens_rec[0, i, j] = sd[j] if i == j else 0.0
        rec = 1
    for k in range(n_steps):
        uk = u_s[k] if closed else zero3
        attitude_step(ci, ig, nu, rho, w_nodes[k], g_nodes[k], tau, c1, c2, rot, wq, fq, work,
                      uk)
        wb0 = 0.5 * (wq[0, 0] + wq[1, 0])
        wb1 = 0.5 * (wq[0, 1] + wq[1, 1])
        wb2 = 0.5 * (wq[0, 2] + wq[1, 2])
        # Sigma <- rot Sigma + sum_q (h/2) Phi(t_{k+1}, tau_q) B(tau_q)
        #          + h [rho x][f x] Sigma       (debalance coupling, 1e-9 /s: Euler)
        fb0 = 0.5 * (fq[0, 0] + fq[1, 0])
        fb1 = 0.5 * (fq[0, 1] + fq[1, 1])
        fb2 = 0.5 * (fq[0, 2] + fq[1, 2])
        for i in range(3):
            for j in range(18):
                acc = 0.0
                for q in range(3):
                    acc += rot[i, q] * sig[q, j]
                new[i, j] = acc
        # [rho x][f x] Sigma: first u = f x Sigma_col, then rho x u
        for j in range(18):
            s0, s1, s2 = sig[0, j], sig[1, j], sig[2, j]
            u0 = fb1 * s2 - fb2 * s1
            u1 = fb2 * s0 - fb0 * s2
            u2 = fb0 * s1 - fb1 * s0
            new[0, j] += step_s * (rho[1] * u2 - rho[2] * u1)
            new[1, j] += step_s * (rho[2] * u0 - rho[0] * u2)
            new[2, j] += step_s * (rho[0] * u1 - rho[1] * u0)
        for q in range(2):
            dt = step_s - tau[q]     # Phi(t_{k+1}, tau_q) ~ I - dt [w x]
            phq[0, 0], phq[1, 1], phq[2, 2] = 1.0, 1.0, 1.0
            phq[0, 1], phq[0, 2], phq[1, 2] = dt * wb2, -dt * wb1, dt * wb0
            phq[1, 0], phq[2, 0], phq[2, 1] = -dt * wb2, dt * wb1, -dt * wb0
            for i in range(3):       # B(tau_q): Gamma, nu, rho columns (normalized)
                for j in range(3):
                    bq[i, 3 + 3 * i + j] = (w_nodes[k, q, j] + uk[j]) * sd[3 + 3 * i + j]
                bq[i, 12 + i] = sd[12 + i]
            f0, f1, f2 = fq[q, 0], fq[q, 1], fq[q, 2]
            bq[0, 16], bq[0, 17] = f2 * sd[16], -f1 * sd[17]
            bq[1, 15], bq[1, 17] = -f2 * sd[15], f0 * sd[17]
            bq[2, 15], bq[2, 16] = f1 * sd[15], -f0 * sd[16]
            w = 0.5 * step_s
            # new += w Phi_q B_q over B_q's nonzero pattern only: each Gamma and nu column
            # has one nonzero row p, each rho column two; the products are the dense
            # sum's (the skipped terms are exact zeros)
            for i in range(3):
                for p in range(3):
                    ph = phq[i, p]
                    for j in range(3 + 3 * p, 6 + 3 * p):
                        new[i, j] += w * (ph * bq[p, j])
                    new[i, 12 + p] += w * (ph * bq[p, 12 + p])
                new[i, 15] += w * (phq[i, 1] * bq[1, 15] + phq[i, 2] * bq[2, 15])
                new[i, 16] += w * (phq[i, 0] * bq[0, 16] + phq[i, 2] * bq[2, 16])
                new[i, 17] += w * (phq[i, 0] * bq[0, 17] + phq[i, 1] * bq[1, 17])
        sig[:, :] = new
        # measurement at t_{k+1}
        gk = g_steps[k + 1]
        for i in range(3):
            fz[i] = ci[i, 0] * gk[0] + ci[i, 1] * gk[1] + ci[i, 2] * gk[2]
        p0 = ((1.0 + d1) * fz[0] + df1) - f_y[k + 1, 0]
        p1 = (((1.0 + d2) * fz[1] + al * fz[0]) + df2) - f_y[k + 1, 1]
        res0 = z_s[k, 0] - p0
        res1 = z_s[k, 1] - p1
        # d f_z / d eps = [f_z x]
        a[0, 0], a[0, 1], a[0, 2] = 0.0, -fz[2] * (1.0 + d1), fz[1] * (1.0 + d1)
        a[1, 0] = fz[2] * (1.0 + d2)
        a[1, 1] = -al * fz[2]
        a[1, 2] = -fz[0] * (1.0 + d2) + al * fz[1]
        for c in range(2):
            for j in range(18):
                jac[c, j] = a[c, 0] * sig[0, j] + a[c, 1] * sig[1, j] + a[c, 2] * sig[2, j]
        jac[0, 18], jac[0, 20] = fz[0] * sd[18], sd[20]
        jac[1, 19], jac[1, 21], jac[1, 22] = fz[1] * sd[19], sd[21], fz[0] * sd[22]
        if keep:
            pred[k, 0], pred[k, 1] = p0, p1
            for c in range(2):
                for j in range(n):
                    rows[k, c, j] = jac[c, j]
        for c in range(2):
            rinv = 1.0 / r[c]
            res = res0 if c == 0 else res1
            for i in range(n):
                ji = jac[c, i] * rinv
                if ji != 0.0:
                    g[i] += ji * res
                    for j in range(i + 1):
                        Y[i, j] += ji * jac[c, j]
        if record[k + 1]:
            log_into(ci @ m_steps[k + 1].T, bn)
            for i in range(3):
                beta_rec[rec, i] = -bn[i]
            # d beta / d eps = I + [beta x] / 2
            bb0, bb1, bb2 = -bn[0], -bn[1], -bn[2]
            for j in range(18):
                s0, s1, s2 = sig[0, j], sig[1, j], sig[2, j]
                sens_rec[rec, 0, j] = s0 + 0.5 * (bb1 * s2 - bb2 * s1)
                sens_rec[rec, 1, j] = s1 + 0.5 * (bb2 * s0 - bb0 * s2)
                sens_rec[rec, 2, j] = s2 + 0.5 * (bb0 * s1 - bb1 * s0)
            rec += 1
    for i in range(n):
        for j in range(i):
            Y[j, i] = Y[i, j]


@numba.njit(cache=True, nogil=True)
def _gn_kernel(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z, record,
               max_iter, tol, est, cov0, sens, iters, conv, u, closed, share_first):
    n = sd.shape[0]
    S = z.shape[0]
    G = est.shape[1]
    Y = np.empty((n, n))
    g = np.empty(n)
    beta_rec = np.empty((G, 3))
    sens_rec = np.zeros((G, 3, 18))
    xn = np.zeros(n)
    x_si = np.empty(n)
    eye = np.eye(n)
    # open loop, several seeds: every first pass is about the prior mean with the same
    # inputs, so the first seed's attitude, Jacobian rows and J^T R^-1 J serve all, and
    # each other seed forms only its residuals and gradient (its own pass's bits)
    share = share_first and not closed and S > 1
    m = w_nodes.shape[0] if share else 1
    rows, pred = np.empty((m, 2, n)), np.empty((m, 2))
    Y1, beta1, sens1 = np.empty((n, n)), np.empty((G, 3)), np.empty((G, 3, 18))
    rinv = np.empty(2)
    rinv[0], rinv[1] = 1.0 / r[0], 1.0 / r[1]
    one, g1 = np.zeros(1, dtype=np.int64), np.empty((n, 1))
    for s in range(S):
        xn[:] = 0.0
        conv[s] = False
        it = 0
        delta = np.zeros(n)
        p0 = eye.copy()
        while it < max_iter:
            for i in range(n):
                x_si[i] = xn[i] * sd[i]
            if share and it == 0 and s > 0:
                Y[:, :] = Y1
                beta_rec[:, :] = beta1
                sens_rec[:, :, :] = sens1
                one[0] = s
                shared_gradients(rows, pred, z, one, rinv, g1)
                for i in range(n):
                    g[i] = g1[i, 0]
            else:
                keep = share and it == 0
                _gn_pass(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z[s], x_si,
                         record, Y, g, beta_rec, sens_rec, u[s if closed else 0], closed,
                         rows, pred, keep)
                if keep:
                    Y1[:, :] = Y
                    beta1[:, :] = beta_rec
                    sens1[:, :, :] = sens_rec
            delta, p0, worst = gn_step(Y, g, xn, eye)
            for i in range(n):
                xn[i] += delta[i]
            it += 1
            if worst < tol:
                conv[s] = True
                break
        iters[s] = it
        cov0[s] = p0
        # estimates at the grid: model beta of the last pass, moved by the last step
        for q in range(G):
            for i in range(3):
                acc = beta_rec[q, i]
                for j in range(18):
                    acc += sens_rec[q, i, j] * delta[j]
                est[s, q, i] = acc / sd[i]
            for i in range(3, n):
                est[s, q, i] = xn[i]
            for i in range(3):
                for j in range(18):
                    sens[s, q, i, j] = sens_rec[q, i, j] / sd[i]


#: batches of at most this many seeds run the per-seed Gauss-Newton kernel (the same bits;
#: measured: one seed 8 x, ten seeds 1.3 x faster there; twenty seeds 1.3 x slower)
PER_SEED_UP_TO = 12


def run_iterated(inputs, prior_sd, noise_var, z, steps, max_iter=8, tol=1e-4, u=None,
                 per_seed=None, share_first=True):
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
    per_seed : bool, optional
        Iterate one seed after another (the engine before the seed-batched passes of
        :mod:`mcstudy.estimation.gauss_newton`; the same bits). By default the batched
        passes run for batches of more than :data:`PER_SEED_UP_TO` seeds, the per-seed
        kernel below (faster there).
    share_first : bool
        The per-seed kernel computes the first pass of an open-loop batch once (every
        seed starts at the prior mean) and each seed only its gradient; the same bits.
        False: every pass in full (the engine before; for the tests).

    Returns
    -------
    Estimates
    """
    from mcstudy.estimation.gauss_newton import gn_batch_kernel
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
    if per_seed is None:
        per_seed = z.shape[0] <= PER_SEED_UP_TO
    args = (inputs.w_nodes, inputs.g_nodes, inputs.g_steps, inputs.m_steps, inputs.f_y,
            inputs.step_s, np.asarray(prior_sd, dtype=float),
            np.asarray(noise_var, dtype=float), np.ascontiguousarray(z), mask,
            int(max_iter), float(tol), est, cov0, sens, iters, conv,
            np.zeros((1, 1, 3)) if u is None else np.ascontiguousarray(u), u is not None)
    if per_seed:
        _gn_kernel(*args, bool(share_first))
    else:
        gn_batch_kernel(*args)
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
