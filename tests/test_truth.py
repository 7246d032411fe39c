"""Nonlinear truth: integrator against solve_ivp, and the linear model against it."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mcstudy.model.errormodel import ALPHA, BETA, DELTA, DF, GAMMA, NU, RHO, discretize
from mcstudy.model.program import commanded
from mcstudy.physics.rotation import exp_so3, log_so3, skew
from mcstudy.sim.truth import (
    draw_parameters,
    simulate_linear,
    simulate_nonlinear,
    truth_inputs,
)


def _reference_truth(program, site, params, times):
    """dC/dt = -[(omega_z - C omega_x) x] C in the x frame by DOP853 (independent path)."""
    ig = np.eye(3) + params[GAMMA].reshape(3, 3)
    nu, rho = params[NU], params[RHO]

    def rhs(t, y):
        C = y.reshape(3, 3)
        _, w_y, _ = commanded(program, site, [t])
        f_z = C @ site.f_x
        omega = ig @ w_y[0] + nu + np.cross(rho, f_z) - C @ site.omega_x
        return (-skew(omega) @ C).ravel()

    sol = solve_ivp(rhs, (0.0, times[-1]), exp_so3(-params[BETA]).ravel(), t_eval=times,
                    method="DOP853", rtol=1e-12, atol=1e-14)
    C = sol.y.T.reshape(-1, 3, 3)
    L, _, f_y = commanded(program, site, times)
    f_z = C @ site.f_x
    d, df, al = params[DELTA], params[DF], params[ALPHA][0]
    z = np.stack([(1 + d[0]) * f_z[:, 0] + df[0],
                  (1 + d[1]) * f_z[:, 1] + al * f_z[:, 0] + df[1]], axis=-1) - f_y[:, :2]
    beta = -log_so3(C @ np.swapaxes(L, 1, 2))
    return z, beta


def test_nonlinear_truth_matches_solve_ivp(short_program, site, prior):
    # large errors (10x the paper prior for the instruments) exercise the integrator
    rng = np.random.default_rng(7)
    params = draw_parameters(prior.sd_si * np.r_[np.ones(3), 10 * np.ones(20)], rng, 1)
    ti = truth_inputs(site, short_program, 1.0)
    rec = simulate_nonlinear(ti, params, np.zeros((1, len(ti.times_s) - 1, 2)))
    times = ti.times_s[[100, 299, 300, 301, 700, 1200]]
    z_ref, beta_ref = _reference_truth(short_program, site, params[0], times)
    idx = (times / 1.0).astype(int)
    # 3e-11 m/s^2 = 0.003 mGal, a three-millionth of the per-sample noise; the reference
    # itself is good to about 5e-12 (its rtol 1e-12 on C times g)
    np.testing.assert_allclose(rec.z[0, idx - 1], z_ref, rtol=0, atol=3e-11)
    np.testing.assert_allclose(rec.beta[0, idx], beta_ref, rtol=0, atol=5e-12)


def test_zero_errors_give_zero_measurements(paper):
    ti = truth_inputs(paper.site, paper.program, 1.0)
    n = len(ti.times_s) - 1
    rec = simulate_nonlinear(ti, np.zeros((1, 23)), np.zeros((1, n, 2)))
    # round-off of 10 800 rotation products: far below a micro-Gal
    assert np.abs(rec.z).max() < 1e-10           # m/s^2
    assert np.abs(rec.beta).max() < 1e-11        # rad


def test_linear_model_is_first_order_of_truth(short_program, site, prior):
    """Residual truth - linear is second order: halving the errors quarters it."""
    rng = np.random.default_rng(3)
    params = draw_parameters(prior.sd_si, rng, 3)
    disc = discretize(site, short_program, 1.0)
    ti = truth_inputs(site, short_program, 1.0)
    zero = np.zeros((3, disc.steps, 2))
    res = []
    for eps in (0.2, 0.1, 0.05):
        nl = simulate_nonlinear(ti, eps * params, zero)
        li = simulate_linear(disc, eps * params, zero)
        lin = np.abs(li.z).max()
        r = np.abs(nl.z - li.z).max()
        assert r < 0.05 * lin                     # first-order agreement
        res.append(r)
    ratios = np.array(res[:-1]) / np.array(res[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.03)   # second-order residual


def test_noise_enters_measurements_additively(short_program, site, prior):
    rng = np.random.default_rng(11)
    params = draw_parameters(prior.sd_si, rng, 2)
    disc = discretize(site, short_program, 1.0)
    noise = rng.standard_normal((2, disc.steps, 2)) * 1e-4
    ti = truth_inputs(site, short_program, 1.0)
    a = simulate_nonlinear(ti, params, noise)
    b = simulate_nonlinear(ti, params, np.zeros_like(noise))
    np.testing.assert_allclose(a.z - b.z, noise, rtol=0, atol=1e-14)  # ulps of 10 m/s^2
    np.testing.assert_array_equal(a.beta, b.beta)
    lin = simulate_linear(disc, params, noise)
    lin0 = simulate_linear(disc, params, np.zeros_like(noise))
    np.testing.assert_allclose(lin.z - lin0.z, noise, rtol=0, atol=1e-16)


def test_draws_follow_the_prior(prior):
    """Exact chi-square test per parameter: sum (x / sigma)^2 over 40 000 draws is
    chi-square of 40 000 dof, accepted in its central 1 - 1e-3 / 23 (the 23 tests
    together: false-alarm rate 1e-3). That bounds every sample sd within 1.5 % of the
    prior sigma; a draw 3 % off fails for every parameter."""
    from scipy import stats
    x = draw_parameters(prior.sd_si, np.random.default_rng(5), 40000)
    assert x.shape == (40000, 23)
    q = np.sum((x / prior.sd_si) ** 2, axis=0)
    lo, hi = stats.chi2.ppf([0.5e-3 / 23, 1 - 0.5e-3 / 23], 40000)
    assert np.all((lo <= q) & (q <= hi)), q / 40000
    assert np.sqrt(hi / 40000) < 1.015 and np.sqrt(lo / 40000) > 0.985
    assert not np.any((lo <= 1.03**2 * q) & (1.03**2 * q <= hi))
    assert np.abs(x.mean(axis=0) / prior.sd_si).max() < 4.3 / np.sqrt(40000)  # 1e-3 / 23 each
    again = draw_parameters(prior.sd_si, np.random.default_rng(5), 40000)
    np.testing.assert_array_equal(x, again)


def test_states_at_a_step(short_program, site, prior):
    disc = discretize(site, short_program, 1.0)
    params = draw_parameters(prior.sd_si, np.random.default_rng(1), 2)
    rec = simulate_linear(disc, params, np.zeros((2, disc.steps, 2)))
    x = rec.states(disc.steps)
    np.testing.assert_array_equal(x[:, 3:], params[:, 3:])
    np.testing.assert_array_equal(x[:, :3], rec.beta[:, -1])
    with pytest.raises(IndexError):
        rec.states(disc.steps + 1)


def test_each_parameter_column_matches_finite_differences(short_program, site, prior):
    """Central differences of the nonlinear truth, one parameter at a time (23 seeds in
    one batch), against the linear model's response to the same unit perturbation."""
    disc = discretize(site, short_program, 1.0)
    ti = truth_inputs(site, short_program, 1.0)
    eps = 1e-2 * np.diag(prior.sd_si)                      # 1 % of each prior sigma
    zero = np.zeros((23, disc.steps, 2))
    plus = simulate_nonlinear(ti, eps, zero)
    minus = simulate_nonlinear(ti, -eps, zero)
    fd_z = (plus.z - minus.z) / 2.0
    fd_beta = (plus.beta - minus.beta) / 2.0
    lin = simulate_linear(disc, eps, zero)
    for i in range(23):
        scale = np.abs(lin.z[i]).max()
        # central differences cancel the second-order term; what is left is third order
        np.testing.assert_allclose(fd_z[i], lin.z[i], rtol=0, atol=1e-6 * scale + 1e-15)
        bscale = np.abs(lin.beta[i]).max()
        np.testing.assert_allclose(fd_beta[i], lin.beta[i], rtol=0, atol=1e-6 * bscale + 1e-16)


def test_compiled_kernel_equals_numpy_reference(paper):
    from mcstudy.sim.truth import simulate_nonlinear_reference
    ti = truth_inputs(paper.site, paper.program, 1.0)
    n = len(ti.times_s) - 1
    rng = np.random.default_rng(2)
    params = draw_parameters(paper.prior.sd_si, rng, 3)
    noise = rng.standard_normal((3, n, 2)) * 1e-4
    fast = simulate_nonlinear(ti, params, noise)
    ref = simulate_nonlinear_reference(ti, params, noise)
    # same algorithm, different evaluation order: round-off only (z ~ 1e-2, beta ~ 1e-2)
    np.testing.assert_allclose(fast.z, ref.z, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fast.beta, ref.beta, rtol=0, atol=1e-14)


def test_a_seed_does_not_depend_on_its_batch(paper):
    """Bit-identical per-seed results whatever the batch (needed for chunk-free MC)."""
    ti = truth_inputs(paper.site, paper.program, 1.0)
    disc = discretize(paper.site, paper.program, 1.0)
    n = len(ti.times_s) - 1
    rng = np.random.default_rng(4)
    params = draw_parameters(paper.prior.sd_si, rng, 5)
    noise = rng.standard_normal((5, n, 2)) * 1e-4
    grid = np.arange(0, n + 1, 600)
    for sim, arg in ((simulate_nonlinear, ti), (simulate_linear, disc)):
        batch = sim(arg, params, noise, record_steps=grid)
        alone = sim(arg, params[2:3], noise[2:3], record_steps=grid)
        np.testing.assert_array_equal(batch.z[2:3], alone.z)
        np.testing.assert_array_equal(batch.beta[2:3], alone.beta)
        np.testing.assert_array_equal(batch.steps, grid)
