"""The end-to-end study that ``mcstudy report`` renders: every study of one scenario.

Steps, in dependency order: the covariance analysis of the program (and its path), the
Monte Carlo with every estimator and the end-to-end flight, the three observability
views, the flight analysis with its assumptions' variants, the sweeps of ``[report]``,
and open against closed loop. :func:`study` runs them (from a cache where one is given)
and returns one :class:`Study`; :func:`mcstudy.report.build_report` renders it.
"""

import sys
import time
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import pandas as pd

from mcstudy import __version__, units
from mcstudy.studies.analysis import AnalysisFigures
from mcstudy.studies.cache import NoCache, StepCache, cache_key, git_revision
from mcstudy.studies.flight import FlightFigures
from mcstudy.studies.observability import ObservabilityFigures
from mcstudy.studies.schemes import SchemesFigures
from mcstudy.studies.settings import (
    CLOSED_LOOP_SEEDS,
    ReportSettings,
    check_report_budget,
    plan_sweep,
    report_settings,
)
from mcstudy.studies.sweep import SweepFigures, sweep_frame
from mcstudy.studies.tables import (
    flight_seeds_frame,
    montecarlo_tables,
    program_path_frame,
    segment_frame,
)

STEPS = ("covariance", "montecarlo", "observability", "flight", "sweep", "closedloop",
         "robustness", "detection")

#: step name to the class of its typed result: ``to_dict()`` writes the step's document,
#: ``from_dict(doc)`` gives the result back from it (the cache); the steps not named here
#: hold their document
STEP_RESULTS = {"covariance": AnalysisFigures, "flight": FlightFigures,
                "observability": ObservabilityFigures, "sweep": SweepFigures,
                "closedloop": SchemesFigures}


@dataclass
class StepData:
    """Results of one step: its result, tables, and where they came from.

    ``result`` is the step's typed result (a class of :data:`STEP_RESULTS`: the report
    reads it by attribute) or, for a step without one, its JSON-ready document; ``doc``
    is the document either way, built by the result's ``to_dict()`` when it is written.
    ``meta`` holds ``wall_time_s`` (of the computation, s), ``computed_at`` (UTC),
    ``git`` and ``version`` of the code that computed them, ``source`` (``computed`` or
    ``cache``) and ``this_run_s`` (the step's time in this run, s).
    """

    result: object
    frames: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    #: in-memory results later steps of this run may reuse (never cached)
    shared: dict = field(default_factory=dict, repr=False)

    @property
    def doc(self):
        """The step's JSON-ready document (the matching ``--json`` document where there
        is one)."""
        return self.result if isinstance(self.result, dict) else self.result.to_dict()


@dataclass(frozen=True)
class RunContext:
    """How steps run: worker processes, progress bars, the sweep's point cache."""

    jobs: int = 1
    progress: bool = False
    sweep_cache: Path = None


def progress_bar(ctx, total, unit, desc):
    """A tqdm bar on stderr, shown only when ``ctx.progress``."""
    from tqdm import tqdm
    return tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, disable=not ctx.progress)


def step_covariance(scenario, settings, ctx, steps):
    """Covariance analysis of the program (the paper's filter), and the program's path."""
    from mcstudy.studies.api import analyze
    res = analyze(scenario)
    figures = res.figures
    # the report's document keeps the analysis without its scheme, health and mismatch
    # figures (those live in the robustness section), with the segment boundaries
    figures = replace(
        figures, scheme=None, note=None, health=None, expected_anees=None, mismatch=None,
        parameters=tuple(replace(p, true_sd=None, optimism=None) for p in figures.parameters),
        segment_boundaries_s=tuple(float(b) for b in res.covariance.segment_boundaries_s))
    return StepData(figures, {
        "parameters": res.to_frame(), "ratio_history": res.history_frame(),
        "program_path": program_path_frame(scenario.program),
        "segments": segment_frame(scenario.program)})


def step_montecarlo(scenario, settings, ctx, steps):
    """Monte Carlo with the scenario's ``[montecarlo]`` settings and the end-to-end flight."""
    from mcstudy.studies.api import montecarlo_config
    from mcstudy.studies.flight import scenario_end_to_end
    from mcstudy.studies.montecarlo import run_montecarlo
    from mcstudy.studies.results import MonteCarloStudy
    cfg = scenario.montecarlo
    with progress_bar(ctx, cfg.seeds, "seed", f"Monte Carlo {scenario.name}") as bar:
        # (api.run_montecarlo's run, keeping the closed-loop step's first seeds)
        result = run_montecarlo(scenario, montecarlo_config(scenario), jobs=ctx.jobs,
                                progress=bar.update, keep_prefix=CLOSED_LOOP_SEEDS)
    mc = MonteCarloStudy(scenario, result, scenario_end_to_end(scenario, result))
    tables = montecarlo_tables(mc.result)
    frames = {k: tables[k] for k in ("parameters", "timegrid", "nees", "seeds")}
    frames["flight_seeds"] = flight_seeds_frame(mc.flight)
    doc = mc.to_dict()
    doc["estimators_run"] = list(cfg.estimators)
    seeds = min(cfg.seeds, CLOSED_LOOP_SEEDS)
    return StepData(doc, frames, shared={"open_loop": result.prefix or result,
                                         "open_loop_seeds": seeds})


def step_observability(scenario, settings, ctx, steps):
    """The three observability views (the Monte Carlo one from this study's run) and
    the structural case with Earth rate off."""
    from mcstudy.studies.api import observability
    obs = observability(scenario, montecarlo=steps["montecarlo"].doc)
    # the report's document predates the scheme key: None leaves it out
    return StepData(replace(obs.figures, scheme=None))


def flight_variants(scenario, res, L_end):
    """Final RMS position error under each take-off and azimuth assumption.

    Returns
    -------
    pandas.DataFrame
        ``case, assumption, setting, rms_position_km, scenario_setting``.
    """
    from mcstudy.config.scenario import ATTITUDES_CAL, ATTITUDES_UNCAL, AZIMUTHS
    from mcstudy.studies.flight import flight_analysis
    cfg, memo = res.config, {}

    def final_km(c, case):
        key = (c.uncalibrated_attitude, c.calibrated_attitude, c.platform_azimuth)
        if key not in memo:
            memo[key] = res if c == cfg else flight_analysis(
                c, scenario.site, scenario.prior.sd_si, res.posterior_cov, L_end)
        return float(getattr(memo[key], case).rms_position_m[-1] / units.KM)

    rows = []
    for case, field_name, options in (("uncalibrated", "uncalibrated_attitude", ATTITUDES_UNCAL),
                                      ("calibrated", "calibrated_attitude", ATTITUDES_CAL)):
        for opt in options:
            rows.append({"case": case, "assumption": "take-off attitude", "setting": opt,
                         "rms_position_km": final_km(replace(cfg, **{field_name: opt}), case),
                         "scenario_setting": opt == getattr(cfg, field_name)})
    for az in AZIMUTHS:
        for case in ("uncalibrated", "calibrated"):
            rows.append({"case": case, "assumption": "platform azimuth", "setting": az,
                         "rms_position_km": final_km(replace(cfg, platform_azimuth=az), case),
                         "scenario_setting": az == cfg.platform_azimuth})
    return pd.DataFrame(rows)


def step_flight(scenario, settings, ctx, steps):
    """Flight covariance analysis, its assumptions' variants and the model check."""
    from mcstudy.studies.api import flight
    fl = flight(scenario, validate=settings.validate_draws)
    figures = replace(fl.figures, duration_h=fl.result.config.duration_h, config_source=(
        "the scenario's [flight]" if scenario.flight
        else "the defaults (the scenario has no [flight] section)"))
    return StepData(figures, {"variants": flight_variants(scenario, fl.result, fl.L_end)})


def step_sweep(scenario, settings, ctx, steps, grid):
    """Covariance and flight analyses over the tilt x segment grid."""
    from mcstudy.studies.api import sweep_over
    axes, points = grid
    with progress_bar(ctx, len(points), "point", f"sweep {scenario.name}") as bar:
        sw = sweep_over(scenario, axes, points, jobs=ctx.jobs, cache_dir=ctx.sweep_cache,
                        progress=bar.update)
    figures = sw.figures
    return StepData(figures, {"sweep": sweep_frame(figures)})


def step_closed_loop(scenario, settings, ctx, steps):
    """Open loop against closed loop on the scenario's program (``compare_schemes``)."""
    from mcstudy.studies.results import SchemesStudy
    from mcstudy.studies.schemes import compare_schemes
    seeds = min(scenario.montecarlo.seeds, CLOSED_LOOP_SEEDS)
    mc = steps["montecarlo"].shared      # its run's first seeds, when computed in this run
    cs = SchemesStudy(scenario, compare_schemes(scenario, seeds=seeds, jobs=ctx.jobs,
                                                open_loop=mc.get("open_loop")))
    ratios = cs.to_frame()[["label", "open_loop_ratio", "closed_loop_ratio",
                            "relative_difference"]]
    return StepData(cs.figures, {"ratios": ratios})


def step_robustness(scenario, settings, ctx, steps):
    """Tolerance to unmodeled instrument errors (``[report] robustness_seeds``)."""
    from mcstudy.studies.robustness import robustness_study
    from mcstudy.studies.settings import robustness_detail, robustness_seeds
    doc, frames = robustness_study(scenario, robustness_seeds(scenario), ctx.jobs,
                                   detail=robustness_detail(scenario))
    return StepData(doc, frames)


def step_detection(scenario, settings, ctx, steps):
    """Detection power of the residual verdict (``[report] detection_records``): each
    source at its payoff limit (the robustness section's, when it ran) and the
    mismatch-free control, ``detection_records`` simulated records each, at the filter
    rate, estimated with the iterated estimator."""
    from mcstudy.studies.detection import detection_power, source_limits
    from mcstudy.studies.settings import detection_records
    rb = steps.get("robustness")
    if rb is not None:
        est = rb.doc.get("consistent_estimator")
        limits = {s["key"]: {"consistency": ((s["consistency_limit"] or {}).get(est) or {})
                             .get("level") if est else None, "payoff": s["payoff_limit"]}
                  for s in rb.doc["sources"]}
    else:
        limits = source_limits(scenario, None)
    levels = {k: [v["payoff"]] if v["payoff"] is not None else [] for k, v in limits.items()}
    res = detection_power(scenario, sources=list(limits), levels=levels,
                          records=detection_records(scenario),
                          estimator="iterated", jobs=ctx.jobs,
                          limits=limits)
    doc = res.to_dict()
    doc["sentences"] = res.payoff_sentences()
    doc["limits_from"] = "robustness" if rb is not None else "tolerance"
    return StepData(doc, {"detection": res.to_frame().drop(columns=["rejected_by_test"])})


def run_step(name, func, cache, *args):
    """Load a step from the cache or compute and store it; times either way."""
    t0 = time.perf_counter()
    cached = cache.load(name)
    if cached is None:
        data = func(*args)
        data.meta = {"wall_time_s": time.perf_counter() - t0, "version": __version__,
                     "git": git_revision(),
                     "computed_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        cache.save(name, data.doc, data.frames, data.meta)
        data.meta["source"] = "computed"
    else:
        doc, frames, meta = cached
        result_type = STEP_RESULTS.get(name)
        data = StepData(doc if result_type is None else result_type.from_dict(doc),
                        frames, meta)
    data.meta["this_run_s"] = time.perf_counter() - t0
    return data


def run_steps(scenario, settings, cache, ctx, grid, sweep_cached=False, on_step=None):
    """Every computing step, in dependency order (the sweep when there is a ``grid`` to
    evaluate or a cached result); ``on_step(steps)``, when given, is called after each
    step with the steps finished so far (e.g. to draw their figures meanwhile).

    Returns
    -------
    dict
        Step name to :class:`StepData`.
    """
    steps = {}

    def run(name, func, *extra):
        steps[name] = run_step(name, func, cache, scenario, settings, ctx, steps, *extra)
        if on_step is not None:
            on_step(steps)

    for name, func in (("covariance", step_covariance), ("montecarlo", step_montecarlo),
                       ("observability", step_observability), ("flight", step_flight)):
        run(name, func)
    if grid is not None or sweep_cached:
        run("sweep", step_sweep, grid)
    run("closedloop", step_closed_loop)
    from mcstudy.studies.settings import robustness_seeds
    if robustness_seeds(scenario) is not None:
        run("robustness", step_robustness)
    from mcstudy.studies.settings import detection_records
    if detection_records(scenario) is not None:
        run("detection", step_detection)
    return steps


@dataclass(frozen=True)
class Study:
    """Every study of one scenario, as ``mcstudy report`` runs them.

    Attributes
    ----------
    scenario : mcstudy.config.Scenario
    settings : ReportSettings
        The validated ``[report]`` section.
    covariance, montecarlo, observability, flight, closedloop : StepData
        Each step's document (``doc``, the matching ``--json`` document where there is
        one), frames (``frames``, file units) and ``meta`` (timing, source, code).
    sweep : StepData or None
        The sweep over ``[report]``'s axes, None when there is none.
    sweep_note : str or None
        Why the sweep was left out.
    jobs : int
        Worker processes the steps ran with.
    cache_key : str
        Key of the step cache (:func:`mcstudy.studies.cache.cache_key`).
    robustness, detection : StepData or None
        The robustness section's tolerance study (``[report] robustness_seeds``) and the
        detection power of the residual verdict (``[report] detection_records``), None
        when the key is absent.
    """

    scenario: object
    settings: ReportSettings
    covariance: StepData
    montecarlo: StepData
    observability: StepData
    flight: StepData
    closedloop: StepData
    sweep: StepData = None
    sweep_note: str = None
    jobs: int = 1
    cache_key: str = ""
    robustness: StepData = None
    detection: StepData = None

    @property
    def steps(self):
        """Step name to :class:`StepData`, in the order they ran."""
        names = [n for n in STEPS if getattr(self, n) is not None]
        return {n: getattr(self, n) for n in names}

    def to_dict(self):
        """The scenario's name, the settings, the sweep note and each step's document
        (JSON-ready)."""
        settings = {k: list(v) if isinstance(v, tuple) else v
                    for k, v in asdict(self.settings).items()}
        return {"scenario": self.scenario.name, "settings": settings,
                "sweep_note": self.sweep_note,
                "steps": {n: d.doc for n, d in self.steps.items()}}

    def to_frame(self, step, name):
        """One frame of one step (e.g. ``("montecarlo", "timegrid")``), file units."""
        return self.steps[step].frames[name]


def study(scenario, *, settings: ReportSettings | None = None, jobs: int = 1,
          progress: bool = False, cache_dir: str | Path | None = None,
          on_step=None) -> Study:
    """Run every study of a scenario end to end (what ``mcstudy report`` renders).

    Parameters
    ----------
    scenario : mcstudy.config.Scenario
    settings : ReportSettings, optional
        From :func:`mcstudy.studies.settings.report_settings` (by default read from the
        scenario's ``[report]``).
    jobs : int
        Worker processes for the Monte Carlo, the sweep and the closed-loop comparison.
    progress : bool
        Progress bars on stderr for the long steps.
    cache_dir : path, optional
        Where step results (``report/<key>/``) and sweep points (``sweep/``) are cached;
        a step found there is loaded, not computed. None: nothing is cached.
    on_step : callable, optional
        Called after each step with the dict of the steps finished so far (the report
        draws their figures while the later steps compute); it must not change them.

    Returns
    -------
    Study

    Raises
    ------
    ScenarioError
        Bad ``[report]`` settings or sweep axes; raised before anything is computed.

    Examples
    --------
    >>> from mcstudy.io.scenario import load_scenario              # doctest: +SKIP
    >>> st = study(load_scenario("scenarios/ci-consistency.toml"), jobs=2)
    >>> st.montecarlo.doc["estimators"]["iterated"]["consistent"]
    True
    """
    settings = settings or report_settings(scenario)
    check_report_budget(scenario, settings, jobs, "mcstudy.study()")
    key = cache_key(scenario)
    if cache_dir is None:
        cache, sweep_cache = NoCache(), None
    else:
        cache, sweep_cache = StepCache(Path(cache_dir) / "report", key), Path(cache_dir) / "sweep"
    # a cached sweep was built from this very scenario, so its grid was valid: skip
    # rebuilding it (the tilt root-finding is most of a warm report's time)
    sweep_cached = cache.load("sweep") is not None
    grid, sweep_note = (None, None) if sweep_cached else plan_sweep(scenario, settings)
    ctx = RunContext(jobs, progress, sweep_cache)
    steps = run_steps(scenario, settings, cache, ctx, grid, sweep_cached, on_step)
    return Study(scenario, settings, sweep_note=sweep_note, jobs=jobs, cache_key=key, **steps)
