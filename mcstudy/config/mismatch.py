"""The ``[truth]`` and ``[filter]`` sections: errors of the real instrument that the
paper's filter does not model, and what the filter does about them.

Every source has one *level* key (a standard deviation, or a random-walk intensity) in
scenario-file units; its shape parameters (correlation time, period) have their own keys.
A level of zero switches the source off; with every level at zero (or no ``[truth]``)
the truth is exactly today's. Inside, everything is SI (see :data:`SOURCES`).

Our choices (the paper is silent on all of this):

- Gauss-Markov processes start from their stationary distribution; random walks start
  at zero; the level key of a Gauss-Markov process is its steady-state sd.
- ``accel_bias_trend_mgal_per_h`` is the sd of a per-seed constant rate of change of each
  accelerometer's bias, zero at t = 0.
- ``accel_scale_nonlinearity_per_g`` is the sd of a per-seed coefficient ``k`` of each
  accelerometer, output ``+ k f^2`` (``k`` in 1/g, ``f`` the specific force along it).
- ``base_sway_arcsec`` is the sd (rms) of a sinusoidal sway of the base about east and
  north, each axis ``a cos(2 pi t / T) + b sin(2 pi t / T)`` with independent normal
  ``a, b`` (so the amplitude is Rayleigh with rms sqrt(2) times the key).
- Base motion reaches the accelerometers as an unmodeled tilt of the platform from the
  local vertical (the platform's reference follows the base); it does not enter beta.
"""

import math
from dataclasses import dataclass, fields, replace

from mcstudy import units

ARCSEC = units.DEG / 3600.0  #: one arcsec in rad
RT_HOUR = math.sqrt(units.HOUR)  #: sqrt(1 h) in sqrt(s)

#: The sources: scenario key -> (TruthConfig field, factor to SI, unit in scenario files,
#: number of states it adds, kind). ``kind``: "accel" (adds to the accelerometer
#: outputs), "gyro" (adds to the platform rate), "base" (tilts the base), "noise".
SOURCES = {
    "accel_noise_mgal_per_rthz": (
        "accel_noise_m_per_s2_per_rthz", units.MGAL_PER_RTHZ, "mGal/sqrt(Hz)", 0, "noise"),
    "accel_bias_instability_mgal": (
        "accel_bias_instability_m_per_s2", units.MGAL, "mGal", 2, "accel"),
    "accel_bias_random_walk_mgal_per_rth": (
        "accel_bias_random_walk_m_per_s2_per_rts", units.MGAL / RT_HOUR, "mGal/sqrt(h)", 2,
        "accel"),
    "accel_bias_trend_mgal_per_h": (
        "accel_bias_trend_m_per_s3", units.MGAL / units.HOUR, "mGal/h", 2, "accel"),
    "accel_scale_nonlinearity_per_g": (
        "accel_scale_nonlinearity_per_m_per_s2", 1.0 / units.G0, "1/g", 2, "accel"),
    "gyro_drift_instability_deg_per_h": (
        "gyro_drift_instability_rad_per_s", units.DEG_PER_H, "deg/h", 3, "gyro"),
    "gyro_rate_random_walk_deg_per_h_per_rth": (
        "gyro_rate_random_walk_rad_per_s_per_rts", units.DEG_PER_H / RT_HOUR,
        "deg/h/sqrt(h)", 3, "gyro"),
    "gyro_angle_random_walk_deg_per_rth": (
        "gyro_angle_random_walk_rad_per_rts", units.DEG / RT_HOUR, "deg/sqrt(h)", 3, "gyro"),
    "base_tilt_random_walk_arcsec_per_rth": (
        "base_tilt_random_walk_rad_per_rts", ARCSEC / RT_HOUR, "arcsec/sqrt(h)", 2, "base"),
    "base_sway_arcsec": ("base_sway_rad", ARCSEC, "arcsec", 4, "base"),
}
#: Shape parameters: scenario key -> (TruthConfig field, default in file units).
SHAPES = {
    "accel_bias_correlation_time_s": ("accel_bias_correlation_time_s", 3600.0),
    "gyro_drift_correlation_time_s": ("gyro_drift_correlation_time_s", 3600.0),
    "base_sway_period_s": ("base_sway_period_s", 60.0),
}
TRUTH_KEYS = tuple(SOURCES) + tuple(SHAPES)
#: Sources a filter can consider or estimate (all but the noise level).
PROCESS_KEYS = tuple(k for k, v in SOURCES.items() if v[4] != "noise")
FILTER_KEYS = ("consider", "estimate")


@dataclass(frozen=True)
class TruthConfig:
    """The ``[truth]`` section in SI (None / 0: the source is off).

    Attributes
    ----------
    accel_noise_m_per_s2_per_rthz : float or None
        The truth's accelerometer white-noise root-PSD, (m/s^2)/sqrt(Hz); None: the
        ``[sensors]`` value (the filter always uses the ``[sensors]`` value).
    accel_bias_instability_m_per_s2 : float
        Steady-state sd of the first-order Gauss-Markov bias of each accelerometer, m/s^2.
    accel_bias_correlation_time_s : float
    accel_bias_random_walk_m_per_s2_per_rts : float
        Bias random walk, (m/s^2)/sqrt(s).
    accel_bias_trend_m_per_s3 : float
        Sd of the per-seed bias trend, m/s^3.
    accel_scale_nonlinearity_per_m_per_s2 : float
        Sd of the quadratic scale-factor coefficient, 1/(m/s^2).
    gyro_drift_instability_rad_per_s : float
        Steady-state sd of the Gauss-Markov drift of each gyro, rad/s.
    gyro_drift_correlation_time_s : float
    gyro_rate_random_walk_rad_per_s_per_rts : float
        (rad/s)/sqrt(s).
    gyro_angle_random_walk_rad_per_rts : float
        rad/sqrt(s).
    base_tilt_random_walk_rad_per_rts : float
        rad/sqrt(s), about east and north.
    base_sway_rad : float
        Sd of the sway angle about east and north, rad.
    base_sway_period_s : float
    """

    accel_noise_m_per_s2_per_rthz: float = None
    accel_bias_instability_m_per_s2: float = 0.0
    accel_bias_correlation_time_s: float = 3600.0
    accel_bias_random_walk_m_per_s2_per_rts: float = 0.0
    accel_bias_trend_m_per_s3: float = 0.0
    accel_scale_nonlinearity_per_m_per_s2: float = 0.0
    gyro_drift_instability_rad_per_s: float = 0.0
    gyro_drift_correlation_time_s: float = 3600.0
    gyro_rate_random_walk_rad_per_s_per_rts: float = 0.0
    gyro_angle_random_walk_rad_per_rts: float = 0.0
    base_tilt_random_walk_rad_per_rts: float = 0.0
    base_sway_rad: float = 0.0
    base_sway_period_s: float = 60.0

    def level_si(self, key):
        """The SI level of a source key (the noise level: None when not set)."""
        return getattr(self, SOURCES[key][0])

    def level(self, key):
        """The level of a source key in scenario-file units (noise: None when not set)."""
        v = self.level_si(key)
        return None if v is None else v / SOURCES[key][1]

    def with_level(self, key, value):
        """A copy with the source ``key`` at ``value`` (scenario-file units)."""
        return replace(self, **{SOURCES[key][0]: None if value is None
                                else float(value) * SOURCES[key][1]})

    @property
    def active_processes(self):
        """Process keys with a level above zero, in :data:`PROCESS_KEYS` order."""
        return tuple(k for k in PROCESS_KEYS if self.level_si(k) > 0.0)

    def noise_m_per_s2_per_rthz(self, sensors):
        """The truth's noise root-PSD, (m/s^2)/sqrt(Hz)."""
        v = self.accel_noise_m_per_s2_per_rthz
        return sensors.accel_noise_m_per_s2_per_rthz if v is None else v

    def noise_sd_m_per_s2(self, sensors):
        """The truth's per-sample noise sd, m/s^2 (the ``[sensors]`` one when not set, as
        the same float, so results stay bit-identical)."""
        if self.accel_noise_m_per_s2_per_rthz is None:
            return sensors.noise_sd_m_per_s2
        return self.accel_noise_m_per_s2_per_rthz / math.sqrt(sensors.step_s)

    def differs(self, sensors):
        """True when the truth is not the filter's model (a process on, or another noise)."""
        v = self.accel_noise_m_per_s2_per_rthz
        return bool(self.active_processes) or (
            v is not None and v != sensors.accel_noise_m_per_s2_per_rthz)

    def to_dict(self):
        """Scenario-file keys and values (unset noise omitted)."""
        out = {}
        for k in SOURCES:
            v = self.level(k)
            if v is not None:
                out[k] = v
        for k, (f, _) in SHAPES.items():
            out[k] = getattr(self, f)
        return out


@dataclass(frozen=True)
class FilterConfig:
    """The ``[filter]`` section: what the filter does with the truth's processes.

    Attributes
    ----------
    consider : tuple of str
        Process keys the filter carries as consider parameters (Schmidt-Kalman: their
        covariance is propagated, they are never updated).
    estimate : tuple of str
        Process keys the filter estimates as augmented states.

    Keys in neither list are ignored, as the paper's filter does.
    """

    consider: tuple = ()
    estimate: tuple = ()

    def role(self, key):
        """``"consider"``, ``"estimate"`` or ``"ignore"``."""
        return "consider" if key in self.consider else (
            "estimate" if key in self.estimate else "ignore")


def default_truth():
    return TruthConfig()


def truth_field_names():
    return tuple(f.name for f in fields(TruthConfig))
