"""The ``[report]`` section resolved against the program: what the end-to-end study runs
beyond the scenario's own sections (sweep axes, the flight model check), checked before
anything is computed. The section itself is validated when the scenario is loaded
(:class:`mcstudy.config.sections.ReportConfig`, where its defaults are declared)."""

from dataclasses import dataclass

from mcstudy.config.scenario import ScenarioError
from mcstudy.config.sections import (  # noqa: F401  (names of this module's API)
    DEFAULT_MAX_SEGMENTS,
    DEFAULT_TILTS_DEG,
    REPORT_KEYS,
    ROBUSTNESS_DETAILS,
    ReportConfig,
)

DEFAULT_VALIDATE_DRAWS = ReportConfig.flight_validate_draws
CLOSED_LOOP_SEEDS = 100  #: seeds per scheme and prior case of the closed-loop comparison


@dataclass(frozen=True)
class ReportSettings:
    """What the report runs beyond the scenario's own sections.

    Attributes
    ----------
    tilts_deg : tuple of float
        Maximum tilts of the tilt sweep, deg (empty: no tilt axis).
    segments : tuple of int
        Segment counts of the segment sweep (empty: no segment axis).
    validate_draws : int
        Nonlinear navigation runs that check the flight error model (0: none).
    user_sweep : bool
        True when a sweep axis was given in ``[report]`` (its errors are then input
        errors; default axes that cannot be built are left out with a note).
    notes : tuple of str
        Why a default part was left out.
    """

    tilts_deg: tuple = DEFAULT_TILTS_DEG
    segments: tuple = tuple(range(1, DEFAULT_MAX_SEGMENTS + 1))
    validate_draws: int = DEFAULT_VALIDATE_DRAWS
    user_sweep: bool = False
    notes: tuple = ()


def _report_error(scenario, key, what):
    return ScenarioError(f"{scenario.source or '<scenario>'}: [report] {key}: {what}")


def report_settings(scenario):
    """The scenario's ``[report]`` section (:attr:`Scenario.report
    <mcstudy.config.scenario.Scenario.report>`) resolved against its program: the
    default sweep axes filled in, the given ones checked against the program.

    Keys: ``sweep_tilt_deg`` (maximum tilts, deg, in (0, 180); ``[]`` switches the tilt
    sweep off; needs a tilting segment), ``sweep_segments`` (segment counts within
    1..number of segments; ``[]`` switches it off), ``flight_validate_draws``.

    Raises
    ------
    ScenarioError
        One line naming the file, ``[report]`` and the key.
    """
    from mcstudy.studies.sweep import tilting
    rep = scenario.report
    segs = scenario.program.segments
    n, tilts_ok = len(segs), any(tilting(s) for s in segs)
    notes = []
    if rep.sweep_tilt_deg is not None:
        tilts = rep.sweep_tilt_deg
        if tilts and not tilts_ok:
            raise _report_error(scenario, "sweep_tilt_deg", "the program has no tilting "
                                                            "segment (no x or y rate) to scale")
    else:
        tilts = DEFAULT_TILTS_DEG if tilts_ok else ()
        if not tilts_ok:
            notes.append("tilt sweep left out: the program has no tilting segment")
    if rep.sweep_segments is not None:
        counts = rep.sweep_segments
        if any(not 1 <= c <= n for c in counts):
            raise _report_error(scenario, "sweep_segments", f"segment counts must lie in "
                                                            f"1..{n}, got {list(counts)}")
    else:
        counts = tuple(range(1, min(DEFAULT_MAX_SEGMENTS, n) + 1)) if n >= 2 else ()
        if n < 2:
            notes.append("segment sweep left out: the program has a single segment")
    user = rep.sweep_tilt_deg is not None or rep.sweep_segments is not None
    return ReportSettings(tuple(float(t) for t in tilts), tuple(int(c) for c in counts),
                          int(rep.flight_validate_draws), user, tuple(notes))


def robustness_seeds(scenario):
    """``[report] robustness_seeds``: seeds of the Monte Carlo run confirming each
    tolerance limit of the robustness section (0: no confirmation), or None (the key
    absent): no robustness section."""
    return scenario.report.robustness_seeds


def robustness_detail(scenario):
    """``[report] robustness_detail``: ``"full"`` (the default: the tolerance table, the
    considered and estimated limits, optimism, payoff curves and ignore / consider /
    estimate side by side) or ``"limits"`` (the ignoring filter's tolerance table, its
    Monte Carlo confirmation and the sentences only; see
    :func:`mcstudy.studies.robustness.robustness_study`)."""
    return scenario.report.robustness_detail


def detection_records(scenario):
    """``[report] detection_records``: simulated records per source (and for the
    mismatch-free control) of the report's detection-power section, each source at its
    payoff limit, or None (the key absent): no detection section."""
    return scenario.report.detection_records


def plan_sweep(scenario, settings):
    """Build the sweep grid before anything is written.

    Returns
    -------
    (grid, note) : ((dict, list) or None, str or None)
        The axes and points of :func:`mcstudy.studies.sweep.sweep_grid`, or None with the
        reason when there is nothing to sweep.

    Raises
    ------
    ScenarioError
        When axes given in ``[report]`` cannot be built.
    """
    from mcstudy.studies.sweep import sweep_grid
    if not settings.tilts_deg and not settings.segments:
        return None, "no sweep axis applies to this program"
    try:
        grid = sweep_grid(scenario, list(settings.tilts_deg) or None,
                          list(settings.segments) or None)
    except ScenarioError as e:
        if settings.user_sweep:
            raise
        return None, f"the default sweep cannot be built for this program: {e}"
    return grid, None


def check_report_budget(scenario, settings, jobs=1, what="mcstudy report"):
    """The budget check of the whole study (every step computed, none from the cache):
    the covariance and observability passes, the Monte Carlo run, the flight analyses
    and their nonlinear check (``[report] flight_validate_draws``), the sweep's grid
    points, the closed-loop comparison, the robustness section (``[report]
    robustness_seeds``) and the detection section (``[report] detection_records``).

    Raises
    ------
    mcstudy.config.budget.BudgetError
        A ScenarioError naming the ``[report]`` (or other) key that drives the refusal.
    """
    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    from mcstudy.config.mismatch import SOURCES
    n_points = (max(1, len(settings.tilts_deg)) * max(1, len(settings.segments))
                if settings.tilts_deg or settings.segments else 0)
    sweep_key = "[report] sweep_tilt_deg" if len(settings.tilts_deg) >= len(
        settings.segments) else "[report] sweep_segments"
    seeds = scenario.montecarlo.seeds
    closed = min(seeds, CLOSED_LOOP_SEEDS)
    robust, records = robustness_seeds(scenario), detection_records(scenario)
    parts = [budget.program(scenario, passes=4),
             budget.flight(scenario, analyses=3),
             budget.validation(scenario, settings.validate_draws,
                               key="[report] flight_validate_draws"),
             budget.points(scenario, n_points, jobs, key=sweep_key),
             budget.montecarlo(scenario, 3 * closed, jobs, phase="closed loop")]
    if robust is not None:
        detail = robustness_detail(scenario)
        parts.append(budget.tolerance(
            scenario, len(SOURCES), detail, robust, jobs, key="[report] robustness_detail",
            seeds_key="[report] robustness_seeds",
            hint=('[report] robustness_detail = "limits", or no robustness_seeds'
                  if detail == "full" else "no [report] robustness_seeds (no robustness "
                  "section)")))
    if records:
        if robust is None:
            parts.append(budget.tolerance(scenario, len(SOURCES), "limits",
                                          key="[report] detection_records",
                                          hint="no [report] detection_records"))
        parts.append(budget.records(scenario, records, None, len(SOURCES) + 1, jobs,
                                    key="[report] detection_records",
                                    rate_key="[report] detection_records"))
    return check_budget(scenario, seeds=seeds, jobs=jobs, what=what, parts=parts)
