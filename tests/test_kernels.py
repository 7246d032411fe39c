"""Compiled kernels: a seed's numbers do not depend on its batch or on threads and
processes, the kernels give the numbers of their numpy references, the 3 x 3 attitude
product is numpy's sum of products, and the optional additive truth errors enter where
they should."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT

from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.estimators import grid_steps, prepare_linear, run_linear
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import NU, RHO
from mcstudy.sim.rng import draw_batch
from mcstudy.sim.batched import rotate_batch
from mcstudy.sim.truth import simulate_linear, simulate_nonlinear, truth_inputs
from mcstudy.studies.montecarlo import _workers, run_montecarlo

CI = ROOT / "scenarios" / "ci-consistency.toml"


@pytest.fixture(scope="module")
def setup():
    sc = load_scenario(CI)
    m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
    n = m.phi_dyn.shape[0]
    steps = grid_steps(n, 60)
    params, noise = draw_batch(m.prior_sd, sc.sensors.noise_sd_m_per_s2, n, 7, range(5))
    ti = truth_inputs(sc.site, sc.program, sc.sensors.step_s)
    return sc, m, steps, params, noise, ti


def test_attitude_product_is_the_numpy_sum_of_products():
    """rotate_batch is ``(r0 c0 + r1 c1) + r2 c2`` per entry, each operation rounded once:
    numpy's elementwise products and sums of the same terms bit for bit (no fused
    multiply-add anywhere), and ``rot @ ci`` within the bound of a three-term dot
    product (Higham, 3.1: gamma_3 |rot| |ci|)."""
    rng = np.random.default_rng(17)
    S = 2000
    a = rng.standard_normal((3, 3, S))
    c = rng.standard_normal((3, 3, S)) * 10.0 ** rng.integers(-8, 8, S)
    want = a[:, 0:1] * c[0] + a[:, 1:2] * c[1] + a[:, 2:3] * c[2]
    got = c.copy()
    rotate_batch(a, got, np.empty((3, S)))
    np.testing.assert_array_equal(got, want)
    gamma3 = 3 * 2.0**-53 / (1 - 3 * 2.0**-53)
    exact = np.einsum("ijs,jks->iks", a, c)
    bound = np.einsum("ijs,jks->iks", np.abs(a), np.abs(c))
    assert np.all(np.abs(got - exact) <= 2 * gamma3 * bound)


@pytest.mark.parametrize("truth", ["linear", "nonlinear"])
def test_a_seed_gives_the_same_bits_alone_and_in_any_batch(setup, truth):
    sc, m, steps, params, noise, ti = setup

    def sim(p, e):
        if truth == "linear":
            return simulate_linear(m.disc, p, e, record_steps=steps)
        return simulate_nonlinear(ti, p, e, record_steps=steps)
    batch = sim(params, noise)
    lin = prepare_linear(m, steps)
    est = run_linear(lin, batch.z)
    for s in (0, 3):
        alone = sim(params[s:s + 1], noise[s:s + 1])
        np.testing.assert_array_equal(alone.z[0], batch.z[s])
        np.testing.assert_array_equal(alone.beta[0], batch.beta[s])
        np.testing.assert_array_equal(run_linear(lin, alone.z).x[0], est.x[s])
    pair = sim(params[1:3], noise[1:3])
    np.testing.assert_array_equal(pair.z, batch.z[1:3])


def test_threads_and_processes_give_the_same_bits():
    sc = load_scenario(CI)
    cfg = replace(sc.montecarlo, seeds=6, chunk_size=2)
    one = run_montecarlo(sc, cfg, jobs=1)
    threads = run_montecarlo(sc, cfg, jobs=2)
    loky = run_montecarlo(sc, cfg, jobs=2, backend="loky")
    for other in (threads, loky):
        np.testing.assert_array_equal(one.true_final, other.true_final)
        for name, s in one.estimators.items():
            o = other.estimators[name]
            for field in ("mean_error", "rms_error", "rms_over_sd", "anees", "nees_grid",
                          "estimate_final", "iterations"):
                np.testing.assert_array_equal(getattr(s, field), getattr(o, field), err_msg=field)


def test_workers_are_capped_at_chunks_and_cores():
    from mcstudy.config.limits import cores as _cores
    cores = _cores()
    assert _workers(8, 3) == min(3, cores)
    assert _workers(1, 50) == 1
    assert _workers(64, 1000) == cores


@pytest.mark.parametrize("truth", ["linear", "nonlinear"])
def test_zero_additive_errors_change_no_bit(setup, truth):
    sc, m, steps, params, noise, ti = setup
    S, N = noise.shape[:2]
    zero_a, zero_g = np.zeros((S, N, 2)), np.zeros((S, N, 3))
    if truth == "linear":
        a = simulate_linear(m.disc, params, noise, record_steps=steps)
        b = simulate_linear(m.disc, params, noise, record_steps=steps, accel_err=zero_a,
                            gyro_err=zero_g)
    else:
        a = simulate_nonlinear(ti, params, noise, record_steps=steps)
        b = simulate_nonlinear(ti, params, noise, record_steps=steps, accel_err=zero_a,
                               gyro_err=zero_g)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.beta, b.beta)


def test_additive_accelerometer_error_adds_to_the_measurements(setup):
    sc, m, steps, params, noise, ti = setup
    S, N = noise.shape[:2]
    err = np.random.default_rng(3).standard_normal((S, N, 2)) * 1e-4
    a = simulate_nonlinear(ti, params, noise, record_steps=steps)
    b = simulate_nonlinear(ti, params, noise, record_steps=steps, accel_err=err)
    np.testing.assert_allclose(b.z - a.z, err, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.beta, b.beta)         # the attitude does not see it


def test_constant_gyro_error_is_a_drift(setup):
    """A constant additive rate error acts exactly as that much more gyro drift in the
    nonlinear truth, and to round-off in the linear one (through ``b_u``)."""
    sc, m, steps, params, noise, ti = setup
    S, N = noise.shape[:2]
    e = np.array([3e-7, -2e-7, 1e-7])                      # rad/s, about 0.06 deg/h
    more = params.copy()
    more[:, NU] = params[:, NU] + e
    const = np.broadcast_to(e, (S, N, 3))
    a = simulate_nonlinear(ti, more, noise, record_steps=steps)
    b = simulate_nonlinear(ti, params, noise, record_steps=steps, gyro_err=const)
    np.testing.assert_array_equal(a.z, b.z)
    la = simulate_linear(m.disc, more, noise, record_steps=steps)
    lb = simulate_linear(m.disc, params, noise, record_steps=steps, gyro_err=const)
    np.testing.assert_allclose(lb.beta, la.beta, rtol=0, atol=1e-12 * np.abs(la.beta).max())
    with pytest.raises(ValueError, match="shape"):
        simulate_nonlinear(ti, params, noise, gyro_err=np.zeros((S, N, 2)))


def test_a_remembered_covariance_pass_is_the_pass(setup):
    """The second identical pass comes from memory: same numbers, any subset of the grid,
    and arrays the caller may change without touching the next answer."""
    from mcstudy.estimation import kalman
    sc, m, steps, params, noise, ti = setup
    grid = steps[steps > 0]
    kalman._PASSES.clear()
    first = kalman.covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23), grid_steps=grid)
    assert len(kalman._PASSES) == 1
    again = kalman.covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23), grid_steps=grid)
    part = kalman.covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23), grid_steps=grid[::3])
    kalman._PASSES.clear()
    fresh = kalman.covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23), grid_steps=grid[::3])
    for a, b in ((first, again), (part, fresh)):
        for f in ("p_final", "variances", "gains", "p_grid"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        assert (a.min_eigenvalue, a.max_asymmetry) == (b.min_eigenvalue, b.max_asymmetry)
    fresh.gains[:] = 0.0                          # the caller changes its copy
    third = kalman.covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23), grid_steps=grid[::3])
    np.testing.assert_array_equal(third.gains, first.gains)


@pytest.mark.parametrize("scheme", ["open", "closed"])
def test_nonlinear_truth_is_the_numpy_reference(setup, scheme):
    """The compiled nonlinear truth is simulate_nonlinear_reference's recursion to
    round-off, with and without the closed loop (the paper's levelling gains and an
    azimuth gain) and the additive errors, for large errors too (30 times the prior)."""
    from mcstudy.sim.truth import simulate_nonlinear_reference
    sc, m, steps, params, noise, ti = setup
    S, N = noise.shape[:2]
    gains = np.zeros(3)
    if scheme == "closed":
        cl = load_scenario(ROOT / "scenarios" / "paper-closed-loop.toml")
        gains = np.array(cl.calibration.gains(sc.site), dtype=float)
        gains[2] = 1e-4
    rng = np.random.default_rng(11)
    extra = {"accel_err": rng.standard_normal((S, N, 2)) * 1e-4,
             "gyro_err": rng.standard_normal((S, N, 3)) * 1e-7}
    for p, kw in ((params, {}), (params * 30.0, extra)):
        a = simulate_nonlinear(ti, p, noise, loop_gains=gains, **kw)
        b = simulate_nonlinear_reference(ti, p, noise, loop_gains=gains, **kw)
        # the same operations in another order: round-off over 3600 steps, seen up to
        # 1.4e-14 m/s^2 in z (of up to 4.5), 1.5e-14 rad in beta (of up to 2) and 5e-17
        # rad/s in u (of up to 1e-2); allowed: 1e-12, 1e-13, 1e-15
        np.testing.assert_allclose(a.z, b.z, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.beta, b.beta, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(a.steps, b.steps)
        if scheme == "closed":
            np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-15)
            assert np.abs(a.u).max() > 1e-4               # the loop acted
        else:
            assert a.u is None and b.u is None


@pytest.mark.parametrize("max_iter", [1, 3, 8])
def test_iterations_of_a_seed_do_not_depend_on_its_batch(setup, max_iter):
    """The Gauss-Newton passes batched over the seeds still iterating give each seed the
    estimates, covariances and iteration counts it gets alone (a batch of one, every
    pass in full) and in another batch, bit for bit, though the open-loop batch shares
    its first pass; seeds stop when they converge (different counts in one batch), with
    and without a closed loop."""
    from mcstudy.estimation.estimators import run_iterated
    sc, m, steps, params, noise, ti = setup
    p = params.copy()
    p[0] *= 20.0                            # one seed far from the prior: more iterations
    z = simulate_nonlinear(ti, p, noise, record_steps=steps).z
    for u in (None, np.random.default_rng(5).standard_normal(noise.shape[:2] + (3,)) * 1e-6):
        a = run_iterated(ti, m.prior_sd, m.r, z, steps, max_iter=max_iter, u=u)
        pair = run_iterated(ti, m.prior_sd, m.r, z[2:4], steps, max_iter=max_iter,
                            u=None if u is None else u[2:4])
        for s in range(z.shape[0]):
            b = run_iterated(ti, m.prior_sd, m.r, z[s:s + 1], steps, max_iter=max_iter,
                             u=None if u is None else u[s:s + 1])
            for f in ("x", "cov", "iterations", "converged"):
                np.testing.assert_array_equal(getattr(a, f)[s], getattr(b, f)[0], err_msg=f)
                if s in (2, 3):
                    np.testing.assert_array_equal(getattr(pair, f)[s - 2], getattr(b, f)[0],
                                                  err_msg=f)
    if max_iter == 8:
        assert len(set(a.iterations.tolist())) > 1      # the masks were exercised


def test_one_gauss_newton_pass_is_the_normal_equations_of_the_truth(setup):
    """The first Gauss-Newton step about the prior mean is numpy's regularized solve
    ``(I + J^T R^-1 J)^-1 J^T R^-1 (z - h(0))``, ``J`` the central differences of the
    compiled truth (itself the numpy reference's, test above): the estimate within 1e-4
    posterior sigma (seen 5.0e-6), the covariance within 3e-5 in correlation units (seen
    1.1e-6), the grid misalignment within 5e-8 rad (seen 1.1e-9 of 3e-2). The pass
    propagates the sensitivity to first order within a step and the debalance coupling
    by Euler; the differences of step 1e-3 sigma are exact to about 1e-6."""
    from mcstudy.estimation.estimators import run_iterated
    sc, m, steps, params, noise, ti = setup
    n_steps, n = noise.shape[1], 23
    sd, h = m.prior_sd, 1e-3
    z = simulate_nonlinear(ti, params[:2], noise[:2], record_steps=steps).z
    rows = np.concatenate([np.zeros((1, n)), np.eye(n) * h, -np.eye(n) * h]) * sd
    sim = simulate_nonlinear(ti, rows, np.zeros((len(rows), n_steps, 2)), record_steps=steps)
    jac = ((sim.z[1:n + 1] - sim.z[n + 1:]) / (2 * h)).transpose(1, 2, 0)   # (N, 2, 23)
    w = jac / np.asarray(m.r)[:, None]
    P = np.linalg.inv(np.eye(n) + np.einsum("kci,kcj->ij", w, jac))
    sens = (sim.beta[1:n + 1] - sim.beta[n + 1:]) / (2 * h)                # (23, G, 3)
    est = run_iterated(ti, sd, m.r, z, steps, max_iter=1)
    sig = np.sqrt(np.diag(P))
    for s in range(2):
        x = P @ np.einsum("kci,kc->i", w, z[s] - sim.z[0])
        np.testing.assert_array_less(np.abs(est.x[s, -1, 3:] - x[3:]), 1e-4 * sig[3:])
        np.testing.assert_array_less(np.abs(est.cov[s, -1, 3:, 3:] - P[3:, 3:]),
                                     3e-5 * np.outer(sig[3:], sig[3:]))
        beta = sim.beta[0] + np.einsum("jgi,j->gi", sens, x)
        np.testing.assert_allclose(est.x[s, :, :3] * sd[:3], beta, rtol=0, atol=5e-8)


def test_a_second_gauss_newton_pass_linearizes_about_the_first_estimate(setup):
    """The second pass's covariance is numpy's ``(I + J^T R^-1 J)^-1`` with ``J`` the
    central differences of the compiled truth about the first step's estimate (initial
    attitude error and parameters), for a seed with a debalance of 30 prior sigmas and
    errors all along the state, where the terms that vanish about the prior mean (the
    debalance's and the misalignment's coupling into the sensitivity) count: within 3e-5
    in correlation units (seen 1e-6; about the prior mean instead, 2e-2); the attitude
    error's covariance on the grid, through the finite-difference sensitivities, within
    1e-3 (seen 8.3e-5: first order within a step; a sign error in the grid
    sensitivity's misalignment term gives 0.38)."""
    from mcstudy.estimation.estimators import run_iterated
    sc, m, steps, params, noise, ti = setup
    n_steps, n = noise.shape[1], 23
    sd, h = m.prior_sd, 1e-3
    assert steps[0] == 0
    p = params[:1].copy()
    p[0, RHO] = 30.0 * sd[RHO]
    z = simulate_nonlinear(ti, p, noise[:1], record_steps=steps).z
    first = run_iterated(ti, sd, m.r, z, steps, max_iter=1)
    x1 = np.r_[first.x[0, 0, :3], first.x[0, -1, 3:]]      # beta at t = 0, parameters
    est = run_iterated(ti, sd, m.r, z, steps, max_iter=2)
    assert est.iterations[0] == 2
    rows = (x1 + np.concatenate([np.eye(n) * h, -np.eye(n) * h])) * sd
    sim = simulate_nonlinear(ti, rows, np.zeros((len(rows), n_steps, 2)), record_steps=steps)
    jac = ((sim.z[:n] - sim.z[n:]) / (2 * h)).transpose(1, 2, 0)          # (N, 2, 23)
    P = np.linalg.inv(np.eye(n) + np.einsum("kci,kcj->ij", jac / np.asarray(m.r)[:, None],
                                            jac))
    sig = np.sqrt(np.diag(P))
    np.testing.assert_array_less(np.abs(est.cov[0, -1, 3:, 3:] - P[3:, 3:]),
                                 3e-5 * np.outer(sig[3:], sig[3:]))
    sens = (sim.beta[:n] - sim.beta[n:]) / (2 * h) / sd[:3]                # (23, G, 3)
    cb = np.einsum("jgi,jk,kgl->gil", sens, P, sens)
    sb = np.sqrt(np.einsum("gii->gi", cb))
    np.testing.assert_array_less(np.abs(est.cov[0, :, :3, :3] - cb),
                                 1e-3 * sb[:, :, None] * sb[:, None, :])


def test_fast_nees_is_numpy_nees():
    """NEES with one Cholesky factor per covariance and block equals consistency.nees and
    group_nees to round-off, shared or per-seed covariances, with states scaled over eight
    decades (the relative difference is of order the correlation matrix's condition
    number times the epsilon: 1e-9 bounds it here); a singular covariance raises as
    ``nees`` does."""
    from mcstudy.estimation import fastnees
    from mcstudy.estimation.consistency import group_nees, nees
    from mcstudy.studies.montecarlo import GROUP_SLICES
    rng = np.random.default_rng(23)
    S, G, n = 7, 9, 23
    for lead in (1, S):
        a = rng.standard_normal((lead, G, n, n))
        scale = np.logspace(-8, 0, n)
        cov = (a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(n)) * scale[:, None] * scale
        err = rng.standard_normal((S, G, n)) * np.sqrt(scale)
        err[3, 2, 5] = np.nan
        got = fastnees.nees_and_groups(err, cov, GROUP_SLICES)
        for g, ref in zip(got, (nees(err, cov), group_nees(err, cov, GROUP_SLICES))):
            assert g.shape == ref.shape
            np.testing.assert_array_equal(np.isnan(g), np.isnan(ref))
            np.testing.assert_allclose(g, ref, rtol=1e-9)
    cov[0, 0] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        fastnees.nees_and_groups(err, cov, GROUP_SLICES)


@pytest.mark.parametrize("kb", [8, 5])
def test_normal_equations_add_step_by_step(kb):
    """The blocked normal-equation sums equal the plain step-by-step additions
    (a zero Jacobian entry skipped) bit for bit: on finite blocks with zero entries (the
    vectorized sums) and on blocks with a non-finite Jacobian entry or residual (the
    exact ones: a residual of inf beside a zero Jacobian entry is skipped, not 0 * inf)."""
    from mcstudy.estimation.gauss_newton import BLOCK, normal_equations
    rng = np.random.default_rng(29)
    n, lanes = 23, 24
    rinv = np.array([1.0 / 3e-9, 1.0 / 7e-9])
    for bad in (None, "jacobian", "residual"):
        jb = rng.standard_normal((n, BLOCK, 2, lanes)) * 1e-3
        jb[rng.random(jb.shape) < 0.2] = 0.0
        jb[:, :, :, 5] = -0.0
        rb = rng.standard_normal((BLOCK, 2, lanes)) * 1e-5
        if bad == "jacobian":
            jb[4, 1, 0, 7] = np.inf
        elif bad == "residual":
            jb[:, 2, 1, 9] = 0.0
            jb[3, 2, 1, 9] = 1e-3
            rb[2, 1, 9] = np.inf
        Y0 = rng.standard_normal((n, n, lanes)) * 1e-2
        g0 = rng.standard_normal((n, lanes)) * 1e-2
        Y0[:, :, 5], g0[:, 5] = 0.0, 0.0
        Y, g = Y0.copy(), g0.copy()
        want_Y, want_g = Y0.copy(), g0.copy()
        for a in range(lanes):               # one seed's loop, lane by lane
            for k in range(kb):
                for c in range(2):
                    for i in range(n):
                        ji = jb[i, k, c, a] * rinv[c]
                        if ji != 0.0:
                            want_g[i, a] += ji * rb[k, c, a]
                            for j in range(i + 1):
                                want_Y[i, j, a] += ji * jb[j, k, c, a]
        normal_equations(jb, rb, kb, rinv, Y, g)
        low = np.tril(np.ones((n, n), dtype=bool))
        np.testing.assert_array_equal(Y[low], want_Y[low])
        np.testing.assert_array_equal(g, want_g)
        assert np.signbit(Y[:, :, 5]).sum() == 0


@pytest.mark.parametrize("kb", [8, 3])
def test_normal_equations_of_one_channel_rows_are_the_full_sums(kb):
    """With rows 18-22 nonzero in their one channel only (gauss_newton.ONE_CHANNEL, as the
    pass writes them), the sums that skip the other channel's +0 terms are the full
    sums bit for bit, zero entries and -0 included; a nonzero entry in a skipped
    channel would be lost (so the rows must have the pass's shape)."""
    from mcstudy.estimation.gauss_newton import BLOCK, ONE_CHANNEL, normal_equations
    rng = np.random.default_rng(31)
    n, lanes = 23, 12
    rinv = np.array([1.0 / 3e-9, 1.0 / 7e-9])
    jb = rng.standard_normal((n, BLOCK, 2, lanes)) * 1e-3
    jb[rng.random(jb.shape) < 0.2] = 0.0
    jb[:, :, :, 5] = -0.0
    for r, c in enumerate(ONE_CHANNEL):
        jb[18 + r, :, 1 - c, :] = 0.0
    rb = rng.standard_normal((BLOCK, 2, lanes)) * 1e-5
    Y0 = np.tril(rng.standard_normal((n, n, lanes)).transpose(2, 0, 1)).transpose(1, 2, 0)
    g0 = rng.standard_normal((n, lanes)) * 1e-2
    Y0[:, :, 5], g0[:, 5] = 0.0, 0.0
    out = {}
    for one in (False, True):
        Y, g = Y0.copy(), g0.copy()
        normal_equations(jb.copy(), rb.copy(), kb, rinv, Y, g, one)
        out[one] = (Y, g)
    np.testing.assert_array_equal(out[True][0], out[False][0])
    np.testing.assert_array_equal(out[True][1], out[False][1])
    assert np.signbit(out[True][0][:, :, 5]).sum() == 0
    jb[20, 0, 1, 0] = 1e-3                        # not the pass's shape: the sums differ
    Y, g = Y0.copy(), g0.copy()
    normal_equations(jb.copy(), rb.copy(), kb, rinv, Y, g, True)
    Yf, gf = Y0.copy(), g0.copy()
    normal_equations(jb.copy(), rb.copy(), kb, rinv, Yf, gf, False)
    assert not np.array_equal(g, gf)


def test_batched_closed_loop_filter_is_run_linear():
    """The closed-loop linear filter batched over seeds (transition rows built on the fly,
    one Joseph pass per seed in one loop) gives run_linear's estimates and covariances
    bit for bit."""
    from mcstudy.estimation.loopfilter import run_linear_closed
    from mcstudy.studies.montecarlo import _setup
    sc = load_scenario(ROOT / "scenarios" / "paper-closed-loop.toml")
    st = _setup(sc, sc.montecarlo)
    m = st.model
    n = m.phi_dyn.shape[0]
    params, noise = draw_batch(m.prior_sd, sc.sensors.noise_sd_m_per_s2, n, 9, range(3))
    rec = simulate_nonlinear(st.inputs, params, noise, record_steps=st.steps,
                             loop_gains=sc.calibration.gains(sc.site))
    a = run_linear(st.prepared["linear"], rec.z, u=rec.u)
    b = run_linear_closed(st.prepared["linear"], rec.z, rec.u)
    for f in ("steps", "x", "cov", "iterations", "converged"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_flight_model_is_shared_by_assumption_variants():
    """Flight models differing only in the attitude assumptions are one computation (the
    report's flight variants): the same read-only arrays; another azimuth is another."""
    from mcstudy.config.scenario import FlightConfig
    from mcstudy.model import flight as mf
    sc = load_scenario(CI)
    cfg = replace(FlightConfig(), duration_h=0.05)
    a = mf.flight_model(cfg, sc.site, 0.3)
    b = mf.flight_model(replace(cfg, uncalibrated_attitude="prior",
                                calibrated_attitude="gyrocompass"), sc.site, 0.3)
    assert a is b and not a.phi0.flags.writeable
    c = mf.flight_model(cfg, sc.site, 0.4)
    assert c is not a
    np.testing.assert_array_equal(mf._flight_model(cfg, sc.site, 0.3, 60.0).phi0, a.phi0)


def test_grid_covariance_by_blocks_is_the_full_product():
    """The iterated estimator's grid covariance computed by blocks equals the full
    ``T P0 T^T`` over shapes and scales (covariance entries over 12 decades, sensitivities
    over 8): the copied block bit for bit, the product blocks within the round-off of a
    product of three 23 x 23 matrices, whose summation order depends on the BLAS kernel."""
    from mcstudy.estimation.estimators import grid_covariance

    def full(sens, cov0):
        S, G, n = sens.shape[0], sens.shape[1], cov0.shape[-1]
        T = np.broadcast_to(np.eye(n), (S, G, n, n)).copy()
        T[:, :, :3, :] = 0.0
        T[:, :, :3, :18] = sens
        return T, T @ cov0[:, None] @ np.swapaxes(T, -1, -2)

    rng = np.random.default_rng(31)
    n = 23
    # each of the two results is within gamma_2n |T| |P0| |T^T| of the exact product
    # (Higham, Accuracy and Stability, 3.5), so they differ by at most twice that
    gamma = 2 * n * 2.0**-53 / (1 - 2 * n * 2.0**-53)
    for S, G in ((1, 1), (3, 7), (20, 181)):
        a = rng.standard_normal((S, n, n)) * np.logspace(-6, 0, n)
        cov0 = a @ np.swapaxes(a, -1, -2)
        sens = rng.standard_normal((S, G, 3, 18)) * 10.0 ** rng.integers(-4, 4, (S, G, 3, 18))
        T, want = full(sens, cov0)
        got = grid_covariance(sens, cov0)
        # T's identity rows make these entries one exact term plus exact zeros
        np.testing.assert_array_equal(got[:, :, 3:, 3:], want[:, :, 3:, 3:])
        bound = 2 * gamma * (np.abs(T) @ np.abs(cov0[:, None]) @ np.swapaxes(np.abs(T), -1, -2))
        assert np.all(np.abs(got - want) <= bound), np.max(np.abs(got - want) / bound)
