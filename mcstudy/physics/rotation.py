"""Rotation algebra on arrays: skew matrices, rotation vectors and direction cosines.

All functions accept arrays with arbitrary leading axes (seeds, time) and keep the
matrix axes last. A direction cosine matrix ``mat_ab`` maps coordinates in frame ``b``
to frame ``a``: ``p_a = mat_ab @ p_b``. The frame rotation by angle ``a`` about a unit
axis ``n`` (the new frame turned by ``a`` right-handed about ``n``) has the direction
cosine matrix (old to new) ``exp(-a [n x])``, which :func:`frame_rotation` returns.
"""

import numpy as np


def skew(v):
    """Skew-symmetric cross-product matrix ``[v x]``, so ``skew(a) @ b == cross(a, b)``.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def vee(m):
    """Inverse of :func:`skew` for the skew-symmetric part of ``m``, shape (..., 3)."""
    m = np.asarray(m, dtype=float)
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )


def exp_so3(v):
    """Matrix exponential ``exp([v x])`` of a rotation vector by Rodrigues' formula.

    Accurate to round-off for all angles: ``1 - cos`` is written ``2 sin^2(theta/2)`` to
    avoid cancellation, and below 1e-4 rad the coefficients use their Taylor series.

    Parameters
    ----------
    v : array_like, shape (..., 3)
        Rotation vector, rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Proper orthogonal matrix.
    """
    v = np.asarray(v, dtype=float)
    theta2 = np.sum(v * v, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0 + theta2**2 / 120.0, np.sin(safe) / safe)
    b = np.where(
        small, 0.5 - theta2 / 24.0 + theta2**2 / 720.0, 2.0 * (np.sin(0.5 * safe) / safe) ** 2
    )
    k = skew(v)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def log_so3(m):
    """Rotation vector ``v`` with ``exp_so3(v) == m`` (angle in [0, pi)), shape (..., 3).

    Uses the skew part and the trace; accurate for the small and moderate angles this
    package meets (it is not meant for angles within 1e-6 rad of pi).
    """
    m = np.asarray(m, dtype=float)
    w = vee(m)
    s = np.linalg.norm(w, axis=-1)  # sin(theta)
    c = 0.5 * (np.trace(m, axis1=-2, axis2=-1) - 1.0)  # cos(theta)
    theta = np.arctan2(s, c)
    small = s < 1e-8
    factor = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, s))
    return factor[..., None] * w


def frame_rotation(axis_rate, t):
    """Direction cosine matrix of a frame turning at a constant rate, ``exp(-[w x] t)``.

    Parameters
    ----------
    axis_rate : array_like, shape (3,)
        Angular rate of the new frame relative to the old, in new-frame axes, rad/s.
    t : array_like, shape (n,)
        Times since the start of the turn, s.

    Returns
    -------
    ndarray, shape (n, 3, 3)
        Old-to-new direction cosine matrices.
    """
    t = np.asarray(t, dtype=float)
    return exp_so3(-np.asarray(axis_rate, dtype=float) * t[..., None])


def orthonormalize(m):
    """Nearest proper orthogonal matrix (polar factor by SVD), shape (..., 3, 3)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt
