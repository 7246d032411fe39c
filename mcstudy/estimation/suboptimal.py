"""Suboptimal-filter covariance analysis: what the paper's filter claims against what its
error really is when the truth has processes the filter does not model.

The truth is the linear model plus the processes of :mod:`mcstudy.sim.processes`
(``s_k = a s_{k-1} + w_k``; accelerometer-like ``z_k += D_k s_k``, gyro-like
``beta_k += B_u,k s_{k-1}``) and white noise of the truth's level. The filter has its own
state: the 23 parameters, plus the states of the sources it *estimates* (augmented,
updated) and of those it *considers* (Schmidt-Kalman: propagated and correlated, but
with their gain rows set to zero), with the same process models and the ``[sensors]``
noise. Its gains ``K_k`` come from its own covariance pass. Sources it *ignores* stay in
the truth only.

The error ``e = x_hat - x`` of the filter's states and the ignored states ``s_i`` obey
(Gelb, "Applied Optimal Estimation", sec. 7.2; Maybeck vol. 1, ch. 6)::

    e_k^- = Phi_f e_{k-1} - w_f,k - B_i s_i,k-1        s_i,k = a_i s_i,k-1 + w_i,k
    e_k   = (I - K_k H_f) e_k^- + K_k D_i s_i,k + K_k v_k

a linear system driven by the true noises, whose joint covariance is propagated with the
filter's own gains (a Joseph update of ``[e; s_i]`` with measurement matrix
``[H_f, -D_i]``, gain ``[K; 0]`` and the truth's noise variance). Its ``e`` block is the
real error covariance ``P_true``; the filter's own is ``P_filter``. Per parameter,
``optimism = true_sd / posterior_sd``; the expected NEES of the 23 parameters is
``trace(P_filter^-1 P_true)``. With nothing ignored and the truth's noise the filter's,
``P_true = P_filter`` (a consider filter is exact for its considered sources). Without
``[truth]`` the result is the plain pass (:func:`mcstudy.estimation.covariance.analyze`)
and ``true_sd`` is its ``posterior_sd``, the same array.

Everything runs in normalized coordinates: parameters over their prior sigma, process
states over their ``ProcessModel.scale``.
"""

from dataclasses import dataclass

import numba
import numpy as np

from mcstudy.config import mismatch
from mcstudy.estimation.covariance import (
    CovarianceResult,
    analyze,
    analyze_model,
    normalized_model,
)
from mcstudy.estimation.kalman import NumericalHealthError, _joseph_pass
from mcstudy.model.errormodel import LAYOUT, N_DYN
from mcstudy.model.program import max_tilt_rad
from mcstudy.sim.processes import process_model

N = LAYOUT.n




@dataclass(frozen=True)
class StateModel:
    """A normalized model for :func:`run_pass`: rows (N, 3, n), diag, q, h (N, 2, n),
    initial covariance p0 (n, n), gain mask (n,)."""

    rows: np.ndarray
    diag: np.ndarray
    q: np.ndarray
    h: np.ndarray
    p0: np.ndarray
    mask: np.ndarray

    @property
    def n(self):
        return self.p0.shape[0]


@numba.njit(cache=True, nogil=True)
def _given_gain_pass(rows, diag, q, h, r, P, given, fcols, n_fcols, hcols, n_hcols, gained,
                     gains, variances, keep, p_grid, worst):
    """The Joseph pass of :func:`mcstudy.estimation.kalman._joseph_pass` with the gains
    ``given`` instead of the optimal ones, over the model's structure: the products run
    over the columns of ``rows`` (``fcols[a, :n_fcols[a]]``) and of ``h``
    (``hcols[c, :n_hcols[c]]``) that are nonzero at some step, the rows of states whose
    gain is zero at every step (``gained[i]`` False: ignored and considered states) skip
    the ``K pht'`` terms, and the loops run with contiguous inner loops (vectorized).
    Every skipped term is an exact ``0 * x`` and each sum keeps its terms' order, so the
    covariances are those of the pass over the full matrices, each sum in column order,
    to the last bit (up to the sign of an exact zero)."""
    n_steps, p_dyn, n = rows.shape
    m = h.shape[1]
    top = np.empty((p_dyn, n))
    pht = np.empty((n, m))
    phtT = np.empty((m, n))
    KT = np.empty((m, n))
    mhT = np.empty((m, n))
    a1 = np.empty(n)
    a2 = np.empty(n)
    M = np.empty((n, n))
    mh = np.empty((n, m))
    paa = np.empty((p_dyn, p_dyn))
    g = 0
    for i in range(n):
        variances[0, i] = P[i, i]
    for k in range(n_steps):
        F = rows[k]
        for a in range(p_dyn):               # the same sums, each over c in order
            for j in range(n):
                top[a, j] = 0.0
            for t in range(n_fcols[a]):
                c = fcols[a, t]
                f = F[a, c]
                for j in range(n):
                    top[a, j] += f * P[c, j]
        for a in range(p_dyn):
            for b in range(p_dyn):
                acc = 0.0
                for t in range(n_fcols[b]):
                    c = fcols[b, t]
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
        K = given[k]
        for i in range(n):
            for c in range(m):
                acc = 0.0
                for t in range(n_hcols[c]):
                    j = hcols[c, t]
                    acc += P[i, j] * H[c, j]
                pht[i, c] = acc
        for c in range(m):
            for j in range(n):
                phtT[c, j] = pht[j, c]
        for i in range(n):
            for j in range(n):
                M[i, j] = P[i, j]
            if gained[i]:
                for c in range(m):
                    kc = K[i, c]
                    for j in range(n):
                        M[i, j] -= kc * phtT[c, j]
        for i in range(n):
            for c in range(m):
                acc = 0.0
                for t in range(n_hcols[c]):
                    j = hcols[c, t]
                    acc += M[i, j] * H[c, j]
                mh[i, c] = acc
        for c in range(m):
            for j in range(n):
                KT[c, j] = K[j, c]
                mhT[c, j] = mh[j, c]
        for i in range(n):                   # the generic pass's sums, vectorized over j
            for j in range(i + 1):
                a1[j] = M[i, j]
                a2[j] = M[j, i]
            for c in range(m):
                kic, mic, rc = K[i, c], mh[i, c], r[c]
                for j in range(i + 1):
                    kk = kic * KT[c, j] * rc
                    a1[j] += kk - mic * KT[c, j]
                    a2[j] += kk - mhT[c, j] * kic
            for j in range(i + 1):
                v = 0.5 * (a1[j] + a2[j])
                worst[0] = max(worst[0], abs(a1[j] - a2[j]))
                P[i, j] = v
                P[j, i] = v
        for i in range(n):
            variances[k + 1, i] = P[i, i]
            for c in range(m):
                gains[k, i, c] = K[i, c]
        if keep[k]:
            p_grid[g] = P
            g += 1


def _nonzero_columns(a):
    """Per row of ``a`` (N, rows, n): the columns nonzero at some step, padded, and
    their counts."""
    nz = np.any(a != 0.0, axis=0)
    cols = np.zeros((nz.shape[0], max(1, int(nz.sum(axis=1).max(initial=0)))), dtype=np.intp)
    counts = np.zeros(nz.shape[0], dtype=np.intp)
    for a_, row in enumerate(nz):
        idx = np.flatnonzero(row)
        cols[a_, :len(idx)] = idx
        counts[a_] = len(idx)
    return cols, counts


def run_pass(sm, r, given=None, grid_steps=None):
    """Covariance pass of a :class:`StateModel`: ``(P_final, variances, gains)``, and
    the covariances after the updates of ``grid_steps`` (1..N) when they are given."""
    n_steps = sm.rows.shape[0]
    P = np.array(sm.p0, dtype=float)
    variances = np.empty((n_steps + 1, sm.n))
    gains = np.empty((n_steps, sm.n, 2))
    keep = np.zeros(n_steps, dtype=np.bool_)
    steps = np.unique(np.asarray([] if grid_steps is None else grid_steps, dtype=int))
    keep[steps - 1] = True
    p_grid = np.empty((len(steps), sm.n, sm.n))
    rows, h = np.ascontiguousarray(sm.rows), np.ascontiguousarray(sm.h)
    if given is None:
        _joseph_pass(rows, sm.diag, sm.q, h, np.asarray(r, dtype=float), P, sm.mask, gains,
                     variances, keep, p_grid, np.zeros(1))
    else:                                  # the filter's gains given: exploit the structure
        given = np.ascontiguousarray(given, dtype=float)
        fcols, n_fcols = _nonzero_columns(rows)
        hcols, n_hcols = _nonzero_columns(h)
        _given_gain_pass(rows, np.asarray(sm.diag, dtype=float), np.asarray(sm.q, dtype=float),
                         h, np.asarray(r, dtype=float), P, given, fcols, n_fcols, hcols,
                         n_hcols, np.any(given != 0.0, axis=(0, 2)), gains, variances, keep,
                         p_grid, np.zeros(1))
    if not np.all(np.isfinite(P)):
        raise NumericalHealthError("suboptimal covariance pass became non-finite")
    if grid_steps is not None:
        return P, variances, gains, p_grid
    return P, variances, gains


def _process_columns(model, procs, sign=1.0):
    """Normalized beta-row and measurement columns of process states, and their diag,
    q and initial variances."""
    n_steps = model.phi_dyn.shape[0]
    sd_b = model.prior_sd[:N_DYN]
    rows = np.zeros((n_steps, N_DYN, procs.n))
    for j, ax in enumerate(procs.rate_axis):
        if ax >= 0:
            rows[:, :, j] = sign * model.disc.b_u[:, :, ax] * procs.scale[j] / sd_b[None, :]
    h = sign * procs.d * procs.scale[None, None, :]
    return rows, h, procs.a.copy(), procs.q / procs.scale ** 2, procs.p0 / procs.scale ** 2


def filter_model(model, procs_est, procs_con):
    """The filter's :class:`StateModel`: 23 parameters, estimated states, considered
    states (in that order)."""
    n_steps = model.phi_dyn.shape[0]
    parts = [_process_columns(model, p) for p in (procs_est, procs_con)]
    if procs_est.n + procs_con.n == 0:      # the paper's filter: its arrays, not copies
        rows, h = model.phi_dyn, model.h
    else:
        rows = np.concatenate([model.phi_dyn] + [p[0] for p in parts], axis=2)
        h = np.concatenate([model.h] + [p[1] for p in parts], axis=2)
    diag = np.concatenate([np.ones(N)] + [p[2] for p in parts])
    q = np.concatenate([np.zeros(N)] + [p[3] for p in parts])
    p0 = np.diag(np.concatenate([np.ones(N)] + [p[4] for p in parts]))
    mask = np.concatenate([np.ones(N + procs_est.n), np.zeros(procs_con.n)])
    assert rows.shape == (n_steps, N_DYN, len(diag))
    return StateModel(rows, diag, q, h, p0, mask)


def joint_model(model, fm, procs_ign, p0_filter=None):
    """The :class:`StateModel` of ``[filter error; ignored states]`` (see the module)."""
    rows_i, h_i, a_i, q_i, p0_i = _process_columns(model, procs_ign, sign=-1.0)
    n_f = fm.n
    rows = np.concatenate([fm.rows, rows_i], axis=2)
    h = np.concatenate([fm.h, h_i], axis=2)
    p0 = np.zeros((n_f + procs_ign.n,) * 2)
    p0[:n_f, :n_f] = fm.p0 if p0_filter is None else p0_filter
    p0[n_f:, n_f:] = np.diag(p0_i)
    return StateModel(rows, np.concatenate([fm.diag, a_i]), np.concatenate([fm.q, q_i]), h,
                      p0, np.zeros(n_f + procs_ign.n))


@dataclass(frozen=True)
class MismatchResult:
    """The filter's claim and the truth, per parameter (SI).

    Attributes
    ----------
    covariance : CovarianceResult
        The filter's own covariance analysis (its 23 parameters).
    p_true : ndarray, shape (23, 23)
        Real covariance of the filter's error at the end, SI.
    true_sd_history : ndarray, shape (N + 1, 23)
        Real error sd of each parameter at t_0 and after each update, SI.
    roles : dict
        Source key -> "ignore", "consider" or "estimate" (active sources only).
    truth_noise_ratio : float
        The truth's noise sd over the filter's.
    """

    covariance: CovarianceResult
    p_true: np.ndarray
    true_sd_history: np.ndarray
    roles: dict
    truth_noise_ratio: float = 1.0

    @property
    def posterior_sd(self):
        return self.covariance.posterior_sd

    @property
    def true_sd(self):
        """Real error sd at the end, SI, shape (23,)."""
        return self.true_sd_history[-1]

    @property
    def optimism(self):
        """``true_sd / posterior_sd`` per parameter (1: honest; > 1: the sigma lies)."""
        return self.true_sd / self.posterior_sd

    @property
    def expected_anees(self):
        """Expected NEES of the 23 parameters, ``trace(P_filter^-1 P_true)`` (exactly 23
        when the truth is the filter's model)."""
        if self.p_true is self.covariance.p_final:
            return float(N)
        return expected_nees(self.covariance.p_final, self.p_true, self.covariance.prior_sd)


def expected_nees(p_filter, p_true, scale):
    """``trace(P_filter^-1 P_true)`` (computed in coordinates divided by ``scale``)."""
    s = np.outer(scale, scale)
    return float(np.trace(np.linalg.solve(p_filter / s, p_true / s)))


def _result_from(model, program, var, p_final, gains):
    sd = model.prior_sd
    ratio = np.sqrt(np.maximum(var[:, :N], 0.0))
    pf = p_final[:N, :N]
    return CovarianceResult(
        times_s=model.disc.times_s, prior_sd=sd, sd_history=ratio * sd,
        p_final=pf * np.outer(sd, sd), ratio_history=ratio, gains_normalized=gains[:, :N],
        segment_boundaries_s=program.boundaries_s, max_tilt_rad=max_tilt_rad(program),
        min_eigenvalue=float(np.linalg.eigvalsh(p_final)[0]), max_asymmetry=0.0)


def analyze_mismatch(scenario, truth=None, filt=None, covariance=None, model=None):
    """Suboptimal-filter covariance analysis of a scenario.

    Parameters
    ----------
    scenario : mcstudy.config.scenario.Scenario
    truth, filt : TruthConfig, FilterConfig, optional
        Override the scenario's ``[truth]`` and ``[filter]``.
    covariance : CovarianceResult, optional
        The scenario's plain covariance analysis when the caller has it (reused when the
        filter neither considers nor estimates anything).
    model : NormalizedModel, optional
        The scenario's normalized model when the caller has it.

    Returns
    -------
    MismatchResult
    """
    truth = scenario.truth if truth is None else truth
    filt = scenario.filter if filt is None else filt
    sensors = scenario.sensors
    ratio = truth.noise_sd_m_per_s2(sensors) / sensors.noise_sd_m_per_s2
    procs = process_model(truth, scenario.site, scenario.program, sensors.step_s)
    roles = {k: filt.role(k) for k in procs.sources}
    est = procs.select([k for k, v in roles.items() if v == "estimate"])
    con = procs.select([k for k, v in roles.items() if v == "consider"])
    ign = procs.select([k for k, v in roles.items() if v == "ignore"])
    model = model or normalized_model(scenario.site, sensors, scenario.prior, scenario.program)
    if est.n == 0 and con.n == 0:
        cov = covariance or analyze_model(model, scenario.program, sensors.step_s)
        if ign.n == 0 and ratio == 1.0:
            return MismatchResult(cov, cov.p_final, cov.sd_history, roles, 1.0)
        fm = filter_model(model, est, con)
        gains = cov.gains_normalized
    else:
        fm = filter_model(model, est, con)
        pf, var, gains = run_pass(fm, model.r)
        cov = _result_from(model, scenario.program, var, pf, gains)
    jm = joint_model(model, fm, ign)
    given = np.zeros((gains.shape[0], jm.n, 2))
    given[:, :fm.n] = gains
    pj, var_j, _ = run_pass(jm, model.r * ratio ** 2, given)
    sd = model.prior_sd
    return MismatchResult(cov, pj[:N, :N] * np.outer(sd, sd),
                          np.sqrt(np.maximum(var_j[:, :N], 0.0)) * sd, roles, float(ratio))


@dataclass(frozen=True)
class IgnoreDecomposition:
    """The real error covariance of the ignoring filter as a function of the levels:
    ``P_true = P_prior + rho^2 P_noise + sum_j level_j^2 P_j`` (SI), exact because the
    gains do not depend on the levels (``rho`` the truth's noise over the filter's)."""

    covariance: CovarianceResult
    p_prior: np.ndarray
    p_noise: np.ndarray
    p_unit: dict          # source key -> covariance at level 1 (scenario-file units)

    def p_true(self, levels=None, noise_ratio=1.0):
        p = self.p_prior + noise_ratio ** 2 * self.p_noise
        for k, v in (levels or {}).items():
            p = p + v ** 2 * self.p_unit[k]
        return p


def ignore_decomposition(scenario, sources, truth=None, covariance=None):
    """:class:`IgnoreDecomposition` of the ignoring filter for each of ``sources``
    (process keys; their shape parameters from ``truth`` or the scenario's)."""
    truth = scenario.truth if truth is None else truth
    sensors = scenario.sensors
    model = normalized_model(scenario.site, sensors, scenario.prior, scenario.program)
    cov = covariance or analyze(scenario.site, sensors, scenario.prior, scenario.program)
    none = process_model(truth, scenario.site, scenario.program, sensors.step_s, ())
    fm = filter_model(model, none, none)
    sd = model.prior_sd
    s2 = np.outer(sd, sd)
    gains = cov.gains_normalized
    jm = joint_model(model, fm, none)
    p_prior, _, _ = run_pass(jm, np.zeros(2), gains)
    p_prior = p_prior * s2
    p_noise = cov.p_final - p_prior
    units = {}
    for k in sources:
        unit = truth.with_level(k, 1.0)
        procs = process_model(unit, scenario.site, scenario.program, sensors.step_s, (k,))
        jm = joint_model(model, fm, procs, p0_filter=np.zeros((N, N)))
        given = np.zeros((gains.shape[0], jm.n, 2))
        given[:, :N] = gains
        pj, _, _ = run_pass(jm, np.zeros(2), given)
        units[k] = pj[:N, :N] * s2
        assert mismatch.SOURCES[k][4] != "noise"
    return IgnoreDecomposition(cov, p_prior, p_noise, units)


def mismatch_dict(scenario, res):
    """``analyze --json`` additions: per parameter ``true_sd`` and ``optimism``
    (scenario-file units), and the expected ANEES."""
    to = LAYOUT.to_si
    return {"parameters": [{"label": lab, "true_sd": float(res.true_sd[i] / to[i]),
                            "optimism": float(res.optimism[i])}
                           for i, lab in enumerate(LAYOUT.labels)],
            "expected_anees": res.expected_anees, "roles": res.roles,
            "truth_noise_ratio": res.truth_noise_ratio}


def with_truth(doc, scenario, mis):
    """An ``analyze --json`` document with the suboptimal-filter analysis added: per
    parameter ``true_sd`` (the real error sd under the scenario's ``[truth]``,
    scenario-file units) and ``optimism``, the ``expected_anees``, and ``mismatch``
    (roles, noise ratio, the ``[truth]`` settings) when the truth differs."""
    extra = mismatch_dict(scenario, mis)
    for p, q in zip(doc["parameters"], extra["parameters"]):
        p["true_sd"], p["optimism"] = q["true_sd"], q["optimism"]
    doc["expected_anees"] = extra["expected_anees"]
    if scenario.truth.differs(scenario.sensors) or extra["roles"]:
        doc["mismatch"] = {"roles": extra["roles"],
                           "truth_noise_ratio": extra["truth_noise_ratio"],
                           "truth": scenario.truth.to_dict()}
    return doc
