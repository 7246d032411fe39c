"""Scenario files: TOML in, validated frozen dataclasses in SI out.

A scenario is data: it is parsed with the standard library's ``tomllib`` and nothing in
it is evaluated or imported. Every mistake raises :class:`ScenarioError` with one line
naming the file, the section and the key (see :func:`load_scenario`).
"""

import difflib
import math
import os
import tomllib
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from mcstudy import units
from mcstudy.config import limits
from mcstudy.config.mismatch import (
    FILTER_KEYS,
    PROCESS_KEYS,
    SHAPES,
    SOURCES,
    TRUTH_KEYS,
    FilterConfig,
    TruthConfig,
)
from mcstudy.config.scenario import (
    ATTITUDES_CAL,
    ATTITUDES_UNCAL,
    AZIMUTH_MODES,
    AZIMUTHS,
    ESTIMATORS,
    SCHEMA_VERSION,
    SCHEMES,
    TRUTHS,
    FlightConfig,
    LoopConfig,
    MonteCarloConfig,
    Prior,
    Program,
    Scenario,
    ScenarioError,
    Segment,
    Sensors,
    Site,
)
from mcstudy.config.sections import SECTION_NAMES
from mcstudy.config.validate import (
    check_runnable,
    parse_sections,
    scenario_name,
)
from mcstudy.io.atomic import atomic_path
from mcstudy.io.tomlfile import nesting, one_line, read_toml, short
from mcstudy.model.errormodel import LAYOUT
from mcstudy.physics.earth import normal_gravity

#: Paper defaults of the prior, in scenario-file units: key -> (value, number of axes).
PRIOR_KEYS = {
    "misalignment_rad": ("beta", 0.01),
    "gyro_matrix": ("gamma", 1e-4),
    "gyro_drift_deg_per_h": ("nu", 0.1),
    "debalance_deg_per_h_per_g": ("rho", 1e-3),
    "accel_scale": ("delta", 1e-4),
    "accel_bias_mgal": ("df", 10.0),
    "accel_nonorthogonality_rad": ("alpha", 1e-4),
}
TOP_KEYS = ("schema_version", "name", "description", "site", "sensors", "prior", "program",
            "montecarlo", "flight", "calibration", "truth", "filter")
SITE_KEYS = ("latitude_deg", "gravity_m_per_s2", "earth_rate_rad_per_s")
SENSOR_KEYS = ("step_s", "accel_noise_mgal_per_rthz")
SEGMENT_KEYS = ("axis", "rate_deg_per_h", "rate_vector_deg_per_h", "duration_h", "duration_s")
MONTECARLO_KEYS = ("seeds", "master_seed", "estimators", "truth", "grid_every_s",
                   "chunk_size", "expect_consistent", "max_iterations")
FLIGHT_KEYS = ("speed_m_per_s", "heading_mean_rad", "heading_amplitude_rad",
               "heading_period_s", "duration_h", "uncalibrated_attitude",
               "calibrated_attitude", "platform_azimuth", "reliability_threshold_km", "step_s")
CALIBRATION_KEYS = ("scheme", "leveling_period_s", "damping", "azimuth",
                    "azimuth_time_constant_s", "gain_scale")
#: ``[report]``, ``[sweep]``, ``[design]``: validated and frozen by
#: :func:`mcstudy.config.validate.parse_sections`.
OTHER_SECTIONS = SECTION_NAMES
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}





#: The portability run's switch (``make test-portable``): when set to ``k``, every number read
#: from a scenario file is multiplied by ``1 + s k 2**-52`` (``s`` = +1 or -1, fixed by the
#: section and key), which moves it by about ``k`` units in the last place: a stand-in for
#: the round-off of another machine, CPU or library release. Unset in normal use. Durations,
#: steps and the grid spacing are not moved (see :func:`_roundoff`).
PERTURB_ENV = "MCSTUDY_PERTURB_ULPS"


def _roundoff(section, key, value):
    """``value``, moved by the portability run's few ulps when :data:`PERTURB_ENV` is set."""
    ulps = os.environ.get(PERTURB_ENV)
    # the time grid's keys stay: exact in files, and segments, flight and grid are whole
    # numbers of steps, so moving them would only shift a boundary off its step
    if not ulps or value == 0.0 or key in ("duration_h", "duration_s", "step_s",
                                           "grid_every_s"):
        return value
    sign = 1.0 if zlib.crc32(f"{section}.{key}".encode()) & 1 else -1.0
    return value * (1.0 + sign * float(ulps) * 2.0**-52)


def _hint(key, allowed):
    """`` (did you mean 'x'?)`` for the closest valid name, or ''. A name that is the
    start of a valid one (a key written without its unit suffix) counts as close."""
    key = str(key)
    close = difflib.get_close_matches(key, allowed, n=1)
    close = close or [a for a in allowed if a.startswith(key + "_")][:1]
    return f" (did you mean '{close[0]}'?)" if close else ""


class _Reader:
    """Validation helpers bound to one file, so every error names it."""

    def __init__(self, path):
        self.path = str(path)

    def fail(self, section, key, what):
        where = f"[{section}]" if section else "(top level)"
        raise ScenarioError(one_line(f"{self.path}: {where} {key}: {what}"))

    def check_keys(self, section, table, allowed):
        for key in table:
            if key not in allowed:
                self.fail(section, key, f"unknown key{_hint(key, allowed)}")

    def number(self, section, key, value, *, positive=False, nonnegative=False,
               ranged=True):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(section, key, f"expected a number, got {type(value).__name__} "
                      f"{short(value)}")
        try:
            value = float(value)
        except OverflowError:                       # an integer beyond the float range
            self.fail(section, key, f"must be finite, got {short(value)}")
        if not math.isfinite(value):
            self.fail(section, key, f"must be finite, got {value!r}")
        if positive and value <= 0.0:
            self.fail(section, key, f"must be > 0, got {value!r}")
        if nonnegative and value < 0.0:
            self.fail(section, key, f"must be >= 0, got {value!r}")
        if ranged:
            limits.check_range(self.fail, section, key, value)
        return _roundoff(section, key, value)

    def vector(self, section, key, value, size, **kw):
        """A scalar (same for all axes) or a list of ``size`` numbers (9 numbers may also
        be given as a matrix, 3 rows of 3; ragged rows are refused)."""
        if isinstance(value, list):
            flat = [v for row in value for v in (row if isinstance(row, list) else [row])]
            if len(flat) != size:
                self.fail(section, key, f"expected a number or {size} numbers, got {len(flat)}")
            rows = [len(r) if isinstance(r, list) else None for r in value]
            if any(n is not None for n in rows) and (size != 9 or rows != [3, 3, 3]):
                self.fail(section, key, f"expected a number or a list of {size} numbers"
                          f"{' (or 3 rows of 3)' if size == 9 else ''}, got rows of "
                          f"{', '.join('a number' if n is None else str(n) for n in rows)}")
            return [self.number(section, key, v, **kw) for v in flat]
        return [self.number(section, key, value, **kw)] * size

    def integer(self, section, key, value, *, minimum=1, maximum=2**63 - 1):
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(section, key, f"expected a whole number, got {type(value).__name__} "
                      f"{short(value)}")
        if value < minimum:
            self.fail(section, key, f"must be >= {minimum}, got {short(value)}")
        if value > maximum:
            self.fail(section, key, f"must be <= {maximum}, got {short(value)}")
        return value

    def names(self, section, key, value, allowed):
        if not isinstance(value, list) or not value:
            self.fail(section, key, f"expected a non-empty list of names from {list(allowed)}")
        for v in value:
            if not isinstance(v, str) or v not in allowed:
                self.fail(section, key, f"unknown name {short(v)}{_hint(v, allowed)}; "
                          f"choose from {list(allowed)}")
        if len(set(value)) != len(value):
            self.fail(section, key, "names must not repeat")
        return tuple(value)

    def choice(self, section, key, value, allowed):
        if not isinstance(value, str) or value not in allowed:
            self.fail(section, key, f"expected one of {list(allowed)}, got {short(value)}")
        return value

    def table(self, doc, key):
        value = doc.get(key, {})
        if not isinstance(value, dict):
            self.fail("", key, f"expected a table [{key}], got {type(value).__name__}")
        return value


def _segment(rd, i, seg, step_s):
    sec = f"program #{i + 1}"
    if not isinstance(seg, dict):
        rd.fail(sec, "(segment)", "expected a table [[program]]")
    rd.check_keys(sec, seg, SEGMENT_KEYS)
    if "rate_vector_deg_per_h" in seg:
        for other in ("axis", "rate_deg_per_h"):
            if other in seg:
                rd.fail(sec, other, "give either axis with rate_deg_per_h, "
                        "or rate_vector_deg_per_h, not both")
        rate = rd.vector(sec, "rate_vector_deg_per_h", seg["rate_vector_deg_per_h"], 3,
                         ranged=False)
        if not isinstance(seg["rate_vector_deg_per_h"], list):
            rd.fail(sec, "rate_vector_deg_per_h", "expected a list of 3 numbers")
        norm = math.sqrt(sum(v * v for v in rate))
        lo, hi, why = limits.RANGES[("program", "rate_deg_per_h")]
        if norm > hi:
            rd.fail(sec, "rate_vector_deg_per_h", f"magnitude {norm:g} deg/h is outside the "
                    f"valid range 0..{hi:g} ({why}; see docs/guide/input-ranges.md)")
    else:
        if "axis" not in seg:
            rd.fail(sec, "axis", "missing (give axis and rate_deg_per_h, "
                    "or rate_vector_deg_per_h)")
        axis = seg["axis"]
        if not isinstance(axis, str) or axis not in AXES:
            rd.fail(sec, "axis", f"expected \"x\", \"y\" or \"z\", got {axis!r}")
        if "rate_deg_per_h" not in seg:
            rd.fail(sec, "rate_deg_per_h", "missing")
        r = rd.number(sec, "rate_deg_per_h", seg["rate_deg_per_h"])
        rate = [r * a for a in AXES[axis]]
    if ("duration_h" in seg) == ("duration_s" in seg):
        rd.fail(sec, "duration_h", "give exactly one of duration_h or duration_s")
    if "duration_h" in seg:
        duration = rd.number(sec, "duration_h", seg["duration_h"], positive=True) * units.HOUR
        dkey = "duration_h"
        if not math.isfinite(duration):
            rd.fail(sec, dkey, f"must be finite, got {seg['duration_h']!r}")
    else:
        duration = rd.number(sec, "duration_s", seg["duration_s"], positive=True)
        dkey = "duration_s"
    total_h = limits.RANGES[("program", "duration_total_h")][1]
    if duration > total_h * units.HOUR:
        rd.fail(sec, dkey, f"segment of {duration / units.HOUR:g} h is longer than the valid "
                f"program of at most {total_h:g} h (see docs/guide/input-ranges.md)")
    if duration < step_s:
        rd.fail(sec, dkey, f"segment of {duration:g} s is shorter than the step of {step_s:g} s")
    count = duration / step_s
    if abs(count - round(count)) > 1e-9 * count:
        rd.fail(sec, dkey, f"segment of {duration:g} s is not a whole number of "
                f"{step_s:g} s steps")
    return Segment(tuple(v * units.DEG_PER_H for v in rate), duration)


def _montecarlo(rd, t, step_s):
    sec = "montecarlo"
    rd.check_keys(sec, t, MONTECARLO_KEYS)
    kw = {}
    if "seeds" in t:
        kw["seeds"] = rd.integer(sec, "seeds", t["seeds"], maximum=2**63 - 1)
    if "master_seed" in t:
        kw["master_seed"] = rd.integer(sec, "master_seed", t["master_seed"], minimum=0,
                                       maximum=2**128 - 1)
    if "estimators" in t:
        kw["estimators"] = rd.names(sec, "estimators", t["estimators"], ESTIMATORS)
    if "truth" in t:
        kw["truth"] = rd.choice(sec, "truth", t["truth"], TRUTHS)
    if "grid_every_s" in t:
        g = rd.number(sec, "grid_every_s", t["grid_every_s"], positive=True)
        c = g / step_s
        if abs(c - round(c)) > 1e-9 * c or round(c) < 1:
            rd.fail(sec, "grid_every_s", f"must be a whole number of {step_s:g} s steps")
        kw["grid_every_s"] = g
    if "chunk_size" in t:
        kw["chunk_size"] = rd.integer(sec, "chunk_size", t["chunk_size"], maximum=10**6)
    if "expect_consistent" in t:
        v = t["expect_consistent"]
        kw["expect_consistent"] = () if v == [] else rd.names(sec, "expect_consistent", v,
                                                              ESTIMATORS)
    if "max_iterations" in t:
        kw["max_iterations"] = rd.integer(sec, "max_iterations", t["max_iterations"],
                                          maximum=100)
    return MonteCarloConfig(**kw)


def _flight(rd, t):
    sec = "flight"
    rd.check_keys(sec, t, FLIGHT_KEYS)
    kw = {}
    for key in ("speed_m_per_s", "heading_period_s", "duration_h", "reliability_threshold_km",
                "step_s"):
        if key in t:
            kw[key] = rd.number(sec, key, t[key], positive=True)
    for key in ("heading_mean_rad", "heading_amplitude_rad"):
        if key in t:
            kw[key] = rd.number(sec, key, t[key])
            if abs(kw[key]) > 100.0:
                rd.fail(sec, key, f"{kw[key]!r} rad is outside the valid range -100..100")
    for key, allowed in (("uncalibrated_attitude", ATTITUDES_UNCAL),
                         ("calibrated_attitude", ATTITUDES_CAL),
                         ("platform_azimuth", AZIMUTHS)):
        if key in t:
            kw[key] = rd.choice(sec, key, t[key], allowed)
    cfg = FlightConfig(**kw)
    n = cfg.duration_s / cfg.step_s
    if abs(n - round(n)) > 1e-9 * n:
        rd.fail(sec, "step_s", f"the flight of {cfg.duration_s:g} s is not a whole number of "
                f"{cfg.step_s:g} s steps")
    return cfg


def flight_latitudes_deg(cfg, site):
    """Smallest and largest latitude along the flight's track, deg (the snake's north
    velocity integrated in steps of 1 s)."""
    from mcstudy.model.flight import snake
    t = np.arange(0.0, cfg.duration_s + 1.0, 1.0)
    v, _ = snake(cfg, t)
    lat = site.latitude_rad + np.concatenate([[0.0], np.cumsum(v[1:, 1])]) / 6.371e6
    return float(np.degrees(lat.min())), float(np.degrees(lat.max()))


def check_flight_latitude(cfg, site, path):
    """Refuse a flight whose track leaves the latitudes the flight error model holds
    for (:data:`mcstudy.config.limits.FLIGHT_MAX_LATITUDE_DEG`).

    Raises
    ------
    ScenarioError
    """
    lo, hi = flight_latitudes_deg(cfg, site)
    worst = max(abs(lo), abs(hi))
    limit = limits.FLIGHT_MAX_LATITUDE_DEG
    if worst > limit:
        raise ScenarioError(one_line(
            f"{path}: [site] latitude_deg: the flight reaches latitude {worst:.1f} deg; the "
            f"flight error model (latitude and longitude, ENU frame) holds up to |latitude| "
            f"{limit:g} deg (see docs/guide/input-ranges.md)"))


def _calibration(rd, t):
    sec = "calibration"
    rd.check_keys(sec, t, CALIBRATION_KEYS)
    kw = {}
    if "scheme" in t:
        kw["scheme"] = rd.choice(sec, "scheme", t["scheme"], SCHEMES)
    if "azimuth" in t:
        kw["azimuth"] = rd.choice(sec, "azimuth", t["azimuth"], AZIMUTH_MODES)
    for key in ("leveling_period_s", "damping", "azimuth_time_constant_s"):
        if key in t:
            kw[key] = rd.number(sec, key, t[key], positive=True)
    if "gain_scale" in t:
        kw["gain_scale"] = rd.number(sec, "gain_scale", t["gain_scale"], nonnegative=True)
    return LoopConfig(**kw)


def _truth(rd, t):
    """The ``[truth]`` section: levels >= 0 (the noise level > 0), shapes > 0."""
    sec = "truth"
    rd.check_keys(sec, t, TRUTH_KEYS)
    kw = {}
    for key, (name, factor, _, _, kind) in SOURCES.items():
        if key in t:
            v = rd.number(sec, key, t[key], positive=kind == "noise", nonnegative=True)
            kw[name] = v * factor
    for key, (name, _) in SHAPES.items():
        if key in t:
            kw[name] = rd.number(sec, key, t[key], positive=True)
    return TruthConfig(**kw)


def _filter(rd, t):
    """The ``[filter]`` section: lists of process keys, no key in both."""
    sec = "filter"
    rd.check_keys(sec, t, FILTER_KEYS)
    kw = {k: () if t[k] == [] else rd.names(sec, k, t[k], PROCESS_KEYS)
          for k in FILTER_KEYS if k in t}
    both = [k for k in kw.get("consider", ()) if k in kw.get("estimate", ())]
    if both:
        rd.fail(sec, "estimate", f"{both[0]!r} is also in consider; a source is either "
                "considered or estimated")
    return FilterConfig(**kw)


def parse_scenario(doc, path="<scenario>"):
    """Validate a parsed TOML document and build a :class:`Scenario`.

    Raises
    ------
    ScenarioError
    """
    rd = _Reader(path)
    if not isinstance(doc, dict):
        rd.fail("", "(document)", f"expected a table of sections, got {type(doc).__name__}")
    if nesting(doc) > limits.MAX_NESTING:
        rd.fail("", "(document)", f"arrays or tables nested too deeply (at most "
                f"{limits.MAX_NESTING} levels)")
    for key, value in doc.items():
        if key not in TOP_KEYS and key not in OTHER_SECTIONS:
            rd.fail("", key, f"unknown section or key{_hint(key, TOP_KEYS + OTHER_SECTIONS)}")
    version = doc.get("schema_version", SCHEMA_VERSION)
    if type(version) is not int or version != SCHEMA_VERSION:
        rd.fail("", "schema_version", f"this mcstudy reads schema_version = {SCHEMA_VERSION} "
                f"(a whole number), got {short(version)}")
    name = doc.get("name", Path(path).stem)
    why = scenario_name(name)
    if why:
        rd.fail("", "name", why)
    description = doc.get("description", "")
    if not isinstance(description, str):
        rd.fail("", "description", f"expected a string, got {type(description).__name__}")

    site_t = rd.table(doc, "site")
    rd.check_keys("site", site_t, SITE_KEYS)
    if "latitude_deg" not in site_t:
        rd.fail("site", "latitude_deg", "missing")
    lat = rd.number("site", "latitude_deg", site_t["latitude_deg"], ranged=False)
    if abs(lat) > 90.0:
        rd.fail("site", "latitude_deg", f"must lie within -90..90, got {lat!r}")
    lat_rad = lat * units.DEG
    g = (rd.number("site", "gravity_m_per_s2", site_t["gravity_m_per_s2"], positive=True)
         if "gravity_m_per_s2" in site_t else float(normal_gravity(lat_rad)))
    site = Site(lat_rad, g, **({"earth_rate_rad_per_s": rd.number(
        "site", "earth_rate_rad_per_s", site_t["earth_rate_rad_per_s"], nonnegative=True)}
        if "earth_rate_rad_per_s" in site_t else {}))

    sens_t = rd.table(doc, "sensors")
    rd.check_keys("sensors", sens_t, SENSOR_KEYS)
    step = rd.number("sensors", "step_s", sens_t.get("step_s", 1.0), positive=True)
    noise = rd.number("sensors", "accel_noise_mgal_per_rthz",
                      sens_t.get("accel_noise_mgal_per_rthz", 10.0), positive=True)
    sensors = Sensors(step, noise * units.MGAL_PER_RTHZ)

    prior_t = rd.table(doc, "prior")
    rd.check_keys("prior", prior_t, tuple(PRIOR_KEYS))
    sd = []
    for key, (group, default) in PRIOR_KEYS.items():
        sl = LAYOUT.group_slices[group]
        values = rd.vector("prior", key, prior_t.get(key, default), sl.stop - sl.start,
                           positive=True)
        sd += [v * f for v, f in zip(values, LAYOUT.to_si[sl])]
    prior = Prior(tuple(sd))

    segs = doc.get("program")
    if segs is None or segs == []:
        rd.fail("program", "(segments)", "empty program: give at least one [[program]] segment")
    if not isinstance(segs, list):
        rd.fail("", "program", "expected an array of tables [[program]]")
    program = Program(tuple(_segment(rd, i, s, step) for i, s in enumerate(segs)))

    total_h = limits.RANGES[("program", "duration_total_h")][1]
    if program.duration_s > total_h * units.HOUR:
        rd.fail("program", "duration_h", f"the program lasts {program.duration_s / 3600:g} h, "
                f"longer than the valid {total_h:g} h (see docs/guide/input-ranges.md)")
    montecarlo = _montecarlo(rd, rd.table(doc, "montecarlo"), step)
    flight = _flight(rd, rd.table(doc, "flight")) if "flight" in doc else None
    if flight is not None:
        check_flight_latitude(flight, site, rd.path)
    calibration = _calibration(rd, rd.table(doc, "calibration"))
    if calibration.closed and calibration.azimuth == "held" and (
            abs(lat) > limits.HELD_AZIMUTH_MAX_LATITUDE_DEG):
        rd.fail("calibration", "azimuth", f"\"held\" needs |latitude| <= "
                f"{limits.HELD_AZIMUTH_MAX_LATITUDE_DEG:g} deg (its gyrocompass gain grows as "
                f"1/cos(latitude)), the site is at {lat:g} deg; use \"free\"")
    sections = parse_sections({k: doc[k] for k in OTHER_SECTIONS if k in doc}, rd.fail)
    truth = _truth(rd, rd.table(doc, "truth"))
    filt = _filter(rd, rd.table(doc, "filter"))
    sc = Scenario(name, description, site, sensors, prior, program, montecarlo, flight,
                  calibration, sections, str(path), truth, filt)
    if "estimators" in rd.table(doc, "montecarlo"):
        check_runnable(sc, montecarlo.estimators)
    return sc


def load_scenario(path):
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line: ``FILE: [section] key: what is wrong``.
    """
    return parse_scenario(read_toml(path), str(path))


def load_document(path):
    """The raw TOML document of a scenario file (for building variants of it)."""
    return read_toml(path)


def set_value(doc, key, value):
    """Set ``section.key`` (or ``program.N.key``, N from 1, or a top-level ``key``) in a
    parsed document, in place; validation happens when the document is parsed.

    Raises
    ------
    ScenarioError
        If the key does not name a place in the document's structure.
    """
    parts = key.split(".")
    if parts[0] == "program" and len(parts) == 3:
        segs = doc.get("program")
        try:
            i = int(parts[1]) - 1
            if not 0 <= i < len(segs):
                raise IndexError
        except (ValueError, IndexError, TypeError):
            raise ScenarioError(f"--set {key}: no program segment {parts[1]!r} (segments "
                                f"are numbered from 1)") from None
        seg = segs[i]
        # a segment's duration is one key: setting either replaces the other
        for pair in (("duration_h", "duration_s"), ("duration_s", "duration_h")):
            if parts[2] == pair[0] and isinstance(seg, dict):
                seg.pop(pair[1], None)
        seg[parts[2]] = value
    elif len(parts) == 2:
        table = doc.setdefault(parts[0], {})
        if not isinstance(table, dict):
            raise ScenarioError(f"--set {key}: [{parts[0]}] is not a table")
        table[parts[1]] = value
    elif len(parts) == 1:
        doc[parts[0]] = value
    else:
        raise ScenarioError(f"--set {key}: expected SECTION.KEY or program.N.KEY")
    return doc


def program_document(program):
    """``[[program]]`` tables for a program (``rate_vector_deg_per_h`` and ``duration_s``)."""
    return [{"rate_vector_deg_per_h": [float(v / units.DEG_PER_H) for v in seg.rate_rad_per_s],
             "duration_s": float(seg.duration_s)} for seg in program.segments]


def variant_text(base_doc, name, description, program, header=""):
    """The TOML text of ``base_doc`` with a new name, description and program, the
    ``header`` lines as comments on top (what :func:`write_variant` writes)."""
    import tomli_w
    doc = {k: v for k, v in base_doc.items() if k != "program"}
    doc.update({"name": name, "description": description,
                "program": program_document(program)})
    return "".join(f"# {line}\n" for line in header.splitlines()) + tomli_w.dumps(doc)


def parse_text(text, source):
    """The scenario in TOML ``text``, validated, as if loaded from a file ``source``
    (no file is read)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(one_line(f"{source}: invalid TOML: {str(e).splitlines()[0]}")) \
            from None
    return parse_scenario(doc, str(source))


def write_variant(path, base_doc, name, description, program, header=""):
    """Write a scenario file: ``base_doc`` with a new name, description and program,
    atomically (:func:`mcstudy.io.atomic.atomic_path`), and check that it loads back to
    the same program.

    Returns
    -------
    Scenario
        The scenario as loaded from the written file.
    """
    text = variant_text(base_doc, name, description, program, header)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
        loaded = load_scenario(tmp)
    return replace_source(loaded, str(path))


def replace_source(scenario, source):
    return replace(scenario, source=source)



