"""The calibration program: piecewise-constant commanded rates, and the model frame ``y``.

The model frame obeys ``p_y = L p_x``, ``dL/dt = -[W0 x] L``, ``L(0) = E``, where ``W0`` is
the commanded rate of ``y`` relative to ``x`` in ``y`` axes, constant within a segment, so
``L(t) = exp(-[W0 x] (t - t_k)) L(t_k)`` in closed form. The torque command is
``W_y = W0 + L omega_x`` and the specific force in ``y`` axes ``f_y = L f_x``.
"""


import numpy as np

from mcstudy.physics.rotation import exp_so3, frame_rotation


def _segment_starts(program):
    """``L`` at the start of each segment, shape (n_segments, 3, 3)."""
    starts = [np.eye(3)]
    for seg in program.segments[:-1]:
        starts.append(exp_so3(-np.asarray(seg.rate_rad_per_s) * seg.duration_s) @ starts[-1])
    return np.array(starts)


def segment_index(program, t):
    """Index of the segment containing each time ``t`` (s); the end belongs to the last."""
    b = program.boundaries_s
    return np.clip(np.searchsorted(b, np.asarray(t, dtype=float), side="right") - 1, 0,
                   len(program.segments) - 1)


def model_attitude(program, t):
    """Direction cosine matrix ``L(t)`` from ``x`` to ``y`` in closed form.

    Parameters
    ----------
    program : Program
    t : array_like, shape (n,)
        Times, s, within ``[0, program.duration_s]``.

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    idx = segment_index(program, t)
    tau = t - program.boundaries_s[idx]
    return exp_so3(-program.rates[idx] * tau[:, None]) @ _segment_starts(program)[idx]


def earth_attitude(site, t):
    """Direction cosine matrix ``X(t)`` from the inertial frame (``x`` at t = 0) to ``x``.

    ``dX/dt = -[omega_x x] X`` with constant ``omega_x``, so ``X(t) = exp(-[omega_x x] t)``.
    Returns shape (n, 3, 3).
    """
    return frame_rotation(site.omega_x, np.atleast_1d(np.asarray(t, dtype=float)))


def commanded(program, site, t):
    """The program's model attitude, torque command and specific force at times ``t``.

    Parameters
    ----------
    program : Program
    site : mcstudy.earth.Site
    t : array_like, shape (n,)
        Times, s. A time on a segment boundary takes the later segment's rate.

    Returns
    -------
    L : ndarray, shape (n, 3, 3)
        ``x`` to ``y`` direction cosines.
    w_y : ndarray, shape (n, 3)
        Torque command ``W_y = W0 + L omega_x``, rad/s.
    f_y : ndarray, shape (n, 3)
        Specific force ``f_y = L f_x``, m/s^2.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    L = model_attitude(program, t)
    w0 = program.rates[segment_index(program, t)]
    return L, w0 + L @ site.omega_x, L @ site.f_x


def tilt_rad(L):
    """Angle between the platform axis z3 (here y3) and the local vertical, rad, shape (n,).

    Row 3 of ``L`` is the y3 axis in ``x`` axes; ``atan2`` of its horizontal and vertical
    parts keeps full precision near level, where ``arccos`` would not.
    """
    return np.arctan2(np.hypot(L[..., 2, 0], L[..., 2, 1]), L[..., 2, 2])


def max_tilt_rad(program, resolution_s=1.0):
    """Maximum tilt of the model frame over the program, rad.

    Evaluated on a grid of ``resolution_s`` that includes every segment boundary; with
    rates of at most a few hundred deg/h the grid error is below 0.01 deg.
    """
    pieces = [np.linspace(a, b, max(2, int(np.ceil((b - a) / resolution_s)) + 1))
              for a, b in zip(program.boundaries_s[:-1], program.boundaries_s[1:])]
    return float(tilt_rad(model_attitude(program, np.concatenate(pieces))).max())
