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

import difflib
import math
import numbers
import os
import unicodedata
from collections.abc import Mapping

from mcstudy.config import estimators as _estimators
from mcstudy.config import mismatch
from mcstudy.config.limits import MAX_VALIDATE_DRAWS, NAME_MAX_CHARS, ScenarioError
from mcstudy.config.sections import (
    REPORT_KEYS,
    ROBUSTNESS_DETAILS,
    SECTION_NAMES,
    TABLE_SECTIONS,
    ReportConfig,
    Sections,
    Table,
)

#: The calibration schemes, the azimuth modes of the loop and the Monte Carlo truths
#: (``[calibration] scheme``, ``[calibration] azimuth``, ``[montecarlo] truth``).
SCHEMES = ("open-loop", "closed-loop")
AZIMUTH_MODES = ("free", "held")
TRUTHS = ("nonlinear", "linear")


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


# --- the [report], [sweep] and [design] sections ---------------------------------------

def _shown_item(value):
    """Like :func:`_shown`, a list or table named by its type (it may be huge)."""
    return f"a {type(value).__name__}" if isinstance(value, list | dict) else _shown(value)


def _numbers(fail, key, value, integer=False):
    """A tuple of finite numbers (whole numbers with ``integer``), booleans refused."""
    kind = "whole numbers" if integer else "numbers"
    if not isinstance(value, list | tuple):
        fail("report", key, f"expected a list of {kind}, got {type(value).__name__} "
             f"{_shown_item(value)}")
    for v in value:
        ok = isinstance(v, int) if integer else isinstance(v, int | float)
        if isinstance(v, bool) or not ok or not math.isfinite(v):
            fail("report", key, f"expected a list of {kind}, got {_shown_item(v)}")
    if len(set(value)) != len(value):
        fail("report", key, "values must not repeat")
    return tuple(int(v) if integer else float(v) for v in value)


def _count(fail, key, value, low, high=None, why=""):
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (
            high is not None and value > high):
        span = f"in {low}..{high}" if high is not None else f">= {low}"
        fail("report", key, f"expected a whole number {span}{why}, got {_shown_item(value)}")
    return value


def parse_report(table, fail):
    """Validate a ``[report]`` table and build its :class:`ReportConfig`.

    Parameters
    ----------
    table : mapping
        The section as parsed (or a :class:`ReportConfig`, returned as it is).
    fail : callable
        ``fail(section, key, what)`` raises the one-line error (it names the file).
    """
    if isinstance(table, ReportConfig):
        return table
    if not isinstance(table, Mapping):
        fail("", "report", f"expected a table [report], got {type(table).__name__}")
    for key in table:
        if key not in REPORT_KEYS:
            close = difflib.get_close_matches(str(key), REPORT_KEYS, n=1)
            fail("report", key, "unknown key" + (f" (did you mean '{close[0]}'?)"
                                                 if close else ""))
    kw = {}
    if "sweep_tilt_deg" in table:
        tilts = _numbers(fail, "sweep_tilt_deg", table["sweep_tilt_deg"])
        if any(not 0.0 < t < 180.0 for t in tilts):
            fail("report", "sweep_tilt_deg", f"tilts must lie in (0, 180) deg, got "
                 f"{list(tilts)}")
        kw["sweep_tilt_deg"] = tilts
    if "sweep_segments" in table:
        counts = _numbers(fail, "sweep_segments", table["sweep_segments"], integer=True)
        if any(c < 1 for c in counts):
            fail("report", "sweep_segments", f"segment counts must be >= 1, got "
                 f"{list(counts)}")
        kw["sweep_segments"] = counts
    if "flight_validate_draws" in table:
        kw["flight_validate_draws"] = _count(
            fail, "flight_validate_draws", table["flight_validate_draws"], 0,
            MAX_VALIDATE_DRAWS, " (as flight --validate)")
    if "robustness_seeds" in table:
        kw["robustness_seeds"] = _count(fail, "robustness_seeds", table["robustness_seeds"], 0)
    if "robustness_detail" in table:
        d = table["robustness_detail"]
        if not isinstance(d, str) or d not in ROBUSTNESS_DETAILS:
            fail("report", "robustness_detail", f"expected one of "
                 f"{', '.join(map(repr, ROBUSTNESS_DETAILS))}, got {_shown_item(d)}")
        kw["robustness_detail"] = d
    if "detection_records" in table:
        kw["detection_records"] = _count(fail, "detection_records",
                                         table["detection_records"], 1)
    return ReportConfig(**kw)


def parse_sections(sections, fail):
    """Validate the ``[report]``, ``[sweep]`` and ``[design]`` sections and freeze them.

    Parameters
    ----------
    sections : mapping
        Section name to its table (absent ones left out); a :class:`Sections` is
        returned as it is.
    fail : callable
        ``fail(section, key, what)`` raises the one-line error.

    Returns
    -------
    Sections
    """
    if isinstance(sections, Sections):
        return sections
    if not isinstance(sections, Mapping):
        fail("", "sections", f"expected a mapping of sections, got "
             f"{type(sections).__name__}")
    for name, table in sections.items():
        if name not in SECTION_NAMES:
            fail("", name, f"not one of the sections {', '.join(SECTION_NAMES)}")
        if not isinstance(table, Mapping | ReportConfig):
            fail("", name, f"expected a table [{name}], got {type(table).__name__}")
    kw = {name: Table.of(sections[name]) for name in TABLE_SECTIONS if name in sections}
    if "report" in sections:
        kw["report"] = parse_report(sections["report"], fail)
    return Sections(**kw)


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
    names(s("estimators"), mc.estimators, _estimators.ESTIMATORS, optional=False)
    if mc.expect_consistent:
        names(s("expect_consistent"), mc.expect_consistent, _estimators.ESTIMATORS)
    choice(s("truth"), mc.truth, TRUTHS)
    _finite(s, "grid_every_s", mc.grid_every_s, positive=True)
    cal, s = sc.calibration, at("calibration")
    choice(s("scheme"), cal.scheme, SCHEMES)
    choice(s("azimuth"), cal.azimuth, AZIMUTH_MODES)
    for key in ("leveling_period_s", "damping", "azimuth_time_constant_s"):
        _finite(s, key, getattr(cal, key), positive=True)
    _finite(s, "gain_scale", cal.gain_scale, nonnegative=True)
    s = at("truth")
    for key, (name, *_, kind) in mismatch.SOURCES.items():
        v = getattr(sc.truth, name)
        if v is not None or kind != "noise":
            _finite(s, name, v, positive=kind == "noise", nonnegative=True)
    for name, _ in mismatch.SHAPES.values():
        _finite(s, name, getattr(sc.truth, name), positive=True)
    s = at("filter")
    for key in ("consider", "estimate"):
        listed = getattr(sc.filter, key)
        if listed:
            names(s(key), listed, mismatch.PROCESS_KEYS)
    both = set(sc.filter.consider) & set(sc.filter.estimate)
    if both:
        _fail(s("estimate"), f"{sorted(both)[0]!r} is also in consider; a source is either "
              "considered or estimated")
    if not isinstance(sc.sections.report, ReportConfig):
        _fail(at("")("sections"), f"expected a ReportConfig as report, got "
              f"{type(sc.sections.report).__name__}")
    parse_report(sc.sections.report.to_dict(), lambda section, key, what: _fail(
        at(section)(key), what))
    check_runnable(sc)


def check_runnable(sc, estimators=()):
    """Refuse a configuration no engine can run, before any work: the ``[filter]``
    consider/estimate lists with the closed-loop scheme (always), and a source one of
    ``estimators`` cannot consider or estimate, or a scheme it cannot run
    (:func:`mcstudy.config.estimators.refusal`: gyro sources for the ``iterated``
    estimator); the loader passes the ``[montecarlo] estimators`` a file lists, a Monte
    Carlo run the estimators it runs.

    Raises
    ------
    ScenarioError
    """
    src = sc.source or "<scenario>"
    active = set(sc.truth.active_processes)
    handled = [k for k in sc.filter.consider + sc.filter.estimate if k in active]
    if handled and sc.calibration.closed:
        role = "estimate" if handled[0] in sc.filter.estimate else "consider"
        _fail(f"{src}: [filter] {role}", f"{handled[0]!r}: the filter considers or "
              "estimates sources with the open-loop scheme only, and [calibration] scheme "
              "is \"closed-loop\"")
    refused = _estimators.refusal(tuple(estimators), [mismatch.SOURCES[k][4] for k in handled],
                      sc.calibration.closed)
    if refused and refused[1] is None:
        _fail(f"{src}: [calibration] scheme", refused[2])
    if refused:
        key = handled[refused[1]]
        role = "estimate" if key in sc.filter.estimate else "consider"
        _fail(f"{src}: [filter] {role}", f"{key!r}: {refused[2]}")
