"""The truth's unmodeled processes (the ``[truth]`` section) as one linear state-space
model, and their per-seed draws.

Every source is a set of scalar states ``s`` on the filter grid, ``s_k = a s_{k-1} +
w_k`` (``w_k`` white, variance ``q``; ``s_0`` of variance ``p0``), that reach the truth in
one of two ways:

- accelerometer-like (bias instability, random walk, trend, quadratic scale factor, base
  tilt and sway): ``z_k += D_k s_k``, added to the accelerometer outputs at ``t_k``;
- gyro-like (drift instability, rate random walk, angle random walk): the platform rate
  over step k (``t_{k-1}`` to ``t_k``) gains ``s_{k-1}`` on its axis, so in the linear
  model ``beta_k += B_u,k s_{k-1}`` (``B_u`` the exact input matrix of a rate held over
  the step, :class:`mcstudy.model.errormodel.Discretization`).

The discrete model is the definition: the simulation draws exactly it, and the
covariance analysis (:mod:`mcstudy.estimation.suboptimal`) propagates exactly it, so the
linear control case matches to sampling error. Per source:

==========================================  ======  =============  ============  ==========
key                                          states  a              q             p0
==========================================  ======  =============  ============  ==========
accel_bias_instability_mgal (sd, tau)        2       exp(-h/tau)    sd^2(1-a^2)   sd^2
accel_bias_random_walk_mgal_per_rth (c)      2       1              c^2 h         0
accel_bias_trend_mgal_per_h (sd)             2       1 (D_k = t_k)  0             sd^2
accel_scale_nonlinearity_per_g (sd)          2       1 (D = f_y^2)  0             sd^2
gyro_drift_instability_deg_per_h (sd, tau)   3       exp(-h/tau)    sd^2(1-a^2)   sd^2
gyro_rate_random_walk_deg_per_h_per_rth (c)  3       1              c^2 h         0
gyro_angle_random_walk_deg_per_rth (c)       3       0              c^2 / h       c^2 / h
base_tilt_random_walk_arcsec_per_rth (c)     2       1              c^2 h         0
base_sway_arcsec (sd, T)                     4       1 (cos, sin)   0             sd^2
==========================================  ======  =============  ============  ==========

A base tilt ``eps`` (east, north, rad) tilts the platform from the local vertical as the
filter does not know: ``z_k += ([f_y x] L_k)[:2, :2] eps`` (first order in ``eps``).
In the nonlinear truth the accelerometer-like terms are the same additive arrays (so the
quadratic scale factor there is evaluated at the commanded specific force ``f_y``, not
at the real ``f_z``: a relative error of order beta in a term of order ``k g^2``) and
the gyro-like ones add to the platform rate exactly.

Randomness: source ``j`` (its place in :data:`mcstudy.config.mismatch.PROCESS_KEYS`) of
seed ``i`` draws from ``SeedSequence(master_seed, spawn_key=(i, STREAM, j))``, a stream of
its own: the parameter and noise stream of the seed (:mod:`mcstudy.sim.rng`) is untouched,
and switching one source on or off does not change the others' draws.
"""

from dataclasses import dataclass

import numba
import numpy as np

from mcstudy.config.mismatch import PROCESS_KEYS, SOURCES
from mcstudy.model.errormodel import step_times
from mcstudy.model.program import commanded
from mcstudy.physics.rotation import skew

STREAM = 15  #: second spawn-key entry of the process streams (the issue's number)


@dataclass(frozen=True)
class ProcessModel:
    """The active processes as scalar states (SI).

    Attributes
    ----------
    sources : tuple of str
        Source keys, in :data:`PROCESS_KEYS` order.
    keys : tuple of str
        Source key of each state, shape (ns,).
    a, q, p0 : ndarray, shape (ns,)
        One-step factor, process-noise variance per step, initial variance.
    d : ndarray, shape (N, 2, ns)
        Map of the states at ``t_k`` to the measurement at ``t_k`` (k = 1..N).
    rate_axis : ndarray of int, shape (ns,)
        Platform axis whose rate a gyro-like state adds to over the next step (-1: none).
    scale : ndarray, shape (ns,)
        A characteristic sd of each state (for normalized coordinates).
    """

    sources: tuple
    keys: tuple
    a: np.ndarray
    q: np.ndarray
    p0: np.ndarray
    d: np.ndarray
    rate_axis: np.ndarray
    scale: np.ndarray

    @property
    def n(self):
        return len(self.keys)

    def indices(self, sources):
        """State indices of the given source keys (in state order)."""
        return np.array([i for i, k in enumerate(self.keys) if k in sources], dtype=int)

    def select(self, sources):
        """The sub-model of the given sources."""
        idx = self.indices(sources)
        return ProcessModel(tuple(s for s in self.sources if s in sources),
                            tuple(self.keys[i] for i in idx), self.a[idx], self.q[idx],
                            self.p0[idx], self.d[:, :, idx], self.rate_axis[idx],
                            self.scale[idx])


def _source_states(key, truth, h, t, f_y, tilt_map):
    """(a, q, p0, d (N, 2, n), rate_axis) of one source."""
    level = truth.level_si(key)
    n_t = len(t)
    kind = SOURCES[key][4]
    n = SOURCES[key][3]
    d = np.zeros((n_t, 2, n))
    axis = -np.ones(n, dtype=int)
    if kind == "accel":
        for c in range(2):
            d[:, c, c] = (t if key == "accel_bias_trend_mgal_per_h" else
                          f_y[:, c] ** 2 if key == "accel_scale_nonlinearity_per_g" else 1.0)
    if key in ("accel_bias_instability_mgal", "gyro_drift_instability_deg_per_h"):
        tau = (truth.accel_bias_correlation_time_s if kind == "accel"
               else truth.gyro_drift_correlation_time_s)
        a = np.exp(-h / tau)
        q, p0 = level ** 2 * -np.expm1(-2.0 * h / tau), level ** 2
    elif key in ("accel_bias_random_walk_mgal_per_rth", "gyro_rate_random_walk_deg_per_h_per_rth",
                 "base_tilt_random_walk_arcsec_per_rth"):
        a, q, p0 = 1.0, level ** 2 * h, 0.0
    elif key == "gyro_angle_random_walk_deg_per_rth":
        a, q = 0.0, level ** 2 / h
        p0 = q
    else:                                   # per-seed constants: trend, nonlinearity, sway
        a, q, p0 = 1.0, 0.0, level ** 2
    if kind == "gyro":
        axis = np.arange(3)
    if key == "base_tilt_random_walk_arcsec_per_rth":
        d[:] = tilt_map
    if key == "base_sway_arcsec":
        w = 2.0 * np.pi * t / truth.base_sway_period_s
        for ax in range(2):
            d[:, :, 2 * ax] = tilt_map[:, :, ax] * np.cos(w)[:, None]
            d[:, :, 2 * ax + 1] = tilt_map[:, :, ax] * np.sin(w)[:, None]
    return (np.full(n, a), np.full(n, q), np.full(n, p0), d, axis)


def process_model(truth, site, program, step_s, sources=None):
    """The :class:`ProcessModel` of the truth's active processes (or of ``sources``).

    Parameters
    ----------
    truth : mcstudy.config.mismatch.TruthConfig
    site, program : the scenario's site and program
    step_s : float
        Filter step, s.
    sources : sequence of str, optional
        Source keys to include (default: every process with a level above zero).
    """
    sources = truth.active_processes if sources is None else tuple(
        k for k in PROCESS_KEYS if k in sources and truth.level_si(k) > 0.0)
    t = step_times(program, step_s)[1:]
    L, _, f_y = commanded(program, site, t)
    tilt_map = (skew(f_y) @ L)[:, :2, :2]              # (N, 2 accelerometers, 2 axes)
    parts = [_source_states(k, truth, float(step_s), t, f_y, tilt_map) for k in sources]
    keys = tuple(k for k in sources for _ in range(SOURCES[k][3]))
    if not parts:
        z = np.zeros(0)
        return ProcessModel((), (), z, z, z, np.zeros((len(t), 2, 0)), np.zeros(0, int), z)
    a, q, p0, d, axis = (np.concatenate(x, axis=-1) for x in zip(*parts))
    scale = np.where(p0 > 0, np.sqrt(p0), np.sqrt(q * len(t)))
    return ProcessModel(tuple(sources), keys, a, q, p0, d, axis, scale)


def process_generator(master_seed, index, source):
    """The generator of ``source`` (a process key) for seed ``index``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        int(master_seed), spawn_key=(int(index), STREAM, PROCESS_KEYS.index(source)))))


def draw_states(model, master_seed, indices):
    """States ``s_0..s_N`` of every seed, shape (S, N + 1, ns), SI.

    Draw order within a source's stream: ``(N + 1, n_states)`` standard normals for a
    source with process noise (the first row gives ``s_0``), one row for a constant.
    """
    from scipy.signal import lfilter
    n_t = model.d.shape[0] + 1
    out = np.zeros((len(indices), n_t, model.n))
    for src in model.sources:
        idx = model.indices((src,))
        a, q, p0 = model.a[idx[0]], model.q[idx[0]], model.p0[idx[0]]
        constant = q == 0.0
        for r, i in enumerate(indices):
            g = process_generator(master_seed, i, src)
            w = g.standard_normal((1 if constant else n_t, len(idx)))
            if constant:
                out[r, :, idx] = (np.sqrt(p0) * w[0])[:, None]
                continue
            x = w * np.sqrt(q)
            x[0] = w[0] * np.sqrt(p0)
            out[r, :, idx] = lfilter([1.0], [1.0, -a], x, axis=0).T
    return out


def truth_errors(model, states):
    """The additive accelerometer error at t_1..t_N (S, N, 2), m/s^2, and the platform
    rate error over steps 1..N (S, N, 3), rad/s, of drawn states (S, N + 1, ns)."""
    S = states.shape[0]
    accel = np.einsum("kcj,skj->skc", model.d, states[:, 1:])
    rate = np.zeros((S, model.d.shape[0], 3))
    for j, ax in enumerate(model.rate_axis):
        if ax >= 0:
            rate[:, :, ax] += states[:, :-1, j]
    return accel, rate


# --- the process streams, drawn inside the compiled loop --------------------------------
#
# numpy's PCG64 (128-bit LCG, XSL-RR output) and its ziggurat ``standard_normal``
# (numpy/random/src/distributions/distributions.c), step for step, so that the compiled
# loop draws exactly the numbers ``Generator(PCG64(...)).standard_normal`` gives
# (tests/test_mismatch.py compares them) without a call through numpy per number.

_PCG_MULT_HI = np.uint64(0x2360ED051FC65DA4)
_PCG_MULT_LO = np.uint64(0x4385DF649FCCF645)
_M32 = np.uint64(0xFFFFFFFF)
_U32 = np.uint64(32)
_U58 = np.uint64(58)
_U64 = np.uint64(64)
_U11 = np.uint64(11)
_U8 = np.uint64(8)
_U1 = np.uint64(1)
_UFF = np.uint64(0xFF)
_M52 = np.uint64(0x000FFFFFFFFFFFFF)


@numba.njit(cache=True, nogil=True)
def _mulhi(a, b):
    """High 64 bits of the 128-bit product of two uint64."""
    a_lo, a_hi = a & _M32, a >> _U32
    b_lo, b_hi = b & _M32, b >> _U32
    p0, p1, p2, p3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    mid = (p0 >> _U32) + (p1 & _M32) + (p2 & _M32)
    return p3 + (p1 >> _U32) + (p2 >> _U32) + (mid >> _U32)


def _ziggurat_tables():
    """numpy's ziggurat tables (numba ships numpy's, for its own Generator support)."""
    from numba.np.random import _constants as c
    return (np.ascontiguousarray(c.ki_double, dtype=np.uint64),
            np.ascontiguousarray(c.wi_double, dtype=float),
            np.ascontiguousarray(c.fi_double, dtype=float),
            float(c.ziggurat_nor_r), float(c.ziggurat_nor_inv_r))


_ZIG_KI, _ZIG_WI, _ZIG_FI, _ZIG_R, _ZIG_INV_R = _ziggurat_tables()


@numba.njit(cache=True, nogil=True)
def _next_uint64(hi, lo, inc_hi, inc_lo):
    """numpy's ``pcg64_next64`` on the state ``(hi, lo)``, increment ``(inc_hi, inc_lo)``:
    step, then XSL-RR of the new state. Returns (output, new hi, new lo)."""
    new_lo = lo * _PCG_MULT_LO
    new_hi = _mulhi(lo, _PCG_MULT_LO) + lo * _PCG_MULT_HI + hi * _PCG_MULT_LO
    out_lo = new_lo + inc_lo
    new_hi = new_hi + inc_hi + (_U1 if out_lo < new_lo else np.uint64(0))
    v = new_hi ^ out_lo
    rot = new_hi >> _U58
    return (v >> rot) | (v << ((_U64 - rot) & np.uint64(63))), new_hi, out_lo


@numba.njit(cache=True, nogil=True)
def _next_double(hi, lo, inc_hi, inc_lo):
    r, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
    return np.float64(r >> _U11) * (1.0 / 9007199254740992.0), hi, lo


@numba.njit(cache=True, nogil=True)
def _normal_tail(hi, lo, inc_hi, inc_lo, rabs):
    """The ziggurat's tail beyond ``r`` (strip 0, rare): numpy's loop."""
    while True:
        u, hi, lo = _next_double(hi, lo, inc_hi, inc_lo)
        xx = -_ZIG_INV_R * np.log1p(-u)
        u, hi, lo = _next_double(hi, lo, inc_hi, inc_lo)
        yy = -np.log1p(-u)
        if yy + yy > xx * xx:
            if ((rabs >> _U8) & _U1) != np.uint64(0):
                return -(_ZIG_R + xx), hi, lo
            return _ZIG_R + xx, hi, lo


@numba.njit(cache=True, nogil=True)
def _normal_slow(hi, lo, inc_hi, inc_lo, idx, rabs, x):
    """numpy's ziggurat loop after its fast test failed on (idx, rabs, x)."""
    while True:
        if idx == 0:
            return _normal_tail(hi, lo, inc_hi, inc_lo, rabs)
        u, hi, lo = _next_double(hi, lo, inc_hi, inc_lo)
        if ((_ZIG_FI[idx - 1] - _ZIG_FI[idx]) * u + _ZIG_FI[idx]) < np.exp(-0.5 * x * x):
            return x, hi, lo
        r, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
        idx = np.intp(r & _UFF)
        r = r >> _U8
        rabs = (r >> _U1) & _M52
        x = np.float64(np.int64(rabs)) * _ZIG_WI[idx]
        if (r & _U1) != np.uint64(0):
            x = -x
        if rabs < _ZIG_KI[idx]:
            return x, hi, lo


@numba.njit(cache=True, nogil=True, inline="always")
def _standard_normal(hi, lo, inc_hi, inc_lo):
    """numpy's ziggurat ``random_standard_normal`` on a PCG64 state (as
    :func:`_next_uint64`): the fast test here (inlined), the rest in
    :func:`_normal_slow`. Returns (the normal, new hi, new lo)."""
    r, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
    idx = np.intp(r & _UFF)
    r = r >> _U8
    rabs = (r >> _U1) & _M52
    x = np.float64(np.int64(rabs)) * _ZIG_WI[idx]     # rabs < 2**52: exact either way
    if (r & _U1) != np.uint64(0):
        x = -x
    if rabs < _ZIG_KI[idx]:
        return x, hi, lo
    return _normal_slow(hi, lo, inc_hi, inc_lo, idx, rabs, x)


_BLOCK = 128   #: steps per block of :func:`_draw_accumulate` (its buffers stay in cache)

# how a source's states reach the errors (``_plan``): 0 the rate only (D = 0), 1 D = I,
# 2 D diagonal, 3 anything else (every term of D, and the rate)
_RATE, _UNIT, _DIAG, _GENERAL = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True)
def _draw_accumulate(pcg, offsets, a, sq, sp0, constant, kinds, dflat, axes, accel, rate):
    """Draw every seed's process streams and write their errors to ``accel`` (N, 2, S)
    and ``rate`` (N, 3, S) (seeds innermost, as the batched linear truth reads them).

    Source m of seed r draws from the PCG64 state ``pcg[r, m]`` row by row - row k: its
    states in order, as ``standard_normal((N + 1, n_states))`` would - and runs its
    recursion ``s_0 = sqrt(p0) w_0``, ``s_k = a s_{k-1} + sqrt(q) w_k`` (a constant:
    one row, ``s_k = s_0``). The errors: ``accel[k-1, :, r] = sum_m D_k s_k`` (k = 1..N)
    and ``rate[k, axis, r] = sum_m s_k`` (k = 0..N-1, the rate over the next step), the
    sources added in order to a sum that starts at zero, each source's ``D_k s_k`` summed
    over its states first - the arithmetic of adding source by source into zeroed arrays,
    so the result is bit-identical to that. ``kinds[m]`` (``_RATE`` .. ``_GENERAL``) skips
    only terms that are exactly ``0 * s`` (adding them changes no sum) or ``1 * s``.

    The steps run in blocks of :data:`_BLOCK`: per block, each stream of each seed draws
    its normals in one tight loop into a (block, ns, S) buffer, then the recursions and
    sums run over the block with the seeds innermost (vector loops); the streams' states
    carry from block to block.
    """
    S, n_src = pcg.shape[0], pcg.shape[1]
    n_steps = accel.shape[0]
    ns = offsets[n_src]
    d = dflat.reshape((n_steps, 2, ns))
    hi = np.empty((S, n_src), dtype=np.uint64)
    lo = np.empty((S, n_src), dtype=np.uint64)
    x = np.empty((ns, S))
    buf = np.empty((_BLOCK, ns, S))
    s0 = np.empty(S); s1 = np.empty(S); acc = np.empty(S); g = np.empty((3, S))
    for r in range(S):
        for i in range(3):
            g[i, r] = 0.0
        for m in range(n_src):
            h, lw, ih, il = pcg[r, m, 0], pcg[r, m, 1], pcg[r, m, 2], pcg[r, m, 3]
            for j in range(offsets[m], offsets[m + 1]):
                w, h, lw = _standard_normal(h, lw, ih, il)
                x[j, r] = w * sp0[m]
                if axes[j] >= 0:
                    g[axes[j], r] += x[j, r]
            hi[r, m], lo[r, m] = h, lw
        if n_steps > 0:
            rate[0, 0, r], rate[0, 1, r], rate[0, 2, r] = g[0, r], g[1, r], g[2, r]
    for k0 in range(1, n_steps + 1, _BLOCK):
        rows = min(_BLOCK, n_steps + 1 - k0)
        for r in range(S):
            for m in range(n_src):
                if not constant[m]:
                    j0, n = offsets[m], offsets[m + 1] - offsets[m]
                    h, lw, ih, il = hi[r, m], lo[r, m], pcg[r, m, 2], pcg[r, m, 3]
                    for i in range(rows):
                        for j in range(j0, j0 + n):
                            w, h, lw = _standard_normal(h, lw, ih, il)
                            buf[i, j, r] = w
                    hi[r, m], lo[r, m] = h, lw
        for i in range(rows):
            k = k0 + i
            for r in range(S):
                s0[r] = 0.0; s1[r] = 0.0; g[0, r] = 0.0; g[1, r] = 0.0; g[2, r] = 0.0
            for m in range(n_src):
                j0, j1 = offsets[m], offsets[m + 1]
                if not constant[m]:
                    am, sqm = a[m], sq[m]
                    for j in range(j0, j1):
                        for r in range(S):
                            x[j, r] = buf[i, j, r] * sqm + am * x[j, r]
                kind = kinds[m]
                if kind == _UNIT:
                    for r in range(S):
                        s0[r] += x[j0, r]
                        s1[r] += x[j0 + 1, r]
                elif kind == _DIAG:
                    c0, c1 = d[k - 1, 0, j0], d[k - 1, 1, j0 + 1]
                    for r in range(S):
                        s0[r] += c0 * x[j0, r]
                        s1[r] += c1 * x[j0 + 1, r]
                elif kind == _GENERAL:
                    for c in range(2):
                        for r in range(S):
                            acc[r] = 0.0
                        for j in range(j0, j1):
                            dc = d[k - 1, c, j]
                            for r in range(S):
                                acc[r] += dc * x[j, r]
                        if c == 0:
                            for r in range(S):
                                s0[r] += acc[r]
                        else:
                            for r in range(S):
                                s1[r] += acc[r]
                if kind == _RATE or kind == _GENERAL:
                    for j in range(j0, j1):
                        ax = axes[j]
                        if ax >= 0:
                            for r in range(S):
                                g[ax, r] += x[j, r]
            for r in range(S):
                accel[k - 1, 0, r] = s0[r]
                accel[k - 1, 1, r] = s1[r]
            if k < n_steps:
                for c in range(3):
                    for r in range(S):
                        rate[k, c, r] = g[c, r]


def _kind(d, axes):
    """The :func:`_draw_accumulate` kind of one source: its D (N, 2, n), rate axes (n,)."""
    zero, one = np.all(d == 0.0, axis=0), np.all(d == 1.0, axis=0)
    diag = np.eye(2, dtype=bool)
    if np.all(zero):
        return _RATE
    if d.shape[2] == 2 and np.all(axes < 0):
        if np.all(one[diag]) and np.all(zero[~diag]):
            return _UNIT
        if np.all(zero[~diag]):
            return _DIAG
    return _GENERAL


# numpy's SeedSequence (numpy/random/bit_generator.pyx: pool of 4 uint32, hashmix, mix,
# generate_state) and PCG64's seeding from it (pcg64_set_seed, pcg_setseq_128_srandom_r)
_SS_INIT_A, _SS_MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
_SS_INIT_B, _SS_MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
_SS_MIX_L, _SS_MIX_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
_SS_SHIFT = np.uint64(16)
_SS_POOL = 4


@numba.njit(cache=True, nogil=True, inline="always")
def _hashmix(value, h):
    """numpy's ``hashmix`` (uint32 arithmetic, carried in uint64 and masked: numba widens
    small integers). Returns (value, new hash constant)."""
    value = (value ^ h) & _M32
    h = (h * _SS_MULT_A) & _M32
    value = (value * h) & _M32
    return value ^ (value >> _SS_SHIFT), h


@numba.njit(cache=True, nogil=True, inline="always")
def _mix(x, y):
    res = (_SS_MIX_L * x - _SS_MIX_R * y) & _M32
    return res ^ (res >> _SS_SHIFT)


@numba.njit(cache=True, nogil=True)
def _seed_sequence_state(entropy, n_entropy, out):
    """``out`` (uint64 holding uint32 values, even length) = ``SeedSequence`` of the
    assembled entropy words ``entropy[:n_entropy]`` ``.generate_state(len(out),
    np.uint32)``."""
    pool = np.empty(_SS_POOL, dtype=np.uint64)
    h = _SS_INIT_A
    for i in range(_SS_POOL):
        pool[i], h = _hashmix(entropy[i] if i < n_entropy else np.uint64(0), h)
    for i_src in range(_SS_POOL):
        for i_dst in range(_SS_POOL):
            if i_src != i_dst:
                v, h = _hashmix(pool[i_src], h)
                pool[i_dst] = _mix(pool[i_dst], v)
    for i_src in range(_SS_POOL, n_entropy):
        for i_dst in range(_SS_POOL):
            v, h = _hashmix(entropy[i_src], h)
            pool[i_dst] = _mix(pool[i_dst], v)
    h = _SS_INIT_B
    for i in range(out.shape[0]):
        v = (pool[i % _SS_POOL] ^ h) & _M32
        h = (h * _SS_MULT_B) & _M32
        v = (v * h) & _M32
        out[i] = v ^ (v >> _SS_SHIFT)


@numba.njit(cache=True, nogil=True)
def _pcg_states_kernel(run_words, index_words, n_index_words, keys, out):
    """``out[r, m]`` = the PCG64 state (hi, lo, inc hi, inc lo) of
    ``PCG64(SeedSequence(master, spawn_key=(index_r, STREAM, keys[m])))``, from the
    master seed's uint32 words ``run_words`` and each index's (``index_words[r,
    :n_index_words[r]]``)."""
    n_run = run_words.shape[0]
    ent = np.zeros(max(n_run, _SS_POOL) + index_words.shape[1] + 2, dtype=np.uint64)
    words = np.empty(8, dtype=np.uint64)
    for r in range(out.shape[0]):
        for m in range(out.shape[1]):
            n = 0
            for i in range(n_run):
                ent[n] = np.uint64(run_words[i])
                n += 1
            while n < _SS_POOL:                    # spawn key given: run entropy padded
                ent[n] = np.uint64(0)
                n += 1
            for i in range(n_index_words[r]):
                ent[n] = np.uint64(index_words[r, i])
                n += 1
            ent[n] = np.uint64(STREAM)
            ent[n + 1] = np.uint64(keys[m])
            _seed_sequence_state(ent, n + 2, words)
            v = np.empty(4, dtype=np.uint64)      # generate_state(4, uint64): word pairs
            for i in range(4):
                v[i] = words[2 * i] | (words[2 * i + 1] << _U32)
            # pcg_setseq_128_srandom_r(initstate = (v0, v1), initseq = (v2, v3))
            inc_hi = (v[2] << _U1) | (v[3] >> np.uint64(63))
            inc_lo = (v[3] << _U1) | _U1
            _, hi, lo = _next_uint64(np.uint64(0), np.uint64(0), inc_hi, inc_lo)
            lo2 = lo + v[1]
            hi = hi + v[0] + (_U1 if lo2 < lo else np.uint64(0))
            _, hi, lo = _next_uint64(hi, lo2, inc_hi, inc_lo)
            out[r, m, 0], out[r, m, 1], out[r, m, 2], out[r, m, 3] = hi, lo, inc_hi, inc_lo


def _uint32_words(n):
    """numpy's ``_int_to_uint32_array``: a non-negative int as little-endian uint32
    words (0: one zero word)."""
    n = int(n)
    if n < 0:
        raise ValueError("seed entropy must be non-negative")
    words = [0] if n == 0 else []
    while n > 0:
        words.append(n & 0xFFFFFFFF)
        n >>= 32
    return words


def _pcg_states(master_seed, indices, sources):
    """Initial PCG64 states of the process streams, (S, n_sources, 4) uint64: state hi,
    lo, increment hi, lo - those :func:`process_generator` seeds (numpy's SeedSequence
    and PCG64 seeding, compiled; tests/test_mismatch.py compares them)."""
    idx = [_uint32_words(i) for i in indices]
    width = max((len(w) for w in idx), default=1)
    index_words = np.zeros((len(idx), width), dtype=np.uint32)
    for r, w in enumerate(idx):
        index_words[r, :len(w)] = w
    out = np.empty((len(idx), len(sources), 4), dtype=np.uint64)
    _pcg_states_kernel(np.array(_uint32_words(master_seed), dtype=np.uint32), index_words,
                       np.array([len(w) for w in idx], dtype=np.intp),
                       np.array([PROCESS_KEYS.index(s) for s in sources], dtype=np.intp), out)
    return out


def _pcg_states_numpy(master_seed, indices, sources):
    """:func:`_pcg_states` by numpy's own objects (the reference)."""
    out = np.empty((len(indices), len(sources), 4), dtype=np.uint64)
    mask = (1 << 64) - 1
    for r, i in enumerate(indices):
        for m, src in enumerate(sources):
            s = process_generator(master_seed, i, src).bit_generator.state["state"]
            out[r, m] = (s["state"] >> 64, s["state"] & mask, s["inc"] >> 64, s["inc"] & mask)
    return out


_PLANS = {}


def _plan(model):
    """Per-source arrays of ``model`` for :func:`_draw_accumulate` (cached per model)."""
    hit = _PLANS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    srcs = model.sources
    idx = [model.indices((s,)) for s in srcs]
    offsets = np.cumsum([0] + [len(i) for i in idx]).astype(np.intp)
    first = np.array([i[0] for i in idx], dtype=int)
    a, q, p0 = model.a[first], model.q[first], model.p0[first]
    order = np.concatenate(idx)
    d = model.d[:, :, order]
    axes = np.ascontiguousarray(model.rate_axis[order]).astype(np.intp)
    kinds = np.array([_kind(d[:, :, offsets[m]:offsets[m + 1]], axes[offsets[m]:offsets[m + 1]])
                      for m in range(len(srcs))], dtype=np.intp)
    plan = (offsets, np.ascontiguousarray(a, dtype=float), np.sqrt(q), np.sqrt(p0),
            q == 0.0, kinds, np.ascontiguousarray(d).ravel(), axes)
    _PLANS.clear()
    _PLANS[id(model)] = (model, plan)
    return plan


def draw_truth_errors(model, master_seed, indices):
    """The additive accelerometer error at t_1..t_N (S, N, 2), m/s^2, and the platform
    rate error over steps 1..N (S, N, 3), rad/s, of the seeds ``indices`` (the same as
    :func:`truth_errors` of :func:`draw_states` to the last bit, drawn and summed in one
    compiled loop that releases the GIL and keeps neither the states nor the normals);
    ``(None, None)`` without processes, and None for a kind (accelerometer or rate) no
    active process has. The arrays are views of (N, k, S) ones, seeds innermost, which
    :func:`mcstudy.sim.truth.simulate_linear` takes without a copy."""
    if model.n == 0:
        return None, None
    n = model.d.shape[0]
    offsets, a, sq, sp0, constant, kinds, dflat, axes = _plan(model)
    has_rate = bool(np.any(axes >= 0))
    has_accel = bool(np.any(kinds != _RATE))
    accel = np.empty((n, 2, len(indices)))        # seeds innermost; returned as (S, N, k)
    rate = np.empty((n, 3, len(indices)))
    _draw_accumulate(_pcg_states(master_seed, indices, model.sources), offsets, a, sq, sp0,
                     constant, kinds, dflat, axes, accel, rate)
    accel, rate = accel.transpose(2, 0, 1), rate.transpose(2, 0, 1)
    return (accel if has_accel else None), (rate if has_rate else None)


_MODELS = {}


def scenario_processes(scenario):
    """The :class:`ProcessModel` of a scenario's ``[truth]`` (cached per process)."""
    hit = _MODELS.get(scenario.hash)      # (thread-safe: the value is returned)
    if hit is None:
        hit = process_model(scenario.truth, scenario.site, scenario.program,
                            scenario.sensors.step_s)
        _MODELS.clear()
        _MODELS[scenario.hash] = hit
    return hit
