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
linear control case matches to sampling error. Each source's declaration
(:data:`mcstudy.config.mismatch.REGISTRY`) names its process and its coupling:

============  ===========  ============  ==========
process       a            q             p0
============  ===========  ============  ==========
gauss_markov  exp(-h/tau)  sd^2(1-a^2)   sd^2
random_walk   1            c^2 h         0
white         0            c^2 / h       c^2 / h
constant      1            0             sd^2
============  ===========  ============  ==========

(``sd`` or ``c`` the level, ``tau`` the source's first shape parameter, ``h`` the step)
and ``D_k``: ``bias`` I, ``trend`` t_k I, ``quadratic`` diag(f_y^2), ``tilt`` the tilt
map below, ``sway`` the tilt map times cos and sin of ``2 pi t_k / T`` (``T`` its first
shape parameter), ``rate`` 0 (state j adds to the rate of gyro axis j).

A base tilt ``eps`` (east, north, rad) tilts the platform from the local vertical as the
filter does not know: ``z_k += ([f_y x] L_k)[:2, :2] eps`` (first order in ``eps``).
In the nonlinear truth the accelerometer-like terms are the same additive arrays (so the
quadratic scale factor there is evaluated at the commanded specific force ``f_y``, not
at the real ``f_z``: a relative error of order beta in a term of order ``k g^2``) and
the gyro-like ones add to the platform rate exactly.

Randomness: source ``j`` (its place in :data:`mcstudy.config.mismatch.PROCESS_KEYS`) of
seed ``i`` draws from ``SeedSequence(master_seed, spawn_key=(i, STREAM, j))``, a stream of
its own: the parameter and noise stream of the seed (:mod:`mcstudy.sim.rng`) is untouched,
and switching one source on or off does not change the others' draws. The numbers are
that generator's ``standard_normal`` ones, drawn in compiled code (numba's support for
numpy's ``Generator``) as the recursion needs them.
"""

from dataclasses import dataclass

import numba
import numpy as np

from mcstudy.config import mismatch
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


def _recursion(process, level, h, tau):
    """(a, q, p0) of a source's states: its :attr:`~mcstudy.config.mismatch.Source.process`
    at SI ``level``, step ``h`` (s) and correlation time ``tau`` (s, Gauss-Markov only)."""
    if process == "gauss_markov":
        return np.exp(-h / tau), level ** 2 * -np.expm1(-2.0 * h / tau), level ** 2
    if process == "random_walk":
        return 1.0, level ** 2 * h, 0.0
    if process == "white":
        q = level ** 2 / h
        return 0.0, q, q
    if process == "constant":                 # a per-seed draw: trend, nonlinearity, sway
        return 1.0, 0.0, level ** 2
    raise ValueError(f"unknown process {process!r}")


def _coupling(src, truth, t, f_y, tilt_map):
    """(d (N, 2, n), rate_axis (n,)) of a source: its
    :attr:`~mcstudy.config.mismatch.Source.coupling`."""
    n, how = src.n_states, src.coupling
    d = np.zeros((len(t), 2, n))
    axis = -np.ones(n, dtype=int)
    if how in ("bias", "trend", "quadratic"):
        for c in range(2):
            d[:, c, c] = t if how == "trend" else f_y[:, c] ** 2 if how == "quadratic" else 1.0
    elif how == "rate":
        axis = np.arange(n)
    elif how == "tilt":
        d[:] = tilt_map
    elif how == "sway":
        w = 2.0 * np.pi * t / getattr(truth, src.shapes[0].key)
        for ax in range(2):
            d[:, :, 2 * ax] = tilt_map[:, :, ax] * np.cos(w)[:, None]
            d[:, :, 2 * ax + 1] = tilt_map[:, :, ax] * np.sin(w)[:, None]
    else:
        raise ValueError(f"unknown coupling {how!r}")
    return d, axis


def _source_states(key, truth, h, t, f_y, tilt_map):
    """(a, q, p0, d (N, 2, n), rate_axis) of one source, from its
    :class:`~mcstudy.config.mismatch.Source` declaration."""
    src = mismatch.source(key)
    tau = getattr(truth, src.shapes[0].key) if src.process == "gauss_markov" else None
    a, q, p0 = _recursion(src.process, truth.level_si(key), h, tau)
    d, axis = _coupling(src, truth, t, f_y, tilt_map)
    n = src.n_states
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
        k for k in mismatch.PROCESS_KEYS if k in sources and truth.level_si(k) > 0.0)
    t = step_times(program, step_s)[1:]
    L, _, f_y = commanded(program, site, t)
    tilt_map = (skew(f_y) @ L)[:, :2, :2]              # (N, 2 accelerometers, 2 axes)
    parts = [_source_states(k, truth, float(step_s), t, f_y, tilt_map) for k in sources]
    keys = tuple(k for k in sources for _ in range(mismatch.source(k).n_states))
    if not parts:
        z = np.zeros(0)
        return ProcessModel((), (), z, z, z, np.zeros((len(t), 2, 0)), np.zeros(0, int), z)
    a, q, p0, d, axis = (np.concatenate(x, axis=-1) for x in zip(*parts))
    scale = np.where(p0 > 0, np.sqrt(p0), np.sqrt(q * len(t)))
    return ProcessModel(tuple(sources), keys, a, q, p0, d, axis, scale)


def process_generator(master_seed, index, source):
    """The generator of ``source`` (a process key) for seed ``index``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        int(master_seed), spawn_key=(int(index), STREAM, mismatch.PROCESS_KEYS.index(source)))))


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


# --- the process streams, drawn by numpy's Generator inside the compiled loop -----------
#
# numba compiles the methods of numpy's Generator: ``gen.standard_normal()`` in compiled
# code runs numpy's ziggurat on the generator's own bit generator (numpy's PCG64, called
# through its ctypes interface), so the loop draws exactly the numbers the generator
# gives in Python (tests/test_mismatch.py compares them), one at a time as the recursion
# needs them: neither the normals nor the states are kept.

# how a source's states reach the errors (``_plan``): 0 the rate only (D = 0), 1 D = I,
# 2 D diagonal, 3 anything else (every term of D, and the rate)
_RATE, _UNIT, _DIAG, _GENERAL = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True)
def _add_source(gen, a, sq, sp0, constant, kind, d, axes, accel, rate):
    """Draw one source's stream for one seed and add its errors to that seed's
    ``accel`` (N, 2) and ``rate`` (N, 3).

    ``gen`` (a :class:`numpy.random.Generator`) draws row by row - row k: the source's
    states in order, as ``gen.standard_normal((N + 1, n_states))`` would - and the
    recursion runs ``s_0 = sp0 w_0``, ``s_k = a s_{k-1} + sq w_k`` (``sq`` = sqrt(q),
    ``sp0`` = sqrt(p0); a ``constant``: one row, ``s_k = s_0``). The errors:
    ``accel[k-1] += D_k s_k`` for k = 1..N (``d`` is D, (N, 2, n_states), each row's
    terms summed over the states first) and ``rate[k, axes[j]] += s_k[j]`` for k =
    0..N-1 (the rate over the next step; ``axes[j]`` -1: none). Called source after
    source on zeroed arrays, this is the arithmetic of adding the sources' errors in
    order into zeroed arrays, to the bit. ``kind`` (``_RATE`` .. ``_GENERAL``) skips
    only terms that are exactly ``0 * s`` (adding them changes no sum) or ``1 * s``.
    """
    n_steps, n = accel.shape[0], axes.shape[0]
    x = np.empty(n)
    for j in range(n):
        x[j] = gen.standard_normal() * sp0
        if axes[j] >= 0 and n_steps > 0:
            rate[0, axes[j]] += x[j]
    if constant and kind == _DIAG:            # (trend, nonlinearity): no draws in the loop
        x0, x1 = x[0], x[1]
        for i in range(n_steps):
            accel[i, 0] += d[i, 0, 0] * x0
            accel[i, 1] += d[i, 1, 1] * x1
        return
    for i in range(n_steps):                   # step k = i + 1
        if not constant:
            for j in range(n):
                x[j] = gen.standard_normal() * sq + a * x[j]
        if kind == _UNIT:
            accel[i, 0] += x[0]
            accel[i, 1] += x[1]
        elif kind == _DIAG:
            accel[i, 0] += d[i, 0, 0] * x[0]
            accel[i, 1] += d[i, 1, 1] * x[1]
        elif kind == _GENERAL:
            for c in range(2):
                acc = 0.0
                for j in range(n):
                    acc += d[i, c, j] * x[j]
                accel[i, c] += acc
        if (kind == _RATE or kind == _GENERAL) and i + 1 < n_steps:
            for j in range(n):
                if axes[j] >= 0:
                    rate[i + 1, axes[j]] += x[j]


def _kind(d, axes):
    """The :func:`_add_source` kind of one source: its D (N, 2, n), rate axes (n,)."""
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


_PLANS = {}


def _plan(model):
    """Per source of ``model``, the arguments of :func:`_add_source` after the generator
    and before the seed's arrays (cached per model)."""
    hit = _PLANS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    plan = []
    for src in model.sources:
        idx = model.indices((src,))
        d = np.ascontiguousarray(model.d[:, :, idx], dtype=float)
        axes = np.ascontiguousarray(model.rate_axis[idx], dtype=np.intp)
        q = float(model.q[idx[0]])
        plan.append((src, (float(model.a[idx[0]]), float(np.sqrt(q)),
                           float(np.sqrt(model.p0[idx[0]])), q == 0.0, _kind(d, axes), d,
                           axes)))
    plan = tuple(plan)
    _PLANS.clear()
    _PLANS[id(model)] = (model, plan)
    return plan


def draw_truth_errors(model, master_seed, indices):
    """The additive accelerometer error at t_1..t_N (S, N, 2), m/s^2, and the platform
    rate error over steps 1..N (S, N, 3), rad/s, of the seeds ``indices`` (the same as
    :func:`truth_errors` of :func:`draw_states` to the last bit: each stream is drawn and
    summed in a compiled loop that releases the GIL and keeps neither the states nor the
    normals); ``(None, None)`` without processes, and None for a kind (accelerometer or
    rate) no active process has. The arrays are views of (N, k, S) ones, seeds
    innermost, which :func:`mcstudy.sim.truth.simulate_linear` takes without a copy."""
    if model.n == 0:
        return None, None
    n = model.d.shape[0]
    plan = _plan(model)
    has_rate = any(bool(np.any(p[6] >= 0)) for _, p in plan)
    has_accel = any(p[4] != _RATE for _, p in plan)
    accel = np.empty((n, 2, len(indices)))        # seeds innermost; returned as (S, N, k)
    rate = np.empty((n, 3, len(indices)))
    seed_accel, seed_rate = np.empty((n, 2)), np.empty((n, 3))
    for r, i in enumerate(indices):
        seed_accel[:] = 0.0
        seed_rate[:] = 0.0
        for src, args in plan:
            _add_source(process_generator(master_seed, i, src), *args, seed_accel, seed_rate)
        accel[:, :, r] = seed_accel
        rate[:, :, r] = seed_rate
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
