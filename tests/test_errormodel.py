"""Error model: layout, A/H builders, and the exact discretization against solve_ivp."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mcstudy import units
from mcstudy.config.scenario import Program, Segment
from mcstudy.model.errormodel import (
    LAYOUT,
    continuous_matrix,
    discretize,
    measurement_matrix,
    params_to_si,
    params_to_user,
    step_times,
)
from mcstudy.model.program import commanded

LABELS = (["beta_1", "beta_2", "beta_3"]
          + [f"gamma_{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
          + ["nu_1", "nu_2", "nu_3", "rho_1", "rho_2", "rho_3", "delta_1", "delta_2",
             "df_1", "df_2", "alpha"])


def test_layout_labels_order_and_units():
    assert list(LAYOUT.labels) == LABELS
    assert LAYOUT.n == 23
    assert LAYOUT.groups == ("beta", "gamma", "nu", "rho", "delta", "df", "alpha")
    assert LAYOUT.units[LAYOUT.index("nu_2")] == "deg/h"
    assert LAYOUT.units[LAYOUT.index("df_1")] == "mGal"
    assert LAYOUT.group_of("gamma_23") == "gamma"
    # conversions: 1 deg/h, 1 mGal, 1 (deg/h)/g in SI
    x = np.ones(23)
    si = params_to_si(x)
    assert si[LAYOUT.index("nu_1")] == pytest.approx(np.pi / 180 / 3600, rel=1e-15)
    assert si[LAYOUT.index("df_2")] == pytest.approx(1e-5, rel=1e-15)
    assert si[LAYOUT.index("rho_3")] == pytest.approx(np.pi / 180 / 3600 / 9.80665, rel=1e-15)
    np.testing.assert_allclose(params_to_user(si), x, rtol=1e-15)


def test_measurement_matrix_rows():
    f = np.array([1.0, 2.0, 3.0])
    h = measurement_matrix(f)
    row1 = dict(zip(LABELS, h[0]))
    row2 = dict(zip(LABELS, h[1]))
    assert (row1["beta_2"], row1["beta_3"], row1["delta_1"], row1["df_1"]) == (-3.0, 2.0, 1.0, 1.0)
    assert (row2["beta_1"], row2["beta_3"], row2["delta_2"], row2["alpha"], row2["df_2"]) == \
        (3.0, -1.0, 2.0, 1.0, 1.0)
    assert np.count_nonzero(h) == 9


def test_dynamics_rows():
    w = np.array([1e-4, -2e-4, 3e-4])
    f = np.array([0.1, -0.2, 9.8])
    a = continuous_matrix(w, f)
    x = np.random.default_rng(0).standard_normal(23)
    beta, gam, nu, rho = x[:3], x[3:12].reshape(3, 3), x[12:15], x[15:18]
    expect = -np.cross(w, beta) + gam @ w + nu + np.cross(rho, f)
    np.testing.assert_allclose(a @ x, np.r_[expect, np.zeros(20)], rtol=1e-13, atol=1e-18)


def _reference_transition(program, site, t0, t1):
    """Phi(t1, t0) from dPhi/dt = A(t) Phi by an 8th-order Runge-Kutta at tight tolerance."""
    def rhs(t, y):
        _, w, f = commanded(program, site, [t])
        return (continuous_matrix(w, f)[0] @ y.reshape(23, 23)).ravel()
    sol = solve_ivp(rhs, (t0, t1), np.eye(23).ravel(), method="DOP853", rtol=1e-13, atol=1e-16)
    return sol.y[:, -1].reshape(23, 23)


@pytest.mark.parametrize("k", [1, 300, 301, 950])   # steps around a segment boundary too
def test_one_step_transition_is_exact(short_program, site, k):
    disc = discretize(site, short_program, 1.0)
    phi = disc.full_transition()[k - 1]
    ref = _reference_transition(short_program, site, k - 1.0, float(k))
    # the beta rows: entries up to ~1; reference tolerance 1e-13
    np.testing.assert_allclose(phi, ref, rtol=0, atol=5e-13)


def test_transition_over_many_steps_and_euler_is_worse(short_program, site):
    disc = discretize(site, short_program, 1.0)
    phi = disc.full_transition()
    prod = np.eye(23)
    for k in range(250, 350):                       # across the boundary at 300 s
        prod = phi[k] @ prod
    ref = _reference_transition(short_program, site, 250.0, 350.0)
    np.testing.assert_allclose(prod, ref, rtol=0, atol=1e-11)
    # Euler, Phi = I + A dt, is first order: its error is many orders larger here
    euler = np.eye(23)
    for k in range(250, 350):
        _, w, f = commanded(short_program, site, [float(k)])
        euler = (np.eye(23) + continuous_matrix(w, f)[0]) @ euler
    assert np.abs(euler - ref).max() > 1e3 * np.abs(prod - ref).max()


def test_step_times_require_whole_steps(site):
    p = Program((Segment((0.0, 0.0, 0.0), 10.5),))
    with pytest.raises(ValueError, match="whole number"):
        step_times(p, 1.0)
    assert len(step_times(p, 0.5)) == 22
    w = 60 * units.DEG_PER_H
    assert discretize(site, Program((Segment((w, 0, 0), 5.0),)), 1.0).steps == 5


def test_group_of_every_label_including_group_edges():
    """Exact: each of the 23 labels belongs to the group whose slice holds it (first and
    last state of every group included)."""
    for g, sl in LAYOUT.group_slices.items():
        for i in range(sl.start, sl.stop):
            assert LAYOUT.group_of(LAYOUT.labels[i]) == g
    assert [LAYOUT.group_of(lbl) for lbl in ("beta_1", "beta_3", "gamma_11", "gamma_33",
                                             "nu_1", "alpha")] == [
        "beta", "beta", "gamma", "gamma", "nu", "alpha"]
