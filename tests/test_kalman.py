"""Kalman linear algebra: the compiled Joseph pass against filterpy and closed forms."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.kalman import (
    NumericalHealthError,
    covariance_pass,
    cumulative_transition,
    information_posterior,
    joseph_loop_dense,
)


@pytest.fixture(scope="module")
def short_model(site, sensors, prior, short_program):
    return normalized_model(site, sensors, prior, short_program)


def test_pass_equals_filterpy_step_by_step(short_model):
    m = short_model
    n_steps = m.phi_dyn.shape[0]
    phi = np.broadcast_to(np.eye(23), (n_steps, 23, 23)).copy()
    phi[:, :3, :] = m.phi_dyn
    ours = covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23), grid_steps=[1, 37, 600, n_steps])
    kf = KalmanFilter(dim_x=23, dim_z=2)
    kf.P = np.eye(23)
    kf.R = np.diag(m.r)
    kf.Q = np.zeros((23, 23))
    grid = {1: 0, 37: 1, 600: 2, n_steps: 3}
    for k in range(n_steps):
        kf.F = phi[k]
        kf.H = m.h[k]
        kf.predict()
        kf.update(np.zeros(2))          # covariance and gain do not depend on z
        # filterpy's update is the Joseph form too: same algebra, other evaluation order.
        # Both agree with an 80-bit reference to ~1e-9 relative, so allow 1e-7.
        scale = np.abs(kf.K).max()
        np.testing.assert_allclose(ours.gains[k], kf.K, rtol=0, atol=1e-7 * scale)
        np.testing.assert_allclose(ours.variances[k + 1], np.diag(kf.P), rtol=1e-7, atol=0)
        if k + 1 in grid:
            np.testing.assert_allclose(ours.p_grid[grid[k + 1]], kf.P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.p_final, kf.P, rtol=0, atol=1e-9)


def test_pass_equals_dense_loop_and_information_form(short_model):
    m = short_model
    phi = np.broadcast_to(np.eye(23), (m.phi_dyn.shape[0], 23, 23)).copy()
    phi[:, :3, :] = m.phi_dyn
    ours = covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23)).p_final
    # P entries are at most 1 (normalized coordinates); round-off floor ~1e-10
    np.testing.assert_allclose(ours, joseph_loop_dense(phi, m.h, m.r, np.eye(23)),
                               rtol=0, atol=1e-9)
    info = information_posterior(m.phi_dyn, m.h, m.r, np.eye(23))
    sd_ours, sd_info = np.sqrt(np.diag(ours)), np.sqrt(np.diag(info))
    np.testing.assert_allclose(sd_ours, sd_info, rtol=1e-7, atol=0)


def test_cumulative_transition_is_product(short_model):
    m = short_model
    phi0 = cumulative_transition(m.phi_dyn[:50])
    prod = np.eye(23)
    for k in range(50):
        step = np.eye(23)
        step[:3] = m.phi_dyn[k]
        prod = step @ prod
        np.testing.assert_allclose(phi0[k], prod, rtol=0, atol=1e-13)


def test_loss_of_positive_definiteness_is_an_error(short_model):
    m = short_model
    bad = np.eye(23)
    bad[5, 5] = -1e-3
    with pytest.raises(NumericalHealthError, match="positive definiteness"):
        covariance_pass(m.phi_dyn[:10], m.h[:10], m.r, bad)
    with pytest.raises(ValueError, match="non-finite"):
        covariance_pass(m.phi_dyn[:10], m.h[:10], np.array([np.nan, 1.0]), np.eye(23))
    with pytest.raises(ValueError, match="> 0"):
        covariance_pass(m.phi_dyn[:10], m.h[:10], np.array([0.0, 1.0]), np.eye(23))
    with pytest.raises(ValueError, match="grid steps"):
        covariance_pass(m.phi_dyn[:10], m.h[:10], m.r, np.eye(23), grid_steps=[11])


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 6), st.integers(1, 3))
def test_measurements_never_increase_variance(seed, n, p):
    """Invariants on random small systems: symmetric PD covariance, variances of constant
    states never grow (there is no process noise)."""
    rng = np.random.default_rng(seed)
    p = min(p, n)
    steps = 20
    q, _ = np.linalg.qr(rng.standard_normal((p, p)))
    phi = np.zeros((steps, p, n))
    phi[:, :, :p] = q
    phi[:, :, p:] = 0.1 * rng.standard_normal((steps, p, n - p))
    h = rng.standard_normal((steps, 2, n))
    a = rng.standard_normal((n, n))
    p0 = a @ a.T + n * np.eye(n)
    res = covariance_pass(phi, h, np.array([0.5, 2.0]), p0, grid_steps=range(1, steps + 1))
    for pk in res.p_grid:
        np.testing.assert_array_equal(pk, pk.T)
        assert np.linalg.eigvalsh(pk)[0] > 0
    const = res.variances[:, p:]
    assert np.all(np.diff(const, axis=0) <= 1e-12 * const[:-1])


def test_joseph_update_is_right_for_a_suboptimal_gain():
    """Exact: with half the optimal gain the updated error (I - K H) e - K v has the
    covariance [I - K H, -K] diag(P, R) [I - K H, -K]^T; the Joseph form gives it, the
    short form (I - K H) P does not (it is right only for the optimal gain). With the
    optimal gain both agree, and the dense reference loop is the Joseph one."""
    from mcstudy.estimation.kalman import joseph_update
    rng = np.random.default_rng(9)
    a = rng.standard_normal((5, 5))
    P = a @ a.T + np.eye(5)
    H = rng.standard_normal((2, 5))
    r = np.array([0.3, 2.0])
    K_opt = P @ H.T @ np.linalg.inv(H @ P @ H.T + np.diag(r))
    K = 0.5 * K_opt
    L = np.hstack([np.eye(5) - K @ H, -K])
    big = np.zeros((7, 7))
    big[:5, :5], big[5:, 5:] = P, np.diag(r)
    exact = L @ big @ L.T
    np.testing.assert_allclose(joseph_update(P, H, r, K), exact, rtol=1e-12, atol=1e-12)
    short = (np.eye(5) - K @ H) @ P
    assert np.abs(short - exact).max() > 0.05 * np.abs(exact).max()
    np.testing.assert_allclose(joseph_update(P, H, r, K_opt), (np.eye(5) - K_opt @ H) @ P,
                               rtol=0, atol=1e-12)
    # by simulation too: 200 000 draws, each entry within 4.4 standard errors (1e-3 over
    # the 15 distinct entries)
    e = rng.standard_normal((200000, 5)) @ np.linalg.cholesky(P).T
    v = rng.standard_normal((200000, 2)) * np.sqrt(r)
    post = e @ (np.eye(5) - K @ H).T - v @ K.T
    sample = post.T @ post / len(post)
    d = np.sqrt(np.diag(exact))
    se = np.sqrt((exact ** 2 + np.outer(d ** 2, d ** 2)) / len(post))
    assert np.all(np.abs(sample - exact) < 4.4 * se)


def test_error_transition_and_information_matrix_against_dense_products(short_model):
    """Exact: the error transition is the product of (I - K_k H_k) Phi_k with the pass's
    gains, and with them the prior's share A P0 A^T plus the noise's share
    sum_k B_k K_k R K_k^T B_k^T is the final covariance; the information matrix is
    sum_k Phi_k0^T H_k^T R^-1 H_k Phi_k0, so (P0^-1 + Y)^-1 carried to t_N is P_N."""
    from mcstudy.estimation.kalman import error_transition, information_matrix
    m = short_model
    phi_dyn, h = m.phi_dyn[:200], m.h[:200]
    n_steps = phi_dyn.shape[0]
    cp = covariance_pass(phi_dyn, h, m.r, np.eye(23))
    phi = np.broadcast_to(np.eye(23), (n_steps, 23, 23)).copy()
    phi[:, :3, :] = phi_dyn
    a = np.eye(23)
    noise = np.zeros((23, 23))
    R = np.diag(m.r)
    for k in range(n_steps):
        step = (np.eye(23) - cp.gains[k] @ h[k]) @ phi[k]
        a = step @ a
        noise = step @ noise @ step.T + cp.gains[k] @ R @ cp.gains[k].T
    A = error_transition(phi_dyn, h, cp.gains)
    np.testing.assert_allclose(A, a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(A @ A.T + noise, cp.p_final, rtol=0, atol=1e-9)
    y = information_matrix(phi_dyn, h, m.r)
    phi0 = cumulative_transition(phi_dyn)
    ref = sum(phi0[k].T @ h[k].T @ np.diag(1.0 / m.r) @ h[k] @ phi0[k] for k in range(n_steps))
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    p_n = phi0[-1] @ np.linalg.inv(np.eye(23) + y) @ phi0[-1].T
    np.testing.assert_allclose(p_n, cp.p_final, rtol=0, atol=1e-9)


def test_pass_reports_its_health_and_names_bad_input(short_model):
    """Exact: the pass's smallest eigenvalue is the least over the kept grid and the end;
    its asymmetry is round-off (a finite float near 1e-16 relative); each non-finite
    input and a covariance with an eigenvalue below round-off are named, with the step."""
    m = short_model
    res = covariance_pass(m.phi_dyn[:300], m.h[:300], m.r, np.eye(23), grid_steps=[50, 300])
    lam = min(np.linalg.eigvalsh(p)[0] for p in list(res.p_grid) + [res.p_final])
    assert res.min_eigenvalue == pytest.approx(lam, rel=1e-9)
    assert isinstance(res.max_asymmetry, float) and 0.0 < res.max_asymmetry < 1e-12
    bad_p0 = np.eye(23)
    bad_p0[5, 5] = -1e-3
    with pytest.raises(NumericalHealthError, match="positive definiteness at step 10: "):
        covariance_pass(m.phi_dyn[:10], m.h[:10], m.r, bad_p0)
    assert res.variances.shape == (301, 23) and res.gains.shape == (300, 23, 2)
    np.testing.assert_array_equal(res.variances[0], np.ones(23))
    args = {"phi_dyn": m.phi_dyn[:10], "h": m.h[:10], "r": m.r, "p0": np.eye(23)}
    for name in args:
        bad = dict(args)
        bad[name] = np.array(args[name], dtype=float)
        bad[name].flat[0] = np.nan
        with pytest.raises(ValueError, match=f"^covariance_pass: {name} has non-finite"):
            covariance_pass(bad["phi_dyn"], bad["h"], bad["r"], bad["p0"])
    with pytest.raises(ValueError, match="^covariance_pass: measurement variances must be > 0$"):
        covariance_pass(m.phi_dyn[:10], m.h[:10], np.array([0.0, 1.0]), np.eye(23))
    from mcstudy.estimation.kalman import _check
    # a zero eigenvalue is positive semidefinite to working precision (round-off of
    # n eps |P| sqrt(k) is tolerated); one clearly below it is a loss of definiteness
    assert _check(np.diag([1.0, 0.0]), 7) == 0.0
    with pytest.raises(NumericalHealthError, match="positive definiteness at step 7: "):
        _check(np.diag([1.0, -1e-12]), 7)
    with pytest.raises(NumericalHealthError, match="^covariance became non-finite at step 3$"):
        _check(np.diag([1.0, np.inf]), 3)
