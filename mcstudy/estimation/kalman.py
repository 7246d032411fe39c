"""Kalman filter linear algebra for constant-parameter models: no navigation in here.

The models here have ``n`` states whose first ``p`` (the dynamic states) move with a
known one-step transition and whose other ``n - p`` are constants, with no process noise.
A one-step transition is therefore given by its first ``p`` rows, ``phi_dyn`` (p x n); the
remaining rows are the identity. Measurements are ``z_k = H_k x_k + v_k`` with
independent noise of variance ``r`` per component.

Covariance updates use the Joseph form ``(I - K H) P (I - K H)^T + K R K^T``, which stays
symmetric positive semi-definite under round-off and is first-order insensitive to errors
in ``K`` (Bucy and Joseph, 1968; Grewal and Andrews, "Kalman Filtering", sec. 7.1). It is
evaluated as ``M = P - K (H P)``, ``P+ = M - (M H^T) K^T + K R K^T``, which is the same
product without forming ``I - K H``. Callers should pass well-scaled coordinates (for
example states divided by their prior sigma) so that ``P`` has entries of order one.
On the paper program this pass, the textbook dense loop and filterpy agree with an 80-bit
long-double evaluation to about 1e-9 relative (the round-off floor of double precision
for a covariance whose information grows by ten orders of magnitude).
"""

import hashlib
import threading
from dataclasses import dataclass, replace

import numba
import numpy as np


class NumericalHealthError(ArithmeticError):
    """The covariance lost symmetry or positive definiteness, or became non-finite."""


@dataclass(frozen=True)
class CovariancePass:
    """Result of :func:`covariance_pass` (in the caller's coordinates).

    Attributes
    ----------
    p_final : ndarray, shape (n, n)
        Posterior covariance after the last measurement.
    variances : ndarray, shape (N + 1, n)
        Diagonal of the covariance at t_0 (prior) and after each update.
    gains : ndarray, shape (N, n, m)
        Kalman gain of each update (applied to the innovation of the predicted state).
    p_grid : ndarray, shape (len(grid), n, n)
        Posterior covariance at the requested grid steps.
    min_eigenvalue : float
        Smallest eigenvalue of the covariance seen at the grid steps and the end.
    max_asymmetry : float
        Largest ``|P_ij - P_ji|`` produced by an update before it was symmetrized (the
        round-off the Joseph evaluation leaves; it should be near ``eps * |P|``).
    """

    p_final: np.ndarray
    variances: np.ndarray
    gains: np.ndarray
    p_grid: np.ndarray
    min_eigenvalue: float
    max_asymmetry: float = 0.0


def _check(p, k):
    """Raise if ``p`` (after step k) is non-finite or not positive definite."""
    if not np.all(np.isfinite(p)):
        raise NumericalHealthError(f"covariance became non-finite at step {k}")
    eig = np.linalg.eigvalsh(p)
    lam = eig[0]
    # an eigenvalue within round-off of zero is not resolvable: each of the k updates
    # rounds by about n eps |P|, independently, so their sum grows as sqrt(k); below that
    # the covariance is positive semidefinite to working precision
    tol = p.shape[0] * np.finfo(float).eps * max(1.0, abs(eig[-1])) * np.sqrt(max(k, 1))
    if lam <= -tol:
        raise NumericalHealthError(
            f"covariance lost positive definiteness at step {k}: min eigenvalue {lam:.3e}")
    return lam


@numba.njit(cache=True, nogil=True)
def _joseph_pass(rows, diag, q, h, r, P, mask, gains, variances, keep, p_grid, worst):
    """Compiled Joseph-form covariance recursion, ``P`` updated in place: the model's
    transition is the identity except its first ``p`` rows (``rows``, dense) and a
    diagonal ``diag`` elsewhere, with diagonal process noise ``q``; the update uses the
    optimal gain (rows multiplied by ``mask``: 0 for consider states; the pass with
    given gains is :func:`mcstudy.estimation.suboptimal._given_gain_pass`). ``worst[0]``
    collects the largest asymmetry before
    symmetrizing. The paper's filter (:func:`covariance_pass`) is the case ``diag = 1``,
    ``q = 0``, ``mask = 1``: those factors are exact in floating point, so it is the
    plain Joseph pass to the last bit.

    Written as explicit loops over the structure (only ``p`` rows move in the
    prediction; ``m`` is small), since a per-step numpy loop of 23 x 23 products is
    dominated by call overhead.
    """
    n_steps, p_dyn, n = rows.shape
    m = h.shape[1]
    top = np.empty((p_dyn, n))
    pht = np.empty((n, m))
    s = np.empty((m, m))
    K = np.empty((n, m))
    M = np.empty((n, n))
    mh = np.empty((n, m))
    paa = np.empty((p_dyn, p_dyn))
    g = 0
    for i in range(n):
        variances[0, i] = P[i, i]
    for k in range(n_steps):
        F = rows[k]
        for a in range(p_dyn):
            for j in range(n):
                acc = 0.0
                for c in range(n):
                    acc += F[a, c] * P[c, j]
                top[a, j] = acc
        for a in range(p_dyn):
            for b in range(p_dyn):
                acc = 0.0
                for c in range(n):
                    acc += top[a, c] * F[b, c]
                paa[a, b] = acc
        for i in range(p_dyn, n):
            for j in range(p_dyn, n):
                P[i, j] *= diag[i] * diag[j]
            P[i, i] += q[i]
        for a in range(p_dyn):
            for j in range(p_dyn, n):
                v = top[a, j] * diag[j]
                P[a, j] = v
                P[j, a] = v
            for b in range(p_dyn):
                P[a, b] = paa[a, b]
        H = h[k]
        for i in range(n):
            for c in range(m):
                acc = 0.0
                for j in range(n):
                    acc += P[i, j] * H[c, j]
                pht[i, c] = acc
        for c in range(m):
            for d in range(m):
                acc = 0.0
                for j in range(n):
                    acc += H[c, j] * pht[j, d]
                s[c, d] = acc
            s[c, c] += r[c]
        sinv = np.linalg.inv(s)
        for i in range(n):
            for c in range(m):
                acc = 0.0
                for d in range(m):
                    acc += pht[i, d] * sinv[d, c]
                K[i, c] = acc * mask[i]
        for i in range(n):
            for j in range(n):
                acc = P[i, j]
                for c in range(m):
                    acc -= K[i, c] * pht[j, c]
                M[i, j] = acc
        for i in range(n):
            for c in range(m):
                acc = 0.0
                for j in range(n):
                    acc += M[i, j] * H[c, j]
                mh[i, c] = acc
        for i in range(n):
            for j in range(i + 1):
                a1 = M[i, j]
                a2 = M[j, i]
                for c in range(m):
                    kk = K[i, c] * K[j, c] * r[c]
                    a1 += kk - mh[i, c] * K[j, c]
                    a2 += kk - mh[j, c] * K[i, c]
                v = 0.5 * (a1 + a2)
                d = abs(a1 - a2)
                if d > worst[0]:
                    worst[0] = d
                P[i, j] = v
                P[j, i] = v
        for i in range(n):
            variances[k + 1, i] = P[i, i]
            for c in range(m):
                gains[k, i, c] = K[i, c]
        if keep[k]:
            p_grid[g] = P
            g += 1


_PASSES = {}          # input digest -> (grid steps kept, CovariancePass); see _remembered
_PASSES_LOCK = threading.Lock()
_PASSES_KEPT = 2


def _digest(*arrays):
    h = hashlib.sha256()        # (with the CPU's SHA instructions: 9 ms per 10 MB, blake2b 15)
    for a in arrays:
        h.update(str((a.shape, a.dtype.str)).encode())
        h.update(memoryview(np.ascontiguousarray(a)).cast("B"))
    return h.digest()


def _remembered(key, steps):
    """The pass of the same inputs run earlier in this process, if it kept every grid
    step asked for now (the recursion is deterministic: the numbers are the ones a new
    pass would give)."""
    with _PASSES_LOCK:
        hit = _PASSES.get(key)
    if hit is None or not np.all(np.isin(steps, hit[0])):
        return None
    kept, cp = hit
    where = np.searchsorted(kept, steps)
    return CovariancePass(cp.p_final.copy(), cp.variances.copy(), cp.gains.copy(),
                          cp.p_grid[where].copy(), cp.min_eigenvalue, cp.max_asymmetry)


def covariance_pass(phi_dyn, h, r, p0, grid_steps=()):
    """Covariance and gains of the Kalman filter over every step, Joseph form.

    The last passes of this process are remembered by a digest of their inputs, so a
    command that needs the same pass twice (the Monte Carlo's filter gains and the
    flight's posterior, say) computes it once.

    Parameters
    ----------
    phi_dyn : ndarray, shape (N, p, n)
        First ``p`` rows of each one-step transition ``Phi_k`` (from t_{k-1} to t_k).
    h : ndarray, shape (N, m, n)
        Measurement matrix at t_k.
    r : array_like, shape (m,)
        Measurement noise variance of each component.
    p0 : ndarray, shape (n, n)
        Prior covariance at t_0.
    grid_steps : sequence of int
        Steps k (1..N) after whose update the full covariance is kept (in increasing
        order); the final step is always checked.

    Returns
    -------
    CovariancePass

    Raises
    ------
    NumericalHealthError
        If the covariance becomes non-finite or loses positive definiteness at a grid
        step or at the end.
    """
    phi_dyn = np.ascontiguousarray(phi_dyn, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    n_steps, _, n = phi_dyn.shape
    m = h.shape[1]
    steps = np.unique(np.asarray(grid_steps, dtype=int))
    if steps.size and (steps[0] < 1 or steps[-1] > n_steps):
        raise ValueError(f"grid steps must lie in 1..{n_steps}")
    r = np.asarray(r, dtype=float)
    for name, a in (("phi_dyn", phi_dyn), ("h", h), ("r", r), ("p0", p0)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"covariance_pass: {name} has non-finite entries")
    if np.any(r <= 0):
        raise ValueError("covariance_pass: measurement variances must be > 0")
    key = _digest(phi_dyn, h, r, np.asarray(p0, dtype=float))
    hit = _remembered(key, steps)
    if hit is not None:
        return replace(hit, min_eigenvalue=_min_eigenvalue(steps, hit.p_grid, hit.p_final,
                                                           n_steps))
    keep = np.zeros(n_steps, dtype=np.bool_)
    keep[steps - 1] = True
    P = np.array(p0, dtype=float)
    variances = np.empty((n_steps + 1, n))
    gains = np.empty((n_steps, n, m))
    p_grid = np.empty((steps.size, n, n))
    worst = np.zeros(1)
    ones = np.ones(n)
    _joseph_pass(phi_dyn, ones, np.zeros(n), h, r, P, ones, gains, variances, keep, p_grid,
                 worst)
    cp = CovariancePass(P, variances, gains, p_grid, _min_eigenvalue(steps, p_grid, P, n_steps),
                        float(worst[0]))
    with _PASSES_LOCK:
        _PASSES.pop(key, None)
        _PASSES[key] = (steps, cp)
        while len(_PASSES) > _PASSES_KEPT:
            _PASSES.pop(next(iter(_PASSES)))
    return replace(cp, p_final=P.copy(), variances=variances.copy(), gains=gains.copy(),
                   p_grid=p_grid.copy())


def _min_eigenvalue(steps, p_grid, p_final, n_steps):
    """Smallest eigenvalue over the grid steps and the end; raises as :func:`_check`."""
    min_eig = np.inf
    for k, pk in zip(list(steps) + [n_steps], list(p_grid) + [p_final]):
        min_eig = min(min_eig, _check(pk, k))
    return float(min_eig)


def joseph_update(P, H, r, K):
    """Joseph-form covariance after a measurement update with any gain ``K``.

    ``(I - K H) P (I - K H)^T + K R K^T``, the covariance of ``(I - K H) e - K v`` for an
    error ``e`` of covariance ``P`` and noise ``v`` of covariance ``R = diag(r)``: right for
    a suboptimal gain too, where the short form ``(I - K H) P`` is not.

    Parameters
    ----------
    P : ndarray, shape (n, n)
    H : ndarray, shape (m, n)
    r : array_like, shape (m,)
    K : ndarray, shape (n, m)

    Returns
    -------
    ndarray, shape (n, n), symmetric
    """
    R = np.diag(np.asarray(r, dtype=float))
    A = np.eye(P.shape[0]) - K @ H
    out = A @ P @ A.T + K @ R @ K.T
    return 0.5 * (out + out.T)


def joseph_loop_dense(phi, h, r, p0):
    """Textbook per-step Kalman covariance loop with full matrices (reference, benchmark).

    Parameters
    ----------
    phi : ndarray, shape (N, n, n)
        Full one-step transitions.
    h : ndarray, shape (N, m, n)
    r : array_like, shape (m,)
    p0 : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
        Posterior covariance after the last update.
    """
    R = np.diag(np.asarray(r, dtype=float))
    eye = np.eye(p0.shape[0])
    P = np.array(p0, dtype=float)
    for k in range(phi.shape[0]):
        P = phi[k] @ P @ phi[k].T
        H = h[k]
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        A = eye - K @ H
        P = A @ P @ A.T + K @ R @ K.T
    return P


def cumulative_transition(phi_dyn):
    """Transitions from t_0 to every t_k for the constant-parameter structure.

    Returns ``Phi(t_k, t_0)`` for k = 1..N, shape (N, n, n): ``Phi(t_k, t_0) = Phi_k
    Phi(t_{k-1}, t_0)``, of which only the first ``p`` rows change.
    """
    n_steps, p_dyn, n = phi_dyn.shape
    out = np.empty((n_steps, n, n))
    cur = np.eye(n)
    for k in range(n_steps):
        cur = cur.copy()
        cur[:p_dyn] = phi_dyn[k] @ cur
        out[k] = cur
    return out


def information_posterior(phi_dyn, h, r, p0):
    """Posterior covariance at t_N from the information form (cross-check of the pass).

    ``P_N = Phi(t_N, t_0) (P0^-1 + sum_k Phi_k0^T H_k^T R^-1 H_k Phi_k0)^-1 Phi(t_N, t_0)^T``,
    valid because there is no process noise.
    """
    phi0 = cumulative_transition(phi_dyn)
    hk = h @ phi0                                  # (N, m, n)
    r = np.asarray(r, dtype=float)
    info = np.linalg.inv(p0) + np.einsum("kmi,m,kmj->ij", hk, 1.0 / r, hk)
    p_start = np.linalg.inv(info)
    return phi0[-1] @ p_start @ phi0[-1].T


def information_matrix(phi_dyn, h, r):
    """Information about the initial state carried by the whole record.

    ``Y = sum_k Phi_k0^T H_k^T R^-1 H_k Phi_k0`` (no prior term), shape (n, n).
    """
    phi0 = cumulative_transition(phi_dyn)
    hk = h @ phi0
    return np.einsum("kmi,m,kmj->ij", hk, 1.0 / np.asarray(r, dtype=float), hk)


def error_transition(phi_dyn, h, gains):
    """Transition of the estimation error over the whole pass: ``e_N = A e_0 + noise``.

    ``A = prod_k (I - K_k H_k) Phi_k`` for the filter with the given gains. With prior
    covariance ``P0`` the prior's share of the final covariance is ``A P0 A^T`` and the
    rest is the measurement noise's (a covariance split in the manner of PSINS
    ``kfstat`` or ODTBX ``varpiles``).

    Returns
    -------
    ndarray, shape (n, n)
    """
    n_steps, p_dyn, n = phi_dyn.shape
    a = np.eye(n)
    for k in range(n_steps):
        a[:p_dyn] = phi_dyn[k] @ a
        a -= gains[k] @ (h[k] @ a)
    return a
