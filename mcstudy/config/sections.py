"""The ``[report]``, ``[sweep]`` and ``[design]`` sections as frozen objects.

``[report]`` says what the end-to-end study runs beyond the scenario's own sections
(:class:`ReportConfig`, its defaults declared here only); ``[sweep]`` and ``[design]``
are accepted as tables and kept, frozen, for later versions (:class:`Table`).
:class:`Sections` holds the three; it reads like the mapping of the present sections
that ``Scenario.sections`` always was (file keys, plain values).

:func:`parse_sections` validates them once, where they enter: the scenario loader
(:mod:`mcstudy.io.scenario`) and a ``Scenario`` built or replaced with a plain dict.
What depends on the program (a tilt sweep needs a tilting segment, segment counts at
most the number of segments) is checked where the report resolves them
(:func:`mcstudy.studies.settings.report_settings`).
"""

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass

#: Valid ``[report]`` keys (the fields of :class:`ReportConfig`, in this order).
REPORT_KEYS = ("sweep_tilt_deg", "sweep_segments", "flight_validate_draws", "robustness_seeds",
               "robustness_detail", "detection_records")
#: Tilts of the report's tilt sweep when ``[report]`` gives none and a segment tilts, deg.
DEFAULT_TILTS_DEG = (5.0, 10.0, 20.0, 30.0, 45.0, 60.0)
#: The report's segment sweep, when ``[report]`` gives none: counts 1..this (at most the
#: number of segments; none for a single segment).
DEFAULT_MAX_SEGMENTS = 3
ROBUSTNESS_DETAILS = ("full", "limits")  #: values of ``[report] robustness_detail``
#: Sections kept as tables (nothing reads them yet).
TABLE_SECTIONS = ("sweep", "design")
SECTION_NAMES = ("sweep", "design", "report")   # as the loader lists them


@dataclass(frozen=True)
class ReportConfig:
    """The ``[report]`` section, validated; attributes are its keys.

    Attributes
    ----------
    sweep_tilt_deg : tuple of float or None
        Maximum tilts of the report's tilt sweep, deg, each in (0, 180); ``()``: no tilt
        sweep; None (absent): :data:`DEFAULT_TILTS_DEG` when a segment tilts.
    sweep_segments : tuple of int or None
        Segment counts of the segment sweep; ``()``: none; None (absent): 1 ..
        :data:`DEFAULT_MAX_SEGMENTS` (at most the number of segments).
    flight_validate_draws : int
        Nonlinear navigation runs that check the flight error model (0: none).
    robustness_seeds : int or None
        Seeds confirming each tolerance limit (0: unconfirmed); None: no robustness
        section.
    robustness_detail : str
        ``"full"`` or ``"limits"`` (:data:`ROBUSTNESS_DETAILS`).
    detection_records : int or None
        Simulated records per source of the detection section; None: no such section.
    """

    sweep_tilt_deg: tuple = None
    sweep_segments: tuple = None
    flight_validate_draws: int = 3
    robustness_seeds: int = None
    robustness_detail: str = "full"
    detection_records: int = None

    def to_dict(self):
        """The keys whose values differ from the defaults, as a file gives them (lists
        for tuples): the canonical form of the section, in the scenario hash."""
        default = ReportConfig()
        return {k: list(v) if isinstance(v, tuple) else v
                for k in REPORT_KEYS
                if (v := getattr(self, k)) != getattr(default, k)}


def _freeze(value):
    if isinstance(value, dict):
        return Table.of(value)
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value):
    if isinstance(value, Table):
        return value.to_dict()
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


@dataclass(frozen=True, eq=False)
class Table(Mapping):
    """A TOML table kept as given, frozen (tables as :class:`Table`, arrays as tuples);
    reads as a mapping and compares equal to the ``dict`` it was made from.

    Attributes
    ----------
    items_ : tuple of (str, value) pairs
        In key order.
    """

    items_: tuple = ()

    @classmethod
    def of(cls, table):
        """The frozen copy of a parsed TOML table (a ``Mapping``)."""
        return cls(tuple(sorted((str(k), _freeze(v)) for k, v in table.items())))

    def __getitem__(self, key):
        for k, v in self.items_:
            if k == key:
                return v
        raise KeyError(key)

    def __iter__(self):
        return (k for k, _ in self.items_)

    def __len__(self):
        return len(self.items_)

    def __eq__(self, other):
        if isinstance(other, Mapping):
            return self.to_dict() == {k: _thaw(_freeze(v)) for k, v in other.items()}
        return NotImplemented

    def __hash__(self):
        return hash(self.items_)

    def to_dict(self):
        """The table as plain ``dict`` and ``list`` values."""
        return {k: _thaw(v) for k, v in self.items_}


@dataclass(frozen=True, eq=False)
class Sections(Mapping):
    """``[report]``, ``[sweep]`` and ``[design]``, validated and frozen.

    As a mapping it holds the sections that say something: ``"report"`` (its keys that
    differ from the defaults, :meth:`ReportConfig.to_dict`) unless it is all defaults,
    and ``"sweep"`` and ``"design"`` when given, each as a plain ``dict``; it compares
    equal to that ``dict``.

    Attributes
    ----------
    report : ReportConfig
    sweep, design : Table or None
        None when the file has no such table.
    """

    report: ReportConfig = ReportConfig()
    sweep: Table = None
    design: Table = None

    def to_dict(self):
        """The present sections as plain values, by name (what :meth:`keys` lists)."""
        out = {}
        for name in SECTION_NAMES:
            if name == "report":
                if self.report != ReportConfig():
                    out[name] = self.report.to_dict()
            elif getattr(self, name) is not None:
                out[name] = getattr(self, name).to_dict()
        return out

    def __getitem__(self, key):
        return self.to_dict()[key]

    def __iter__(self):
        return iter(self.to_dict())

    def __len__(self):
        return len(self.to_dict())

    def __eq__(self, other):
        if isinstance(other, Sections):
            return (self.report, self.sweep, self.design) == (
                other.report, other.sweep, other.design)
        if isinstance(other, Mapping):
            return self.to_dict() == {k: _thaw(_freeze(v)) for k, v in other.items()}
        return NotImplemented

    def __hash__(self):
        return hash((self.report, self.sweep, self.design))


# --- validation -------------------------------------------------------------------------

def _shown(value, limit=60):
    if isinstance(value, list | dict):
        return f"a {type(value).__name__}"
    try:
        text = repr(value)
    except ValueError:                  # an int too long to print
        return "a very large number"
    return text if len(text) <= limit else text[:limit] + "..."


def _numbers(fail, key, value, integer=False):
    """A tuple of finite numbers (whole numbers with ``integer``), booleans refused."""
    kind = "whole numbers" if integer else "numbers"
    if not isinstance(value, list | tuple):
        fail("report", key, f"expected a list of {kind}, got {type(value).__name__} "
             f"{_shown(value)}")
    for v in value:
        ok = isinstance(v, int) if integer else isinstance(v, int | float)
        if isinstance(v, bool) or not ok or not math.isfinite(v):
            fail("report", key, f"expected a list of {kind}, got {_shown(v)}")
    if len(set(value)) != len(value):
        fail("report", key, "values must not repeat")
    return tuple(int(v) if integer else float(v) for v in value)


def _count(fail, key, value, low, high=None, why=""):
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (
            high is not None and value > high):
        span = f"in {low}..{high}" if high is not None else f">= {low}"
        fail("report", key, f"expected a whole number {span}{why}, got {_shown(value)}")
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
    from mcstudy.config.limits import MAX_VALIDATE_DRAWS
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
                 f"{', '.join(map(repr, ROBUSTNESS_DETAILS))}, got {_shown(d)}")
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
