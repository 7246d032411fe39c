"""Rotation algebra: properties checked with hypothesis (derandomized) and references."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from mcstudy.physics.rotation import (
    exp_so3,
    frame_rotation,
    log_so3,
    orthonormalize,
    skew,
    vee,
)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
small_angle = arrays(np.float64, 3, elements=st.floats(-3.0 / np.sqrt(3), 3.0 / np.sqrt(3)))
SETTINGS = settings(derandomize=True, max_examples=200, deadline=None)


@SETTINGS
@given(vec3, vec3)
def test_skew_is_cross_product(a, b):
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(skew(a), -skew(a).T)
    np.testing.assert_array_equal(vee(skew(a)), a)


@SETTINGS
@given(vec3)
def test_exp_is_rotation_and_matches_expm(v):
    r = exp_so3(v)
    np.testing.assert_allclose(r @ r.T, np.eye(3), rtol=0, atol=1e-13)
    assert abs(np.linalg.det(r) - 1.0) < 1e-12
    np.testing.assert_allclose(r, expm(skew(v)), rtol=0, atol=1e-12)


@SETTINGS
@given(small_angle)
def test_log_inverts_exp(v):
    # angles up to 3 rad (away from pi, where the rotation vector is ambiguous)
    np.testing.assert_allclose(log_so3(exp_so3(v)), v, rtol=0, atol=1e-9)


@SETTINGS
@given(vec3)
def test_exp_agrees_with_scipy_rotation(v):
    # scipy's Rotation.from_rotvec(v).as_matrix() is the same active rotation exp([v x])
    np.testing.assert_allclose(exp_so3(v), Rotation.from_rotvec(v).as_matrix(),
                               rtol=0, atol=1e-12)


def test_small_angle_branch_is_continuous():
    # the Taylor branch (below 1e-4 rad) and the closed form agree across the switch
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for angle in (1e-4 * (1 - 1e-12), 1e-4 * (1 + 1e-12), 3e-3, 1e-6):
        v = angle * axis
        # reference: expm on the skew matrix; 2e-16 is a few ulps of the unit diagonal
        np.testing.assert_allclose(exp_so3(v), expm(skew(v)), rtol=0, atol=2e-16)
    tiny = 1e-9 * axis
    np.testing.assert_allclose(log_so3(exp_so3(tiny)), tiny, rtol=1e-12, atol=0)


@SETTINGS
@given(vec3, vec3)
def test_exp_of_rotated_vector_is_conjugate(v, w):
    r = exp_so3(w)
    np.testing.assert_allclose(exp_so3(r @ v), r @ exp_so3(v) @ r.T, rtol=0, atol=1e-11)


def test_frame_rotation_turns_the_frame():
    # a frame turned +90 deg about z sees the old x axis at -90 deg: old x = new -y
    m = frame_rotation([0.0, 0.0, np.pi / 2], [1.0])[0]
    np.testing.assert_allclose(m @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-15)


@SETTINGS
@given(vec3, arrays(np.float64, (3, 3), elements=st.floats(-1e-3, 1e-3)))
def test_orthonormalize_projects_back(v, noise):
    r = exp_so3(v)
    q = orthonormalize(r + noise)
    np.testing.assert_allclose(q @ q.T, np.eye(3), atol=1e-13)
    assert np.abs(q - r).max() < 1e-2
    np.testing.assert_allclose(orthonormalize(r), r, atol=1e-13)
