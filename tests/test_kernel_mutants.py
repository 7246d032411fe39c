"""Tests written to kill mutants of the compiled kernels (tests/mutants/kernels.py) that
the rest of the suite let through: each kernel against a plain numpy statement of its
recursion, on inputs that exercise the terms the paper's scenario leaves at 0 or 1
(process noise, decay, consider states, unequal channel noise, known inputs)."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT

from mcstudy.config.scenario import LoopConfig
from mcstudy.estimation.augmented import _filter_kernel
from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.estimators import grid_steps, run_iterated
from mcstudy.estimation.kalman import _joseph_pass
from mcstudy.estimation.suboptimal import StateModel, run_pass
from mcstudy.io.scenario import load_scenario
from mcstudy.sim.rng import draw_batch
from mcstudy.sim.truth import simulate_linear, simulate_nonlinear, truth_inputs
CI = ROOT / "scenarios" / "ci-consistency.toml"


def test_every_kernel_mutant_applies_to_the_tree():
    """Each listed mutant's line occurs exactly once in its compiled function and the
    mutated file still compiles (a mutant whose line is gone is an error, not a pass)."""
    from tests.mutants.kernels import MUTANTS
    from tests.mutants.runner import check_all
    assert check_all(MUTANTS) == []
    assert len(MUTANTS) >= 30


def _model(rng, n_steps=25, n=9, p=3, m=2):
    """A random model of the pass's structure: ``p`` dense rows (a few columns always
    zero), decaying states with process noise, two considered states."""
    rows = np.zeros((n_steps, p, n))
    rows[:, :, :p] = np.eye(p) + 0.05 * rng.standard_normal((n_steps, p, p))
    rows[:, :, p:n - 1] = 0.3 * rng.standard_normal((n_steps, p, n - 1 - p))
    diag = np.concatenate([np.ones(p), rng.uniform(0.6, 0.95, n - p)])
    q = np.concatenate([np.zeros(p), rng.uniform(0.01, 0.1, n - p)])
    h = rng.standard_normal((n_steps, m, n))
    h[:, :, 4] = 0.0                                  # a state never measured
    a = rng.standard_normal((n, n))
    p0 = a @ a.T / n + np.eye(n)
    mask = np.ones(n)
    mask[-2:] = 0.0
    r = np.array([0.5, 2.0])
    return rows, diag, q, h, p0, mask, r


def _reference(rows, diag, q, h, p0, mask, r, given=None):
    """The Joseph-form pass written with dense numpy matrices."""
    n_steps, p, n = rows.shape
    P = p0.copy()
    var, gains, ps = [np.diag(P).copy()], [], []
    for k in range(n_steps):
        F = np.diag(diag)
        F[:p] = rows[k]
        P = F @ P @ F.T
        P[p:, p:] += np.diag(q[p:])
        H = h[k]
        S = H @ P @ H.T + np.diag(r)
        K = (P @ H.T @ np.linalg.inv(S)) * mask[:, None] if given is None else given[k]
        IKH = np.eye(n) - K @ H
        P = IKH @ P @ IKH.T + K @ np.diag(r) @ K.T
        var.append(np.diag(P).copy())
        gains.append(K)
        ps.append(P)
    return P, np.array(var), np.array(gains), np.array(ps)


def _pass(rows, diag, q, h, p0, mask, r):
    n_steps, p, n = rows.shape
    P = p0.copy()
    var, gains = np.empty((n_steps + 1, n)), np.empty((n_steps, n, 2))
    keep = np.ones(n_steps, dtype=np.bool_)
    grid = np.empty((n_steps, n, n))
    worst = np.zeros(1)
    _joseph_pass(rows, diag, q, h, r, P, mask, gains, var, keep, grid, worst)
    return P, var, gains, grid, worst[0]


def test_joseph_pass_with_process_noise_and_consider_states():
    """The compiled pass equals the dense Joseph recursion with decay, process noise,
    considered states (gain rows 0) and unequal channel noise; its recorded variances,
    gains and grid covariances are those of each step."""
    rng = np.random.default_rng(3)
    rows, diag, q, h, p0, mask, r = _model(rng)
    P, var, gains, grid, worst = _pass(rows, diag, q, h, p0, mask, r)
    Pr, var_r, gains_r, grid_r = _reference(rows, diag, q, h, p0, mask, r)
    np.testing.assert_allclose(P, Pr, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(var, var_r, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gains, gains_r, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(grid, grid_r, rtol=1e-10, atol=1e-12)
    assert np.all(gains[:, -2:] == 0.0)
    # the largest asymmetry before symmetrizing: round-off, above 0 over 25 steps
    assert 0.0 < worst < 1e-12


def test_given_gain_pass_is_the_dense_joseph_recursion():
    """The structured given-gain pass of the suboptimal analysis equals the dense Joseph
    recursion with the same gains (variances, gains and grid covariances of each step),
    with ungained states, never-measured states and always-zero transition columns."""
    rng = np.random.default_rng(4)
    rows, diag, q, h, p0, mask, r = _model(rng)
    n_steps, _, n = rows.shape
    given = 0.1 * rng.standard_normal((n_steps, n, 2))
    given[:, [1, 6]] = 0.0                       # states the filter never corrects
    sm = StateModel(rows, diag, q, h, p0, mask)
    steps = np.arange(1, n_steps + 1)
    P, var, gains, grid = run_pass(sm, r, given=given, grid_steps=steps)
    Pr, var_r, gains_r, grid_r = _reference(rows, diag, q, h, p0, mask, r, given)
    np.testing.assert_allclose(P, Pr, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(var, var_r, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(gains, given)
    np.testing.assert_allclose(grid, grid_r, rtol=1e-10, atol=1e-12)


def test_augmented_filter_kernel_is_the_recursion():
    """The augmented filter's state update: predict with the dense rows and the decay of
    the process states, then add the gains times the innovation; recorded and final."""
    rng = np.random.default_rng(5)
    rows, diag, q, h, p0, mask, r = _model(rng)
    n_steps, p, n = rows.shape
    S, n_rec = 3, 6
    gains = 0.2 * rng.standard_normal((n_steps, n, 2))
    z = rng.standard_normal((S, n_steps, 2))
    x0 = rng.standard_normal((S, n))
    record = np.zeros(n_steps + 1, dtype=np.bool_)
    record[[0, 7, n_steps]] = True
    est, final = np.empty((S, 3, n_rec)), np.empty((S, n))
    _filter_kernel(rows, diag, h, gains, z, x0, record, est, final)
    for s in range(S):
        x, rec = x0[s].copy(), [x0[s][:n_rec].copy()]
        for k in range(n_steps):
            xb = rows[k] @ x
            x = diag * x
            x[:p] = xb
            x = x + gains[k] @ (z[s, k] - h[k] @ x)
            if record[k + 1]:
                rec.append(x[:n_rec].copy())
        np.testing.assert_allclose(final[s], x, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(est[s], np.array(rec), rtol=1e-12, atol=1e-14)


@pytest.fixture(scope="module")
def ci():
    sc = load_scenario(CI)
    m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
    return sc, m


@pytest.mark.parametrize("closed", [False, True])
def test_linear_truth_is_the_linear_recursion(ci, closed):
    """The compiled linear truth: x_k = Phi x_{k-1} + B_u ((E + Gamma) u + gyro error),
    z_k = H x_k + noise + accelerometer error, and the loop's update of u from z (the
    closed loop with the scenario's gains), as dense numpy products."""
    sc, m = ci
    disc = m.disc
    n_steps = disc.phi_dyn.shape[0]
    S = 2
    rng = np.random.default_rng(6)
    params, noise = draw_batch(m.prior_sd, sc.sensors.noise_sd_m_per_s2, n_steps, 11, range(S))
    params = params * 30.0                      # errors large enough that Gamma u matters
    accel = 1e-5 * rng.standard_normal((S, n_steps, 2))
    gyro = 1e-7 * rng.standard_normal((S, n_steps, 3))
    gains = (replace(sc, calibration=LoopConfig(scheme="closed-loop")).calibration
             .gains(sc.site) if closed else None)
    g = 9.81
    rec = simulate_linear(disc, params, noise, loop_gains=gains, gravity=g, accel_err=accel,
                          gyro_err=gyro)
    step = disc.times_s[1] - disc.times_s[0]
    for s in range(S):
        x = params[s].copy()
        u, integ = np.zeros(3), np.zeros(2)
        beta, z, us = [x[:3].copy()], [], []
        for k in range(n_steps):
            xb = disc.phi_dyn[k] @ x
            if closed:
                us.append(u)
                xb = xb + disc.b_u[k] @ (u + x[3:12].reshape(3, 3) @ u)
            xb = xb + disc.b_u[k] @ gyro[s, k]
            x[:3] = xb
            zk = disc.h[k] @ x + noise[s, k] + accel[s, k]
            z.append(zk)
            if closed:
                e1, e2 = zk[1] / g, -zk[0] / g
                integ += np.array([e1, e2]) * step
                u = np.array([-(gains[0] * e1 + gains[1] * integ[0]),
                              -(gains[0] * e2 + gains[1] * integ[1]), gains[2] * integ[0]])
            beta.append(x[:3].copy())
        scale = np.abs(np.array(z)).max()
        np.testing.assert_allclose(rec.z[s], np.array(z), rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(rec.beta[s], np.array(beta), rtol=1e-9,
                                   atol=1e-9 * np.abs(beta).max())
        if closed:
            np.testing.assert_allclose(rec.u[s], np.array(us), rtol=1e-9,
                                       atol=1e-9 * np.abs(us).max())


def test_iterated_weighs_each_channel_by_its_own_noise(ci):
    """With unequal noise on the two accelerometers the batch (whose first pass is shared)
    gives each seed the estimates and covariances of its own full passes alone bit for
    bit (each channel weighted by its own variance), and the posterior differs from the
    equal-noise one."""
    sc, m = ci
    n_steps = m.phi_dyn.shape[0]
    steps = grid_steps(n_steps, 600)
    params, noise = draw_batch(m.prior_sd, sc.sensors.noise_sd_m_per_s2, n_steps, 13, range(3))
    ti = truth_inputs(sc.site, sc.program, sc.sensors.step_s)
    z = simulate_nonlinear(ti, params, noise, record_steps=steps).z
    r = m.r * np.array([1.0, 9.0])
    a = run_iterated(ti, m.prior_sd, r, z, steps, max_iter=3)
    for s in range(z.shape[0]):
        b = run_iterated(ti, m.prior_sd, r, z[s:s + 1], steps, max_iter=3)
        np.testing.assert_array_equal(a.x[s], b.x[0])
        np.testing.assert_array_equal(a.cov[s], b.cov[0])
    c = run_iterated(ti, m.prior_sd, m.r, z, steps, max_iter=3)
    assert not np.allclose(a.cov[:, -1], c.cov[:, -1])


def test_gauss_newton_step_is_the_regularized_solve():
    """One Gauss-Newton step from normal equations Y, g about x: the step (I + Y)^-1 (g -
    x), the covariance (I + Y)^-1 and the step's largest component in posterior sigmas
    (the convergence test's statistic)."""
    from mcstudy.estimation.gauss_newton import gn_step
    rng = np.random.default_rng(14)
    n = 23
    a = rng.standard_normal((n, 3 * n)) * np.logspace(0, 4, n)[:, None]
    Y = a @ a.T
    g, x = rng.standard_normal(n) * 100.0, rng.standard_normal(n)
    d, p0, worst = gn_step(Y, g, x, np.eye(n))
    cov = np.linalg.inv(np.eye(n) + Y)
    np.testing.assert_allclose(d, cov @ (g - x), rtol=1e-8, atol=1e-12 * np.abs(d).max())
    np.testing.assert_allclose(p0, cov, rtol=1e-8, atol=1e-14 * np.abs(cov).max())
    sig = np.abs(d) / np.sqrt(np.diag(cov))
    assert worst == pytest.approx(sig.max(), rel=1e-8)
    assert worst > 5 * np.abs(d).max()             # posterior sigmas below 1: they matter
