"""The 23-parameter error model: state layout, priors, and the linear model ``A, H, Phi``.

State order (SI inside): beta (3, rad), Gamma (9, row-major, 1), nu (3, rad/s),
rho (3, (rad/s)/(m/s^2)), delta (2, 1), Df (2, m/s^2), alpha (1, rad).

Linearized about the program (the paper's filter model)::

    d(beta)/dt = -W_y x beta + Gamma W_y + nu + rho x f_y      (all else constant)
    z1 = beta_3 f_y2 - beta_2 f_y3 + delta_1 f_y1 + df_1 + n1
    z2 = beta_1 f_y3 - beta_3 f_y1 + delta_2 f_y2 + alpha f_y1 + df_2 + n2

Discretization is exact where it matters: the homogeneous beta transition is the closed
form ``Phi_bb(t, s) = M(t) M(s)^T`` with ``M = L X`` the model frame's attitude relative to
inertial space (beta, as a small rotation of ``z`` from ``y``, behaves like a vector fixed in
inertial space expressed in ``y``), and the forcing ``int Phi_bb(t_k, tau) B(tau) dtau`` over
a step is integrated by 3-node Gauss-Legendre quadrature, whose error for rates of
hundreds of deg/h and 1 s steps is below 1e-20 relative (the integrand's sixth derivative
scales with the sixth power of the rate).
"""

import functools
from dataclasses import dataclass

import numpy as np

from mcstudy import units
from mcstudy.model.program import commanded, earth_attitude
from mcstudy.physics.rotation import skew

GROUPS = (
    # name, size, SI unit, scenario-file unit, scenario unit in SI
    ("beta", 3, "rad", "rad", 1.0),
    ("gamma", 9, "1", "1", 1.0),
    ("nu", 3, "rad/s", "deg/h", units.DEG_PER_H),
    ("rho", 3, "(rad/s)/(m/s^2)", "(deg/h)/g", units.DEG_PER_H_PER_G),
    ("delta", 2, "1", "1", 1.0),
    ("df", 2, "m/s^2", "mGal", units.MGAL),
    ("alpha", 1, "rad", "rad", 1.0),
)


def _labels(name, size):  # pragma: no mutate block (runs at import: see docs/theory/verdicts.md)
    if name == "gamma":
        return [f"gamma_{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
    if size == 1:
        return [name]
    return [f"{name}_{i}" for i in range(1, size + 1)]


@dataclass(frozen=True)
class StateLayout:
    """Names, positions and units of the states; the one place indices are defined.

    Attributes
    ----------
    labels : tuple of str
        State labels in order (``beta_1`` ... ``alpha``).
    groups : tuple of str
        Group names in order.
    group_slices : dict
        Group name to slice into the state vector.
    si_units, units : tuple of str
        Unit of each state inside (SI) and in scenario files / outputs.
    to_si : ndarray, shape (n,)
        Factor from the scenario-file unit of each state to SI.
    """

    labels: tuple
    groups: tuple
    group_slices: dict
    si_units: tuple
    units: tuple
    to_si: np.ndarray

    @property
    def n(self):
        """Number of states."""
        return len(self.labels)

    def index(self, label):
        """Position of a state by label."""
        return self.labels.index(label)

    def group_of(self, label):
        """Group name of a state label."""
        i = self.index(label)
        return next(g for g, s in self.group_slices.items() if s.start <= i < s.stop)


def _make_layout():  # pragma: no mutate block (runs at import)
    labels, si, user, factor, slices, start = [], [], [], [], {}, 0
    for name, size, si_unit, user_unit, to_si in GROUPS:
        labels += _labels(name, size)
        si += [si_unit] * size
        user += [user_unit] * size
        factor += [to_si] * size
        slices[name] = slice(start, start + size)
        start += size
    return StateLayout(tuple(labels), tuple(g[0] for g in GROUPS), slices, tuple(si),
                       tuple(user), np.array(factor))


LAYOUT = _make_layout()  #: the 23-state layout of the paper's model
N_DYN = 3  #: beta, the only states with dynamics, come first
N_FORCED = 15  #: Gamma, nu, rho: the constant states that drive beta, right after it
BETA, GAMMA, NU, RHO, DELTA, DF, ALPHA = (LAYOUT.group_slices[g] for g in LAYOUT.groups)




def forcing_matrix(w_y, f_y):
    """``B(t)`` with ``d(beta)/dt = ... + B [Gamma, nu, rho]``, shape (..., 3, 15).

    ``(Gamma W_y)_i = sum_j Gamma_ij W_y_j`` (row-major Gamma), then ``nu``, then
    ``rho x f_y = -[f_y x] rho``.
    """
    w_y = np.asarray(w_y, dtype=float)
    shape = w_y.shape[:-1]
    b = np.zeros(shape + (3, N_FORCED))
    for i in range(3):
        b[..., i, 3 * i:3 * i + 3] = w_y
    b[..., :, 9:12] = np.eye(3)
    b[..., :, 12:15] = -skew(f_y)
    return b


def continuous_matrix(w_y, f_y):
    """Continuous-time system matrix ``A(t)``, shape (..., 23, 23)."""
    w_y = np.asarray(w_y, dtype=float)
    a = np.zeros(w_y.shape[:-1] + (LAYOUT.n, LAYOUT.n))
    a[..., BETA, BETA] = -skew(w_y)
    a[..., BETA, N_DYN:N_DYN + N_FORCED] = forcing_matrix(w_y, f_y)
    return a


def measurement_matrix(f_y):
    """Measurement matrix ``H(t)`` of ``z = (f1', f2') - (f_y1, f_y2)``, shape (..., 2, 23)."""
    f_y = np.asarray(f_y, dtype=float)
    h = np.zeros(f_y.shape[:-1] + (2, LAYOUT.n))
    f1, f2, f3 = f_y[..., 0], f_y[..., 1], f_y[..., 2]
    b = BETA.start
    h[..., 0, b + 1] = -f3
    h[..., 0, b + 2] = f2
    h[..., 0, DELTA.start] = f1
    h[..., 0, DF.start] = 1.0
    h[..., 1, b + 0] = f3
    h[..., 1, b + 2] = -f1
    h[..., 1, DELTA.start + 1] = f2
    h[..., 1, ALPHA.start] = f1
    h[..., 1, DF.start + 1] = 1.0
    return h


_GL_NODES = np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
_GL_WEIGHTS = np.array([5.0, 8.0, 5.0]) / 9.0


@dataclass(frozen=True)
class Discretization:
    """The linear model on the filter's time grid ``t_k = k * step_s``, k = 0..N (SI).

    Step k (1..N) goes from ``t_{k-1}`` to ``t_k``, then the measurement at ``t_k`` is
    taken. Arrays are indexed by step, ``[k - 1]``.

    Attributes
    ----------
    times_s : ndarray, shape (N + 1,)
    phi_dyn : ndarray, shape (N, 3, 23)
        Rows of the one-step transition for beta: ``[Phi_bb, G, 0]``; the other rows of
        the transition are the identity.
    h : ndarray, shape (N, 2, 23)
        Measurement matrix at ``t_k``.
    f_y : ndarray, shape (N + 1, 3)
        Specific force in ``y`` axes at ``t_k``, m/s^2.
    b_u : ndarray, shape (N, 3, 3)
        Input matrix ``int Phi_bb(t_k, tau) dtau`` of a platform rate held constant over
        the step (the closed-loop scheme's correction enters beta through it), s.
    """

    times_s: np.ndarray
    phi_dyn: np.ndarray
    h: np.ndarray
    f_y: np.ndarray
    b_u: np.ndarray = None

    @property
    def steps(self):
        """Number of filter steps N."""
        return len(self.times_s) - 1

    def full_transition(self):
        """The 23 x 23 one-step transitions, shape (N, 23, 23)."""
        phi = np.broadcast_to(np.eye(LAYOUT.n), (self.steps, LAYOUT.n, LAYOUT.n)).copy()
        phi[:, BETA, :] = self.phi_dyn
        return phi


def step_times(program, step_s):  # pragma: no mutate block (time grid, not the measurement)
    """The filter's time grid ``k * step_s``, k = 0..N, s.

    Raises ``ValueError`` unless every segment is a whole number of steps (so no step
    straddles a change of commanded rate, which keeps the quadrature exact).
    """
    counts = []
    for i, seg in enumerate(program.segments):
        c = seg.duration_s / step_s
        if abs(c - round(c)) > 1e-9 * max(1.0, c) or round(c) < 1:
            raise ValueError(f"segment {i + 1} lasts {seg.duration_s} s, not a whole number "
                             f"of {step_s} s steps")
        counts.append(int(round(c)))
    return np.arange(sum(counts) + 1) * float(step_s)


def discretize(site, program, step_s):  # pragma: no mutate block (checked against solve_ivp)
    """Exact one-step transitions and measurement matrices over the program (SI).

    The last few discretizations of this process are remembered by their inputs and
    shared (their arrays are read-only): a command's Monte Carlo setup and its covariance
    analysis of the same scenario discretize once.

    Parameters
    ----------
    site : mcstudy.earth.Site
    program : mcstudy.program.Program
    step_s : float
        Filter step, s.

    Returns
    -------
    Discretization
    """
    return _discretize_kept(site, program, float(step_s))


@functools.lru_cache(maxsize=4)
def _discretize_kept(site, program, step_s):
    disc = _discretize(site, program, step_s)
    for a in (disc.times_s, disc.phi_dyn, disc.h, disc.f_y, disc.b_u):
        a.setflags(write=False)
    return disc


def _discretize(site, program, step_s):  # pragma: no mutate block (as discretize)
    t = step_times(program, step_s)
    n = len(t) - 1
    L, _, f_y = commanded(program, site, t)
    M = L @ earth_attitude(site, t)  # inertial -> y
    phi_bb = M[1:] @ np.swapaxes(M[:-1], -1, -2)
    # Forcing: sum_q w_q Phi_bb(t_k, tau_q) B(tau_q) dt, nodes inside (t_{k-1}, t_k).
    # A node strictly inside a step lies in the step's own segment.
    half = 0.5 * step_s
    g = np.zeros((n, 3, N_FORCED))
    b_u = np.zeros((n, 3, 3))
    mid = 0.5 * (t[1:] + t[:-1])
    for node, weight in zip(_GL_NODES, _GL_WEIGHTS):
        tau = mid + node * half
        Lq, wq, fq = commanded(program, site, tau)
        Mq = Lq @ earth_attitude(site, tau)
        phi_q = M[1:] @ np.swapaxes(Mq, -1, -2)
        g += (weight * half) * phi_q @ forcing_matrix(wq, fq)
        b_u += (weight * half) * phi_q
    phi_dyn = np.zeros((n, N_DYN, LAYOUT.n))
    phi_dyn[:, :, BETA] = phi_bb
    phi_dyn[:, :, N_DYN:N_DYN + N_FORCED] = g
    return Discretization(times_s=t, phi_dyn=phi_dyn, h=measurement_matrix(f_y[1:]), f_y=f_y,
                          b_u=b_u)


def params_to_user(x_si):
    """Convert states from SI to scenario-file units (last axis is the state axis)."""
    return np.asarray(x_si) / LAYOUT.to_si


def params_to_si(x_user):
    """Convert states from scenario-file units to SI (last axis is the state axis)."""
    return np.asarray(x_user) * LAYOUT.to_si


