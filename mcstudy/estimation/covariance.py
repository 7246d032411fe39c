"""Covariance analysis of the paper's Kalman filter over a calibration program.

The pass runs in prior-normalized coordinates (each state divided by its prior sigma),
where the prior covariance is the identity and every covariance entry is of order one
whatever the units; results are converted back to SI at the end.
"""

from dataclasses import dataclass

import numpy as np

from mcstudy.estimation.kalman import covariance_pass
from mcstudy.model.errormodel import LAYOUT, N_DYN, discretize
from mcstudy.model.program import max_tilt_rad


@dataclass(frozen=True)
class NormalizedModel:
    """The discretized model in prior-normalized coordinates ``x_n = x / prior_sd``.

    Attributes
    ----------
    disc : mcstudy.errormodel.Discretization
        The SI discretization it came from.
    prior_sd : ndarray, shape (23,)
        SI prior sigmas used for the scaling.
    phi_dyn : ndarray, shape (N, 3, 23)
    h : ndarray, shape (N, 2, 23)
        Measurement matrix mapping normalized states to m/s^2.
    r : ndarray, shape (2,)
        Measurement noise variance, (m/s^2)^2.
    """

    disc: object
    prior_sd: np.ndarray
    phi_dyn: np.ndarray
    h: np.ndarray
    r: np.ndarray


def normalized_model(site, sensors, prior, program):
    """Discretize the model and scale it to prior-normalized coordinates."""
    disc = discretize(site, program, sensors.step_s)
    sd = prior.sd_si
    phi = disc.phi_dyn * sd[None, None, :] / sd[None, :N_DYN, None]
    return NormalizedModel(disc, sd, phi, disc.h * sd, sensors.noise_var)


@dataclass(frozen=True)
class CovarianceResult:
    """Covariance analysis of one scenario (SI unless a name says otherwise).

    Attributes
    ----------
    times_s : ndarray, shape (N + 1,)
    prior_sd : ndarray, shape (23,)
    sd_history : ndarray, shape (N + 1, 23)
        Filter sigma of each state at t_0 (prior) and after each update.
    p_final : ndarray, shape (23, 23)
        Posterior covariance at the end.
    ratio_history : ndarray, shape (N + 1, 23)
        ``sd_history / prior_sd``.
    gains_normalized : ndarray, shape (N, 23, 2)
        Kalman gains in normalized coordinates (per m/s^2 of innovation).
    segment_boundaries_s : ndarray
    max_tilt_rad : float
    min_eigenvalue : float
        Smallest eigenvalue of the normalized covariance seen at the checks.
    max_asymmetry : float
        Worst asymmetry of an update before symmetrization (normalized coordinates).
    """

    times_s: np.ndarray
    prior_sd: np.ndarray
    sd_history: np.ndarray
    p_final: np.ndarray
    ratio_history: np.ndarray
    gains_normalized: np.ndarray
    segment_boundaries_s: np.ndarray
    max_tilt_rad: float
    min_eigenvalue: float
    max_asymmetry: float = 0.0

    @property
    def posterior_sd(self):
        """Posterior sigma at the end, SI, shape (23,)."""
        return self.sd_history[-1]

    @property
    def ratio(self):
        """Posterior over prior sigma at the end, shape (23,)."""
        return self.ratio_history[-1]

    @property
    def duration_s(self):
        return float(self.times_s[-1])

    @property
    def steps(self):
        return len(self.times_s) - 1

    @property
    def correlation(self):
        """Posterior correlation matrix at the end, shape (23, 23)."""
        d = np.sqrt(np.diagonal(self.p_final))
        return self.p_final / np.outer(d, d)


def analyze(site, sensors, prior, program, grid_every_s=60.0):
    """Run the paper's Kalman filter covariance pass over a program.

    Parameters
    ----------
    site : mcstudy.earth.Site
    sensors : mcstudy.errormodel.Sensors
    prior : mcstudy.errormodel.Prior
    program : mcstudy.program.Program
    grid_every_s : float
        Interval, s, at which the covariance is checked for positive definiteness.

    Returns
    -------
    CovarianceResult
    """
    return analyze_model(normalized_model(site, sensors, prior, program), program,
                         sensors.step_s, grid_every_s)


def analyze_model(model, program, step_s, grid_every_s=60.0):
    """:func:`analyze` of a model already discretized (:func:`normalized_model`).

    Parameters
    ----------
    model : NormalizedModel
    program : mcstudy.config.Program
    step_s : float
        Filter step, s.
    grid_every_s : float
        Interval of the kept covariance grid, s.

    Returns
    -------
    CovarianceResult
    """
    n = model.disc.steps
    every = max(1, int(round(grid_every_s / step_s)))
    cp = covariance_pass(model.phi_dyn, model.h, model.r, np.eye(LAYOUT.n),
                         grid_steps=range(every, n + 1, every))
    sd = model.prior_sd
    ratio_hist = np.sqrt(np.maximum(cp.variances, 0.0))
    return CovarianceResult(
        times_s=model.disc.times_s, prior_sd=sd, sd_history=ratio_hist * sd,
        p_final=cp.p_final * np.outer(sd, sd), ratio_history=ratio_hist,
        gains_normalized=cp.gains, segment_boundaries_s=program.boundaries_s,
        max_tilt_rad=max_tilt_rad(program), min_eigenvalue=cp.min_eigenvalue,
        max_asymmetry=cp.max_asymmetry)
