"""Estimators whose filter considers or estimates some of the truth's processes
(the ``[filter]`` section), batched over seeds.

Both use the filter model of :func:`mcstudy.estimation.suboptimal.filter_model` (the
23 parameters, the estimated process states, the considered ones with zero gain rows),
extended by a copy of the initial misalignment (three constant states, no measurement,
fully correlated with beta at t_0, so that the pass also yields the smoothed initial
misalignment). Its gains are the same for every seed and come from one covariance pass.

- ``linear``: that filter on the measurements (the paper's filter, augmented or
  Schmidt-Kalman).
- ``iterated``: Gauss-Newton about its own estimate, like
  :func:`mcstudy.estimation.estimators.run_iterated`, for accelerometer-like and base
  processes: each iteration linearizes the nonlinear model about the current estimate
  of the initial state (central differences of :func:`mcstudy.sim.truth.simulate_nonlinear`)
  and solves the linearized problem with the process states augmented (or considered)
  by a Kalman pass over the constant initial state and the process states. (A first
  version used the Jacobian linearized about the program: its fixed point is biased by
  the neglected second-order terms, ANEES 88 against 24 on scenarios/ci-consistency.toml.)

The closed-loop scheme is not supported here.
"""

from dataclasses import dataclass

import numba
import numpy as np

from mcstudy.config.scenario import ScenarioError
from mcstudy.estimation.estimators import Estimates
from mcstudy.estimation.suboptimal import StateModel, filter_model, run_pass
from mcstudy.model.errormodel import LAYOUT, N_DYN
from mcstudy.sim.processes import process_model
from mcstudy.sim.truth import simulate_nonlinear

N = LAYOUT.n


@dataclass(frozen=True)
class AugmentedFilter:
    """The augmented (or Schmidt-Kalman) filter prepared for a scenario."""

    model: object
    sm: StateModel
    gains: np.ndarray
    steps: np.ndarray
    cov: np.ndarray        # (1, G, 23, 23), normalized
    p_final: np.ndarray    # (n, n), normalized
    procs: object = None   # the considered and estimated processes (ProcessModel)
    update_mask: np.ndarray = None   # 1 estimated, 0 considered, per process state

    @property
    def copy_slice(self):
        """The initial-misalignment copy states."""
        return slice(self.sm.n - N_DYN, self.sm.n)


def with_initial_copy(sm):
    """``sm`` with three constant states copying beta at t_0 (see the module)."""
    n = sm.n
    rows = np.concatenate([sm.rows, np.zeros(sm.rows.shape[:2] + (N_DYN,))], axis=2)
    h = np.concatenate([sm.h, np.zeros(sm.h.shape[:2] + (N_DYN,))], axis=2)
    p0 = np.zeros((n + N_DYN,) * 2)
    p0[:n, :n] = sm.p0
    p0[n:, n:] = sm.p0[:N_DYN, :N_DYN]
    p0[n:, :n] = sm.p0[:N_DYN, :]
    p0[:n, n:] = sm.p0[:, :N_DYN]
    return StateModel(rows, np.r_[sm.diag, np.ones(N_DYN)], np.r_[sm.q, np.zeros(N_DYN)], h,
                      p0, np.r_[sm.mask, np.ones(N_DYN)])


def prepare_augmented(scenario, model, steps):
    """The :class:`AugmentedFilter` of a scenario's ``[filter]``, or None when it neither
    considers nor estimates an active process."""
    truth, filt = scenario.truth, scenario.filter
    procs = process_model(truth, scenario.site, scenario.program, scenario.sensors.step_s)
    est = procs.select([k for k in procs.sources if filt.role(k) == "estimate"])
    con = procs.select([k for k in procs.sources if filt.role(k) == "consider"])
    if est.n == 0 and con.n == 0:
        return None
    if scenario.calibration.closed:
        raise ScenarioError(f"{scenario.source or scenario.name}: [filter] consider/estimate "
                            "is not supported with the closed-loop scheme")
    sm = with_initial_copy(filter_model(model, est, con))
    steps = np.asarray(steps)
    pf, _, gains, p_grid = run_pass(sm, model.r, grid_steps=steps[steps > 0])
    grid = np.concatenate([sm.p0[None, :N, :N]] * int(steps[0] == 0) + [p_grid[:, :N, :N]])
    both = procs.select(est.sources + con.sources)
    upd = np.array([1.0 if filt.role(k) == "estimate" else 0.0 for k in both.keys])
    return AugmentedFilter(model, sm, gains, steps, grid[None], pf, both, upd)


@numba.njit(cache=True, nogil=True)
def _filter_kernel(rows, diag, h, gains, z, x0, record, est, final):
    n_steps, p_dyn, n = rows.shape
    m = h.shape[1]
    x = np.empty(n)
    xb = np.empty(p_dyn)
    innov = np.empty(m)
    n_rec = est.shape[2]
    for s in range(z.shape[0]):
        x[:] = x0[s]
        r = 0
        if record[0]:
            est[s, 0] = x[:n_rec]
            r = 1
        for k in range(n_steps):
            for a in range(p_dyn):
                acc = 0.0
                for j in range(n):
                    acc += rows[k, a, j] * x[j]
                xb[a] = acc
            for i in range(p_dyn, n):
                x[i] *= diag[i]
            x[:p_dyn] = xb
            for c in range(m):
                acc = 0.0
                for j in range(n):
                    acc += h[k, c, j] * x[j]
                innov[c] = z[s, k, c] - acc
            for i in range(n):
                acc = 0.0
                for c in range(m):
                    acc += gains[k, i, c] * innov[c]
                x[i] += acc
            if record[k + 1]:
                est[s, r] = x[:n_rec]
                r += 1
        final[s] = x


def _run(af, z, x0):
    n_steps = af.sm.rows.shape[0]
    mask = np.zeros(n_steps + 1, dtype=np.bool_)
    mask[af.steps] = True
    S = z.shape[0]
    est = np.empty((S, len(af.steps), N))
    final = np.empty((S, af.sm.n))
    _filter_kernel(np.ascontiguousarray(af.sm.rows), af.sm.diag, np.ascontiguousarray(af.sm.h),
                   np.ascontiguousarray(af.gains), np.ascontiguousarray(z),
                   np.ascontiguousarray(x0), mask, est, final)
    return est, final


def run_augmented_linear(af, z):
    """Estimates of the augmented (or Schmidt-Kalman) linear filter, prior-normalized."""
    S = z.shape[0]
    est, _ = _run(af, z, np.zeros((S, af.sm.n)))
    return Estimates("linear", af.steps, est, af.cov, np.ones(S, dtype=int),
                     np.ones(S, dtype=bool))


def _iterated_model(af, jac, steps_grid=None):
    """Per-seed :class:`StateModel` of the iterated step: the constant normalized
    initial state (23, measured through the Jacobian ``jac`` (N, 2, 23)) and the filter's
    accelerometer-like process states."""
    procs = af.procs
    n_steps = jac.shape[0]
    ns = procs.n
    h = np.concatenate([jac, procs.d * procs.scale[None, None, :]], axis=2)
    p0 = np.diag(np.r_[np.ones(N), procs.p0 / procs.scale ** 2])
    return StateModel(np.zeros((n_steps, 0, N + ns)), np.r_[np.ones(N), procs.a],
                      np.r_[np.zeros(N), procs.q / procs.scale ** 2], h, p0,
                      np.r_[np.ones(N), af.update_mask])


def _jacobian(inputs, x0_si, sd, steps, eps=1e-3):
    """Central-difference Jacobian of the nonlinear model's measurements (N, 2, 23) and
    of beta at the grid steps (G, 3, 23) with respect to the normalized initial state,
    and the model's measurements and beta at ``x0_si``."""
    n = len(sd)
    pts = np.repeat(x0_si[None], 2 * n + 1, axis=0)
    for j in range(n):
        pts[1 + 2 * j, j] += eps * sd[j]
        pts[2 + 2 * j, j] -= eps * sd[j]
    rec = simulate_nonlinear(inputs, pts, np.zeros((2 * n + 1, len(inputs.times_s) - 1, 2)),
                             record_steps=steps)
    dz = (rec.z[1::2] - rec.z[2::2]) / (2 * eps)              # (23, N, 2)
    db = (rec.beta[1::2] - rec.beta[2::2]) / (2 * eps)        # (23, G, 3)
    return (np.ascontiguousarray(np.transpose(dz, (1, 2, 0))),
            np.transpose(db, (1, 2, 0)), rec.z[0], rec.beta[0])


def run_augmented_iterated(af, inputs, z, max_iter=8, tol=1e-4):
    """Gauss-Newton estimates with the augmented (or Schmidt-Kalman) filter,
    prior-normalized.

    Each iteration linearizes the nonlinear model about the current estimate of the
    initial state (central differences of :func:`simulate_nonlinear`) and solves the
    linearized problem, with the accelerometer-like process states as augmented (or
    considered) states, by a Kalman pass over ``[x0; s]`` on the residuals (prior mean
    ``-x_hat0``). Its covariance is the pass's (Laplace) one at the final estimate,
    mapped to the grid steps through the sensitivity of beta. Each seed runs on its own.
    """
    if np.any(af.procs.rate_axis >= 0):
        raise ValueError("the iterated estimator considers or estimates only "
                         "accelerometer-like and base processes, not gyro ones; use the "
                         "linear estimator")
    sd = af.model.prior_sd
    S = z.shape[0]
    steps = af.steps
    G = len(steps)
    est = np.empty((S, G, N))
    cov = np.empty((S, G, N, N))
    iters = np.zeros(S, dtype=int)
    conv = np.zeros(S, dtype=bool)
    ns = af.procs.n
    n_steps = z.shape[1]
    mask = np.zeros(n_steps + 1, dtype=np.bool_)
    for s in range(S):
        x0 = np.zeros(N)
        for _ in range(max_iter):
            jac, sens, zm, beta = _jacobian(inputs, x0 * sd, sd, steps)
            sm = _iterated_model(af, jac)
            p, _, gains = run_pass(sm, af.model.r)
            start = np.r_[-x0, np.zeros(ns)][None]
            _, final = _run_model(sm, gains, (z[s] - zm)[None], start, mask)
            step = final[0, :N]
            x0 = x0 + step
            iters[s] += 1
            if np.max(np.abs(step) / np.sqrt(np.diagonal(p)[:N])) < tol:
                conv[s] = True
                break
        p0 = p[:N, :N]
        T = np.broadcast_to(np.eye(N), (G, N, N)).copy()
        T[:, :N_DYN, :] = sens / sd[None, :N_DYN, None]
        est[s] = x0[None, :]
        est[s, :, :N_DYN] = (beta + np.einsum("gij,j->gi", sens, step)) / sd[None, :N_DYN]
        cov[s] = T @ p0 @ np.swapaxes(T, -1, -2)
    return Estimates("iterated", steps, est, cov, iters, conv)


def _run_model(sm, gains, z, x0, mask):
    """The filter of ``sm`` with ``gains`` on ``z`` from ``x0``: its final states."""
    final = np.empty((z.shape[0], sm.n))
    _filter_kernel(np.ascontiguousarray(sm.rows), sm.diag, np.ascontiguousarray(sm.h),
                   np.ascontiguousarray(gains), np.ascontiguousarray(z),
                   np.ascontiguousarray(x0), mask, np.empty((z.shape[0], 1, 0)), final)
    return None, final
