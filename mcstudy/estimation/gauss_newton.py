"""The iterated estimator's Gauss-Newton iterations, batched over seeds.

:func:`gn_batch_kernel` runs the relinearization pass (:func:`gn_pass_batch`) for every
seed still iterating at once, seeds in the innermost axis of every per-seed array
(``sig[i, j, s]``, ``Y[i, j, s]``), so the inner loops run over seeds and vectorize;
between passes each seed solves its own normal equations (:func:`gn_step`) and leaves
the batch when it converges or reaches the iteration limit, exactly when it does alone.
Every seed sees the same operations in the same order whatever its batch (no fast-math;
the skip of a zero Jacobian entry is a per-seed select), so a seed's results do not
depend on its batch and a single seed is a batch of one (tests/test_kernels.py).

The first pass of an open-loop batch linearizes every seed about the prior mean with the
same inputs, so its attitude, Jacobian rows and ``J^T R^-1 J`` are the same numbers for
every seed: one lane computes them and keeps the rows, and each seed only forms its own
residuals and gradient (:func:`shared_gradients`), a few per cent of a pass.
"""

import numba
import numpy as np

from mcstudy.sim.batched import (
    attitude_step_batch,
    batch_workspace,
    misalignment_into,
    start_batch,
)

#: steps whose Jacobian rows are summed into the normal equations together
BLOCK = 8


@numba.njit(cache=True, nogil=True)
def _sums_exact(jib, jb, rb, Y, g):
    """The additions step by step and measurement by measurement: an entry whose
    Jacobian row is zero is skipped (a select per seed)."""
    n = Y.shape[0]
    A = Y.shape[2]
    for i in range(n):
        ji = jib[i]
        for kk in range(BLOCK):
            for c in range(2):
                for a in range(A):
                    v = ji[kk, c, a]
                    y = g[i, a] + v * rb[kk, c, a]
                    g[i, a] = y if v != 0.0 else g[i, a]
        for j in range(i + 1):
            jj = jb[j]
            yij = Y[i, j]
            for kk in range(BLOCK):
                for c in range(2):
                    for a in range(A):
                        v = ji[kk, c, a]
                        y = yij[a] + v * jj[kk, c, a]
                        yij[a] = y if v != 0.0 else yij[a]


@numba.njit(cache=True, nogil=True)
def _sums_finite(jib, jb, rb, Y, g):
    """The same sums when every entry of the block is finite: a zero ``v`` then adds
    ``+-0``, which leaves every sum as it is (a sum that starts at +0 is never -0), so
    the select is dropped and the entry is held over the block's eight steps."""
    n = Y.shape[0]
    A = Y.shape[2]
    for i in range(n):
        ji = jib[i]
        gi = g[i]
        for a in range(A):
            y = gi[a]
            y = y + ji[0, 0, a] * rb[0, 0, a] + ji[0, 1, a] * rb[0, 1, a]
            y = y + ji[1, 0, a] * rb[1, 0, a] + ji[1, 1, a] * rb[1, 1, a]
            y = y + ji[2, 0, a] * rb[2, 0, a] + ji[2, 1, a] * rb[2, 1, a]
            y = y + ji[3, 0, a] * rb[3, 0, a] + ji[3, 1, a] * rb[3, 1, a]
            y = y + ji[4, 0, a] * rb[4, 0, a] + ji[4, 1, a] * rb[4, 1, a]
            y = y + ji[5, 0, a] * rb[5, 0, a] + ji[5, 1, a] * rb[5, 1, a]
            y = y + ji[6, 0, a] * rb[6, 0, a] + ji[6, 1, a] * rb[6, 1, a]
            y = y + ji[7, 0, a] * rb[7, 0, a] + ji[7, 1, a] * rb[7, 1, a]
            gi[a] = y
        for j in range(i + 1):
            jj = jb[j]
            yij = Y[i, j]
            for a in range(A):
                y = yij[a]
                y = y + ji[0, 0, a] * jj[0, 0, a] + ji[0, 1, a] * jj[0, 1, a]
                y = y + ji[1, 0, a] * jj[1, 0, a] + ji[1, 1, a] * jj[1, 1, a]
                y = y + ji[2, 0, a] * jj[2, 0, a] + ji[2, 1, a] * jj[2, 1, a]
                y = y + ji[3, 0, a] * jj[3, 0, a] + ji[3, 1, a] * jj[3, 1, a]
                y = y + ji[4, 0, a] * jj[4, 0, a] + ji[4, 1, a] * jj[4, 1, a]
                y = y + ji[5, 0, a] * jj[5, 0, a] + ji[5, 1, a] * jj[5, 1, a]
                y = y + ji[6, 0, a] * jj[6, 0, a] + ji[6, 1, a] * jj[6, 1, a]
                y = y + ji[7, 0, a] * jj[7, 0, a] + ji[7, 1, a] * jj[7, 1, a]
                yij[a] = y


#: the measurement channel of each of the pass's Jacobian rows 18-22 (the scale factor and
#: zero offset of accelerometer 1 and 2 and the misalignment alpha), whose other channel
#: is never written and stays +0
ONE_CHANNEL = np.array([0, 1, 0, 1, 1])


@numba.njit(cache=True, nogil=True, inline="always")
def _add_channel(y, u, v, c, a):
    """``y`` plus the block's eight products ``u[k, c, a] * v[k, c, a]``, step by step."""
    y = y + u[0, c, a] * v[0, c, a]
    y = y + u[1, c, a] * v[1, c, a]
    y = y + u[2, c, a] * v[2, c, a]
    y = y + u[3, c, a] * v[3, c, a]
    y = y + u[4, c, a] * v[4, c, a]
    y = y + u[5, c, a] * v[5, c, a]
    y = y + u[6, c, a] * v[6, c, a]
    y = y + u[7, c, a] * v[7, c, a]
    return y


@numba.njit(cache=True, nogil=True)
def _sums_one_channel(jib, jb, rb, Y, g):
    """:func:`_sums_finite` for rows whose entries 18-22 lie in one channel each
    (:data:`ONE_CHANNEL`): the terms of the other channel are products with +0, which
    add +-0 and leave every sum as it is, so they are not formed. Each entry adds the
    remaining terms in the order :func:`_sums_finite` does; the same bits."""
    n = Y.shape[0]
    A = Y.shape[2]
    _sums_finite(jib[:18], jb, rb, Y[:18], g[:18])
    for i in range(18, n):
        ci = ONE_CHANNEL[i - 18]
        ji = jib[i]
        gi = g[i]
        for a in range(A):
            gi[a] = _add_channel(gi[a], ji, rb, ci, a)
        for j in range(i + 1):
            if j >= 18 and ONE_CHANNEL[j - 18] != ci:
                continue                           # every term is a product with +0
            jj = jb[j]
            yij = Y[i, j]
            for a in range(A):
                yij[a] = _add_channel(yij[a], ji, jj, ci, a)


@numba.njit(cache=True, nogil=True)
def normal_equations(jb, rb, kb, rinv, Y, g, one_channel=False):
    """Add the first ``kb`` steps of ``jb`` (23, BLOCK, 2, A) and ``rb`` (BLOCK, 2, A) to
    ``Y`` (lower triangle) and ``g``: for each entry the additions of one seed's pass,
    step by step and measurement by measurement (``J^T R^-1 J``, ``J^T R^-1 r``, a zero
    Jacobian entry skipped), in the same order. Steps ``kb..BLOCK`` are padded with zero
    rows, which add nothing. ``one_channel``: rows 18-22 are the pass's, nonzero in their
    :data:`ONE_CHANNEL` only (:func:`_sums_one_channel`)."""
    n = Y.shape[0]
    A = Y.shape[2]
    jib = np.empty_like(jb)
    # t stays +0 while every entry is finite: x - x is 0 for a finite x and NaN for an
    # infinite or NaN one (a sum without branches, which vectorizes); v = x / r is not
    # finite when x is not (r is a positive, finite variance)
    t = 0.0
    for i in range(n):
        for kk in range(kb):
            for c in range(2):
                rc = rinv[c]
                for a in range(A):
                    x = jb[i, kk, c, a]
                    v = x * rc
                    t += v - v
                    jib[i, kk, c, a] = v
        for kk in range(kb, BLOCK):
            for c in range(2):
                for a in range(A):
                    jb[i, kk, c, a] = 0.0
                    jib[i, kk, c, a] = 0.0
    for kk in range(kb):
        for c in range(2):
            for a in range(A):
                x = rb[kk, c, a]
                t += x - x
    for kk in range(kb, BLOCK):
        for c in range(2):
            for a in range(A):
                rb[kk, c, a] = 0.0
    finite = t == 0.0
    if finite and one_channel:
        _sums_one_channel(jib, jb, rb, Y, g)
    elif finite:
        _sums_finite(jib, jb, rb, Y, g)
    else:
        _sums_exact(jib, jb, rb, Y, g)


@numba.njit(cache=True, nogil=True)
def gn_pass_batch(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z, act, x_si,
                  record, Y, g, beta_rec, sens_rec, u, closed, rows, pred, keep):
    """One relinearization pass for the seeds ``act`` (indices into ``z``, ``u`` and the
    records) about their rows of ``x_si`` (A, 23), SI: the normal equations
    ``J^T R^-1 J`` and ``J^T R^-1 (z - h(x))`` in normalized coordinates, and at the
    recorded steps the model's beta and its sensitivity to the normalized initial state.

    Fills ``Y`` (23, 23, L) (lower triangle) and ``g`` (23, L), ``L >= A`` lanes (the
    lanes past ``A`` stay zero), and ``beta_rec[s]``, ``sens_rec[s]`` of each seed ``s``
    in ``act`` at the recorded steps. With ``keep``, the Jacobian rows and the predicted
    measurements of the first seed of ``act`` at every step go to ``rows`` (steps, 2, 23)
    and ``pred`` (steps, 2) (see :func:`shared_gradients`).
    """
    n_steps = w_nodes.shape[0]
    n = sd.shape[0]
    A = act.shape[0]
    tau = np.empty(2)
    tau[0] = step_s * 0.5 * (1.0 - 1.0 / np.sqrt(3.0))
    tau[1] = step_s * 0.5 * (1.0 + 1.0 / np.sqrt(3.0))
    c1, c2 = 0.5 * step_s, np.sqrt(3.0) * step_s * step_s / 12.0
    ci, ig = np.empty((3, 3, A)), np.empty((3, 3, A))
    rot, wq, fq, work = batch_workspace(A)
    xt = np.empty((n, A))
    for a in range(A):
        for i in range(n):
            xt[i, a] = x_si[a, i]
    nu, rho = xt[12:15], xt[15:18]
    start_batch(x_si, ci, ig)
    uk = np.zeros((3, A))
    sig = np.zeros((3, 18, A))
    new = np.empty((3, 18, A))
    for a in range(A):         # d eps0 / d beta0 = I - [b0 x] / 2, times the prior sigma
        b0, b1, b2 = xt[0, a], xt[1, a], xt[2, a]
        h01, h02, h12 = 0.5 * b2, -0.5 * b1, 0.5 * b0
        h10, h20, h21 = -0.5 * b2, 0.5 * b1, -0.5 * b0
        sig[0, 0, a], sig[1, 1, a], sig[2, 2, a] = ((1.0 + 0.0) * sd[0], (1.0 + 0.0) * sd[1],
                                                    (1.0 + 0.0) * sd[2])
        sig[0, 1, a], sig[0, 2, a], sig[1, 2, a] = ((0.0 + h01) * sd[1], (0.0 + h02) * sd[2],
                                                    (0.0 + h12) * sd[2])
        sig[1, 0, a], sig[2, 0, a], sig[2, 1, a] = ((0.0 + h10) * sd[0], (0.0 + h20) * sd[0],
                                                    (0.0 + h21) * sd[1])
    fz = np.empty((3, A))
    lanes = Y.shape[2]
    jb = np.zeros((n, BLOCK, 2, lanes))  # Jacobian rows of the last steps, not yet summed
    rb = np.zeros((BLOCK, 2, lanes))     # and their residuals
    kb = 0
    wb = np.empty((3, A))
    fb = np.empty((3, A))
    ph = np.empty((2, 3, 3, A))
    one = np.empty((3, 3))
    bn = np.empty(3)
    Y[:, :, :] = 0.0
    g[:, :] = 0.0
    rinv = np.empty(2)
    rinv[0], rinv[1] = 1.0 / r[0], 1.0 / r[1]
    rec = 0
    if record[0]:
        for a in range(A):
            s = act[a]
            for i in range(3):
                beta_rec[s, 0, i] = xt[i, a]
                for j in range(18):
                    sens_rec[s, 0, i, j] = sd[j] if i == j else 0.0
        rec = 1
    w = 0.5 * step_s
    for k in range(n_steps):
        if closed:
            for a in range(A):
                s = act[a]
                for i in range(3):
                    uk[i, a] = u[s, k, i]
        attitude_step_batch(ci, ig, nu, rho, w_nodes[k], g_nodes[k], tau, c1, c2, uk, rot, wq,
                            fq, work)
        for i in range(3):
            for a in range(A):
                wb[i, a] = 0.5 * (wq[0, i, a] + wq[1, i, a])
                fb[i, a] = 0.5 * (fq[0, i, a] + fq[1, i, a])
        # Sigma <- rot Sigma
        for i in range(3):
            for j in range(18):
                for a in range(A):
                    acc = 0.0
                    acc += rot[i, 0, a] * sig[0, j, a]
                    acc += rot[i, 1, a] * sig[1, j, a]
                    acc += rot[i, 2, a] * sig[2, j, a]
                    new[i, j, a] = acc
        # + h [rho x][f x] Sigma
        for j in range(18):
            for a in range(A):
                s0, s1, s2 = sig[0, j, a], sig[1, j, a], sig[2, j, a]
                u0 = fb[1, a] * s2 - fb[2, a] * s1
                u1 = fb[2, a] * s0 - fb[0, a] * s2
                u2 = fb[0, a] * s1 - fb[1, a] * s0
                new[0, j, a] += step_s * (rho[1, a] * u2 - rho[2, a] * u1)
                new[1, j, a] += step_s * (rho[2, a] * u0 - rho[0, a] * u2)
                new[2, j, a] += step_s * (rho[0, a] * u1 - rho[1, a] * u0)
        # + sum_q (h/2) Phi(t_{k+1}, tau_q) B(tau_q), over B's nonzero pattern
        for q in range(2):
            dt = step_s - tau[q]
            for a in range(A):
                ph[q, 0, 0, a], ph[q, 1, 1, a], ph[q, 2, 2, a] = 1.0, 1.0, 1.0
                ph[q, 0, 1, a], ph[q, 0, 2, a] = dt * wb[2, a], -dt * wb[1, a]
                ph[q, 1, 2, a], ph[q, 1, 0, a] = dt * wb[0, a], -dt * wb[2, a]
                ph[q, 2, 0, a], ph[q, 2, 1, a] = dt * wb[1, a], -dt * wb[0, a]
        for q in range(2):
            for i in range(3):
                for p in range(3):
                    for jj in range(3):
                        j = 3 + 3 * p + jj
                        wn, sj = w_nodes[k, q, jj], sd[j]
                        for a in range(A):
                            new[i, j, a] += w * (ph[q, i, p, a] * ((wn + uk[jj, a]) * sj))
                    sj = sd[12 + p]
                    for a in range(A):
                        new[i, 12 + p, a] += w * (ph[q, i, p, a] * sj)
                s15, s16, s17 = sd[15], sd[16], sd[17]
                for a in range(A):
                    f0, f1, f2 = fq[q, 0, a], fq[q, 1, a], fq[q, 2, a]
                    new[i, 15, a] += w * (ph[q, i, 1, a] * (-f2 * s15)
                                          + ph[q, i, 2, a] * (f1 * s15))
                    new[i, 16, a] += w * (ph[q, i, 0, a] * (f2 * s16)
                                          + ph[q, i, 2, a] * (-f0 * s16))
                    new[i, 17, a] += w * (ph[q, i, 0, a] * (-f1 * s17)
                                          + ph[q, i, 1, a] * (f0 * s17))
        sig, new = new, sig
        # measurement at t_{k+1}
        g0, g1, g2 = g_steps[k + 1, 0], g_steps[k + 1, 1], g_steps[k + 1, 2]
        fy0, fy1 = f_y[k + 1, 0], f_y[k + 1, 1]
        for i in range(3):
            for a in range(A):
                fz[i, a] = ci[i, 0, a] * g0 + ci[i, 1, a] * g1 + ci[i, 2, a] * g2
        for a in range(A):
            s = act[a]
            d1, d2, df1, df2, al = xt[18, a], xt[19, a], xt[20, a], xt[21, a], xt[22, a]
            p0 = ((1.0 + d1) * fz[0, a] + df1) - fy0
            p1 = (((1.0 + d2) * fz[1, a] + al * fz[0, a]) + df2) - fy1
            rb[kb, 0, a] = z[s, k, 0] - p0
            rb[kb, 1, a] = z[s, k, 1] - p1
            if keep and a == 0:
                pred[k, 0], pred[k, 1] = p0, p1
            a00, a01, a02 = 0.0, -fz[2, a] * (1.0 + d1), fz[1, a] * (1.0 + d1)
            a10 = fz[2, a] * (1.0 + d2)
            a11 = -al * fz[2, a]
            a12 = -fz[0, a] * (1.0 + d2) + al * fz[1, a]
            for j in range(18):
                s0, s1, s2 = sig[0, j, a], sig[1, j, a], sig[2, j, a]
                jb[j, kb, 0, a] = a00 * s0 + a01 * s1 + a02 * s2
                jb[j, kb, 1, a] = a10 * s0 + a11 * s1 + a12 * s2
            jb[18, kb, 0, a], jb[20, kb, 0, a] = fz[0, a] * sd[18], sd[20]
            jb[19, kb, 1, a], jb[21, kb, 1, a] = fz[1, a] * sd[19], sd[21]
            jb[22, kb, 1, a] = fz[0, a] * sd[22]
            if keep and a == 0:
                for c in range(2):
                    for j in range(n):
                        rows[k, c, j] = jb[j, kb, c, a]
        kb += 1
        if kb == BLOCK or k == n_steps - 1:
            normal_equations(jb, rb, kb, rinv, Y, g, True)
            kb = 0
        if record[k + 1]:
            for a in range(A):
                s = act[a]
                misalignment_into(ci, a, m_steps[k + 1], one, bn)
                for i in range(3):
                    beta_rec[s, rec, i] = -bn[i]
                bb0, bb1, bb2 = -bn[0], -bn[1], -bn[2]
                for j in range(18):
                    s0, s1, s2 = sig[0, j, a], sig[1, j, a], sig[2, j, a]
                    sens_rec[s, rec, 0, j] = s0 + 0.5 * (bb1 * s2 - bb2 * s1)
                    sens_rec[s, rec, 1, j] = s1 + 0.5 * (bb2 * s0 - bb0 * s2)
                    sens_rec[s, rec, 2, j] = s2 + 0.5 * (bb0 * s1 - bb1 * s0)
            rec += 1


@numba.njit(cache=True, nogil=True)
def shared_gradients(rows, pred, z, act, rinv, g):
    """``J^T R^-1 r`` of the seeds ``act`` (into ``g`` (23, A)) when they share the
    Jacobian rows ``rows`` (steps, 2, 23) and the predicted measurements ``pred`` (steps,
    2) of a pass about the same state: each residual is ``z - pred`` as the pass forms it
    and each sum adds step by step and measurement by measurement, a zero Jacobian entry
    skipped, as :func:`normal_equations` does (so each seed gets its own pass's bits)."""
    n_steps = rows.shape[0]
    n = rows.shape[2]
    for a in range(act.shape[0]):
        s = act[a]
        for i in range(n):
            g[i, a] = 0.0
        for k in range(n_steps):
            for c in range(2):
                rk = z[s, k, c] - pred[k, c]
                rc = rinv[c]
                for i in range(n):
                    v = rows[k, c, i] * rc
                    if v != 0.0:
                        g[i, a] += v * rk


@numba.njit(cache=True, nogil=True)
def gn_step(Y, g, x, eye):
    """One seed's Gauss-Newton step from its normal equations ``Y`` (23, 23, full) and
    ``g`` about the normalized state ``x``: ``(delta, P0, worst)``, the step, the
    covariance ``(I + Y)^-1`` (Cholesky) and the step's largest component in posterior
    sigmas."""
    L = np.linalg.cholesky(eye + Y)
    y = np.linalg.solve(L, g - x)
    d = np.linalg.solve(L.T, y)
    linv = np.linalg.solve(L, eye)
    p0 = linv.T @ linv
    worst = 0.0
    for i in range(d.shape[0]):
        v = abs(d[i]) / np.sqrt(p0[i, i])
        if v > worst:
            worst = v
    return d, p0, worst


@numba.njit(cache=True, nogil=True)
def gn_batch_kernel(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z, record,
                    max_iter, tol, est, cov0, sens, iters, conv, u, closed):
    """Gauss-Newton iterations of every seed of ``z`` (S, N, 2), the passes batched over
    the seeds still iterating (the arguments are :func:`mcstudy.estimation.estimators.
    run_iterated`'s; ``est``, ``cov0``, ``sens``, ``iters``, ``conv`` out)."""
    n = sd.shape[0]
    S = z.shape[0]
    G = est.shape[1]
    beta_rec = np.zeros((S, G, 3))
    sens_rec = np.zeros((S, G, 3, 18))
    xn = np.zeros((S, n))
    delta = np.zeros((S, n))
    eye = np.eye(n)
    Ys = np.empty((n, n))
    gs = np.empty(n)
    active = np.ones(S, dtype=np.bool_)
    first = True
    rows = np.empty((w_nodes.shape[0], 2, n))
    pred = np.empty((w_nodes.shape[0], 2))
    rinv = np.empty(2)
    rinv[0], rinv[1] = 1.0 / r[0], 1.0 / r[1]
    ga = np.empty((n, 1))
    for s in range(S):
        conv[s] = False
        iters[s] = 0
        cov0[s] = eye
        if max_iter <= 0:
            active[s] = False
    while True:
        A = 0
        for s in range(S):
            if active[s]:
                A += 1
        if A == 0:
            break
        act = np.empty(A, dtype=np.int64)
        x_si = np.empty((A, n))
        a = 0
        for s in range(S):
            if active[s]:
                act[a] = s
                for i in range(n):
                    x_si[a, i] = xn[s, i] * sd[i]
                a += 1
        shared = first and not closed and A > 1
        first = False
        if shared:
            # first pass: every seed about the prior mean with the same inputs, so the
            # attitude, the Jacobian and J^T R^-1 J are the same for all (each lane of a
            # batch would compute the same bits): one lane computes them, and each seed
            # adds its own residuals into its gradient
            one = act[:1]
            Y = np.empty((n, n, 1))
            g = np.empty((n, 1))
            gn_pass_batch(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z, one,
                          x_si[:1], record, Y, g, beta_rec, sens_rec, u, closed, rows, pred,
                          True)
            ga = np.empty((n, A))
            shared_gradients(rows, pred, z, act, rinv, ga)
            for a in range(1, A):
                beta_rec[act[a]] = beta_rec[act[0]]
                sens_rec[act[a]] = sens_rec[act[0]]
        else:
            lanes = A if A < 4 else (A + 3) // 4 * 4     # lanes past A stay zero
            Y = np.empty((n, n, lanes))
            g = np.empty((n, lanes))
            gn_pass_batch(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, sd, r, z, act,
                          x_si, record, Y, g, beta_rec, sens_rec, u, closed, rows[:1],
                          pred[:1], False)
        for a in range(A):
            s = act[a]
            ya = 0 if shared else a
            for i in range(n):
                gs[i] = ga[i, a] if shared else g[i, a]
                for j in range(i + 1):
                    Ys[i, j] = Y[i, j, ya]
                    Ys[j, i] = Y[i, j, ya]
            d, p0, worst = gn_step(Ys, gs, xn[s], eye)
            for i in range(n):
                xn[s, i] += d[i]
                delta[s, i] = d[i]
            iters[s] += 1
            cov0[s] = p0
            if worst < tol:
                conv[s] = True
                active[s] = False
            elif iters[s] >= max_iter:
                active[s] = False
    for s in range(S):
        # estimates at the grid: model beta of the last pass, moved by the last step
        for q in range(G):
            for i in range(3):
                acc = beta_rec[s, q, i]
                for j in range(18):
                    acc += sens_rec[s, q, i, j] * delta[s, j]
                est[s, q, i] = acc / sd[i]
            for i in range(3, n):
                est[s, q, i] = xn[s, i]
            for i in range(3):
                for j in range(18):
                    sens[s, q, i, j] = sens_rec[s, q, i, j] / sd[i]
