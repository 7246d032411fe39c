"""Tidy tables of the studies' results, in scenario-file units.

The frames the ``run`` and ``report`` outputs are written from: the Monte Carlo tables
(and ``run``'s output folder, :func:`write_montecarlo`), each seed's flight error and the
program's path (the covariance analysis's tables are in :mod:`mcstudy.studies.analysis`).
"""

import json

import numpy as np

from mcstudy import units
from mcstudy.io.atomic import atomic_directory
from mcstudy.model.errormodel import LAYOUT


def _table(n, columns):
    """A table of ``n`` rows as ordered columns (scalars broadcast, as a DataFrame's
    constructor does): the one description of each table, from which both the frames
    (:func:`montecarlo_tables`) and ``run``'s CSV files (:func:`write_montecarlo`, without
    importing pandas) are made."""
    return {k: np.asarray(v) if np.ndim(v) else np.full(n, v) for k, v in columns.items()}


def _concat(tables):
    return {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}


def _frame(table):
    import pandas as pd
    return pd.DataFrame(table)


def _write_csv(path, table):
    """``DataFrame(table).to_csv(path, index=False)`` byte for byte (pandas writes each
    value's ``str``, NaN as an empty field, through the csv module), without pandas."""
    import csv
    import os
    n = len(next(iter(table.values()))) if table else 0
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator=os.linesep)
        w.writerow(list(table))
        for lo in range(0, n, _CSV_ROWS):       # in blocks: memory flat in the rows
            cols = []
            for v in table.values():
                v = v[lo:lo + _CSV_ROWS]
                if v.dtype == np.float64:       # Python's repr is numpy's str of a float64
                    cols.append(["" if x != x else repr(x)   # noqa: PLR0124 (NaN)
                                 for x in v.tolist()])
                    continue                    # (twice as fast as astype(str))
                text = v.astype(str)
                if v.dtype.kind == "f":
                    text[np.isnan(v)] = ""
                cols.append(text.tolist())
            w.writerows(zip(*cols))


_CSV_ROWS = 512     #: rows converted to text at a time by :func:`_write_csv`


def _parameter_table(doc):
    rows = []
    for name, e in doc["estimators"].items():
        for p in e["parameters"]:
            rows.append({"estimator": name, "group": LAYOUT.group_of(p["label"]), **{
                k: v for k, v in p.items() if k != "rms_over_sd_ci"},
                "rms_over_sd_ci_low": p["rms_over_sd_ci"][0],
                "rms_over_sd_ci_high": p["rms_over_sd_ci"][1]})
    out = {}
    for k in rows[0]:
        values = [r[k] for r in rows]
        numbers = [v for v in values if v is not None]
        out[k] = (np.array([np.nan if v is None else v for v in values], dtype=float)
                  if numbers and len(numbers) < len(values) and all(
                      isinstance(v, (int, float)) for v in numbers) else np.array(values))
    return out


def montecarlo_parameter_frame(doc):
    """One row per estimator and parameter at the final time, from a ``mcstudy run
    --json`` document: ``estimator, group, label, unit, mean_error, rms_error, mean_sd,
    rms_over_sd, rms_over_sd_ci_low, rms_over_sd_ci_high`` (file units)."""
    return _frame(_parameter_table(doc))


def _timegrid_tables(name, s, t):
    from mcstudy.estimation.consistency import rms_ratio_interval
    lo, hi = rms_ratio_interval(s.rms_over_sd, s.n_seeds)
    return [_table(len(t), {
        "estimator": name, "time_s": t, "label": label, "group": LAYOUT.group_of(label),
        "mean_error": s.mean_error[:, i] / f, "rms_error": s.rms_error[:, i] / f,
        "mean_sd": s.mean_sd[:, i] / f, "rms_over_sd": s.rms_over_sd[:, i],
        "rms_over_sd_ci_low": lo[:, i], "rms_over_sd_ci_high": hi[:, i]})
        for i, (label, f) in enumerate(zip(LAYOUT.labels, LAYOUT.to_si))]


def _nees_tables(name, s, t):
    from mcstudy.estimation.consistency import anees_band
    sizes = {g: sl.stop - sl.start for g, sl in LAYOUT.group_slices.items()}
    band = anees_band(s.n_seeds, LAYOUT.n)
    out = [_table(len(t), {"estimator": name, "time_s": t, "group": "all", "dof": LAYOUT.n,
                           "anees": s.anees, "band_low": band[0], "band_high": band[1]})]
    for j, g in enumerate(LAYOUT.groups):
        b = anees_band(s.n_seeds, sizes[g])
        out.append(_table(len(t), {"estimator": name, "time_s": t, "group": g,
                                   "dof": sizes[g], "anees": s.group_anees[:, j],
                                   "band_low": b[0], "band_high": b[1]}))
    return out


def _montecarlo_tables(result, doc=None):
    """:func:`montecarlo_tables` as column tables (:func:`_table`); ``doc`` is the run's
    document when it is built already (its ``estimators`` give the parameter table)."""
    if doc is None:
        from mcstudy.studies.montecarlo import summary_dict
        doc = summary_dict(result)
    parameters = _parameter_table(doc)
    grid, nees_rows, seed_tables, by_seed = [], [], [], []
    t = result.times_s
    for name, s in result.estimators.items():
        grid += _timegrid_tables(name, s, t)
        nees_rows += _nees_tables(name, s, t)
        sf = _table(s.n_seeds, {"estimator": name, "seed": np.arange(s.n_seeds),
                                "nees_final": s.nees_final, "iterations": s.iterations,
                                "converged": s.converged, "finite": s.finite})
        for j, g in enumerate(LAYOUT.groups):
            sf[f"nees_{g}"] = s.group_nees_final[:, j]
        seed_tables.append(sf)
        wide = _table(s.n_seeds, {"estimator": name, "seed": np.arange(s.n_seeds)})
        for j, x in enumerate(t):
            wide[f"t_{x:g}s"] = s.nees_grid[:, j]
        by_seed.append(wide)
    nees_t = _concat(nees_rows)
    nees_t["inside_band"] = (nees_t["anees"] >= nees_t["band_low"]) & (
        nees_t["anees"] <= nees_t["band_high"])
    return {"parameters": parameters, "timegrid": _concat(grid), "nees": nees_t,
            "seeds": _concat(seed_tables), "nees_by_seed": _concat(by_seed)}


def montecarlo_tables(result):
    """Tidy tables of a Monte Carlo result, in scenario-file units.

    Parameters
    ----------
    result : mcstudy.studies.montecarlo.MonteCarloResult

    Returns
    -------
    dict of pandas.DataFrame
        ``parameters`` (final time, one row per estimator and parameter), ``timegrid``
        (one row per estimator, grid time and parameter), ``nees`` (ANEES per estimator,
        grid time and group, with its band), ``seeds`` (one row per estimator and seed:
        final NEES, group NEES, iterations, status), ``nees_by_seed`` (one row per
        estimator and seed, one column per grid time: the NEES of that seed).
    """
    return {k: _frame(v) for k, v in _montecarlo_tables(result).items()}


#: the files :func:`write_montecarlo` writes (``flight_seeds.csv`` with a flight), known
#: before the run so that a file of the user's at one of them is refused before the work
MONTECARLO_NAMES = ("summary.json", "parameters.csv", "timegrid.csv", "nees.csv",
                    "seeds.csv", "nees_by_seed.csv", "flight_seeds.csv")


def write_montecarlo(study, out_dir, doc=None):
    """Write a Monte Carlo run atomically into ``out_dir``: ``summary.json`` and the
    tables of :func:`montecarlo_tables` as CSV; with end-to-end flight figures also
    ``flight_seeds.csv`` (each seed's error, per estimator).

    Parameters
    ----------
    study : mcstudy.studies.results.MonteCarloStudy
    out_dir : path
    doc : dict, optional
        ``study.to_dict()`` when the caller has built it already (``mcstudy run`` prints
        the same object with ``--json``); built here otherwise. ``summary.json`` is this
        document, the one builder of which is :meth:`MonteCarloStudy.to_dict`.
    """
    doc = study.to_dict() if doc is None else doc
    tables = _montecarlo_tables(study.result, doc)
    if study.flight is not None:
        tables["flight_seeds"] = _flight_seeds_table(study.flight)
    with atomic_directory(out_dir) as tmp:
        (tmp / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
        for name, table in tables.items():
            _write_csv(tmp / f"{name}.csv", table)


def _flight_seeds_table(flight):
    return _concat([_table(len(f["ecdf"]["error_km"]), {
        "estimator": name, "rank": np.arange(len(f["ecdf"]["error_km"])),
        "error_km": f["ecdf"]["error_km"], "ecdf": f["ecdf"]["probability"]})
        for name, f in flight.items()])


def flight_seeds_frame(flight):
    """Each seed's end-to-end flight error per estimator (``flight_seeds.csv``).

    Parameters
    ----------
    flight : dict
        Estimator name to its end-to-end figures
        (:func:`mcstudy.studies.flight.scenario_end_to_end`).

    Returns
    -------
    pandas.DataFrame
        ``estimator, rank, error_km, ecdf``.
    """
    return _frame(_flight_seeds_table(flight))


def program_path_frame(program, points=1500):
    """Tilt and the gravity direction in platform (model-frame) axes over the program.

    Returns
    -------
    pandas.DataFrame
        ``time_s, time_h, segment, tilt_deg, gravity_1, gravity_2, gravity_3`` (the unit
        vector of gravity, pointing down, in platform axes ``y``: ``-L e3``).
    """
    import pandas as pd

    from mcstudy.model.program import model_attitude, segment_index, tilt_rad
    t = np.unique(np.r_[np.linspace(0.0, program.duration_s, points), program.boundaries_s])
    L = model_attitude(program, t)
    g = -L[:, :, 2]
    return pd.DataFrame({"time_s": t, "time_h": t / units.HOUR,
                         "segment": segment_index(program, t) + 1,
                         "tilt_deg": np.degrees(tilt_rad(L)), "gravity_1": g[:, 0],
                         "gravity_2": g[:, 1], "gravity_3": g[:, 2]})


def segment_frame(program):
    """One row per segment: rate vector (deg/h), start and duration (h), the tilt at its
    end (deg)."""
    import pandas as pd

    from mcstudy.model.program import model_attitude, tilt_rad
    b = program.boundaries_s
    end_tilt = np.round(np.degrees(tilt_rad(model_attitude(program, b[1:]))), 6)
    rates = program.rates / units.DEG_PER_H
    return pd.DataFrame({"segment": np.arange(1, len(program.segments) + 1),
                         "rate_x_deg_per_h": rates[:, 0], "rate_y_deg_per_h": rates[:, 1],
                         "rate_z_deg_per_h": rates[:, 2], "start_h": b[:-1] / units.HOUR,
                         "duration_h": np.diff(b) / units.HOUR, "end_tilt_deg": end_tilt})
