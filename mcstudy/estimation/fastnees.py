"""NEES of many seeds in one compiled loop.

:func:`nees_and_groups` gives :func:`mcstudy.estimation.consistency.nees` and
``group_nees`` of a chunk of seeds at once, to round-off. The NEES of an error ``e``
against a covariance ``P = L L^T`` is ``|y|^2`` with ``L y = e``: each covariance (and
each group's diagonal block of it) is factored once by a Cholesky decomposition, shared
by all seeds when the covariance is (the linear filter's), and each seed's error goes
through one forward substitution. Both are plain loops, so every seed's number is the
same whatever else is in the chunk.

A matrix whose Cholesky decomposition meets a pivot that is not positive (a covariance
that is singular, indefinite or not finite) is left to ``nees`` itself, for the seeds
and grid times that use it: numpy's LU solve then gives its number, or raises
``numpy.linalg.LinAlgError`` for an exactly singular matrix, as ``nees`` does.
"""

from itertools import pairwise

import numba
import numpy as np

from mcstudy.estimation.consistency import group_nees, nees


@numba.njit(cache=True, nogil=True)
def _cholesky_into(cov, lo, m, L):
    """Lower Cholesky factor of ``cov[lo:lo + m, lo:lo + m]`` into ``L[:m, :m]``; False
    when a pivot is not positive (or not a number)."""
    for j in range(m):
        d = cov[lo + j, lo + j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        ljj = np.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, m):
            acc = cov[lo + i, lo + j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
    return True


@numba.njit(cache=True, nogil=True)
def _whitened_norm2(L, e, lo, m, y):
    """``|y|^2`` with ``L[:m, :m] y = e[lo:lo + m]`` (forward substitution)."""
    res = 0.0
    for i in range(m):
        acc = e[lo + i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
        res += y[i] * y[i]
    return res


@numba.njit(cache=True, nogil=True)
def _nees_kernel(err, cov, bounds, out, ok):
    """NEES of each block ``bounds[g]:bounds[g + 1]`` of the state into ``out[s, q, g]``
    for ``err`` (S, G, n) and ``cov`` (C, G, n, n), C = 1 (shared by the seeds) or S.
    ``ok[c, q, g]`` is False where that block of ``cov[c, q]`` has no Cholesky factor;
    its seeds' entries of ``out`` are then left unwritten."""
    S, G, n = err.shape
    C = cov.shape[0]
    L = np.empty((n, n))
    y = np.empty(n)
    for g in range(bounds.shape[0] - 1):
        lo = bounds[g]
        m = bounds[g + 1] - lo
        for q in range(G):
            for c in range(C):
                ok[c, q, g] = _cholesky_into(cov[c, q], lo, m, L)
                if not ok[c, q, g]:
                    continue
                if C == 1:
                    for s in range(S):
                        out[s, q, g] = _whitened_norm2(L, err[s, q], lo, m, y)
                else:
                    out[c, q, g] = _whitened_norm2(L, err[c, q], lo, m, y)


def _blocks(err, cov, bounds):
    """NEES of the blocks ``bounds`` of every seed and grid time, (S, G, len(bounds) - 1):
    the kernel's, and ``nees``'s where a block has no Cholesky factor."""
    S, G, _ = err.shape
    out = np.empty((S, G, len(bounds) - 1))
    ok = np.empty((cov.shape[0], G, len(bounds) - 1), dtype=np.bool_)
    _nees_kernel(err, cov, bounds, out, ok)
    for c, q, g in zip(*np.nonzero(~ok)):
        block = slice(bounds[g], bounds[g + 1])
        seeds = slice(None) if cov.shape[0] == 1 else slice(c, c + 1)
        out[seeds, q, g] = nees(err[seeds, q, block], cov[c, q, block, block])
    return out


def nees_and_groups(err, cov, slices):
    """NEES of the whole state and of each group, for many seeds at once.

    Parameters
    ----------
    err : ndarray, shape (S, G, n)
        Estimate minus truth of ``S`` seeds at ``G`` grid times.
    cov : ndarray, shape (1, G, n, n) or (S, G, n, n)
        Estimator covariance, shared by the seeds (leading 1) or per seed.
    slices : sequence of slice
        The groups of the state; where they do not tile ``0:n`` in order (or the shapes
        are other than these), ``nees`` and ``group_nees`` compute the result.

    Returns
    -------
    nees : ndarray, shape (S, G)
    group_nees : ndarray, shape (S, G, len(slices))
        Equal to :func:`mcstudy.estimation.consistency.nees` and ``group_nees`` to
        round-off (a relative difference of order the covariance's condition number
        times the machine epsilon).
    """
    slices = tuple(slices)
    tiles = (len(slices) > 0 and slices[0].start == 0
             and all(a.stop == b.start for a, b in pairwise(slices)))
    if not (tiles and err.ndim == 3 and cov.ndim == 4 and cov.shape[0] in (1, err.shape[0])
            and cov.shape[1:] == err.shape[1:] + err.shape[-1:]
            and slices[-1].stop == err.shape[-1]):
        return nees(err, cov), group_nees(err, cov, slices)
    err = np.ascontiguousarray(err, dtype=float)
    cov = np.ascontiguousarray(cov, dtype=float)
    n = err.shape[-1]
    full = _blocks(err, cov, np.array([0, n], dtype=np.intp))
    groups = _blocks(err, cov, np.array([s.start for s in slices] + [n], dtype=np.intp))
    return full[..., 0], groups
