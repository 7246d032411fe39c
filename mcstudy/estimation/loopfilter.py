"""The paper's filter on closed-loop records, batched over seeds (issue 17).

With the closed loop's known input ``u`` the filter's model depends on each seed
(:func:`mcstudy.estimation.estimators.closed_loop_model`), so every seed needs its own
Joseph-form covariance pass. :func:`run_linear_closed` runs those passes and the state
updates for a whole chunk at once, seeds in the innermost axis (``P[i, j, s]``), building
each seed's transition rows on the fly instead of storing them. Each seed sees the
operations of ``closed_loop_model``, ``covariance_pass`` (``_joseph_pass`` with unit
factors) and ``_linear_filter_kernel`` in the same order, so the estimates and
covariances are those of :func:`mcstudy.estimation.estimators.run_linear` bit for bit
(tests/test_kernels.py); the same health checks raise the same errors.
"""

import numba
import numpy as np

from mcstudy.estimation.estimators import Estimates, run_linear
from mcstudy.estimation.kalman import _min_eigenvalue
from mcstudy.model.errormodel import LAYOUT, N_DYN


@numba.njit(cache=True, nogil=True)
def _times_ht(a, hk, hcols, acc, out):
    """``out[i, c, s] = sum_j a[i, j, s] hk[c, j]`` over H's nonzero columns ``hcols``,
    seeds innermost, each sum in column order from +0 (the pass's P H^T and M H^T)."""
    n, m, S = out.shape
    for i in range(n):
        for c in range(m):
            for s in range(S):
                acc[s] = 0.0
            for j in hcols:
                hc = hk[c, j]
                for s in range(S):
                    acc[s] += a[i, j, s] * hc
            for s in range(S):
                out[i, c, s] = acc[s]


@numba.njit(cache=True, nogil=True)
def _closed_filter_kernel(phi_dyn, b_u, sd, h, r, u, inp, z, keep, record, p_grid, p_final,
                          est, fcols, hcols):
    n_steps, p_dyn, n = phi_dyn.shape
    m = h.shape[1]
    S = u.shape[0]
    P = np.zeros((n, n, S))
    for i in range(n):
        for s in range(S):
            P[i, i, s] = 1.0
    F = np.empty((p_dyn, n, S))
    top = np.empty((p_dyn, n, S))
    paa = np.empty((p_dyn, p_dyn, S))
    pht = np.empty((n, m, S))
    sm = np.empty((m, m, S))
    K = np.empty((n, m, S))
    M = np.empty((n, n, S))
    mh = np.empty((n, m, S))
    acc = np.empty(S)
    a1 = np.empty(S)
    a2 = np.empty(S)
    s2 = np.empty((m, m))
    x = np.zeros((n, S))
    xb = np.empty((p_dyn, S))
    innov = np.empty((m, S))
    g = 0
    rec = 0
    if record[0]:
        for s in range(S):
            for i in range(n):
                est[s, 0, i] = 0.0
        rec = 1
    for k in range(n_steps):
        # the seed's transition rows (closed_loop_model): Gamma_ij multiplies u_j
        for a in range(p_dyn):
            for c in range(n):
                v = phi_dyn[k, a, c]
                for s in range(S):
                    F[a, c, s] = v
            for i in range(3):
                bu = b_u[k, a, i]
                for j in range(3):
                    col = 3 + 3 * i + j
                    sc, sa = sd[col], sd[a]
                    for s in range(S):
                        F[a, col, s] = F[a, col, s] + ((bu * u[s, k, j]) * sc) / sa
        # Joseph pass (_joseph_pass with diag = 1, q = 0, mask = 1)
        for a in range(p_dyn):
            for j in range(n):
                for s in range(S):
                    acc[s] = 0.0
                for c in fcols:
                    for s in range(S):
                        acc[s] += F[a, c, s] * P[c, j, s]
                for s in range(S):
                    top[a, j, s] = acc[s]
        for a in range(p_dyn):
            for b in range(p_dyn):
                for s in range(S):
                    acc[s] = 0.0
                for c in fcols:
                    for s in range(S):
                        acc[s] += top[a, c, s] * F[b, c, s]
                for s in range(S):
                    paa[a, b, s] = acc[s]
        for i in range(p_dyn, n):
            for s in range(S):
                P[i, i, s] += 0.0
        for a in range(p_dyn):
            for j in range(p_dyn, n):
                for s in range(S):
                    v = top[a, j, s]
                    P[a, j, s] = v
                    P[j, a, s] = v
            for b in range(p_dyn):
                for s in range(S):
                    P[a, b, s] = paa[a, b, s]
        _times_ht(P, h[k], hcols, acc, pht)          # P H^T
        for c in range(m):
            for d in range(m):
                for s in range(S):
                    acc[s] = 0.0
                for j in hcols:
                    hc = h[k, c, j]
                    for s in range(S):
                        acc[s] += hc * pht[j, d, s]
                for s in range(S):
                    sm[c, d, s] = acc[s]
            for s in range(S):
                sm[c, c, s] += r[c]
        for s in range(S):
            for c in range(m):
                for d in range(m):
                    s2[c, d] = sm[c, d, s]
            sinv = np.linalg.inv(s2)
            for i in range(n):
                for c in range(m):
                    v = 0.0
                    for d in range(m):
                        v += pht[i, d, s] * sinv[d, c]
                    K[i, c, s] = v
        for i in range(n):
            for j in range(n):
                for s in range(S):
                    acc[s] = P[i, j, s]
                for c in range(m):
                    for s in range(S):
                        acc[s] -= K[i, c, s] * pht[j, c, s]
                for s in range(S):
                    M[i, j, s] = acc[s]
        _times_ht(M, h[k], hcols, acc, mh)           # M H^T
        for i in range(n):
            for j in range(i + 1):
                for s in range(S):
                    a1[s] = M[i, j, s]
                    a2[s] = M[j, i, s]
                for c in range(m):
                    rc = r[c]
                    for s in range(S):
                        kk = K[i, c, s] * K[j, c, s] * rc
                        a1[s] += kk - mh[i, c, s] * K[j, c, s]
                        a2[s] += kk - mh[j, c, s] * K[i, c, s]
                for s in range(S):
                    v = 0.5 * (a1[s] + a2[s])
                    P[i, j, s] = v
                    P[j, i, s] = v
        if keep[k]:
            for s in range(S):
                for i in range(n):
                    for j in range(n):
                        p_grid[s, g, i, j] = P[i, j, s]
            g += 1
        # the state update (_linear_filter_kernel with the input)
        for a in range(p_dyn):
            for s in range(S):
                xb[a, s] = 0.0
            for j in fcols:
                for s in range(S):
                    xb[a, s] += F[a, j, s] * x[j, s]
        for a in range(p_dyn):
            for s in range(S):
                xb[a, s] += inp[s, k, a]
        for a in range(p_dyn):
            for s in range(S):
                x[a, s] = xb[a, s]
        for c in range(m):
            for s in range(S):
                acc[s] = 0.0
            for j in hcols:
                hc = h[k, c, j]
                for s in range(S):
                    acc[s] += hc * x[j, s]
            for s in range(S):
                innov[c, s] = z[s, k, c] - acc[s]
        for i in range(n):
            for s in range(S):
                acc[s] = 0.0
            for c in range(m):
                for s in range(S):
                    acc[s] += K[i, c, s] * innov[c, s]
            for s in range(S):
                x[i, s] += acc[s]
        if record[k + 1]:
            for s in range(S):
                for i in range(n):
                    est[s, rec, i] = x[i, s]
            rec += 1
    for s in range(S):
        for i in range(n):
            for j in range(n):
                p_final[s, i, j] = P[i, j, s]


def _nonzero_columns(m):
    """The columns of the seeds' transition rows (``phi_dyn`` and the Gamma columns the
    input adds to) and of ``h`` that are not zero at every step: the kernel's sums skip
    the others, whose terms are ``+-0`` (its sums start at ``+0.0``, which adding
    ``+-0`` leaves unchanged, so the finite results are those of the full sums bit for
    bit; a non-finite covariance fails the same health check)."""
    fcols = np.any(m.phi_dyn != 0, axis=(0, 1))
    fcols[3:3 + 9] = True                 # Gamma_ij multiplies u_j in column 3 + 3 i + j
    hcols = np.any(m.h != 0, axis=(0, 1))
    return np.flatnonzero(fcols).astype(np.int64), np.flatnonzero(hcols).astype(np.int64)


def _health_check(grid, p_grid, p_final, n_steps):
    """:func:`mcstudy.estimation.kalman._min_eigenvalue` of each seed's covariances
    (``p_grid`` (S, G, n, n) at the steps ``grid``, ``p_final`` (S, n, n) after step
    ``n_steps``) in one batched eigenvalue call: the same test of each matrix (the same
    LAPACK routine, the same tolerance) and the same error, raised for the first seed
    and step that fails, as the seed-by-seed checks raise it."""
    n = p_final.shape[-1]
    mats = np.concatenate([p_grid, p_final[:, None]], axis=1)
    ks = np.concatenate([np.asarray(grid), [n_steps]])
    finite = np.isfinite(mats).all(axis=(2, 3))
    eig = np.linalg.eigvalsh(np.where(finite[..., None, None], mats, np.eye(n)))
    tol = n * np.finfo(float).eps * np.maximum(1.0, np.abs(eig[..., -1])) * np.sqrt(
        np.maximum(ks, 1))
    fails = ~finite | (eig[..., 0] <= -tol)
    if fails.any():
        s = int(np.argmax(fails.any(axis=1)))        # the first failing seed: its own
        _min_eigenvalue(grid, p_grid[s], p_final[s], n_steps)   # check raises the error
        raise AssertionError("the batched health check disagrees with _check")


def run_linear_closed(prepared, z, u):
    """:func:`mcstudy.estimation.estimators.run_linear` with closed-loop inputs ``u``
    (S, N, 3), rad/s, for a batch of records ``z`` (S, N, 2): the same estimates and
    covariances, bit for bit. Non-finite inputs go through ``run_linear`` itself (and
    its errors)."""
    m = prepared.model
    steps = prepared.steps
    u = np.ascontiguousarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        return run_linear(prepared, z, u=u)
    n_steps = m.phi_dyn.shape[0]
    S, n = z.shape[0], LAYOUT.n
    sd = m.prior_sd
    b_u = m.disc.b_u
    inp = np.empty((S, n_steps, N_DYN))
    for s in range(S):                   # the input of closed_loop_model, seed by seed
        inp[s] = np.einsum("kai,ki->ka", b_u, u[s]) / sd[None, :N_DYN]
    grid = np.unique(steps[steps > 0])
    keep = np.zeros(n_steps, dtype=np.bool_)
    keep[grid - 1] = True
    mask = np.zeros(n_steps + 1, dtype=np.bool_)
    mask[steps] = True
    p_grid = np.empty((S, grid.size, n, n))
    p_final = np.empty((S, n, n))
    est = np.empty((S, len(steps), n))
    _closed_filter_kernel(np.ascontiguousarray(m.phi_dyn), np.ascontiguousarray(b_u),
                          np.asarray(sd, dtype=float), np.ascontiguousarray(m.h),
                          np.asarray(m.r, dtype=float), u, inp, np.ascontiguousarray(z),
                          keep, mask, p_grid, p_final, est, *_nonzero_columns(m))
    _health_check(grid, p_grid, p_final, n_steps)               # the pass's health check
    cov = np.empty((S, len(steps), n, n))
    for s in range(S):
        cov[s] = np.concatenate([np.eye(n)[None]] * int(steps[0] == 0) + [p_grid[s]])
    return Estimates("linear", steps, est, cov, np.ones(S, dtype=int), np.ones(S, dtype=bool))
