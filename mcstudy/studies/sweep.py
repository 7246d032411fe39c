"""Sensitivity studies: rebuild a scenario along axes (tilt angle, segment count, any
numeric key) and evaluate every grid point: covariance ratios, maximum tilt, flight RMS
uncalibrated and calibrated, and optionally a Monte Carlo consistency verdict.

Grid points run in parallel (joblib) and each result is cached on disk under the hash of
its scenario (and the package version and Monte Carlo settings), written atomically, so
an interrupted or extended sweep recomputes only what is missing.
"""

import dataclasses
import math
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed
from scipy.optimize import brentq

from mcstudy import __version__, units
from mcstudy.config.budget import workers
from mcstudy.config.scenario import Program, Scenario, ScenarioError, Segment
from mcstudy.estimation.covariance import analyze
from mcstudy.io.checkpoint import (
    Unproven,
    note_on_stderr,
    read_proven_json,
    write_proven_json,
)
from mcstudy.io.document import value_setter
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT
from mcstudy.model.program import max_tilt_rad
from mcstudy.studies.document import Cases, Document
from mcstudy.studies.flight import scenario_flight


def tilting(segment):
    """True for a segment that turns about a horizontal model axis (any x or y rate)."""
    return bool(np.any(np.asarray(segment.rate_rad_per_s)[:2] != 0.0))


def scale_tilting(program, factor):
    """The program with the rates of its tilting segments multiplied by ``factor``."""
    return Program(tuple(Segment(tuple(factor * np.asarray(s.rate_rad_per_s)), s.duration_s)
                         if tilting(s) else s for s in program.segments))


def with_max_tilt(program, tilt_rad):
    """Scale the tilting segments' rates (durations and the azimuth rate kept) so that the
    maximum tilt equals ``tilt_rad``.

    Raises
    ------
    ValueError
        If the program has no tilting segment or the tilt cannot be reached.
    """
    if not (math.isfinite(tilt_rad) and 0.0 < tilt_rad <= math.pi / 2):
        raise ValueError(f"a maximum tilt must lie in 0..90 deg (not 0), got "
                         f"{math.degrees(tilt_rad) if math.isfinite(tilt_rad) else tilt_rad:g}")
    if not any(tilting(s) for s in program.segments):
        raise ValueError("the program has no tilting segment to scale")

    def excess(k):
        return max_tilt_rad(scale_tilting(program, k)) - tilt_rad

    hi = 1.0
    while excess(hi) < 0:
        hi *= 2.0
        if hi > 1e3:
            raise ValueError(f"a maximum tilt of {np.degrees(tilt_rad):g} deg is not reachable")
    lo = 0.0
    # the first crossing: bracket it on a grid (max tilt need not grow monotonically)
    grid = np.linspace(0.0, hi, 65)
    vals = [excess(k) for k in grid]
    i = next(j for j in range(1, len(grid)) if vals[j] >= 0)
    lo, hi = grid[i - 1], grid[i]
    k = brentq(excess, lo, hi, xtol=1e-12, rtol=1e-12)
    return scale_tilting(program, k)


def first_segments(program, k):
    """The first ``k`` segments, then a stationary hold for the rest of the duration."""
    if not 1 <= k <= len(program.segments):
        raise ValueError(f"segment count must lie in 1..{len(program.segments)}, got {k}")
    kept = program.segments[:k]
    rest = program.duration_s - sum(s.duration_s for s in kept)
    hold = (Segment((0.0, 0.0, 0.0), rest),) if rest > 0 else ()
    return Program(tuple(kept) + hold)


def evaluate_point(scenario, seeds=None):
    """Covariance ratios, tilt, duration, flight RMS and (``seeds``) a Monte Carlo verdict.

    Returns a JSON-ready dict (km, deg, s).
    """
    from mcstudy.model.program import model_attitude, tilt_rad
    ca = analyze(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    mis = None
    if scenario.truth.differs(scenario.sensors) or scenario.filter.consider or \
            scenario.filter.estimate:              # [truth]: the filter's claim and the truth
        from mcstudy.estimation.suboptimal import analyze_mismatch
        mis = analyze_mismatch(scenario, covariance=ca)
        ca = mis.covariance
    fr, L_end = scenario_flight(scenario, covariance=ca)
    out = {"max_tilt_deg": float(np.degrees(ca.max_tilt_rad)), "duration_s": ca.duration_s,
           "ratios": {lbl: float(r) for lbl, r in zip(LAYOUT.labels, ca.ratio)},
           "flight_km": {"uncalibrated": float(fr.uncalibrated.rms_position_m[-1] / units.KM),
                         "calibrated": float(fr.calibrated.rms_position_m[-1] / units.KM)},
           "slewed_to_level": fr.slewed_to_level,
           "end_tilt_deg": float(np.degrees(tilt_rad(model_attitude(
               scenario.program, [scenario.program.duration_s]))[0]))}
    if mis is not None:
        out["mismatch"] = {"expected_anees": mis.expected_anees,
                           "optimism": {lbl: float(v) for lbl, v in zip(LAYOUT.labels,
                                                                         mis.optimism)}}
    if seeds:
        from mcstudy.studies.montecarlo import run_montecarlo, summary_dict
        doc = summary_dict(run_montecarlo(scenario, replace(scenario.montecarlo, seeds=seeds)))
        from mcstudy.studies.montecarlo import verdict_fields
        out["montecarlo"] = {n: {"anees": e["anees"], "anees_band": e["anees_band"],
                                 "consistent": e["consistent"], **verdict_fields(e)}
                             for n, e in doc["estimators"].items()}
    return out


@dataclass(frozen=True)
class SweepPoint:
    """One grid point: the axis values and the scenario built from them."""

    values: dict
    scenario: object


@dataclass(frozen=True)
class SweepResult:
    axes: dict
    points: list       # of dicts: axis values + evaluate_point's figures
    computed: int      # points evaluated in this run (the rest came from the cache)


def cache_key(scenario, seeds):
    return f"{scenario.hash[:32]}-{__version__}-{seeds or 0}"


def _identity(scenario, seeds):
    """What a cached point must prove it holds (:mod:`mcstudy.io.checkpoint`)."""
    return {"kind": "sweep-point", "scenario_hash": scenario.hash, "version": __version__,
            "seeds": int(seeds or 0)}


def run_sweep(axes, points, seeds=None, jobs=1, cache_dir=None, progress=None, note=None):
    """Evaluate every point, reusing cached ones.

    Parameters
    ----------
    axes : dict
        Axis name to its values (for the output).
    points : list of SweepPoint
    seeds : int or None
        Monte Carlo seeds per point (None: no Monte Carlo).
    jobs : int
    cache_dir : path or None
    progress : callable or None
        Called with 1 after each point evaluated.
    note : callable or None
        Called with one line for each cached point that does not prove it is the point
        wanted (another scenario, edited, damaged, older form) and is recomputed; default
        ``mcstudy: note: ...`` on stderr.
    """
    cache = Path(cache_dir) if cache_dir else None
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
    results, todo = {}, []
    for i, p in enumerate(points):
        f = cache / f"{cache_key(p.scenario, seeds)}.json" if cache else None
        if f is not None and (f.exists() or f.is_symlink()):
            try:
                results[i] = read_proven_json(f, _identity(p.scenario, seeds))
                continue
            except Unproven as e:
                (note or note_on_stderr)(f"{f}: {e}; recomputing it")
        todo.append(i)
    n_jobs = workers(jobs, max(1, len(todo)))
    gen = (Parallel(n_jobs=n_jobs, return_as="generator")(
        delayed(evaluate_point)(points[i].scenario, seeds) for i in todo) if n_jobs > 1
        else (evaluate_point(points[i].scenario, seeds) for i in todo))
    for i, res in zip(todo, gen):
        results[i] = res
        if cache:
            write_proven_json(cache / f"{cache_key(points[i].scenario, seeds)}.json", res,
                              _identity(points[i].scenario, seeds))
        if progress:
            progress(1)
    out = [{**p.values, **results[i]} for i, p in enumerate(points)]
    return SweepResult(axes, out, len(todo))


@dataclass(frozen=True)
class SweepMismatch(Document):
    """The suboptimal-filter analysis of a point whose truth differs from the filter's
    model (:func:`mcstudy.estimation.suboptimal.analyze_mismatch`).

    Attributes
    ----------
    expected_anees : float
        The ANEES the mismatch leads one to expect [1].
    optimism : dict
        Parameter label to the filter's optimism [1].
    """

    expected_anees: float
    optimism: dict


@dataclass(frozen=True)
class SweepPointFigures(Document):
    """One grid point's figures (a ``points`` item of the sweep document: the axis
    values, then :func:`evaluate_point`'s figures).

    Attributes
    ----------
    values : dict
        Axis name to the point's value; in the document, the point's first keys (not
        nested under a key of their own).
    max_tilt_deg : float
        Maximum tilt of the program, deg.
    duration_s : float
        Program duration, s.
    ratios : dict
        Parameter label to its posterior/prior sigma at the end [1].
    flight_km : Cases of float
        RMS horizontal position error at the end of the flight, km.
    slewed_to_level : bool
        The program does not end level: the platform is assumed slewed back to level.
    end_tilt_deg : float
        Tilt at the end of the program, deg.
    mismatch : SweepMismatch or None
        When the scenario's truth differs from the filter's model.
    montecarlo : dict or None
        Estimator to its Monte Carlo consistency figures, when the sweep ran seeds.
    """

    values: dict
    max_tilt_deg: float
    duration_s: float
    ratios: dict
    flight_km: Cases[float]
    slewed_to_level: bool
    end_tilt_deg: float
    mismatch: SweepMismatch | None = None
    montecarlo: dict | None = None

    def to_dict(self) -> dict:
        """The point's document: the axis values, then the figures."""
        doc = super().to_dict()
        return {**doc.pop("values"), **doc}

    @classmethod
    def _from_dict(cls, doc, typevars):
        keys = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in doc.items() if k not in keys}
        return super()._from_dict({"values": values, **doc}, typevars)


@dataclass(frozen=True)
class SweepFigures(Document):
    """The sweep's figures, typed: the ``mcstudy sweep --json`` document
    (:meth:`~mcstudy.studies.document.Document.to_dict`), what the report's sweep step
    holds and reads by attribute, and what
    :meth:`~mcstudy.studies.document.Document.from_dict` rebuilds from that document
    (the report's cache).

    Attributes
    ----------
    scenario : str
        Name of the scenario the grid was built from.
    axes : dict
        Axis name to its values (a tuple), in grid order.
    points : tuple of SweepPointFigures
        Every grid point, the last axis varying fastest.
    computed : int
        Points evaluated in this run (the rest came from the cache).
    """

    scenario: str
    axes: dict[str, tuple]
    points: tuple[SweepPointFigures, ...]
    computed: int

    @classmethod
    def of(cls, scenario_name, result):
        """The figures of a :class:`SweepResult` of the scenario ``scenario_name``."""
        return cls.from_dict({"scenario": scenario_name, "axes": result.axes,
                              "points": result.points, "computed": result.computed})


def sweep_dict(scenario_name, result):
    """The ``mcstudy sweep --json`` object: :class:`SweepFigures`, as a dict."""
    return SweepFigures.of(scenario_name, result).to_dict()


def sweep_frame(result):
    """Tidy table: one row per grid point and parameter (``result``: a
    :class:`SweepResult` or its :class:`SweepFigures`)."""
    import pandas as pd
    figures = result if isinstance(result, SweepFigures) else SweepFigures.of("", result)
    rows = []
    for p in figures.points:
        base = dict(p.values)
        base.update({"max_tilt_deg": p.max_tilt_deg, "duration_s": p.duration_s,
                     "end_tilt_deg": p.end_tilt_deg, "slewed_to_level": p.slewed_to_level,
                     "flight_uncalibrated_km": p.flight_km.uncalibrated,
                     "flight_calibrated_km": p.flight_km.calibrated})
        for name, mc in (p.montecarlo or {}).items():
            base[f"{name}_anees"] = mc["anees"]
            base[f"{name}_consistent"] = mc["consistent"]
        for lbl in LAYOUT.labels:
            rows.append({**base, "label": lbl, "group": LAYOUT.group_of(lbl),
                         "ratio": p.ratios[lbl]})
    return pd.DataFrame(rows)


def sweep_grid(scenario, tilts=None, segments=None, sets=()):
    """Build the grid of a sweep: every combination of the axes, as scenarios.

    ``scenario`` is a :class:`~mcstudy.config.scenario.Scenario` (the grid is built from
    it as it is in memory; its file, if any, is not read) or the path of a scenario
    file. ``sets`` are ``(key, values)`` pairs of scenario-file keys set on the scenario
    and validated as a file with those values would be
    (:func:`mcstudy.io.document.with_values`, so a bad value gets the usual one-line
    error); then the tilt (the tilting segments' rates scaled to reach each maximum
    tilt) and the segment count (the first k segments, then a stationary hold) are
    applied to the program.
    """
    sc0 = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    path = sc0.source or "<scenario>"
    axes = {}
    for key, values in sets:
        if key in axes:
            raise ScenarioError(f"--set {key}: given twice; give all its values in one "
                                f"--set {key}=V1,V2,...")
        axes[key] = values
    if tilts:
        axes["tilt_deg"] = tilts
    if segments:
        axes["segments"] = segments
    if not axes:
        raise ScenarioError(f"{path}: sweep: give at least one of --tilt-deg, --segments, --set")
    setter = value_setter(sc0) if sets else None
    points = []
    tilted = {}                        # (scenario hash, tilt) -> program: one root-find each
    for combo in product(*axes.values()):
        values = dict(zip(axes, combo))
        sc = sc0
        if sets:
            label = f"{path} with --set " + ",".join(
                f"{key}={values[key]}" for key, _ in sets)
            sc = setter({key: values[key] for key, _ in sets}, label)
        prog = sc.program
        try:
            if "tilt_deg" in values:
                key = (sc.hash, values["tilt_deg"])
                if key not in tilted:
                    tilted[key] = with_max_tilt(prog, math.radians(values["tilt_deg"]))
                prog = tilted[key]
            if "segments" in values:
                prog = first_segments(prog, int(values["segments"]))
        except ValueError as e:
            raise ScenarioError(f"{path}: [program] sweep {values}: {e}") from None
        points.append(SweepPoint(values, replace(sc, program=prog)))
    return axes, points
