"""The ``[truth]`` and ``[filter]`` sections: errors of the real instrument that the
paper's filter does not model, and what the filter does about them.

Every source has one *level* key (a standard deviation, or a random-walk intensity) in
scenario-file units; its shape parameters (correlation time, period) have their own keys.
A level of zero switches the source off; with every level at zero (or no ``[truth]``)
the truth is exactly today's. Inside, everything is SI (see :data:`SOURCES`). Each source
is declared once, in :data:`REGISTRY`; every table about the sources derives from it.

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
from dataclasses import dataclass, replace

from mcstudy import units

ARCSEC = units.DEG / 3600.0  #: one arcsec in rad
RT_HOUR = math.sqrt(units.HOUR)  #: sqrt(1 h) in sqrt(s)


@dataclass(frozen=True)
class Shape:
    """A shape parameter of a source (correlation time, period), in scenario-file units.

    Attributes
    ----------
    key : str
        The ``[truth]`` key; also the :class:`TruthConfig` field (the unit is SI already).
    default : float
    valid_range : tuple
        ``(low, high, why)`` of :data:`mcstudy.config.limits.RANGES`.
    """

    key: str
    default: float
    valid_range: tuple


@dataclass(frozen=True)
class Source:
    """One model-mismatch source of the ``[truth]`` section: the one declaration every
    table about it derives from (:data:`REGISTRY`, docs/developer/add-source.md).

    Attributes
    ----------
    key : str
        The level key, in scenario-file units (``[truth]``, ``[filter]`` lists,
        ``--sources``).
    field : str
        The :class:`TruthConfig` field of the level, SI.
    factor : float
        One scenario-file unit in SI (``field = key * factor``).
    unit : str
        The unit in scenario files and reports.
    n_states : int
        Scalar states it adds to the process model (0: the noise level).
    kind : str
        ``"accel"`` (adds to the accelerometer outputs), ``"gyro"`` (adds to the platform
        rate), ``"base"`` (tilts the base) or ``"noise"``.
    name : str
        Human name, e.g. "accelerometer bias instability".
    description : str
        What it is (our reading): its row of the table in docs/guide/mismatch.md.
    process : str or None
        Its states' recursion ``s_k = a s_{k-1} + w_k``
        (:func:`mcstudy.sim.processes.process_model`): ``"gauss_markov"`` (``a =
        exp(-h/tau)``, stationary start, ``tau`` its first shape), ``"random_walk"``
        (from zero), ``"white"`` (``a = 0``, a white rate over each step) or
        ``"constant"`` (a per-seed draw). The filter's augmented (estimated) and
        considered states are these same states.
    coupling : str or None
        How its states reach the truth: ``"bias"`` (``D = I``), ``"trend"`` (``D =
        t_k I``), ``"quadratic"`` (``D = diag(f_y^2)``), ``"rate"`` (the platform rate of
        each gyro axis), ``"tilt"`` (a base tilt east, north) or ``"sway"`` (the cosine
        and sine amplitudes of a tilt of period its first shape).
    shapes : tuple of Shape
        Its shape parameters.
    start : float or None
        Default tolerance grid: the level (scenario-file units) the bracket search of
        :func:`mcstudy.studies.tolerance.tolerance` starts from (None: the ``[sensors]``
        noise level).
    valid_range : tuple
        ``(low, high, why)`` of the level key in :data:`mcstudy.config.limits.RANGES`.
    resembles : str or None
        The modeled constant whose prior the report expresses the level in
        (``"accel_bias"`` or ``"gyro_drift"``, :func:`mcstudy.studies.robustness.prior_fraction`).
    change : callable or None
        ``change(si, T, g)``: the error the SI level produces by the end of a program of
        ``T`` s (in the unit of that constant; ``g`` the site's gravity, m/s^2).
    """

    key: str
    field: str
    factor: float
    unit: str
    n_states: int
    kind: str
    name: str
    description: str
    process: str = None
    coupling: str = None
    shapes: tuple = ()
    start: float = None
    valid_range: tuple = None
    resembles: str = None
    change: object = None

    @property
    def entry(self):
        """The :data:`SOURCES` tuple: (field, factor, unit, n_states, kind)."""
        return (self.field, self.factor, self.unit, self.n_states, self.kind)


#: The sources, in stream order: a process source's place among the process sources is
#: its ``j`` of ``spawn_key=(seed, STREAM, j)`` (:mod:`mcstudy.sim.processes`), so a new
#: source goes at the end.
REGISTRY = (
    Source("accel_noise_mgal_per_rthz", "accel_noise_m_per_s2_per_rthz", units.MGAL_PER_RTHZ,
           "mGal/sqrt(Hz)", 0, "noise", "accelerometer white noise",
           "the truth's white-noise root-PSD; the filter keeps `[sensors]`",
           valid_range=(0.0, 1e5, "at most 100 mg/rtHz, as [sensors]")),
    Source("accel_bias_instability_mgal", "accel_bias_instability_m_per_s2", units.MGAL,
           "mGal", 2, "accel", "accelerometer bias instability",
           "first-order Gauss-Markov bias on each accelerometer, added like the zero "
           "offset, from its stationary distribution; the key is the steady-state sd",
           "gauss_markov", "bias",
           (Shape("accel_bias_correlation_time_s", 3600.0, (1e-3, 1e7, "correlation time")),), 1.0,
           (0.0, 1e5, "a bias of at most 0.1 g"), "accel_bias", lambda si, T, g: si),
    Source("accel_bias_random_walk_mgal_per_rth", "accel_bias_random_walk_m_per_s2_per_rts",
           units.MGAL / RT_HOUR, "mGal/sqrt(h)", 2, "accel", "accelerometer bias random walk",
           "bias random walk from zero", "random_walk", "bias", (), 1.0,
           (0.0, 1e5, "at most 0.1 g in an hour"), "accel_bias",
           lambda si, T, g: si * math.sqrt(T)),
    Source("accel_bias_trend_mgal_per_h", "accel_bias_trend_m_per_s3", units.MGAL / units.HOUR,
           "mGal/h", 2, "accel", "accelerometer bias trend",
           "sd of a per-seed constant rate of change of each bias (warm-up trend)",
           "constant", "trend", (), 1.0, (0.0, 1e5, "at most 0.1 g in an hour"),
           "accel_bias", lambda si, T, g: si * T),
    Source("accel_scale_nonlinearity_per_g", "accel_scale_nonlinearity_per_m_per_s2",
           1.0 / units.G0, "1/g", 2, "accel", "accelerometer scale-factor nonlinearity",
           "sd of a per-seed quadratic scale factor `k`: output `+ k f^2`",
           "constant", "quadratic", (), 1e-6, (0.0, 0.1, "at most 10 % of 1 g at 1 g"),
           "accel_bias", lambda si, T, g: si * g * g),
    Source("gyro_drift_instability_deg_per_h", "gyro_drift_instability_rad_per_s",
           units.DEG_PER_H, "deg/h", 3, "gyro", "gyro drift instability",
           "Gauss-Markov drift on each gyro", "gauss_markov", "rate",
           (Shape("gyro_drift_correlation_time_s", 3600.0, (1e-3, 1e7, "correlation time")),),
           1e-3, (0.0, 100.0, "a drift of at most 100 deg/h"), "gyro_drift",
           lambda si, T, g: si),
    Source("gyro_rate_random_walk_deg_per_h_per_rth", "gyro_rate_random_walk_rad_per_s_per_rts",
           units.DEG_PER_H / RT_HOUR, "deg/h/sqrt(h)", 3, "gyro", "gyro rate random walk",
           "drift random walk from zero", "random_walk", "rate", (), 1e-3,
           (0.0, 100.0, "at most 100 deg/h in an hour"), "gyro_drift",
           lambda si, T, g: si * math.sqrt(T)),
    Source("gyro_angle_random_walk_deg_per_rth", "gyro_angle_random_walk_rad_per_rts",
           units.DEG / RT_HOUR, "deg/sqrt(h)", 3, "gyro", "gyro angle random walk",
           "white rate noise (angle random walk)", "white", "rate", (), 1e-4,
           (0.0, 10.0, "at most 10 deg in an hour"), "gyro_drift",
           lambda si, T, g: si / math.sqrt(T)),
    Source("base_tilt_random_walk_arcsec_per_rth", "base_tilt_random_walk_rad_per_rts",
           ARCSEC / RT_HOUR, "arcsec/sqrt(h)", 2, "base", "base tilt random walk",
           "the base tilts (east, north) as a random walk", "random_walk", "tilt", (), 1.0,
           (0.0, 3600.0, "at most 1 deg in an hour"), "accel_bias",
           lambda si, T, g: si * math.sqrt(T) * g),
    Source("base_sway_arcsec", "base_sway_rad", ARCSEC, "arcsec", 4, "base", "base sway",
           "sinusoidal sway about east and north with normal cosine and sine amplitudes; "
           "the key is the sway's rms per axis", "constant", "sway",
           (Shape("base_sway_period_s", 60.0, (1e-3, 1e7, "sway period")),), 1.0,
           (0.0, 3600.0, "a sway of at most 1 deg (small-angle model)"), "accel_bias",
           lambda si, T, g: si * g),
)


def derived_tables(registry=None):
    """The tables that derive from a registry (default :data:`REGISTRY`): ``SOURCES``,
    ``SHAPES``, ``TRUTH_KEYS``, ``PROCESS_KEYS`` and ``TRUTH_RANGES`` (the ``[truth]``
    part of :data:`mcstudy.config.limits.RANGES`)."""
    registry = REGISTRY if registry is None else registry
    sources = {s.key: s.entry for s in registry}
    shapes = {h.key: (h.key, h.default) for s in registry for h in s.shapes}
    ranges = {("truth", s.key): s.valid_range for s in registry}
    ranges.update({("truth", h.key): h.valid_range for s in registry for h in s.shapes})
    return {"SOURCES": sources, "SHAPES": shapes, "TRUTH_KEYS": tuple(sources) + tuple(shapes),
            "PROCESS_KEYS": tuple(s.key for s in registry if s.kind != "noise"),
            "TRUTH_RANGES": ranges}


def source(key):
    """The :class:`Source` of a level key (KeyError when there is none)."""
    for s in REGISTRY:
        if s.key == key:
            return s
    raise KeyError(key)


_TABLES = derived_tables()
#: The sources: scenario key -> (TruthConfig field, factor to SI, unit in scenario files,
#: number of states it adds, kind), from :data:`REGISTRY`.
SOURCES = _TABLES["SOURCES"]
#: Shape parameters: scenario key -> (TruthConfig field, default in file units).
SHAPES = _TABLES["SHAPES"]
TRUTH_KEYS = _TABLES["TRUTH_KEYS"]
#: Sources a filter can consider or estimate (all but the noise level).
PROCESS_KEYS = _TABLES["PROCESS_KEYS"]
#: Valid ranges of the ``[truth]`` keys: ("truth", key) -> (low, high, why).
TRUTH_RANGES = _TABLES["TRUTH_RANGES"]
FILTER_KEYS = ("consider", "estimate")


@dataclass(frozen=True)
class TruthConfig:
    """The ``[truth]`` section in SI (None / 0: the source is off): one field per source
    of :data:`REGISTRY`, its level then its shapes, in its order (a shape's default is
    the one its :class:`Shape` declares).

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
    accel_bias_correlation_time_s: float = SHAPES["accel_bias_correlation_time_s"][1]
    accel_bias_random_walk_m_per_s2_per_rts: float = 0.0
    accel_bias_trend_m_per_s3: float = 0.0
    accel_scale_nonlinearity_per_m_per_s2: float = 0.0
    gyro_drift_instability_rad_per_s: float = 0.0
    gyro_drift_correlation_time_s: float = SHAPES["gyro_drift_correlation_time_s"][1]
    gyro_rate_random_walk_rad_per_s_per_rts: float = 0.0
    gyro_angle_random_walk_rad_per_rts: float = 0.0
    base_tilt_random_walk_rad_per_rts: float = 0.0
    base_sway_rad: float = 0.0
    base_sway_period_s: float = SHAPES["base_sway_period_s"][1]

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
