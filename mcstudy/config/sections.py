"""The ``[report]``, ``[sweep]`` and ``[design]`` sections as frozen objects.

``[report]`` says what the end-to-end study runs beyond the scenario's own sections
(:class:`ReportConfig`, its defaults declared here only); ``[sweep]`` and ``[design]``
are accepted as tables and kept, frozen, for later versions (:class:`Table`).
:class:`Sections` holds the three; it reads like the mapping of the present sections
that ``Scenario.sections`` always was (file keys, plain values).

:func:`mcstudy.config.validate.parse_sections` validates them once, where they enter:
the scenario loader (:mod:`mcstudy.io.scenario`) and a ``Scenario`` built or replaced
with a plain dict.
What depends on the program (a tilt sweep needs a tilting segment, segment counts at
most the number of segments) is checked where the report resolves them
(:func:`mcstudy.studies.settings.report_settings`).
"""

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
