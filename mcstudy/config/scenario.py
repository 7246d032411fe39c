"""Configuration: every section of a scenario as a frozen dataclass, in SI, and the
lists of valid names. Nothing here runs an engine; the loader (:mod:`mcstudy.io.scenario`)
builds these objects from a TOML file and the engines read them.
"""

import hashlib
import json
import numbers
from dataclasses import dataclass, field, fields

import numpy as np

from mcstudy import units
from mcstudy.config import estimators as _estimators
from mcstudy.config.estimators import ESTIMATORS  # noqa: F401 (re-exported)
from mcstudy.config.limits import ScenarioError
from mcstudy.config.mismatch import FilterConfig, TruthConfig
from mcstudy.config.sections import Sections
from mcstudy.config.validate import (  # noqa: F401 (re-exported)
    AZIMUTH_MODES,
    SCHEMES,
    TRUTHS,
    check_scenario,
    parse_sections,
)
from mcstudy.units import EARTH_RATE


@dataclass(frozen=True)
class Site:
    """A stationary site.

    Attributes
    ----------
    latitude_rad : float
        Geodetic latitude, rad.
    gravity_m_per_s2 : float
        Magnitude of gravity (specific force at rest), m/s^2.
    earth_rate_rad_per_s : float
        Earth rotation rate, rad/s (0 switches Earth rotation off).
    """

    latitude_rad: float
    gravity_m_per_s2: float
    earth_rate_rad_per_s: float = EARTH_RATE

    @property
    def omega_x(self):
        """Absolute angular rate of frame ``x`` in ``x`` axes, rad/s, shape (3,)."""
        u = self.earth_rate_rad_per_s
        return np.array([0.0, u * np.cos(self.latitude_rad), u * np.sin(self.latitude_rad)])

    @property
    def f_x(self):
        """Specific force at rest in ``x`` axes (up), m/s^2, shape (3,)."""
        return np.array([0.0, 0.0, self.gravity_m_per_s2])


@dataclass(frozen=True)
class Segment:
    """One program segment.

    Attributes
    ----------
    rate_rad_per_s : tuple of 3 floats
        Commanded rate ``W0`` of frame ``y`` relative to ``x``, in ``y`` axes, rad/s.
    duration_s : float
        Duration, s.
    """

    rate_rad_per_s: tuple
    duration_s: float


@dataclass(frozen=True)
class Program:
    """A sequence of segments starting at t = 0 with the platform level (``L(0) = E``)."""

    segments: tuple

    @property
    def duration_s(self):
        """Total duration, s."""
        return float(sum(s.duration_s for s in self.segments))

    @property
    def boundaries_s(self):
        """Segment start times and the end time, s, shape (n_segments + 1,)."""
        return np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])])

    @property
    def rates(self):
        """Commanded rates ``W0`` per segment, rad/s, shape (n_segments, 3)."""
        return np.array([s.rate_rad_per_s for s in self.segments], dtype=float).reshape(-1, 3)


@dataclass(frozen=True)
class Prior:
    """Independent zero-mean prior of the 23 parameters.

    Attributes
    ----------
    sd : tuple of 23 floats
        One-sigma values in SI, state order.
    """

    sd: tuple

    @property
    def sd_si(self):
        """Prior one-sigma in SI, shape (23,)."""
        return np.asarray(self.sd, dtype=float)


@dataclass(frozen=True)
class Sensors:
    """Sampling and accelerometer noise.

    Attributes
    ----------
    step_s : float
        Filter step and accelerometer sampling interval, s.
    accel_noise_m_per_s2_per_rthz : float
        White-noise root-PSD of each accelerometer, (m/s^2)/sqrt(Hz).
    """

    step_s: float
    accel_noise_m_per_s2_per_rthz: float

    @property
    def noise_sd_m_per_s2(self):
        """Per-sample noise standard deviation, m/s^2 (root-PSD / sqrt(step))."""
        return self.accel_noise_m_per_s2_per_rthz / np.sqrt(self.step_s)

    @property
    def noise_var(self):
        """Per-sample noise variance of both accelerometers, (m/s^2)^2, shape (2,)."""
        return np.full(2, self.noise_sd_m_per_s2**2)


@dataclass(frozen=True)
class LoopConfig:
    """The ``[calibration]`` section.

    The closed-loop calibration scheme: the INS's own leveling (and optionally
    gyrocompass) loops stay closed while the program's rate is added to the torque commands.

    The loop works in model-frame axes on the measurement the filter also uses,
    ``z = (f1', f2') - (f_y1, f_y2)`` (the deviation of the accelerometers from the specific
    force the program expects), as the INS of a level platform would: with the tilt signals
    ``e1 = z2 / g ~ beta_1`` and ``e2 = -z1 / g ~ beta_2`` (exact when level; during a tilt
    the loop sees them reduced by the cosine of the tilt and mixed with azimuth), integrators
    ``I += e h``, and the rate correction added to the command over the next step
    (zero-order hold)::

        u_1 = -(k1 e1 + k2 I1),   u_2 = -(k1 e2 + k2 I2),
        u_3 = c I1  (azimuth held: a gyrocompass loop)   or 0 (azimuth free)

    With ``k1 = 2 zeta w_n``, ``k2 = w_n^2``, ``w_n = 2 pi / T`` a level tilt obeys
    ``beta'' + k1 beta' + k2 beta = 0`` (critically damped for ``zeta = 1``); a constant drift
    is integrated out. The gyrocompass gain ``c = k2 / (tau u cos(lat))`` drives the azimuth
    toward ``nu_1 / (u cos lat)`` with time constant ``tau``.

    Attributes
    ----------
    scheme : str
        ``"open-loop"`` (the loops are open; the default) or ``"closed-loop"``.
    leveling_period_s : float
        Natural period ``T`` of the second-order leveling loop, s.
    damping : float
        Damping ratio ``zeta`` (1: critically damped).
    azimuth : str
        ``"free"`` or ``"held"`` (gyrocompass loop).
    azimuth_time_constant_s : float
        Time constant ``tau`` of the gyrocompass loop, s.
    gain_scale : float
        Multiplies every gain (0 opens the loops while keeping the scheme: a test case).
    """

    scheme: str = "open-loop"
    leveling_period_s: float = 600.0
    damping: float = 1.0
    azimuth: str = "free"
    azimuth_time_constant_s: float = 1800.0
    gain_scale: float = 1.0

    @property
    def closed(self):
        return self.scheme == "closed-loop"

    def gains(self, site):
        """``(k1 [1/s], k2 [1/s^2], c [1/s^2 per rad/s... see module])`` as an array of 3;
        zeros for the open-loop scheme."""
        if not self.closed:
            return np.zeros(3)
        wn = 2.0 * np.pi / self.leveling_period_s
        k1, k2 = 2.0 * self.damping * wn, wn * wn
        ucos = site.earth_rate_rad_per_s * np.cos(site.latitude_rad)
        c = k2 / (self.azimuth_time_constant_s * ucos) if (
            self.azimuth == "held" and ucos > 0) else 0.0
        return self.gain_scale * np.array([k1, k2, c])


@dataclass(frozen=True)
class MonteCarloConfig:
    """Settings of a Monte Carlo run (the ``[montecarlo]`` section of a scenario).

    Attributes
    ----------
    seeds : int
        Number of seeds (indices 0..seeds-1).
    master_seed : int
    estimators : tuple of str
        Names from :data:`mcstudy.config.estimators.ESTIMATORS`.
    truth : str
        ``"nonlinear"`` (the real platform) or ``"linear"`` (the filter model itself).
    grid_every_s : float
        Interval of the time grid of the statistics, s (the final time is always on it).
    chunk_size : int
        Seeds per unit of work.
    expect_consistent : tuple of str or None
        Estimators ``mcstudy check`` requires to be consistent; None: the estimators whose
        model matches the truth (:attr:`mcstudy.config.estimators.Estimator.model`:
        ``iterated`` for the nonlinear truth, ``linear`` for the linear one), among those
        run.
    max_iterations : int
        Iteration limit of the ``iterated`` estimator.
    """

    seeds: int = 200
    master_seed: int = 20091
    estimators: tuple = ("linear", "iterated")
    truth: str = "nonlinear"
    grid_every_s: float = 60.0
    chunk_size: int = 20
    expect_consistent: tuple = None
    max_iterations: int = 8

    def expected(self):
        """Estimators expected to be consistent."""
        if self.expect_consistent is not None:
            return tuple(e for e in self.expect_consistent if e in self.estimators)
        return _estimators.matching(self.estimators, self.truth)


ATTITUDES_UNCAL = ("gyrocompass", "level-azimuth-prior", "prior")


ATTITUDES_CAL = ("calibration", "gyrocompass")


AZIMUTHS = ("as-calibrated", "north")


@dataclass(frozen=True)
class FlightConfig:
    """The ``[flight]`` section: the snake, the assumptions, the reliability threshold."""

    speed_m_per_s: float = 200.0
    heading_mean_rad: float = np.pi / 4
    heading_amplitude_rad: float = np.pi / 5
    heading_period_s: float = 900.0
    duration_h: float = 1.0
    uncalibrated_attitude: str = "gyrocompass"
    calibrated_attitude: str = "calibration"
    platform_azimuth: str = "as-calibrated"
    reliability_threshold_km: float = 2.0
    step_s: float = 1.0

    @property
    def duration_s(self):
        return self.duration_h * units.HOUR


SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario, in SI.

    Attributes
    ----------
    name, description : str
    site : mcstudy.earth.Site
    sensors : mcstudy.errormodel.Sensors
    prior : mcstudy.errormodel.Prior
    program : mcstudy.program.Program
    montecarlo : mcstudy.montecarlo.MonteCarloConfig
        Settings of Monte Carlo runs (defaults when the section is absent).
    flight : mcstudy.flight.FlightConfig or None
        The flight check (None when the scenario has no ``[flight]`` section).
    calibration : mcstudy.loop.LoopConfig
        The calibration scheme (open loop unless ``[calibration]`` says otherwise).
    sections : mcstudy.config.sections.Sections
        ``[report]`` (also :attr:`report`), ``[sweep]`` and ``[design]``, validated and
        frozen; it reads as the mapping of the present sections (plain values, file
        keys). A plain ``dict`` of them given here is validated and frozen.
    source : str
        Path of the file it was read from ('' when built in code).
    truth : mcstudy.config.mismatch.TruthConfig
        Unmodeled errors of the real instrument (none unless ``[truth]`` says so).
    filter : mcstudy.config.mismatch.FilterConfig
        What the filter does with them (ignore, unless ``[filter]`` says otherwise).

    Raises
    ------
    ScenarioError
        When built or replaced with a field that a scenario file could not give (a
        negative noise, an unknown estimator) or a configuration that cannot run.
    """

    name: str
    description: str
    site: Site
    sensors: Sensors
    prior: Prior
    program: Program
    montecarlo: MonteCarloConfig = MonteCarloConfig()
    flight: FlightConfig = None
    calibration: LoopConfig = LoopConfig()
    sections: Sections = field(default_factory=Sections)
    source: str = ""
    truth: TruthConfig = TruthConfig()
    filter: FilterConfig = FilterConfig()

    def __post_init__(self):
        """Refuse fields that break a loaded scenario's invariants, whether the object is
        built or changed with ``dataclasses.replace``
        (:func:`mcstudy.config.validate.check_scenario`)."""
        if not isinstance(self.sections, Sections):
            src = self.source or "<scenario>"

            def fail(section, key, what):
                raise ScenarioError(f"{src}: [{section}] {key}: {what}" if section
                                    else f"{src}: {key}: {what}")
            object.__setattr__(self, "sections", parse_sections(self.sections, fail))
        check_scenario(self)

    @property
    def report(self):
        """The ``[report]`` section (:class:`mcstudy.config.sections.ReportConfig`)."""
        return self.sections.report

    def canonical(self):
        """The physical content as plain JSON values: what :attr:`hash` hashes.

        Site, sensors, prior and program as lists of floats in SI; the other sections
        each as the ``repr`` of its dataclass with every field in the type it declares
        (a whole number given for a float as that float, a list for a tuple as that
        tuple, a NumPy scalar as the Python number), so that equal settings have one
        form whether loaded or built in Python; ``sections`` as
        :meth:`mcstudy.config.sections.Sections.to_dict`. ``truth`` and ``filter``
        only when they change the model (so a scenario without them keeps its hash
        from before they existed). Names, description and source are not in it.

        Returns
        -------
        dict
        """
        content = {
            "site": _floats([self.site.latitude_rad, self.site.gravity_m_per_s2,
                             self.site.earth_rate_rad_per_s]),
            "sensors": _floats([self.sensors.step_s,
                                self.sensors.accel_noise_m_per_s2_per_rthz]),
            "prior": _floats(self.prior.sd),
            "program": [[_floats(s.rate_rad_per_s), float(s.duration_s)]
                        for s in self.program.segments],
            "montecarlo": _canonical_repr(self.montecarlo),
            "flight": _canonical_repr(self.flight),
            "calibration": _canonical_repr(self.calibration),
            "sections": self.sections.to_dict(),
        }
        if self.truth.differs(self.sensors) or self.filter != FilterConfig():
            content["truth"] = _canonical_repr(self.truth)
            content["filter"] = _canonical_repr(self.filter)
        return content

    @property
    def hash(self):
        """SHA-256 of the physical content (not of names, comments or formatting): of
        :meth:`canonical` as JSON with sorted keys."""
        text = json.dumps(self.canonical(), sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()


def _floats(values):
    return [float(v) for v in values]


def _as_declared(kind, value):
    """``value`` in the type a dataclass field declares (``float``, ``int``, ``tuple``)."""
    if value is None or isinstance(value, bool):
        return value
    if kind == "float" and isinstance(value, numbers.Real):
        return float(value)
    if kind == "int" and isinstance(value, numbers.Integral):
        return int(value)
    if kind == "tuple" and isinstance(value, list | tuple):
        return tuple(v.item() if isinstance(v, np.generic) else v for v in value)
    return value.item() if isinstance(value, np.generic) else value


def _canonical_repr(obj):
    """The dataclass's ``repr`` with every field in its declared type (None as None)."""
    if obj is None:
        return repr(None)
    kinds = {f.name: f.type if isinstance(f.type, str) else f.type.__name__
             for f in fields(obj) if f.repr}
    inner = ", ".join(f"{name}={_as_declared(kind, getattr(obj, name))!r}"
                      for name, kind in kinds.items())
    return f"{type(obj).__qualname__}({inner})"
