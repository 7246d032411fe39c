"""NEES of many seeds in one compiled loop, with the numbers of
:func:`mcstudy.estimation.consistency.nees` and ``group_nees`` bit for bit (issue 17).

``nees`` solves ``P x = e`` with numpy's ``linalg.solve`` for every seed and grid time:
LAPACK ``dgesv`` (an LU factorization ``dgetrf``, then ``dgetrs``) of numpy's OpenBLAS,
then ``sum(e * x)`` by numpy's pairwise summation. The linear filter's covariance is the
same for every seed, so here each grid time's covariance (and each group block of it) is
factored once, by the same ``dgetrf`` of the same library, and each seed's right-hand
side goes through the same ``dgetrs``; the dot product repeats numpy's pairwise order.
The library is numpy's bundled OpenBLAS (``numpy.libs``); where it cannot be found, or
where a first self-check against ``nees`` on random covariances does not give the same
bits, :func:`nees_and_groups` falls back to ``nees`` and ``group_nees`` themselves.
"""

import ctypes
import glob
import os
import threading

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

_LOCK = threading.Lock()
_STATE = {}


def _lapack():
    """Addresses of ``dgetrf`` and ``dgetrs`` of numpy's OpenBLAS, or None."""
    here = os.path.dirname(np.__file__)
    for path in sorted(glob.glob(os.path.join(here, os.pardir, "numpy.libs",
                                              "libscipy_openblas64_*.so*"))):
        try:
            lib = ctypes.CDLL(path)
            getrf, getrs = lib.scipy_dgetrf_64_, lib.scipy_dgetrs_64_
        except (OSError, AttributeError):
            continue
        return (ctypes.cast(getrf, ctypes.c_void_p).value,
                ctypes.cast(getrs, ctypes.c_void_p).value)
    return None


def _call_codegen(n_ptr, tail_size_t):
    """Code of a call through the address in the first argument, with ``n_ptr``
    pointer arguments (given as integer addresses) and optionally a trailing size_t."""
    def codegen(context, builder, signature, args):
        i8p = ir.IntType(8).as_pointer()
        argtys = [i8p] * n_ptr + ([ir.IntType(64)] if tail_size_t else [])
        fnty = ir.FunctionType(ir.VoidType(), argtys)
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        vals = [builder.inttoptr(a, i8p) for a in args[1:1 + n_ptr]]
        if tail_size_t:
            vals.append(ir.Constant(ir.IntType(64), 1))
        builder.call(fn, vals)
    return codegen


@intrinsic
def _getrf(typingctx, fn, m, n, a, lda, ipiv, info):
    """``dgetrf(m, n, a, lda, ipiv, info)`` through the address ``fn``."""
    return types.void(*[types.uintp] * 7), _call_codegen(6, False)


@intrinsic
def _getrs(typingctx, fn, trans, n, nrhs, a, lda, ipiv, b, ldb, info):
    """``dgetrs(trans, n, nrhs, a, lda, ipiv, b, ldb, info)`` through ``fn``."""
    return types.void(*[types.uintp] * 10), _call_codegen(9, True)


@numba.njit(cache=True, nogil=True)
def _pairwise_dot(x, y, n):
    """``sum(x * y)`` in the order of numpy's pairwise summation (n <= 128)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += x[i] * y[i]
        return res
    r0, r1, r2, r3 = x[0] * y[0], x[1] * y[1], x[2] * y[2], x[3] * y[3]
    r4, r5, r6, r7 = x[4] * y[4], x[5] * y[5], x[6] * y[6], x[7] * y[7]
    m = n - n % 8
    for i in range(8, m, 8):
        r0 += x[i] * y[i]
        r1 += x[i + 1] * y[i + 1]
        r2 += x[i + 2] * y[i + 2]
        r3 += x[i + 3] * y[i + 3]
        r4 += x[i + 4] * y[i + 4]
        r5 += x[i + 5] * y[i + 5]
        r6 += x[i + 6] * y[i + 6]
        r7 += x[i + 7] * y[i + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(m, n):
        res += x[i] * y[i]
    return res


@numba.njit(cache=True, nogil=True)
def _nees_kernel(getrf, getrs, err, cov, bounds, out):
    """NEES of each block ``bounds[g]:bounds[g + 1]`` of the state into ``out[s, q, g]``
    (``cov`` (1 or S, G, n, n): one factorization per grid time when shared). Returns 0,
    or the first nonzero ``dgetrf`` info (singular: the caller falls back to numpy)."""
    S, G, n = err.shape
    shared = cov.shape[0] == 1
    lu = np.empty(n * n)
    ipiv = np.empty(n, dtype=np.int64)
    b = np.empty(n)
    e = np.empty(n)
    dim = np.empty(1, dtype=np.int64)
    one = np.ones(1, dtype=np.int64)
    info = np.zeros(1, dtype=np.int64)
    trans = np.full(1, 78, dtype=np.uint8)          # "N"
    p_lu, p_ipiv, p_b, p_dim = lu.ctypes.data, ipiv.ctypes.data, b.ctypes.data, dim.ctypes.data
    p_one, p_info, p_trans = one.ctypes.data, info.ctypes.data, trans.ctypes.data
    for g in range(bounds.shape[0] - 1):
        lo, hi = bounds[g], bounds[g + 1]
        m = hi - lo
        dim[0] = m
        for q in range(G):
            for s in range(S):
                if s == 0 or not shared:
                    c = 0 if shared else s
                    for j in range(m):              # column-major, as numpy copies it
                        for i in range(m):
                            lu[j * m + i] = cov[c, q, lo + i, lo + j]
                    _getrf(getrf, p_dim, p_dim, p_lu, p_dim, p_ipiv, p_info)
                    if info[0] != 0:
                        return info[0]
                for i in range(m):
                    e[i] = err[s, q, lo + i]
                    b[i] = e[i]
                _getrs(getrs, p_trans, p_dim, p_one, p_lu, p_dim, p_ipiv, p_b, p_dim, p_info)
                out[s, q, g] = _pairwise_dot(e, b, m)
    return 0


def _kernel():
    """The compiled kernel, checked once against numpy on random data; None to fall back."""
    with _LOCK:
        if "kernel" not in _STATE:
            _STATE["kernel"] = None
            fns = _lapack()
            if fns is not None:
                def k(err, cov, bounds, out, fns=fns):
                    return _nees_kernel(fns[0], fns[1], err, cov, bounds, out)
                if _self_check(k):
                    _STATE["kernel"] = k
        return _STATE["kernel"]


def _numpy(err, cov, slices):
    from mcstudy.estimation.consistency import group_nees, nees
    return nees(err, cov), group_nees(err, cov, slices)


def _run(k, err, cov, slices):
    S, G, n = err.shape
    full = np.empty((S, G, 1))
    groups = np.empty((S, G, len(slices)))
    bounds = np.array([s.start for s in slices] + [slices[-1].stop], dtype=np.int64)
    if not all(a.stop == b.start for a, b in zip(slices[:-1], slices[1:])):
        return None
    if k(err, cov, np.array([0, n], dtype=np.int64), full) != 0:
        return None
    if k(err, cov, bounds, groups) != 0:
        return None
    return full[..., 0], groups


def _self_check(k):
    from mcstudy.estimation.consistency import group_nees, nees
    rng = np.random.default_rng(17)
    n, slices = 23, (slice(0, 3), slice(3, 12), slice(12, 15), slice(15, 18), slice(18, 20),
                     slice(20, 22), slice(22, 23))
    for shared in (True, False):
        a = rng.standard_normal((1 if shared else 3, 4, n, n))
        cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(n)
        scale = np.logspace(-6, 0, n)
        cov = cov * scale[:, None] * scale[None, :]
        err = rng.standard_normal((3, 4, n)) * np.sqrt(scale)
        got = _run(k, np.ascontiguousarray(err), np.ascontiguousarray(cov), slices)
        if got is None or not (np.array_equal(got[0], nees(err, cov))
                               and np.array_equal(got[1], group_nees(err, cov, slices))):
            return False
    return True


def nees_and_groups(err, cov, slices):
    """``(nees(err, cov), group_nees(err, cov, slices))`` for ``err`` (S, G, n) and
    ``cov`` (1 or S, G, n, n), the same bits (see the module docstring)."""
    k = _kernel()
    if (k is not None and err.ndim == 3 and cov.ndim == 4 and cov.shape[0] in (1, err.shape[0])
            and cov.shape[1:] == err.shape[1:] + err.shape[-1:]):
        got = _run(k, np.ascontiguousarray(err, dtype=float),
                   np.ascontiguousarray(cov, dtype=float), tuple(slices))
        if got is not None:
            return got
    return _numpy(err, cov, slices)
