"""Tidy tables of the studies' results, in scenario-file units.

The frames the ``analyze``, ``run`` and ``report`` outputs are written from: the
parameter table and sigma/prior history of a covariance analysis, the Monte Carlo
tables, each seed's flight error and the program's path.
"""

import numpy as np
import pandas as pd

from mcstudy import units
from mcstudy.model.errormodel import LAYOUT


def parameter_table(result):
    """Per-parameter table of a covariance analysis, in scenario-file units.

    Parameters
    ----------
    result : mcstudy.estimation.covariance.CovarianceResult
        From :func:`mcstudy.estimation.covariance.analyze`.

    Returns
    -------
    pandas.DataFrame
        Columns ``label, group, unit, prior_sd, posterior_sd, ratio`` in state order.
    """
    return pd.DataFrame({
        "label": LAYOUT.labels,
        "group": [LAYOUT.group_of(lbl) for lbl in LAYOUT.labels],
        "unit": LAYOUT.units,
        "prior_sd": result.prior_sd / LAYOUT.to_si,
        "posterior_sd": result.posterior_sd / LAYOUT.to_si,
        "ratio": result.ratio,
    })


def ratio_history_frame(result, every_s=60.0):
    """Tidy sigma/prior history on a grid of ``every_s`` (s, plus the end).

    Returns
    -------
    pandas.DataFrame
        Columns ``time_s, label, ratio, time_h, group``.
    """
    t = result.times_s
    step = max(1, int(round(every_s / (t[1] - t[0]))))
    idx = np.unique(np.r_[np.arange(0, len(t), step), len(t) - 1])
    wide = pd.DataFrame(result.ratio_history[idx], columns=LAYOUT.labels)
    wide["time_s"] = t[idx]
    tidy = wide.melt(id_vars="time_s", var_name="label", value_name="ratio")
    tidy["time_h"] = tidy["time_s"] / units.HOUR
    tidy["group"] = tidy["label"].map({lbl: LAYOUT.group_of(lbl) for lbl in LAYOUT.labels})
    return tidy


def analysis_doc(scenario, result):
    """The ``mcstudy analyze --json`` parameters plus the program's segment boundaries (s).

    Returns
    -------
    dict
        ``scenario, duration_s, steps, max_tilt_deg, parameters, segment_boundaries_s``.
    """
    params = [{"label": lbl, "unit": LAYOUT.units[i],
               "prior_sd": float(result.prior_sd[i] / LAYOUT.to_si[i]),
               "posterior_sd": float(result.posterior_sd[i] / LAYOUT.to_si[i]),
               "ratio": float(result.ratio[i])} for i, lbl in enumerate(LAYOUT.labels)]
    return {"scenario": scenario.name, "duration_s": result.duration_s, "steps": result.steps,
            "max_tilt_deg": float(np.degrees(result.max_tilt_rad)), "parameters": params,
            "segment_boundaries_s": [float(b) for b in result.segment_boundaries_s]}


def _parameters_frame(doc):
    rows = []
    for name, e in doc["estimators"].items():
        for p in e["parameters"]:
            rows.append({"estimator": name, "group": LAYOUT.group_of(p["label"]), **{
                k: v for k, v in p.items() if k != "rms_over_sd_ci"},
                "rms_over_sd_ci_low": p["rms_over_sd_ci"][0],
                "rms_over_sd_ci_high": p["rms_over_sd_ci"][1]})
    return pd.DataFrame(rows)


def _timegrid_frame(name, s, t):
    from mcstudy.estimation.consistency import rms_ratio_interval
    lo, hi = rms_ratio_interval(s.rms_over_sd, s.n_seeds)
    return [pd.DataFrame({
        "estimator": name, "time_s": t, "label": label, "group": LAYOUT.group_of(label),
        "mean_error": s.mean_error[:, i] / f, "rms_error": s.rms_error[:, i] / f,
        "mean_sd": s.mean_sd[:, i] / f, "rms_over_sd": s.rms_over_sd[:, i],
        "rms_over_sd_ci_low": lo[:, i], "rms_over_sd_ci_high": hi[:, i]})
        for i, (label, f) in enumerate(zip(LAYOUT.labels, LAYOUT.to_si))]


def _nees_frames(name, s, t):
    from mcstudy.estimation.consistency import anees_band
    sizes = {g: sl.stop - sl.start for g, sl in LAYOUT.group_slices.items()}
    band = anees_band(s.n_seeds, LAYOUT.n)
    out = [pd.DataFrame({"estimator": name, "time_s": t, "group": "all", "dof": LAYOUT.n,
                         "anees": s.anees, "band_low": band[0], "band_high": band[1]})]
    for j, g in enumerate(LAYOUT.groups):
        b = anees_band(s.n_seeds, sizes[g])
        out.append(pd.DataFrame({"estimator": name, "time_s": t, "group": g, "dof": sizes[g],
                                 "anees": s.group_anees[:, j], "band_low": b[0],
                                 "band_high": b[1]}))
    return out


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
    from mcstudy.studies.montecarlo import summary_dict

    parameters = _parameters_frame(summary_dict(result))
    grid, nees_rows, seed_frames, by_seed = [], [], [], []
    t = result.times_s
    for name, s in result.estimators.items():
        grid += _timegrid_frame(name, s, t)
        nees_rows += _nees_frames(name, s, t)
        sf = pd.DataFrame({"estimator": name, "seed": np.arange(s.n_seeds),
                           "nees_final": s.nees_final, "iterations": s.iterations,
                           "converged": s.converged, "finite": s.finite})
        for j, g in enumerate(LAYOUT.groups):
            sf[f"nees_{g}"] = s.group_nees_final[:, j]
        seed_frames.append(sf)
        wide = pd.DataFrame(s.nees_grid, columns=[f"t_{x:g}s" for x in t])
        wide.insert(0, "seed", np.arange(s.n_seeds))
        wide.insert(0, "estimator", name)
        by_seed.append(wide)
    nees_t = pd.concat(nees_rows, ignore_index=True)
    nees_t["inside_band"] = (nees_t["anees"] >= nees_t["band_low"]) & (
        nees_t["anees"] <= nees_t["band_high"])
    return {"parameters": parameters, "timegrid": pd.concat(grid, ignore_index=True),
            "nees": nees_t, "seeds": pd.concat(seed_frames, ignore_index=True),
            "nees_by_seed": pd.concat(by_seed, ignore_index=True)}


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
    return pd.concat([pd.DataFrame({
        "estimator": name, "rank": np.arange(len(f["ecdf"]["error_km"])),
        "error_km": f["ecdf"]["error_km"], "ecdf": f["ecdf"]["probability"]})
        for name, f in flight.items()], ignore_index=True)


def program_path_frame(program, points=1500):
    """Tilt and the gravity direction in platform (model-frame) axes over the program.

    Returns
    -------
    pandas.DataFrame
        ``time_s, time_h, segment, tilt_deg, gravity_1, gravity_2, gravity_3`` (the unit
        vector of gravity, pointing down, in platform axes ``y``: ``-L e3``).
    """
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
    from mcstudy.model.program import model_attitude, tilt_rad
    b = program.boundaries_s
    end_tilt = np.round(np.degrees(tilt_rad(model_attitude(program, b[1:]))), 6)
    rates = program.rates / units.DEG_PER_H
    return pd.DataFrame({"segment": np.arange(1, len(program.segments) + 1),
                         "rate_x_deg_per_h": rates[:, 0], "rate_y_deg_per_h": rates[:, 1],
                         "rate_z_deg_per_h": rates[:, 2], "start_h": b[:-1] / units.HOUR,
                         "duration_h": np.diff(b) / units.HOUR, "end_tilt_deg": end_tilt})
