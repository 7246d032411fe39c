"""Records: simulate one seed's calibration record, estimate from a record, and judge a
record by its residuals alone (no truth needed).

Simulation. At the filter's own rate a record is exactly the data seed ``K`` of
``mcstudy run`` sees: the same parameters and noise (:func:`mcstudy.sim.rng.draw_seed`),
the same compiled nonlinear truth, written as the accelerometer outputs
``f' = z + f_y``. At a finer rate (``dt = step / m``) the parameters are still seed
``K``'s; the truth is integrated on the fine grid and the noise, of the same root-PSD
(per-sample sigma ``root-PSD / sqrt(dt)``), comes from a new stream spawned from the
seed's sequence (:func:`fine_noise`), so no existing stream changes. Increments are
``dt * z + integral of f_y over the interval`` (the commanded specific force integrated
exactly by 3-node Gauss-Legendre, the small deviation ``z`` held at the interval's end).

Reduction onto the filter step. Each row becomes a deviation from the commanded specific
force (a sample minus ``f_y`` at its time; an increment over ``dt`` minus the mean of
``f_y`` over its interval); the ``m`` deviations of a step are averaged (so increments
are summed). A step with any missing or NaN row is a gap: the filters predict through it.

Residual verdict (``--estimator linear``: the filter's innovations, whitened by their
covariance ``S_k = (I - H_k K_k)^-1 R`` from the gains of the covariance pass;
``iterated``: the residuals ``z_k - h_k(x_hat)`` of the smoother over ``sqrt(R)``, made
white by :func:`whitened_smoother_residuals`):
NIS overall and per window against chi-square, Ljung-Box whiteness (statsmodels), the
noise level of each accelerometer with its interval against the scenario's, and the
Allan deviation (allantools) against the white-noise slope ``tau^-1/2``. The verdict's
family-wise false-alarm rate is at most :data:`FALSE_ALARM` (Bonferroni over the five
tests and, inside each, over windows, channels and averaging times; exact for the
linear model, first order for the nonlinear one: :mod:`mcstudy.studies.residuals`).
"""

import threading
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from mcstudy.config.scenario import ScenarioError
from mcstudy.estimation.consistency import nees
from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.estimators import LinearFilter, run_iterated, run_linear
from mcstudy.estimation.kalman import covariance_pass
from mcstudy.io.records import Record, RecordError, check_against, state_to_labels
from mcstudy.model.errormodel import LAYOUT, step_times
from mcstudy.model.program import commanded
from mcstudy.physics.rotation import exp_so3
from mcstudy.sim.processes import draw_truth_errors, scenario_processes
from mcstudy.sim.rng import draw_seed
from mcstudy.sim.truth import accelerometers, simulate_nonlinear, truth_inputs
from mcstudy.studies.residuals import (
    FALSE_ALARM,
    TESTS,
    WINDOW_S,
    residual_verdict,
    verdict_line,
)

#: child of the seed's SeedSequence for the noise of records finer than the filter step
FINE_NOISE_CHILD = 1016
__all__ = ["FALSE_ALARM", "TESTS", "estimate_record", "reduce_record",
           "simulate_record", "masked_gauss_newton", "step_average_correction",
           "whitened_smoother_residuals"]
_GL3 = (0.5 * (1.0 + np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])),
        np.array([5.0, 8.0, 5.0]) / 18.0)


#: fewest complete filter steps a record is judged on: the verdict's Allan test averages
#: up to a tenth of the record, and its whiteness test needs more steps than lags
MIN_STEPS = 10


def _open_loop(scenario):
    if scenario.calibration.closed:
        raise ScenarioError(f"{scenario.source or scenario.name}: [calibration] scheme: "
                            "records support the open-loop scheme only")


def fine_noise(scenario, master_seed, index, n_samples, dt):
    """Accelerometer noise of a record sampled every ``dt`` < step: shape (n, 2), m/s^2,
    of the truth's root-PSD (``[truth]``, else ``[sensors]``).

    Drawn from ``SeedSequence(master_seed, spawn_key=(index, FINE_NOISE_CHILD))``, a child
    of the seed's own sequence, so the seed's parameters and filter-rate noise (and the
    ``[truth]`` process streams, ``spawn_key=(index, 15, j)``) are unchanged.
    """
    ss = np.random.SeedSequence(int(master_seed), spawn_key=(int(index), FINE_NOISE_CHILD))
    rng = np.random.Generator(np.random.PCG64(ss))
    sd = scenario.truth.noise_m_per_s2_per_rthz(scenario.sensors) / np.sqrt(dt)
    return rng.standard_normal((n_samples, 2)) * sd


def _fine(arr, m, first=None):
    """Values on the filter grid at t_1..t_N (N, c) onto the rows of each step (N m, c)
    by linear interpolation from t_{k-1} (``first``: the value at t_0; default t_1's)."""
    prev = np.vstack([arr[:1] if first is None else first[None], arr[:-1]])
    u = (np.arange(1, m + 1) / m)[None, :, None]
    return (prev[:, None] + u * (arr - prev)[:, None]).reshape(-1, arr.shape[1])


def _interval(scenario, rate_hz):
    h = scenario.sensors.step_s
    if rate_hz is None:
        return h, 1
    dt = 1.0 / float(rate_hz)
    m = h / dt
    if rate_hz <= 0 or abs(m - round(m)) > 1e-9 * m or round(m) < 1:
        raise ScenarioError(f"--rate-hz {rate_hz:g}: the sample interval must divide the "
                            f"filter step {h:g} s (a rate of a whole multiple of "
                            f"{1.0 / h:g} Hz)")
    return h / round(m), int(round(m))


_KINEMATICS = {}
_KINEMATICS_LOCK = threading.Lock()


def program_kinematics(what, scenario, dt, compute):
    """``compute()``, cached per ``(what, site, program, dt)``: the program's kinematics
    are the same for every record of a scenario (and of its ``[truth]`` variants), so
    each is computed once, not once per record (threads share the cache; callers must
    not modify the arrays)."""
    key = (what, scenario.site, scenario.program, float(dt))
    with _KINEMATICS_LOCK:
        value = _KINEMATICS.get(key)
    if value is None:
        value = compute()
        with _KINEMATICS_LOCK:
            if len(_KINEMATICS) >= 16:
                _KINEMATICS.clear()
            _KINEMATICS[key] = value
    return value


def program_inputs(scenario, dt):
    """:func:`mcstudy.sim.truth.truth_inputs` of the scenario's program at step ``dt``,
    cached (:func:`program_kinematics`)."""
    return program_kinematics("truth_inputs", scenario, dt,
                              lambda: truth_inputs(scenario.site, scenario.program, dt))


def commanded_force(scenario, dt, kind):
    """What the program makes each row read without errors, shape (M, 2), m/s^2: ``f_y``
    at the sample times (samples) or its mean over each interval (increments); cached
    (:func:`program_kinematics`)."""
    return program_kinematics(("commanded_force", kind), scenario, dt,
                              lambda: _commanded_force(scenario, dt, kind))


def _commanded_force(scenario, dt, kind):
    t = step_times(scenario.program, dt)
    if kind == "samples":
        return commanded(scenario.program, scenario.site, t[1:])[2][:, :2]
    x, w = _GL3
    nodes = (t[:-1, None] + dt * x[None, :]).ravel()
    f = commanded(scenario.program, scenario.site, nodes)[2][:, :2].reshape(-1, 3, 2)
    return np.einsum("q,kqc->kc", w, f)


def simulate_record(scenario, seed, rate_hz=None, increments=False, master_seed=None):
    """One seed's record from the nonlinear truth.

    Parameters
    ----------
    scenario : mcstudy.config.scenario.Scenario
    seed : int
        Seed index ``K`` (as in ``mcstudy run``).
    rate_hz : float, optional
        Sample rate, Hz, a whole multiple of the filter rate (default: the filter rate).
    increments : bool
        Write velocity increments (m/s) instead of specific-force samples (m/s^2).
    master_seed : int, optional
        Default: the scenario's ``[montecarlo] master_seed``.

    Returns
    -------
    mcstudy.io.records.Record
    """
    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    check_budget(scenario, what="mcstudy simulate",
                 parts=budget.records(scenario, 1, rate_hz, key="seed", rate_key="rate_hz"))
    _open_loop(scenario)
    master = scenario.montecarlo.master_seed if master_seed is None else int(master_seed)
    h = scenario.sensors.step_s
    dt, m = _interval(scenario, rate_hz)
    sd = scenario.prior.sd_si
    n = len(step_times(scenario.program, h)) - 1
    params, noise = draw_seed(sd, scenario.truth.noise_sd_m_per_s2(scenario.sensors), n,
                              master, seed)
    accel_err, gyro_err = draw_truth_errors(scenario_processes(scenario), master, [seed])
    if m > 1:   # the [truth] processes live on the filter grid: interpolated onto the rows
        noise = fine_noise(scenario, master, seed, n * m, dt)[None]
        if accel_err is not None:
            accel_err = _fine(accel_err[0], m)[None]
        if gyro_err is not None:     # a rate held over each step, as defined
            gyro_err = np.repeat(gyro_err, m, axis=1)
    else:
        noise = noise[None]
    inputs = program_inputs(scenario, dt)
    rec = simulate_nonlinear(inputs, params[None], noise, record_steps=[0, n * m],
                             accel_err=accel_err, gyro_err=gyro_err)
    z = rec.z[0]
    kind = "increments" if increments else "samples"
    if increments:
        values = dt * z + dt * commanded_force(scenario, dt, kind)
    else:
        values = z + inputs.f_y[1:, :2]
    times = np.round(np.arange(1, n * m + 1) * dt, 9)
    meta = {
        "scenario": scenario.name, "scenario_hash": scenario.hash,
        "sample_interval_s": dt, "start_time_s": 0.0,
        "source": "simulated by mcstudy simulate (nonlinear truth)",
        "truth": {"master_seed": master, "seed": int(seed), "model": "nonlinear",
                  "truth_section": scenario.truth.to_dict(),
                  "parameters": state_to_labels(params),
                  "final_state": state_to_labels(rec.states(n * m)[0])},
    }
    return Record(times_s=times, values=values, kind=kind, meta=meta)


@dataclass(frozen=True)
class Reduced:
    """A record on the filter grid: measurements ``z`` (N, 2), m/s^2, NaN-free, zeros at
    gaps; ``valid`` (N,) steps with a measurement; and the counts of what was dropped."""

    z: np.ndarray
    valid: np.ndarray
    rows: int
    nan_rows: int
    gap_steps: int
    missing_rows: int
    rows_per_step: int


def reduce_record(scenario, record, force=False):
    """Check a record against the scenario and average it onto the filter step."""
    _open_loop(scenario)
    h = scenario.sensors.step_s
    duration = scenario.program.duration_s
    j = check_against(record, scenario.name, scenario.hash, duration, h, force)
    dt = record.sample_interval_s
    m = int(round(h / dt))
    n = int(round(duration / h))
    dev = record.values / (dt if record.kind == "increments" else 1.0) \
        - commanded_force(scenario, dt, record.kind)[j - 1]
    grid = np.full((n * m, 2), np.nan)
    grid[j - 1] = dev
    grid = grid.reshape(n, m, 2)
    valid = np.all(np.isfinite(grid), axis=(1, 2))
    z = np.zeros((n, 2))
    z[valid] = grid[valid].mean(axis=1) if m > 1 else grid[valid][:, 0]
    nan_rows = int(np.sum(~np.all(np.isfinite(record.values), axis=1)))
    return Reduced(z=z, valid=valid, rows=len(j), nan_rows=nan_rows,
                   gap_steps=int(np.sum(~valid)), missing_rows=n * m - len(j),
                   rows_per_step=m)


# --- estimation --------------------------------------------------------------------------

@dataclass(frozen=True)
class Residuals:
    """Whitened residuals at the valid steps: ``e`` (n, 2) N(0, I) under the model,
    ``nis`` (n,), ``times_s`` (n,), the per-channel ratio ``u2`` (n, 2) of the squared
    residual to its variance, and the overall statistic with its chi-square dof."""

    e: np.ndarray
    nis: np.ndarray
    times_s: np.ndarray
    u2: np.ndarray
    overall: float
    dof: int
    kind: str


def _inputs(scenario):
    """Truth inputs on the filter grid, cached (:func:`program_inputs`)."""
    return program_inputs(scenario, scenario.sensors.step_s)


def model_deviation(inputs, x0_si):
    """Noise-free ``z`` of the nonlinear model at ``t_0 .. t_N``, shape (N + 1, 2)."""
    x0_si = np.asarray(x0_si, dtype=float)
    n = len(inputs.times_s) - 1
    z = simulate_nonlinear(inputs, x0_si[None], np.zeros((1, n, 2)), record_steps=[0]).z[0]
    f0 = exp_so3(-x0_si[:3]) @ inputs.g_steps[0]
    z0 = accelerometers(f0[None], x0_si[None])[0] - inputs.f_y[0, :2]
    return np.vstack([z0, z])


def _average_weights(m):
    """Weights of z at three grid points whose combination is the mean of the quadratic
    through them at the m row times of a step: backward nodes (t_{k-2}, t_{k-1}, t_k)
    and forward nodes (t_{k-1}, t_k, t_{k+1})."""
    u = np.arange(1, m + 1) / m

    def lagrange(x):
        return np.array([np.mean((x - 1) * (x - 2) / 2), np.mean(-x * (x - 2)),
                         np.mean(x * (x - 1) / 2)])
    return lagrange(1 + u), lagrange(u)


def step_average_correction(scenario, x0_si, dt):
    """``z(t_k) - mean of z at the m row times of step k``, shape (N, 2), m/s^2: what maps
    a step's average onto the step's end, for the nonlinear model (no noise) started at
    ``x0_si`` (SI, shape (23,)).

    ``z`` between grid points is the quadratic through three grid points of the same
    program segment (``z`` has a kink where the commanded rate changes); its error is
    of the order of ``(omega h)^3 z``, 1e-10 m/s^2 at 180 deg/h and 1 s.
    """
    h = scenario.sensors.step_s
    m = int(round(h / dt))
    z = model_deviation(_inputs(scenario), x0_si)
    n = len(z) - 1
    back, fwd = _average_weights(m)
    k = np.arange(1, n + 1)
    seg_start = np.r_[0, np.cumsum([round(s.duration_s / h) for s in
                                    scenario.program.segments])][:-1]
    start = seg_start[np.searchsorted(seg_start, k - 1, side="right") - 1]
    use_back = k - 2 >= start
    a = np.where(use_back, k - 2, k - 1)
    w = np.where(use_back[:, None], back[None], fwd[None])          # (N, 3)
    mean = sum(w[:, j, None] * z[a + j] for j in range(3))
    return z[k] - mean


def _corrected(scenario, red, x0_si, dt):
    """Step averages moved to the step ends at the estimate ``x0_si`` (m > 1)."""
    z = red.z.copy()
    z[red.valid] += step_average_correction(scenario, x0_si, dt)[red.valid]
    return z


def _linear_prepare(model, red):
    """The filter with no measurement at the gaps (``H_k = 0``: it predicts through)."""
    n = model.phi_dyn.shape[0]
    if not np.all(red.valid):
        model = replace(model, h=model.h * red.valid[:, None, None])
    cp = covariance_pass(model.phi_dyn, model.h, model.r, np.eye(LAYOUT.n), grid_steps=[n])
    return model, cp, LinearFilter(model, np.arange(n + 1), cp.gains, cp.p_final[None, None])


def _linear(scenario, red, max_iter, dt):
    """The linear filter on the record; ``max_iter`` unused (it does not iterate)."""
    model = normalized_model(scenario.site, scenario.sensors, scenario.prior,
                             scenario.program)
    z = red.z
    model2, cp, lf = _linear_prepare(model, red)
    x = run_linear(lf, z[None]).x[0]
    if red.rows_per_step > 1:     # map the step averages onto the step ends, then refilter
        phi = np.eye(LAYOUT.n)
        for k in range(model.phi_dyn.shape[0]):
            phi[:3] = model.phi_dyn[k] @ phi
        x0 = np.linalg.solve(phi, x[-1]) * model.prior_sd
        z = _corrected(scenario, red, x0, dt)
        x = run_linear(lf, z[None]).x[0]
    prior = x[:-1].copy()
    prior[:, :3] = np.einsum("kaj,kj->ka", model2.phi_dyn, x[:-1])
    nu = z - np.einsum("kcj,kj->kc", model2.h, prior)
    hk = np.einsum("kcj,kjd->kcd", model2.h, cp.gains)
    s = np.linalg.inv(np.eye(2)[None] - hk) * model2.r[None, None, :]
    s = 0.5 * (s + np.swapaxes(s, 1, 2))
    v = red.valid
    nu, s = nu[v], s[v]
    chol = np.linalg.cholesky(s)
    e = np.linalg.solve(chol, nu[..., None])[..., 0]
    u2 = nu ** 2 / np.diagonal(s, axis1=1, axis2=2)
    nis = np.sum(e * e, axis=1)
    res = Residuals(e, nis, model.disc.times_s[1:][v], u2, float(nis.sum()),
                    2 * int(v.sum()), "innovations")
    return x[-1], cp.p_final, res, 1, True


def _model_batch(inputs, sd, xs):
    """Noise-free nonlinear model at normalized initial states ``xs`` (B, 23): its
    measurements (B, N, 2) and the final state (B, 23), normalized."""
    n = len(inputs.times_s) - 1
    rec = simulate_nonlinear(inputs, xs * sd[None], np.zeros((len(xs), n, 2)),
                             record_steps=[n])
    return rec.z, rec.states(n) / sd[None]


def masked_gauss_newton(inputs, sd, r, z, valid, x_start, max_iter=8, tol=1e-4,
                        fd_step=1e-4):
    """Gauss-Newton MAP smoother over the valid steps only (records with gaps).

    The same estimator as :func:`mcstudy.estimation.estimators.run_iterated` (same
    nonlinear model, prior and cost), but with the Jacobian of the measurements and of the
    final state taken by forward differences of the compiled truth (``fd_step`` prior
    sigmas, central: truncation ~1e-8 and round-off ~1e-10 relative) so steps without a
    measurement can simply be left out of the normal equations.

    Parameters
    ----------
    x_start : ndarray, shape (23,)
        Normalized initial state to start from (e.g. run_iterated's on filled data).

    Returns
    -------
    x_end : (23,) normalized final state; cov_end : (23, 23); x0 : (23,) normalized
    initial state; iterations : int; converged : bool
    """
    x = np.array(x_start, dtype=float)
    n_state = len(sd)
    w = (1.0 / r)[None, :] * valid[:, None]
    eye = np.eye(n_state)
    conv = False
    it = 0
    while it < max_iter:
        xs = np.vstack([x, x + fd_step * eye, x - fd_step * eye])
        zs, ends = _model_batch(inputs, sd, xs)
        jac = (zs[1:n_state + 1] - zs[n_state + 1:]) / (2 * fd_step)   # (23, N, 2)
        res = z - zs[0]
        y = np.einsum("ikc,kc,jkc->ij", jac, w, jac)
        g = np.einsum("ikc,kc,kc->i", jac, w, res)
        p0 = np.linalg.inv(eye + y)
        p0 = 0.5 * (p0 + p0.T)
        delta = p0 @ (g - x)
        x = x + delta
        it += 1
        if np.max(np.abs(delta) / np.sqrt(np.diag(p0))) < tol:
            conv = True
            break
    t = (ends[1:n_state + 1] - ends[n_state + 1:]).T / (2 * fd_step)   # d x_end / d x0
    x_end = ends[0] + t @ delta
    cov = t @ p0 @ t.T
    return x_end, 0.5 * (cov + cov.T), x, it, conv


def _iterated(scenario, red, max_iter, dt):
    """Gauss-Newton smoother (:func:`run_iterated`); step averages mapped onto the step
    ends at its estimate and refined once; gaps by :func:`masked_gauss_newton`."""
    sd = scenario.prior.sd_si
    r = scenario.sensors.noise_var
    inputs = _inputs(scenario)
    n = len(inputs.times_s) - 1
    steps = np.array([0, n])
    v = red.valid
    z = red.z.copy()
    if not np.all(v):     # a start for the masked smoother: interpolated measurements
        k = np.arange(n)
        for c in range(2):
            z[~v, c] = np.interp(k[~v], k[v], red.z[v, c])
    est = run_iterated(inputs, sd, r, z[None], steps, max_iter=max_iter)
    x_end, cov, x0n = est.x[0, -1], est.cov[0, -1], est.x[0, 0]
    iters, conv = int(est.iterations[0]), bool(est.converged[0])
    if red.rows_per_step > 1:
        z = _corrected(scenario, red, x0n * sd, dt)
        if np.all(v):
            est = run_iterated(inputs, sd, r, z[None], steps, max_iter=max_iter)
            x_end, cov, x0n = est.x[0, -1], est.cov[0, -1], est.x[0, 0]
            iters, conv = int(est.iterations[0]), bool(est.converged[0])
    if not np.all(v):
        x_end, cov, x0n, iters, conv = masked_gauss_newton(inputs, sd, r, z, v, x0n,
                                                           max_iter=max_iter)
    model_z = simulate_nonlinear(inputs, (x0n * sd)[None], np.zeros((1, n, 2)),
                                 record_steps=[0]).z[0]
    res = (z - model_z)[v]
    e = res / np.sqrt(r)[None]
    overall = float(np.sum(e * e) + x0n @ x0n)
    e = whitened_smoother_residuals(scenario, e, v, x0n)
    nis = np.sum(e * e, axis=1)
    out = Residuals(e, nis, inputs.times_s[1:][v], e * e, overall, 2 * int(v.sum()),
                    "smoother residuals")
    return x_end, cov, out, iters, conv


#: estimator name -> its estimate from a reduced record, ``f(scenario, reduced,
#: max_iter, sample_interval_s)`` -> (final state, its covariance, residuals, iterations,
#: converged), normalized: the estimators ``mcstudy estimate`` and ``detection`` offer
RECORD_ESTIMATORS = {"iterated": _iterated, "linear": _linear}


def whitened_smoother_residuals(scenario, e, valid, x0=None):
    """The smoother's residuals ``e`` (valid steps, over ``sqrt(R)``) made white.

    In the linear model with whitened measurements ``z = J x0 + v`` (``x0`` the
    prior-normalized initial state, ``x0, v ~ N(0, I)``) the smoother's residuals are
    ``r = z - J x_hat = (I + J J^T)^-1 z``, of covariance ``(I + J J^T)^-1``: below the
    identity in the fitted directions, so a window's or a channel's sum of squares is
    short of its chi-square and the series is not exchangeable. ``w = (I + J J^T)^(1/2) r
    = (I + J J^T)^(-1/2) z`` is exactly N(0, I); with the thin SVD ``J = U S V^T``,
    ``w = r + U ((1 + s^2)^(1/2) - 1) U^T r``. ``J`` is the linear model's Jacobian of
    the valid steps' whitened measurements (first order for the nonlinear model);
    ``|w|^2 = |r|^2 + |x_hat|^2`` in the linear model, the overall statistic.

    Given the estimate ``x0`` (``x_hat``), the well-observed directions (``s > 1``) take
    their component from it instead: the smoother's optimality ``J^T r = x_hat`` gives
    ``U^T r = S^-1 V^T x_hat``, so ``w``'s component there is ``(1 + s^2)^(1/2) / s V^T
    x_hat``, the same in the linear model, and on the nonlinear one free of the
    residual's tiny fitted component multiplied by ``(1 + s^2)^(1/2)`` (up to 1e5).
    """
    u, s, vt = _whitening_basis(scenario, np.asarray(valid, dtype=bool))
    flat = np.asarray(e, dtype=float).reshape(-1)
    comp = u.T @ flat
    white = np.sqrt(1.0 + s * s) * comp
    if x0 is not None:
        strong = s > 1.0
        white[strong] = (np.sqrt(1.0 + s * s) / s * (vt @ np.asarray(x0, dtype=float)))[strong]
    return (flat + u @ (white - comp)).reshape(np.shape(e))


_WHITENING = {}
_WHITENING_LOCK = threading.Lock()


def _whitening_basis(scenario, valid):
    """``(U, s, V^T)``, the thin SVD of the valid steps' Jacobian (see
    :func:`whitened_smoother_residuals`); the last four are kept, by scenario and gaps."""
    from mcstudy.estimation.kalman import cumulative_transition
    key = (scenario.hash, valid.tobytes())
    with _WHITENING_LOCK:
        hit = _WHITENING.get(key)
    if hit is not None:
        return hit
    model = normalized_model(scenario.site, scenario.sensors, scenario.prior,
                             scenario.program)
    phi0 = cumulative_transition(model.phi_dyn)
    jac = np.einsum("kcj,kji->kci", model.h, phi0) / np.sqrt(model.r)[None, :, None]
    out = np.linalg.svd(jac[valid].reshape(-1, LAYOUT.n), full_matrices=False)
    with _WHITENING_LOCK:
        _WHITENING[key] = out
        while len(_WHITENING) > 4:
            _WHITENING.pop(next(iter(_WHITENING)))
    return out


@dataclass(frozen=True)
class RecordEstimate:
    """Estimates from one record and its residual verdict (SI inside, file units out)."""

    scenario: str
    estimator: str
    estimate_si: np.ndarray
    cov_si: np.ndarray
    prior_sd_si: np.ndarray
    residuals: Residuals
    tests: list
    reduced: Reduced
    nees: float = None
    iterations: int = 1
    converged: bool = True
    path: str = ""
    alpha: float = FALSE_ALARM
    truth_si: np.ndarray = None

    @property
    def sd_si(self):
        return np.sqrt(np.diagonal(self.cov_si))

    @property
    def consistent(self):
        return all(t.passed for t in self.tests)

    @property
    def line(self):
        return verdict_line(self.tests)

    def to_dict(self):
        """The ``mcstudy estimate --json`` object (estimates and sigmas in file units)."""
        u = LAYOUT.to_si
        params = [{"label": lab, "unit": LAYOUT.units[i],
                   "estimate": float(self.estimate_si[i] / u[i]),
                   "sd": float(self.sd_si[i] / u[i]),
                   "prior_sd": float(self.prior_sd_si[i] / u[i])}
                  for i, lab in enumerate(LAYOUT.labels)]
        red = self.reduced
        doc = {"scenario": self.scenario, "record": self.path, "estimator": self.estimator,
               "state_time": "end of the program (beta at the final time, constants)",
               "parameters": params,
               "verdict": {"consistent": self.consistent, "line": self.line,
                           "family_false_alarm_rate": self.alpha,
                           "correction": "Bonferroni over the tests (and over windows, "
                                         "channels and taus inside each); a Ljung-Box or "
                                         "Allan rejection also needs its exact p-value "
                                         "(randomization, circulant bound) below the rate",
                           "residuals": self.residuals.kind,
                           "tests": [t.to_dict() for t in self.tests]},
               "record_summary": {"rows": red.rows, "nan_rows": red.nan_rows,
                                  "missing_rows": red.missing_rows,
                                  "gap_steps": red.gap_steps,
                                  "rows_per_step": red.rows_per_step,
                                  "steps_used": int(red.valid.sum())},
               "iterations": self.iterations, "converged": self.converged}
        if self.nees is not None:
            doc["nees"] = {"value": self.nees, "dof": LAYOUT.n,
                           "band": [float(x) for x in stats.chi2.ppf(
                               [0.025, 0.975], LAYOUT.n)]}
        return doc


def estimate_record(scenario, record, estimator="iterated", force=False, window_s=WINDOW_S,
                    alpha=FALSE_ALARM, max_iter=None):
    """Estimate the 23 parameters from a record and judge it by its residuals.

    Parameters
    ----------
    scenario : Scenario
    record : mcstudy.io.records.Record
    estimator : str
        One of :data:`RECORD_ESTIMATORS` (``"iterated"``, ``"linear"``).
    force : bool
        Process a record whose sidecar names another scenario hash.
    window_s : float
        Window of the NIS-per-window test, s.
    alpha : float
        Family-wise false-alarm rate of the verdict.

    Returns
    -------
    RecordEstimate
    """
    if estimator not in RECORD_ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}")
    red = reduce_record(scenario, record, force)
    if red.valid.sum() < MIN_STEPS:
        raise RecordError(f"{record.path or 'record'}: {int(red.valid.sum())} complete filter "
                          f"steps (the others have a missing or NaN row); the residual "
                          f"verdict needs at least {MIN_STEPS}")
    sd = scenario.prior.sd_si
    xn, pn, res, it, conv = RECORD_ESTIMATORS[estimator](
        scenario, red, scenario.montecarlo.max_iterations if max_iter is None else max_iter,
        record.sample_interval_s)
    tests = residual_verdict(res, scenario, window_s, alpha)
    truth = record.true_state()
    value = None
    if truth is not None:
        value = float(nees(xn - truth / sd, pn))
    return RecordEstimate(scenario.name, estimator, xn * sd, pn * np.outer(sd, sd), sd, res,
                          tests, red, value, it, conv, record.path, alpha, truth)
