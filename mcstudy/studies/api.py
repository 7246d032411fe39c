"""The Python API: one function per study, each returning a typed result.

:mod:`mcstudy` re-exports these functions lazily (``mcstudy.analyze`` and so on). They
live here, in the studies layer, rather than beside the command line, because they are
the one orchestration of every study: the command line (:mod:`mcstudy.cli`) only parses
its arguments, calls them and formats the result, and the report (a layer above the
studies, below the command line) calls the same functions, so a study is never written
twice. ``study`` and ``build_report``, which sit in the pipeline and report modules, are
re-exported by :mod:`mcstudy` directly.

Every function takes a :class:`~mcstudy.config.scenario.Scenario` or the path of a
scenario file. Every argument is checked where it enters, types included
(:mod:`mcstudy.config.validate`): a wrong one raises
:class:`~mcstudy.config.scenario.ScenarioError` (a ``ValueError``) naming it, before any
work. Then the budgets of what is asked for are checked, also before any work
(:func:`mcstudy.config.limits.check_budget`; :class:`mcstudy.config.budget.BudgetError`,
a ScenarioError, names the argument or key, the limit and what fits). Results convert to
the command line's JSON with ``to_dict()``, to tidy
tables in scenario-file units with ``to_frame()``, and draw with ``plot(ax=None)``.
"""

import json
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from mcstudy.config import estimators as _estimators
from mcstudy.config import validate as check
from mcstudy.config.scenario import Scenario, ScenarioError
from mcstudy.studies.results import (
    AnalysisStudy,
    DesignStudy,
    FlightStudy,
    MonteCarloStudy,
    ObservabilityStudy,
    SchemesStudy,
    SweepStudy,
)

__all__ = ["analyze", "compare_schemes", "design", "design_constraints", "flight",
           "load_scenario",
           "montecarlo_config", "observability", "run_montecarlo", "sweep"]

ScenarioLike = Scenario | str | os.PathLike
Progress = bool | Callable[[int], object] | None


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or os.PathLike
        A scenario TOML file.

    Returns
    -------
    Scenario
        In SI.

    Raises
    ------
    mcstudy.config.scenario.ScenarioError
        One line naming the file, section and key.

    Examples
    --------
    >>> import mcstudy
    >>> sc = mcstudy.load_scenario("scenarios/paper.toml")
    >>> sc.name
    'paper'
    """
    from mcstudy.io.scenario import load_scenario as _load
    return _load(path)


def _scenario(scenario: ScenarioLike) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


#: most workers an API call may ask for (they are capped at the cores after this)
MAX_JOBS = 10**6


def _jobs(jobs) -> int:
    return check.whole("jobs", jobs, 1, MAX_JOBS)


def _progress(progress: Progress) -> Progress:
    if progress is not None and not isinstance(progress, bool) and not callable(progress):
        raise ScenarioError(f"progress: expected True, False, None or a callable, got "
                            f"{type(progress).__name__}")
    return progress


def _budget(scenario: Scenario, what: str, **sizes):
    """The one check before work (:func:`mcstudy.config.limits.check_budget`): raises
    :class:`mcstudy.config.budget.BudgetError`, a ScenarioError, when the work does not
    fit the memory and time budgets."""
    from mcstudy.config.limits import check_budget
    return check_budget(scenario, what=f"mcstudy.{what}()", **sizes)


def _base_document(scenario: Scenario) -> dict:
    """The TOML document a variant of ``scenario`` is written from: the document of its
    file when the file still describes it (so a copy keeps the file's own keys), else
    the scenario as it is in memory (:func:`mcstudy.io.document.scenario_document`)."""
    from mcstudy.io.document import scenario_document
    from mcstudy.io.scenario import load_document, parse_scenario
    if scenario.source:
        try:
            doc = load_document(scenario.source)
            if parse_scenario(doc, scenario.source).hash == scenario.hash:
                return load_document(scenario.source)
        except ScenarioError:
            pass
    return scenario_document(scenario)


def _with_progress(progress: Progress, total: int, unit: str, desc: str, run):
    """Call ``run(callback)``: with a tqdm bar on stderr for ``progress=True``, the
    caller's callable, or None."""
    if progress is True:
        from tqdm import tqdm
        with tqdm(total=total, unit=unit, file=sys.stderr, desc=desc) as bar:
            return run(bar.update)
    return run(progress or None)


def analyze(scenario: ScenarioLike) -> AnalysisStudy:
    """Covariance analysis of the scenario's calibration program (the paper's filter).

    Parameters
    ----------
    scenario : Scenario or path

    Returns
    -------
    AnalysisStudy
        ``to_frame()``: 23 rows of ``label, group, unit, prior_sd, posterior_sd, ratio``.

    Examples
    --------
    >>> import mcstudy
    >>> res = mcstudy.analyze("scenarios/paper.toml")
    >>> res.to_frame()[["label", "ratio"]].head(3)      # doctest: +SKIP
    """
    from mcstudy.estimation.suboptimal import analyze_mismatch
    sc = _scenario(scenario)
    _budget(sc, "analyze")
    mis = analyze_mismatch(sc)         # without [truth]: the plain pass, true_sd = posterior_sd
    return AnalysisStudy(sc, mis.covariance, mis)


def montecarlo_config(scenario: Scenario, *, seeds: int | None = None,
                      estimators: Sequence[str] | None = None, truth: str | None = None,
                      chunk_size: int | None = None, master_seed: int | None = None,
                      expect_consistent: Sequence[str] | None = None):
    """The scenario's ``[montecarlo]`` settings with the given overrides (None: keep).

    Returns
    -------
    mcstudy.config.scenario.MonteCarloConfig

    Examples
    --------
    >>> cfg = montecarlo_config(sc, seeds=20, estimators=["linear"])   # doctest: +SKIP
    """
    from mcstudy.config.scenario import TRUTHS
    over = {}
    seeds = check.whole("seeds", seeds, 1, optional=True)
    chunk_size = check.whole("chunk_size", chunk_size, 1, 10**6, optional=True)
    master_seed = check.whole("master_seed", master_seed, 0, 2**128 - 1, optional=True)
    estimators = check.names("estimators", estimators, _estimators.ESTIMATORS)
    if truth is not None:
        over["truth"] = check.choice("truth", truth, TRUTHS)
    if expect_consistent is not None:
        over["expect_consistent"] = () if isinstance(expect_consistent, (list, tuple)) and (
            not expect_consistent) else check.names("expect_consistent", expect_consistent,
                                                    _estimators.ESTIMATORS)
    for key, value in (("seeds", seeds), ("chunk_size", chunk_size),
                       ("master_seed", master_seed), ("estimators", estimators)):
        if value is not None:
            over[key] = value
    cfg = replace(scenario.montecarlo, **over)
    check.check_runnable(scenario, cfg.estimators)
    return cfg


def run_montecarlo(scenario: ScenarioLike, *, seeds: int | None = None, jobs: int = 1,
                   estimators: Sequence[str] | None = None, truth: str | None = None,
                   chunk_size: int | None = None, master_seed: int | None = None,
                   progress: Progress = None, flight: bool | None = None,
                   checkpoint: str | os.PathLike | None = None, backend: str = "local",
                   scheduler: str | None = None,
                   expect_consistent: Sequence[str] | None = None) -> MonteCarloStudy:
    """Monte Carlo run: random truths, every estimator on the same measurements, and
    their consistency statistics.

    Parameters
    ----------
    scenario : Scenario or path
    seeds, estimators, truth, chunk_size, master_seed, expect_consistent
        Overrides of the scenario's ``[montecarlo]`` (None: the scenario's).
        Results do not depend on ``chunk_size`` or ``jobs``.
    jobs : int
        Worker processes.
    progress : bool or callable, optional
        True: a progress bar on stderr; a callable is called with the number of seeds
        finished after each chunk.
    flight : bool, optional
        Add each estimator's end-to-end flight figures; default: when the scenario has a
        ``[flight]`` section (as ``mcstudy run`` does).
    checkpoint : path, optional
        Folder where finished chunks are saved; a rerun resumes from it, reusing only
        the chunks that prove what they hold (seeds, scenario hash, settings, checksum;
        :mod:`mcstudy.studies.chunks`): any other is recomputed, with a note on stderr.
    backend : {"local", "dask"}
        ``"dask"`` runs the chunks on the cluster at ``scheduler`` (``tcp://HOST:PORT``).

    Returns
    -------
    MonteCarloStudy
        ``to_dict()`` is the ``mcstudy run --json`` document.

    Raises
    ------
    mcstudy.studies.montecarlo.MonteCarloIncomplete
        Some chunks failed (the others are saved with a checkpoint).
    mcstudy.io.checkpoint.CheckpointMismatch
        The checkpoint folder holds another run.

    Examples
    --------
    >>> import mcstudy
    >>> mc = mcstudy.run_montecarlo("scenarios/ci-consistency.toml", seeds=20,
    ...                             estimators=["linear"])          # doctest: +SKIP
    >>> mc.to_dict()["estimators"]["linear"]["consistent"]          # doctest: +SKIP
    """
    from mcstudy.studies.flight import scenario_end_to_end
    from mcstudy.studies.montecarlo import run_montecarlo as _run
    jobs, progress = _jobs(jobs), _progress(progress)
    check.choice("backend", backend, ("local", "dask"))
    if backend == "dask" and not scheduler:
        raise ScenarioError("backend='dask' needs a scheduler address tcp://HOST:PORT")
    if scheduler is not None and (backend != "dask" or not isinstance(scheduler, str)):
        raise ScenarioError("scheduler: an address (str) for backend='dask' only, got "
                            f"{type(scheduler).__name__} with backend={backend!r}")
    if flight is not None and not isinstance(flight, bool):
        raise ScenarioError(f"flight: expected True, False or None, got {flight!r}")
    check.path_arg("checkpoint", checkpoint, optional=True)
    sc = _scenario(scenario)
    cfg = montecarlo_config(sc, seeds=seeds, estimators=estimators, truth=truth,
                            chunk_size=chunk_size, master_seed=master_seed,
                            expect_consistent=expect_consistent)
    with_flight = bool(sc.flight) if flight is None else flight
    from mcstudy.config import budget
    _budget(sc, "run_montecarlo", seeds=cfg.seeds, chunk_size=cfg.chunk_size, jobs=jobs,
            estimators=cfg.estimators, seeds_key="seeds" if seeds else "[montecarlo] seeds",
            parts=[budget.flight(sc)] if with_flight else ())
    if with_flight:                     # its flight model computes beside the seeds
        from mcstudy.studies.flight import prefetch_scenario_flight
        prefetch_scenario_flight(sc)
    result = _with_progress(
        progress, cfg.seeds, "seed", f"{sc.name} ({cfg.truth} truth)",
        lambda cb: _run(sc, cfg, jobs=jobs, progress=cb, checkpoint=checkpoint,
                        backend=backend, scheduler=scheduler))
    return MonteCarloStudy(sc, result, scenario_end_to_end(sc, result) if with_flight else None)


def _saved_summary(scenario: Scenario, folder, required=False):
    """A saved ``run`` summary of ``scenario`` in ``folder`` (or None and a note).
    ``required``: the folder was named explicitly, so its absence is an error."""
    from mcstudy.studies.observability import montecarlo_ratios
    path = Path(folder)
    f = path / "summary.json"
    if required and not path.is_dir():
        raise ScenarioError(f"--montecarlo {folder}: no such folder")
    if required and not f.is_file():
        raise ScenarioError(f"--montecarlo {folder}: holds no summary.json "
                            "(give the folder `mcstudy run` wrote)")
    if not f.is_file():
        return None, None
    try:
        doc = json.loads(f.read_text())
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        raise ScenarioError(f"{f}: not a readable Monte Carlo summary") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("estimators"), dict):
        raise ScenarioError(f"{f}: not a Monte Carlo summary (no estimators table)")
    if doc.get("scenario_hash") != scenario.hash:
        return None, (f"{f} is for another version of the scenario; "
                      "Monte Carlo view left out")
    try:
        montecarlo_ratios(scenario, doc)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise ScenarioError(f"{f}: not a Monte Carlo summary of this mcstudy "
                            f"({type(e).__name__}: {e})") from None
    return doc, None


def observability(scenario: ScenarioLike, *,
                  montecarlo: MonteCarloStudy | Mapping | str | os.PathLike | None = None,
                  seeds: int | None = None, jobs: int = 1,
                  montecarlo_required: bool = False) -> ObservabilityStudy:
    """Which parameters and combinations the program pins down: covariance, information
    and Monte Carlo views, and the structural case with Earth rate off.

    Parameters
    ----------
    scenario : Scenario or path
    montecarlo : MonteCarloStudy, dict, or path, optional
        The Monte Carlo view's source: a run, a ``mcstudy run --json`` document, or the
        folder of a saved run (its ``summary.json``; left out, with a note in
        ``notes``, when it is for another version of the scenario, and silently when
        the folder has none).
    seeds : int, optional
        Run a Monte Carlo of this many seeds now (the estimator expected to be
        consistent, else ``iterated``), instead of ``montecarlo``.
    jobs : int
        Worker processes of that run.
    montecarlo_required : bool
        A ``montecarlo`` folder that does not hold a run summary is an error (the
        command line's ``--montecarlo``), not a silent omission.

    Returns
    -------
    ObservabilityStudy

    Examples
    --------
    >>> import mcstudy
    >>> obs = mcstudy.observability("scenarios/paper.toml")         # doctest: +SKIP
    >>> obs.to_frame()[["label", "ratio", "verdict"]]               # doctest: +SKIP
    """
    from mcstudy.studies.observability import (
        analyze_observability,
        earth_rate_off,
        montecarlo_ratios,
    )
    seeds, jobs = check.whole("seeds", seeds, 0, optional=True), _jobs(jobs)
    sc = _scenario(scenario)
    _budget(sc, "observability", seeds=seeds or 0, jobs=jobs, seeds_key="seeds",
            estimators=(sc.montecarlo.expected() or ("iterated",))[:1])
    notes = ()
    if seeds:
        name = (sc.montecarlo.expected() or ("iterated",))[0]
        doc = run_montecarlo(sc, seeds=seeds, estimators=(name,), jobs=jobs,
                             flight=False).to_dict()
    elif isinstance(montecarlo, MonteCarloStudy):
        doc = montecarlo.to_dict()
    elif isinstance(montecarlo, Mapping):
        doc = montecarlo
    elif montecarlo is not None:
        doc, note = _saved_summary(sc, montecarlo, required=montecarlo_required)
        notes = (note,) if note else ()
    else:
        doc = None
    rms, n_seeds, name = montecarlo_ratios(sc, doc) if doc is not None else (None,) * 3
    return ObservabilityStudy(sc, analyze_observability(sc, rms, n_seeds),
                              analyze_observability(earth_rate_off(sc)), name, n_seeds, notes)


def flight(scenario: ScenarioLike, *, validate: int = 3) -> FlightStudy:
    """What the calibration buys in flight: RMS position error of the scenario's
    ``[flight]`` (or the defaults), uncalibrated against calibrated, by covariance
    analysis.

    Parameters
    ----------
    scenario : Scenario or path
    validate : int
        Check the linear error model against this many nonlinear flights (0: skip).

    Returns
    -------
    FlightStudy

    Examples
    --------
    >>> import mcstudy
    >>> fl = mcstudy.flight("scenarios/paper.toml", validate=0)     # doctest: +SKIP
    >>> fl.to_dict()["rms_position_km"]                             # doctest: +SKIP
    """
    from mcstudy.config.limits import MAX_VALIDATE_DRAWS
    from mcstudy.studies.flight import scenario_flight
    from mcstudy.studies.flight import validate as _validate
    from mcstudy.config import budget
    validate = check.whole("validate", validate, 0, MAX_VALIDATE_DRAWS)
    sc = _scenario(scenario)
    _budget(sc, "flight", parts=[budget.flight(sc),
                                 budget.validation(sc, validate, key="validate")])
    res, L_end = scenario_flight(sc)
    val = (_validate(res.config, sc.site, res.model, sc.prior.sd_si, draws=validate)
           if validate else None)
    return FlightStudy(sc, res, L_end, val)


def _set_pairs(set) -> list:
    if set is None:
        return []
    items = list(set.items() if isinstance(set, Mapping) else set)
    pairs = []
    for item in items:
        if not isinstance(item, (tuple, list)) or len(item) != 2 or not isinstance(item[0], str) or (
                isinstance(item[1], (str, bytes)) or not isinstance(item[1], Iterable)):
            raise ScenarioError(f"set: expected KEY: [V1, V2, ...] pairs, got {item!r:.60}")
        key, values = item[0], list(item[1])
        if not values:
            raise ScenarioError(f"set {key}: expected at least one value")
        pairs.append((key, [v if isinstance(v, int) and not isinstance(v, bool)
                            else check.number(f"set {key}", v) for v in values]))
    return pairs


def sweep(scenario: ScenarioLike, *, tilt_deg: Iterable[float] | None = None,
          segments: Iterable[int] | None = None,
          set: Mapping[str, Sequence] | Iterable[tuple] | None = None,
          seeds: int | None = None, jobs: int = 1,
          cache_dir: str | os.PathLike | None = None,
          progress: Progress = None) -> SweepStudy:
    """Sensitivity study: rebuild the scenario over a grid and evaluate every point
    (covariance ratios, tilt, flight RMS, optionally a Monte Carlo verdict).

    Parameters
    ----------
    scenario : Scenario or path
        The grid is built from the scenario as it is in memory (a ``Scenario`` changed
        with ``dataclasses.replace`` sweeps its changed values; its file is not read).
    tilt_deg : sequence of float, optional
        Maximum tilts (the tilting segments' rates scaled to reach each).
    segments : sequence of int, optional
        Segment counts (the first k segments, then a stationary hold).
    set : mapping or pairs, optional
        Any numeric scenario key and its values, e.g.
        ``{"sensors.accel_noise_mgal_per_rthz": [1, 10]}``.
    seeds : int, optional
        Monte Carlo seeds per point (None: no Monte Carlo).
    jobs : int
    cache_dir : path, optional
        Cache of evaluated points (``mcstudy sweep`` uses
        ``reports/<scenario>/.cache/sweep``).
    progress : bool or callable, optional

    Returns
    -------
    SweepStudy

    Examples
    --------
    >>> import mcstudy
    >>> sw = mcstudy.sweep("scenarios/paper.toml", tilt_deg=[10, 45])  # doctest: +SKIP
    >>> sw.plot()                                                      # doctest: +SKIP
    """
    seeds = check.whole("seeds", seeds, 1, optional=True)
    jobs, progress = _jobs(jobs), _progress(progress)
    check.path_arg("cache_dir", cache_dir, optional=True)
    for what, values, low, high in (("tilt_deg", tilt_deg, 0.0, 90.0),
                                    ("segments", segments, 1, 1000)):
        if values is not None and (isinstance(values, (str, bytes)) or not isinstance(
                values, Iterable)):
            raise ScenarioError(f"{what}: expected a list of numbers, got "
                                f"{type(values).__name__}")
    if tilt_deg is not None:
        tilt_deg = [check.number("tilt_deg", t, 0.0, 90.0, low_open=True) for t in tilt_deg]
    if segments is not None:
        segments = [check.whole("segments", k, 1, 1000) for k in segments]
    pairs = _set_pairs(set)
    from mcstudy.studies.sweep import sweep_grid
    sc = _scenario(scenario)
    tilts = list(tilt_deg) if tilt_deg is not None else None
    segs = list(segments) if segments is not None else None
    axes, points = sweep_grid(sc, tilts, segs, pairs)
    return sweep_over(sc, axes, points, seeds=seeds, jobs=jobs, cache_dir=cache_dir,
                      progress=progress)


def sweep_over(scenario: Scenario, axes: Mapping, points: Sequence, *,
               seeds: int | None = None, jobs: int = 1,
               cache_dir: str | os.PathLike | None = None,
               progress: Progress = None) -> SweepStudy:
    """Evaluate a grid already built from ``scenario`` (the axes and points of
    :func:`mcstudy.studies.sweep.sweep_grid`); :func:`sweep` builds it and calls this,
    the report builds it first to check its ``[report]`` axes before anything runs.

    Returns
    -------
    SweepStudy

    Examples
    --------
    >>> axes, points = sweep_grid(sc, tilts=[10, 45])           # doctest: +SKIP
    >>> sweep_over(sc, axes, points).to_frame()                        # doctest: +SKIP
    """
    from mcstudy.config import budget
    from mcstudy.config.limits import program_steps
    from mcstudy.studies.sweep import run_sweep
    if points:                      # the costliest point stands for them all
        big = max(points, key=lambda p: program_steps(p.scenario) + budget.flight(
            p.scenario).memory / budget.BYTES_PER_STEP).scenario
        _budget(big, "sweep", parts=budget.points(big, len(points), jobs, seeds or 0,
                                                  seeds_key="seeds"))
    res = _with_progress(progress, len(points), "point", f"sweep {scenario.name}",
                         lambda cb: run_sweep(axes, points, seeds=seeds, jobs=jobs,
                                              cache_dir=cache_dir, progress=cb))
    return SweepStudy(scenario, res)


def _constraint_args(max_tilt_deg, duration_h, max_rate_deg_per_h):
    """The design constraints as given, checked (None: the scenario's own)."""
    return (check.number("max_tilt_deg", max_tilt_deg, 0.0, 90.0, low_open=True,
                         optional=True),
            check.number("duration_h", duration_h, 0.0, 240.0, low_open=True,
                         optional=True),
            check.number("max_rate_deg_per_h", max_rate_deg_per_h, 0.0, 3.6e5,
                         low_open=True, optional=True))


def design_constraints(scenario: Scenario, *, max_tilt_deg: float | None = None,
                       duration_h: float | None = None,
                       max_rate_deg_per_h: float | None = None):
    """The constraints of a program search: the given limits, else the scenario's
    program's own duration, largest rate and maximum tilt.

    Returns
    -------
    mcstudy.studies.design.Constraints
        In SI.

    Raises
    ------
    mcstudy.config.scenario.ScenarioError
        When the limits leave no motion.

    Examples
    --------
    >>> c = design_constraints(sc, max_tilt_deg=30)                    # doctest: +SKIP
    """
    from mcstudy import units
    from mcstudy.model.program import max_tilt_rad
    from mcstudy.studies.design import Constraints
    max_tilt_deg, duration_h, max_rate_deg_per_h = _constraint_args(
        max_tilt_deg, duration_h, max_rate_deg_per_h)
    prog = scenario.program
    c = Constraints(
        duration_s=(duration_h * units.HOUR if duration_h else prog.duration_s),
        max_rate_rad_per_s=(max_rate_deg_per_h * units.DEG_PER_H if max_rate_deg_per_h
                            else max(float(np.linalg.norm(r)) for r in prog.rates)),
        max_tilt_rad=(np.radians(max_tilt_deg) if max_tilt_deg else max_tilt_rad(prog)),
        step_s=scenario.sensors.step_s)
    if c.max_rate_rad_per_s <= 0 or c.max_tilt_rad <= 0:
        raise ScenarioError(f"{scenario.source}: design: the constraints leave no motion "
                            "(maximum rate or tilt is zero)")
    return c


def design_budget(scenario: Scenario, c, budget: int, polish: int, seeds: int, jobs: int,
                  what: str, keys=("--budget + --polish", "--seeds")):
    """The budget check of a program search under constraints ``c``: ``budget + polish``
    evaluations of a program of ``c.duration_s`` and the confirming Monte Carlo run
    (``keys``: the names of the budget and the seeds, for the message).

    Raises
    ------
    mcstudy.config.budget.BudgetError
    """
    from mcstudy.config import budget as _b
    from mcstudy.config.limits import check_budget
    from mcstudy.config.scenario import Program, Segment
    like = replace(scenario, program=Program((Segment((0.0, 0.0, 0.0), c.duration_s),)))
    return check_budget(like, seeds=seeds, jobs=jobs, what=what, seeds_key=keys[1],
                        estimators=("iterated",),
                        parts=_b.points(like, budget + max(0, polish), jobs, key=keys[0],
                                        extra=2))


def design(scenario: ScenarioLike, *, max_tilt_deg: float | None = None,
           duration_h: float | None = None, max_rate_deg_per_h: float | None = None,
           budget: int = 60, polish: int = 20, seeds: int = 100, jobs: int = 1,
           out_scenario: str | os.PathLike | None = None) -> DesignStudy:
    """Search for a calibration program better than the scenario's on the calibrated
    1-h flight RMS, under the same constraints (duration, rate, tilt, ending level).

    Parameters
    ----------
    scenario : Scenario or path
        The best program is written into a copy of its file when the file still
        describes it, else into the scenario as it is in memory
        (:func:`mcstudy.io.document.scenario_document`).
    max_tilt_deg, duration_h, max_rate_deg_per_h : float, optional
        Constraints (default: the scenario's program's own).
    budget : int
        Random candidates.
    polish : int
        Nelder-Mead evaluations on the best candidate.
    seeds : int
        Monte Carlo seeds confirming the best (0: skip).
    jobs : int
    out_scenario : path, optional
        Write the best scenario there, atomically (None: nothing is written).

    Returns
    -------
    DesignStudy

    Examples
    --------
    >>> import mcstudy
    >>> d = mcstudy.design("scenarios/paper.toml", budget=8, polish=0,
    ...                    seeds=0)                                    # doctest: +SKIP
    >>> d.to_frame()                                                   # doctest: +SKIP
    """
    budget = check.whole("budget", budget, 1)
    polish = check.whole("polish", polish, 0)
    seeds, jobs = check.whole("seeds", seeds, 0), _jobs(jobs)
    check.path_arg("out_scenario", out_scenario, optional=True)
    _constraint_args(max_tilt_deg, duration_h, max_rate_deg_per_h)
    from mcstudy import __version__, units
    from mcstudy.io.scenario import parse_text, variant_text, write_variant
    from mcstudy.studies.design import constraints_tag, search
    from mcstudy.studies.sweep import evaluate_point
    sc = _scenario(scenario)
    c = design_constraints(sc, max_tilt_deg=max_tilt_deg, duration_h=duration_h,
                           max_rate_deg_per_h=max_rate_deg_per_h)
    if isinstance(scenario, Scenario):
        base_doc = _base_document(sc)
    else:
        from mcstudy.io.scenario import load_document
        base_doc = load_document(sc.source)
    tag = constraints_tag(c)
    design_budget(sc, c, budget, polish, seeds, jobs, "mcstudy.design()",
                  ("budget + polish", "seeds"))
    res = search(sc, c, budget=budget, polish=polish, jobs=jobs)
    header = (f"Found by `mcstudy design {sc.source}` (mcstudy {__version__}): the best of "
              f"{res.evaluated} programs\nunder: duration {c.duration_s / 3600:g} h, rate <= "
              f"{c.max_rate_rad_per_s / units.DEG_PER_H:g} deg/h, tilt <= "
              f"{np.degrees(c.max_tilt_rad):g} deg, ending level.\nObjective: calibrated 1-h "
              f"flight RMS {res.best_km:.4f} km (the scenario's own program: "
              f"{res.baseline_km:.4f} km).")
    args = (base_doc, f"best-{tag}", f"Program search result under {tag} (from {sc.name})",
            res.best_program, header)
    best_sc = (write_variant(out_scenario, *args) if out_scenario is not None
               else parse_text(variant_text(*args), f"best-{tag}.toml"))
    best, base = evaluate_point(best_sc), evaluate_point(sc)
    mc = None
    if seeds:
        e = run_montecarlo(best_sc, seeds=seeds, estimators=("iterated",), jobs=jobs,
                           flight=True).to_dict()["estimators"]["iterated"]
        from mcstudy.studies.montecarlo import verdict_fields
        mc = {"seeds": seeds, "estimator": "iterated", "anees": e["anees"],
              "anees_band": e["anees_band"], "consistent": e["consistent"],
              **verdict_fields(e),
              "flight": {k: e["flight"][k] for k in (
                  "rms_position_km", "rms_position_ci_km", "predicted_km", "reliability")}}
    return DesignStudy(sc, c, res, best_sc, base, best,
                       None if out_scenario is None else str(out_scenario), mc)


def compare_schemes(scenario: ScenarioLike, *, seeds: int = 100, jobs: int = 1) -> SchemesStudy:
    """Open-loop against closed-loop calibration on the same program, noise and seeds:
    information, linearization residual and consistency.

    Parameters
    ----------
    scenario : Scenario or path
    seeds : int
        Monte Carlo seeds per scheme and prior case.
    jobs : int

    Returns
    -------
    SchemesStudy

    Examples
    --------
    >>> import mcstudy
    >>> cs = mcstudy.compare_schemes("scenarios/paper.toml", seeds=20)   # doctest: +SKIP
    >>> cs.to_frame()[["label", "relative_difference"]]                 # doctest: +SKIP
    """
    from mcstudy.studies.schemes import compare_schemes as _compare
    seeds, jobs = check.whole("seeds", seeds, 1), _jobs(jobs)
    sc = _scenario(scenario)
    _budget(sc, "compare_schemes", seeds=4 * seeds, jobs=jobs, seeds_key="seeds")
    return SchemesStudy(sc, _compare(sc, seeds=seeds, jobs=jobs))
