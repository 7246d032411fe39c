"""Validation at the edges: the checks every value passes where it enters mcstudy.

Two kinds of entry share these checks:

- arguments of the Python API (:mod:`mcstudy.studies.api`) and of the command line:
  :func:`whole`, :func:`choice`, :func:`names`, :func:`path_arg` refuse a wrong type or
  value with :class:`~mcstudy.config.scenario.ScenarioError` (a ``ValueError``), one line
  naming the argument;
- :class:`~mcstudy.config.scenario.Scenario` objects: :func:`check_scenario` runs when
  one is built (by the loader) or changed with ``dataclasses.replace``, so that a
  scenario in memory holds the same invariants as one read from a file (finite numbers,
  signs, names from the lists), and a configuration that cannot run is refused before
  any work (:func:`check_runnable`).

The loader (:mod:`mcstudy.io.scenario`) checks the file's units and stated ranges
first, with messages in scenario-file keys; the checks here are in SI and name the
dataclass fields.
"""

import math
import numbers
import os
import unicodedata

from mcstudy.config.scenario import ScenarioError


def _fail(what, text):
    raise ScenarioError(f"{what}: {text}")


def _shown(value, limit=60):
    try:
        text = repr(value)
    except ValueError:                  # an int too long to print
        return "a very large number"
    return text if len(text) <= limit else text[:limit] + "..."


def whole(what, value, low=1, high=2**63 - 1, *, optional=False):
    """``value`` as an int when it is a whole number in ``low..high`` (an int, or a
    float with no fractional part; not a bool); None passes when ``optional``."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or (
            not isinstance(value, numbers.Integral) and not (
                math.isfinite(value) and float(value).is_integer())):
        _fail(what, f"expected a whole number, got {type(value).__name__} {_shown(value)}")
    value = int(value)
    if not low <= value <= high:
        _fail(what, f"expected a whole number in {low}..{high}, got {value}")
    return value


def number(what, value, low=-math.inf, high=math.inf, *, low_open=False, optional=False):
    """``value`` as a float when it is a finite real number in ``low..high``."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        _fail(what, f"expected a number, got {type(value).__name__} {_shown(value)}")
    value = float(value)
    if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
        bound = f"{'above' if low_open else 'at least'} {low:g} and at most {high:g}"
        _fail(what, f"expected a finite number {bound}, got {value!r}")
    return value


def choice(what, value, allowed):
    """``value`` when it is one of the strings ``allowed``."""
    if not isinstance(value, str) or value not in allowed:
        _fail(what, f"expected one of {', '.join(map(repr, allowed))}, got {_shown(value)}")
    return value


def names(what, value, allowed, *, optional=True):
    """A tuple of names from ``allowed``, without repeats kept: a single string is one
    name (``"iterated"`` is ``("iterated",)``); None passes when ``optional``."""
    if value is None and optional:
        return None
    if isinstance(value, str):
        value = (value,)
    try:
        items = tuple(value)
    except TypeError:
        _fail(what, f"expected a name or a list of names, got {type(value).__name__}")
    if not items:
        _fail(what, f"expected at least one name from {', '.join(map(repr, allowed))}")
    for v in items:
        choice(what, v, allowed)
    return tuple(dict.fromkeys(items))


def path_arg(what, value, *, optional=False):
    """``value`` when it is a path (``str`` or ``os.PathLike``), never a number (which
    ``os.stat`` and ``open`` would take for a file descriptor)."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (str, os.PathLike)):
        _fail(what, f"expected a path (str or os.PathLike), got {type(value).__name__} "
              f"{_shown(value)}")
    return value


def scenario_name(value):
    """Why ``value`` cannot name a scenario (it names folders and files), or ''."""
    from mcstudy.config.limits import NAME_MAX_CHARS
    if isinstance(value, str) and len(value) > NAME_MAX_CHARS or (
            isinstance(value, str) and len(value.encode("utf-8", "replace")) > 200):
        return f"at most {NAME_MAX_CHARS} characters (200 bytes in UTF-8), got {len(value)}"
    if not isinstance(value, str) or not value or "/" in value or value.startswith("."):
        return f"expected a non-empty file-name-safe string, got {_shown(value)}"
    if not value.strip() or value != value.strip():
        return (f"expected a file-name-safe string, not white space at its start or end "
                f"(it names folders), got {_shown(value)}")
    if "\\" in value or any(unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp", "Cs")
                             for c in value):
        return f"must not contain control characters or backslashes, got {_shown(value)}"
    return ""


# --- a Scenario in memory ----------------------------------------------------------------

def _finite(where, key, value, *, positive=False, nonnegative=False):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(
            value):
        _fail(where(key), f"expected a finite number, got {_shown(value)}")
    if positive and not value > 0:
        _fail(where(key), f"must be > 0, got {float(value)!r}")
    if nonnegative and not value >= 0:
        _fail(where(key), f"must be >= 0, got {float(value)!r}")


def check_scenario(sc):
    """Refuse a :class:`~mcstudy.config.scenario.Scenario` whose fields break the
    invariants of a loaded one (run by its ``__post_init__``).

    Raises
    ------
    ScenarioError
        ``SOURCE: [section] field: what is wrong``.
    """
    from mcstudy.config.mismatch import PROCESS_KEYS, SHAPES, SOURCES
    from mcstudy.config.scenario import (
        AZIMUTH_MODES,
        ESTIMATORS,
        SCHEMES,
        TRUTHS,
    )
    src = sc.source or "<scenario>"

    def at(section):
        return lambda key: f"{src}: [{section}] {key}" if section else f"{src}: {key}"
    why = scenario_name(sc.name)
    if why:
        _fail(at("")("name"), why)
    s = at("site")
    _finite(s, "latitude_rad", sc.site.latitude_rad)
    if abs(sc.site.latitude_rad) > math.pi / 2 + 1e-12:
        _fail(s("latitude_rad"), f"must lie within -pi/2..pi/2, got {sc.site.latitude_rad!r}")
    _finite(s, "gravity_m_per_s2", sc.site.gravity_m_per_s2, positive=True)
    _finite(s, "earth_rate_rad_per_s", sc.site.earth_rate_rad_per_s, nonnegative=True)
    s = at("sensors")
    _finite(s, "step_s", sc.sensors.step_s, positive=True)
    _finite(s, "accel_noise_m_per_s2_per_rthz", sc.sensors.accel_noise_m_per_s2_per_rthz,
            positive=True)
    s = at("prior")
    if len(sc.prior.sd) != 23:
        _fail(s("sd"), f"expected 23 values, got {len(sc.prior.sd)}")
    for v in sc.prior.sd:
        _finite(s, "sd", v, positive=True)
    if not sc.program.segments:
        _fail(at("program")("segments"), "empty program")
    for i, seg in enumerate(sc.program.segments):
        s = at(f"program #{i + 1}")
        if len(seg.rate_rad_per_s) != 3:
            _fail(s("rate_rad_per_s"), f"expected 3 values, got {len(seg.rate_rad_per_s)}")
        for v in seg.rate_rad_per_s:
            _finite(s, "rate_rad_per_s", v)
        _finite(s, "duration_s", seg.duration_s, positive=True)
    mc, s = sc.montecarlo, at("montecarlo")
    for key, low in (("seeds", 1), ("master_seed", 0), ("chunk_size", 1),
                     ("max_iterations", 1)):
        whole(s(key), getattr(mc, key), low, 2**128 - 1)
    names(s("estimators"), mc.estimators, ESTIMATORS, optional=False)
    if mc.expect_consistent:
        names(s("expect_consistent"), mc.expect_consistent, ESTIMATORS)
    choice(s("truth"), mc.truth, TRUTHS)
    _finite(s, "grid_every_s", mc.grid_every_s, positive=True)
    cal, s = sc.calibration, at("calibration")
    choice(s("scheme"), cal.scheme, SCHEMES)
    choice(s("azimuth"), cal.azimuth, AZIMUTH_MODES)
    for key in ("leveling_period_s", "damping", "azimuth_time_constant_s"):
        _finite(s, key, getattr(cal, key), positive=True)
    _finite(s, "gain_scale", cal.gain_scale, nonnegative=True)
    s = at("truth")
    for key, (name, *_, kind) in SOURCES.items():
        v = getattr(sc.truth, name)
        if v is not None or kind != "noise":
            _finite(s, name, v, positive=kind == "noise", nonnegative=True)
    for name, _ in SHAPES.values():
        _finite(s, name, getattr(sc.truth, name), positive=True)
    s = at("filter")
    for key in ("consider", "estimate"):
        listed = getattr(sc.filter, key)
        if listed:
            names(s(key), listed, PROCESS_KEYS)
    both = set(sc.filter.consider) & set(sc.filter.estimate)
    if both:
        _fail(s("estimate"), f"{sorted(both)[0]!r} is also in consider; a source is either "
              "considered or estimated")
    from mcstudy.config.sections import ReportConfig, parse_report
    if not isinstance(sc.sections.report, ReportConfig):
        _fail(at("")("sections"), f"expected a ReportConfig as report, got "
              f"{type(sc.sections.report).__name__}")
    parse_report(sc.sections.report.to_dict(), lambda section, key, what: _fail(
        at(section)(key), what))
    check_runnable(sc)


def check_runnable(sc, estimators=()):
    """Refuse a configuration no engine can run, before any work: the ``[filter]``
    consider/estimate lists with the closed-loop scheme (always), and gyro sources
    considered or estimated by the ``iterated`` estimator, when it is among
    ``estimators`` (the loader passes the ``[montecarlo] estimators`` a file lists, a
    Monte Carlo run the estimators it runs).

    Raises
    ------
    ScenarioError
    """
    from mcstudy.config.mismatch import SOURCES
    src = sc.source or "<scenario>"
    active = set(sc.truth.active_processes)
    handled = [k for k in sc.filter.consider + sc.filter.estimate if k in active]
    if handled and sc.calibration.closed:
        role = "estimate" if handled[0] in sc.filter.estimate else "consider"
        _fail(f"{src}: [filter] {role}", f"{handled[0]!r}: the filter considers or "
              "estimates sources with the open-loop scheme only, and [calibration] scheme "
              "is \"closed-loop\"")
    gyro = [k for k in handled if SOURCES[k][4] == "gyro"]
    if gyro and "iterated" in tuple(estimators):
        role = "estimate" if gyro[0] in sc.filter.estimate else "consider"
        _fail(f"{src}: [filter] {role}", f"{gyro[0]!r}: the iterated estimator considers or "
              "estimates accelerometer-like and base sources only, not gyro ones; run the "
              "linear estimator ([montecarlo] estimators = [\"linear\"])")
