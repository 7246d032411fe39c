"""Program kinematics: the closed-form model frame against numerical integration."""

import numpy as np
from scipy.integrate import solve_ivp

from mcstudy import units
from mcstudy.config.scenario import Program, Segment
from mcstudy.model.program import (
    commanded,
    earth_attitude,
    max_tilt_rad,
    model_attitude,
    segment_index,
    tilt_rad,
)
from mcstudy.physics.rotation import skew


def _integrate_L(program, t_eval):
    """dL/dt = -[W0 x] L with L(0) = E, by solve_ivp segment by segment (reference)."""
    L = np.eye(3)
    out = []
    b = program.boundaries_s
    for i, seg in enumerate(program.segments):
        w = np.asarray(seg.rate_rad_per_s)
        ts = t_eval[(t_eval >= b[i]) & ((t_eval < b[i + 1]) | (i == len(b) - 2))]
        sol = solve_ivp(lambda t, y: (-skew(w) @ y.reshape(3, 3)).ravel(), (b[i], b[i + 1]),
                        L.ravel(), t_eval=ts, rtol=1e-12, atol=1e-14, method="DOP853")
        out.append(sol.y.T.reshape(-1, 3, 3))
        L = solve_ivp(lambda t, y: (-skew(w) @ y.reshape(3, 3)).ravel(), (b[i], b[i + 1]),
                      L.ravel(), rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1].reshape(3, 3)
    return np.concatenate(out)


def test_closed_form_matches_solve_ivp(short_program):
    t = np.linspace(0.0, short_program.duration_s, 97)
    np.testing.assert_allclose(model_attitude(short_program, t), _integrate_L(short_program, t),
                               rtol=0, atol=1e-10)


def test_paper_program_tilts_45_deg_and_ends_level(paper):
    assert abs(np.degrees(max_tilt_rad(paper.program)) - 45.0) < 1e-9
    L_end = model_attitude(paper.program, [paper.program.duration_s])[0]
    assert tilt_rad(L_end)[()] < 1e-12
    # ends turned 90 deg in azimuth: y1 along old north... p_y = L p_x
    np.testing.assert_allclose(np.abs(L_end), [[0, 1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_commanded_rate_and_force(paper, site):
    t = np.array([0.0, 1000.0, 5000.0, 10000.0])
    L, w_y, f_y = commanded(paper.program, site, t)
    np.testing.assert_allclose(f_y, L @ [0.0, 0.0, site.gravity_m_per_s2], atol=1e-14)
    w0 = paper.program.rates[segment_index(paper.program, t)]
    np.testing.assert_allclose(w_y - w0, L @ site.omega_x, atol=1e-18)
    np.testing.assert_allclose(np.linalg.norm(f_y, axis=1), site.gravity_m_per_s2, rtol=1e-14)


def test_segment_boundaries_take_later_segment(paper):
    b = paper.program.boundaries_s
    np.testing.assert_array_equal(segment_index(paper.program, b), [0, 1, 2, 2])


def test_earth_attitude_is_earth_rotation(site):
    # after one sidereal day the x frame is back where it started
    day = 2 * np.pi / site.earth_rate_rad_per_s
    np.testing.assert_allclose(earth_attitude(site, [day])[0], np.eye(3), atol=1e-12)


def test_max_tilt_of_a_skew_segment():
    # a single turn about a horizontal axis for 30 deg tilts by 30 deg
    w = 60.0 * units.DEG_PER_H
    p = Program((Segment((w / np.sqrt(2), w / np.sqrt(2), 0.0), 1800.0),))
    assert abs(np.degrees(max_tilt_rad(p)) - 30.0) < 1e-9
