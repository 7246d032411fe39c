"""Estimators: the batched linear filter against filterpy; the Gauss-Newton smoother's
covariance against the covariance analysis."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from mcstudy.estimation.covariance import analyze, normalized_model
from mcstudy.estimation.estimators import (
    grid_steps,
    prepare_linear,
    run_iterated,
    run_linear,
)
from mcstudy.sim.rng import draw_batch
from mcstudy.sim.truth import simulate_nonlinear, truth_inputs


@pytest.fixture(scope="module")
def setup(site, sensors, prior, short_program):
    m = normalized_model(site, sensors, prior, short_program)
    n = m.phi_dyn.shape[0]
    steps = grid_steps(n, 100)
    params, noise = draw_batch(m.prior_sd, sensors.noise_sd_m_per_s2, n, 7, range(4))
    ti = truth_inputs(site, short_program, sensors.step_s)
    rec = simulate_nonlinear(ti, params, noise, record_steps=steps)
    return m, steps, ti, rec


def test_grid_steps_include_start_and_end():
    np.testing.assert_array_equal(grid_steps(250, 100), [0, 100, 200, 250])
    np.testing.assert_array_equal(grid_steps(200, 100), [0, 100, 200])


def test_batched_linear_filter_equals_filterpy_per_seed(setup):
    m, steps, _, rec = setup
    est = run_linear(prepare_linear(m, steps), rec.z)
    n = m.phi_dyn.shape[0]
    phi = np.broadcast_to(np.eye(23), (n, 23, 23)).copy()
    phi[:, :3, :] = m.phi_dyn
    for s in range(rec.z.shape[0]):
        kf = KalmanFilter(dim_x=23, dim_z=2)
        kf.x = np.zeros(23)
        kf.P = np.eye(23)
        kf.R = np.diag(m.r)
        kf.Q = np.zeros((23, 23))
        out = {0: kf.x.copy()}
        for k in range(n):
            kf.F, kf.H = phi[k], m.h[k]
            kf.predict()
            kf.update(rec.z[s, k])
            out[k + 1] = kf.x.copy()
        ref = np.array([out[k] for k in steps])
        # normalized states of order 1; round-off of two evaluation orders
        np.testing.assert_allclose(est.x[s], ref, rtol=0, atol=1e-7)
        np.testing.assert_allclose(est.cov[0, -1], kf.P, rtol=0, atol=1e-9)


def test_iterated_reaches_the_covariance_analysis_sigmas(setup, site, sensors, prior,
                                                        short_program):
    """For small errors the smoother's Laplace covariance is the covariance analysis';
    the difference grows in proportion to the errors (the linearization point moves
    with each seed's own platform motion): 1e-3 of the prior gives 3e-4 relative."""
    m, steps, ti, _ = setup
    n = m.phi_dyn.shape[0]
    ca = analyze(site, sensors, prior, short_program)
    diffs = []
    for scale in (1e-3, 0.3):
        params, noise = draw_batch(m.prior_sd * scale, sensors.noise_sd_m_per_s2, n, 3, range(4))
        rec = simulate_nonlinear(ti, params, noise, record_steps=steps)
        est = run_iterated(ti, m.prior_sd, m.r, rec.z, steps)
        assert est.converged.all() and est.iterations.max() <= 6
        sd = np.sqrt(np.diagonal(est.cov[:, -1], axis1=-2, axis2=-1))     # (S, 23)
        diffs.append(np.abs(sd / ca.ratio - 1.0).max())
    assert diffs[0] < 1e-3
    assert 30 * diffs[0] < diffs[1] < 0.1       # grows with the errors, still < 10 %


def test_iterated_on_noise_free_data_converges_to_the_truth(setup):
    """No noise and a prior 1e4 times wider than the truth's: Gauss-Newton lands on the
    true parameters (all 23, to 1e-3 posterior sigma), so model and Jacobian are right."""
    m, steps, ti, _ = setup
    n = m.phi_dyn.shape[0]
    params, _ = draw_batch(m.prior_sd, 0.0, n, 3, range(2))
    clean = simulate_nonlinear(ti, params, np.zeros((2, n, 2)), record_steps=steps)
    wide = m.prior_sd * 1e4
    est = run_iterated(ti, wide, m.r, clean.z, steps, max_iter=12, tol=1e-8)
    assert est.converged.all() and est.iterations.max() <= 5     # quadratic convergence
    x_true = clean.all_states()[:, -1]
    got = est.x[:, -1] * wide
    sd = np.sqrt(np.diagonal(est.cov[:, -1], axis1=-2, axis2=-1)) * wide
    assert np.max(np.abs(got - x_true) / sd) < 1e-3
