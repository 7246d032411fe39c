"""The compiled nonlinear truth (:mod:`mcstudy.sim.truth` states the model), batched over
seeds.

Every per-seed quantity carries the seeds in its innermost axis (``ci[i, j, s]``), so
each arithmetic statement runs over a contiguous row of seeds and the loops vectorize.
Each seed sees the same operations in the same order whatever its batch (no fast-math,
no reassociation; the branch of the Rodrigues formula is a per-seed select), so a seed's
bits do not depend on the batch and a single seed is a batch of one. The readable numpy
statement of the same steps is :func:`mcstudy.sim.truth.simulate_nonlinear_reference`
(tests/test_kernels.py, tests/test_truth.py).
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def log_into(m, out):
    """``out`` = rotation vector of the rotation matrix ``m`` (as ``log_so3``)."""
    w0 = 0.5 * (m[2, 1] - m[1, 2])
    w1 = 0.5 * (m[0, 2] - m[2, 0])
    w2 = 0.5 * (m[1, 0] - m[0, 1])
    s = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    c = 0.5 * (m[0, 0] + m[1, 1] + m[2, 2] - 1.0)
    theta = np.arctan2(s, c)
    f = 1.0 + theta * theta / 6.0 if s < 1e-8 else theta / s
    out[0], out[1], out[2] = f * w0, f * w1, f * w2


@numba.njit(cache=True, nogil=True)
def batch_workspace(S):
    """Scratch of :func:`attitude_step_batch` for ``S`` seeds:
    ``rot (3, 3, S), wq (2, 3, S), fq (2, 3, S), work (6, 3, S)``."""
    return (np.empty((3, 3, S)), np.empty((2, 3, S)), np.empty((2, 3, S)),
            np.empty((6, 3, S)))


@numba.njit(cache=True, nogil=True)
def exp_neg_batch(theta, out):
    """``out[:, :, s] = exp(-[theta[:, s] x])`` for every seed (Rodrigues, as
    :func:`mcstudy.rotation.exp_so3`)."""
    S = theta.shape[1]
    for s in range(S):
        t0, t1, t2_ = theta[0, s], theta[1, s], theta[2, s]
        t2 = t0 * t0 + t1 * t1 + t2_ * t2_
        t = np.sqrt(t2)
        if t < 1e-4:
            a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
            b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        else:
            a = np.sin(t) / t
            b = 2.0 * (np.sin(0.5 * t) / t) ** 2
        v0, v1, v2 = -t0, -t1, -t2_
        out[0, 0, s] = 1.0 + b * (v0 * v0 - t2)
        out[1, 1, s] = 1.0 + b * (v1 * v1 - t2)
        out[2, 2, s] = 1.0 + b * (v2 * v2 - t2)
        out[0, 1, s] = -a * v2 + b * v0 * v1
        out[1, 0, s] = a * v2 + b * v0 * v1
        out[0, 2, s] = a * v1 + b * v0 * v2
        out[2, 0, s] = -a * v1 + b * v0 * v2
        out[1, 2, s] = -a * v0 + b * v1 * v2
        out[2, 1, s] = a * v0 + b * v1 * v2


@numba.njit(cache=True, nogil=True)
def attitude_step_batch(ci, ig, nu, rho, w2, g2, tau, c1, c2, u, rot, wq, fq, work):
    """Advance ``C_i`` of every seed in place by one Magnus step (the model of
    :mod:`mcstudy.sim.truth`).

    ``ci`` (3, 3, S) platform attitude relative to inertial space; ``ig`` (3, 3, S)
    ``E + Gamma``; ``nu, rho`` (3, S) drift, rad/s, and debalance, SI; ``w2, g2`` (2, 3)
    torque command, rad/s, and inertial specific force, m/s^2, at the two nodes, shared
    by the seeds; ``tau`` (2,) node offsets from the start of the step, s; ``c1, c2``
    Magnus weights; ``u`` (3, S) rate correction added to the command over the step,
    rad/s. Out: ``rot`` (3, 3, S) the step rotation ``exp(-[theta x])``, ``wq, fq`` (2,
    3, S) platform rate and specific force at the nodes; ``work`` (6, 3, S) scratch.
    """
    S = ci.shape[2]
    base, fp, c, cc, tmp = work[0], work[1], work[2], work[3], work[4]
    for q in range(2):
        wa, wb, wc = w2[q, 0], w2[q, 1], w2[q, 2]
        ga, gb, gc = g2[q, 0], g2[q, 1], g2[q, 2]
        t = tau[q]
        ht = 0.5 * t * t
        for i in range(3):
            for s in range(S):
                base[i, s] = (ig[i, 0, s] * (wa + u[0, s]) + ig[i, 1, s] * (wb + u[1, s])
                              + ig[i, 2, s] * (wc + u[2, s]) + nu[i, s])
                fp[i, s] = ci[i, 0, s] * ga + ci[i, 1, s] * gb + ci[i, 2, s] * gc
        for s in range(S):
            c[0, s] = base[1, s] * fp[2, s] - base[2, s] * fp[1, s]
            c[1, s] = base[2, s] * fp[0, s] - base[0, s] * fp[2, s]
            c[2, s] = base[0, s] * fp[1, s] - base[1, s] * fp[0, s]
        for s in range(S):
            cc[0, s] = base[1, s] * c[2, s] - base[2, s] * c[1, s]
            cc[1, s] = base[2, s] * c[0, s] - base[0, s] * c[2, s]
            cc[2, s] = base[0, s] * c[1, s] - base[1, s] * c[0, s]
        for i in range(3):
            for s in range(S):
                fq[q, i, s] = fp[i, s] - t * c[i, s] + ht * cc[i, s]
        for s in range(S):
            c[0, s] = rho[1, s] * fq[q, 2, s] - rho[2, s] * fq[q, 1, s]
            c[1, s] = rho[2, s] * fq[q, 0, s] - rho[0, s] * fq[q, 2, s]
            c[2, s] = rho[0, s] * fq[q, 1, s] - rho[1, s] * fq[q, 0, s]
        for i in range(3):
            for s in range(S):
                wq[q, i, s] = base[i, s] + c[i, s]
    for s in range(S):
        c[0, s] = wq[0, 1, s] * wq[1, 2, s] - wq[0, 2, s] * wq[1, 1, s]
        c[1, s] = wq[0, 2, s] * wq[1, 0, s] - wq[0, 0, s] * wq[1, 2, s]
        c[2, s] = wq[0, 0, s] * wq[1, 1, s] - wq[0, 1, s] * wq[1, 0, s]
    for i in range(3):
        for s in range(S):
            base[i, s] = c1 * (wq[0, i, s] + wq[1, i, s]) + c2 * c[i, s]
    exp_neg_batch(base, rot)
    rotate_batch(rot, ci, tmp)


@numba.njit(cache=True, nogil=True)
def rotate_batch(rot, ci, tmp):
    """``ci[:, :, s] = rot[:, :, s] @ ci[:, :, s]`` in place for every seed (``tmp``: (3, S)
    scratch).

    Each entry is ``(r0 c0 + r1 c1) + r2 c2``, each product and sum rounded once (no
    fused multiply-add: numba without fast-math does not contract), the same on every
    processor.
    """
    S = ci.shape[2]
    for j in range(3):
        for i in range(3):
            for s in range(S):
                tmp[i, s] = ci[i, j, s]
        for i in range(3):
            for s in range(S):
                ci[i, j, s] = (rot[i, 0, s] * tmp[0, s] + rot[i, 1, s] * tmp[1, s]
                               + rot[i, 2, s] * tmp[2, s])


@numba.njit(cache=True, nogil=True)
def start_batch(p, ci, ig):
    """Initial ``C_i = exp(-[beta_0 x])`` and ``E + Gamma`` of each seed from its
    parameter rows ``p`` (S, 23), SI, into ``ci, ig`` (3, 3, S)."""
    S = p.shape[0]
    beta0 = np.empty((3, S))
    for s in range(S):
        for i in range(3):
            beta0[i, s] = p[s, i]
    exp_neg_batch(beta0, ci)
    for s in range(S):
        for i in range(3):
            for j in range(3):
                ig[i, j, s] = (1.0 if i == j else 0.0) + p[s, 3 + 3 * i + j]


@numba.njit(cache=True, nogil=True)
def misalignment_into(ci, s, m, one, out):
    """``out = log(C_i M^T)`` of seed ``s`` (``one``: (3, 3) scratch)."""
    for i in range(3):
        for j in range(3):
            one[i, j] = ci[i, j, s]
    log_into(one @ m.T, out)


@numba.njit(cache=True, nogil=True)
def loop_update_batch(z, k, integ, gains, g, step_s, u):
    """One update of the closed loop after the measurements ``z[:, k]`` (S, N, 2) of every
    seed (see :mod:`mcstudy.loop`): ``integ`` (2, S), the tilt integrals, rad s, and
    ``u`` (3, S), the rate corrections, rad/s, updated in place; ``g`` gravity, m/s^2."""
    for s in range(z.shape[0]):
        e1 = z[s, k, 1] / g
        e2 = -z[s, k, 0] / g
        integ[0, s] += e1 * step_s
        integ[1, s] += e2 * step_s
        u[0, s] = -(gains[0] * e1 + gains[1] * integ[0, s])
        u[1, s] = -(gains[0] * e2 + gains[1] * integ[1, s])
        u[2, s] = gains[2] * integ[0, s]


@numba.njit(cache=True, nogil=True)
def truth_batch_kernel(w_nodes, g_nodes, g_steps, m_steps, f_y, step_s, params, noise, record,
                       z, beta, gains, gravity, u_out, accel_err, gyro_err):
    """The nonlinear truth for a batch of seeds, seeds in the innermost axis.

    ``params`` (S, 23) and ``noise`` (S, N, 2), SI; ``record`` (N + 1,) the steps whose
    beta goes to ``beta`` (S, R, 3); ``z`` (S, N, 2) out; ``gains`` (3,) of the closed
    loop (zeros: open) whose rate corrections go to ``u_out`` (S, N, 3); ``accel_err``
    (S, N, 2) and ``gyro_err`` (S, N, 3) optional additive accelerometer and gyro rate
    errors (shape (0, 0, k): none). The other arguments are the fields of
    :class:`mcstudy.sim.truth.TruthInputs`.
    """
    n_steps = w_nodes.shape[0]
    S = params.shape[0]
    tau = np.empty(2)
    tau[0] = step_s * 0.5 * (1.0 - 1.0 / np.sqrt(3.0))
    tau[1] = step_s * 0.5 * (1.0 + 1.0 / np.sqrt(3.0))
    c1, c2 = 0.5 * step_s, np.sqrt(3.0) * step_s * step_s / 12.0
    ci, ig = np.empty((3, 3, S)), np.empty((3, 3, S))
    rot, wq, fq, work = batch_workspace(S)
    pt = np.empty((23, S))
    for s in range(S):
        for i in range(23):
            pt[i, s] = params[s, i]
    nu, rho = pt[12:15], pt[15:18]
    nu_k = np.empty((3, S))
    u = np.zeros((3, S))
    integ = np.zeros((2, S))
    fz = np.empty((3, S))
    one = np.empty((3, 3))
    b = np.empty(3)
    closed = gains[0] != 0.0 or gains[1] != 0.0 or gains[2] != 0.0
    has_acc, has_gyro = accel_err.shape[0] > 0, gyro_err.shape[0] > 0
    start_batch(params, ci, ig)
    r = 0
    if record[0]:
        for s in range(S):
            for i in range(3):
                beta[s, 0, i] = params[s, i]
        r = 1
    for k in range(n_steps):
        if closed:
            for s in range(S):
                for i in range(3):
                    u_out[s, k, i] = u[i, s]
        if has_gyro:                    # an additive rate error acts as a drift
            for i in range(3):
                for s in range(S):
                    nu_k[i, s] = nu[i, s] + gyro_err[s, k, i]
            attitude_step_batch(ci, ig, nu_k, rho, w_nodes[k], g_nodes[k], tau, c1, c2, u,
                                rot, wq, fq, work)
        else:
            attitude_step_batch(ci, ig, nu, rho, w_nodes[k], g_nodes[k], tau, c1, c2, u,
                                rot, wq, fq, work)
        g0, g1, g2 = g_steps[k + 1, 0], g_steps[k + 1, 1], g_steps[k + 1, 2]
        fy0, fy1 = f_y[k + 1, 0], f_y[k + 1, 1]
        for i in range(3):
            for s in range(S):
                fz[i, s] = ci[i, 0, s] * g0 + ci[i, 1, s] * g1 + ci[i, 2, s] * g2
        for s in range(S):
            z[s, k, 0] = ((1.0 + pt[18, s]) * fz[0, s] + pt[20, s]) + noise[s, k, 0] - fy0
            z[s, k, 1] = (((1.0 + pt[19, s]) * fz[1, s] + pt[22, s] * fz[0, s]) + pt[21, s]) \
                + noise[s, k, 1] - fy1
        if has_acc:
            for s in range(S):
                z[s, k, 0] += accel_err[s, k, 0]
                z[s, k, 1] += accel_err[s, k, 1]
        if closed:
            loop_update_batch(z, k, integ, gains, gravity, step_s, u)
        if record[k + 1]:
            for s in range(S):
                misalignment_into(ci, s, m_steps[k + 1], one, b)
                beta[s, r, 0], beta[s, r, 1], beta[s, r, 2] = -b[0], -b[1], -b[2]
            r += 1
