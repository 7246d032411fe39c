"""The report's tables: frames built from a study's steps for the HTML page (each also
written as ``tables/<name>.csv``)."""

import numpy as np
import pandas as pd

from mcstudy import units
from mcstudy.model.errormodel import LAYOUT


def noise_mgal(scenario):
    """The accelerometer white noise, mGal/sqrt(Hz)."""
    return scenario.sensors.accel_noise_m_per_s2_per_rthz / units.MGAL_PER_RTHZ


def sweep_points(steps):
    """The sweep's tidy table and its axes (name to values)."""
    sw = steps["sweep"]
    return sw.frames["sweep"], dict(sw.result.axes)


def facts_frame(scenario, steps):
    """Key facts of the scenario (item, value)."""
    cov = steps["covariance"].result
    seg = steps["covariance"].frames["segments"]
    mc = scenario.montecarlo
    fl = steps["flight"].result
    rows = [("scenario", scenario.name), ("description", scenario.description or "-"),
            ("scenario file", scenario.source or "-"),
            ("latitude [deg]", f"{np.degrees(scenario.site.latitude_rad):g}"),
            ("gravity [m/s^2]", f"{scenario.site.gravity_m_per_s2:.6g}"),
            ("Earth rate [rad/s]", f"{scenario.site.earth_rate_rad_per_s:.7g}"),
            ("accelerometer noise [mGal/sqrt(Hz)]", f"{noise_mgal(scenario):g}"),
            ("filter step [s]", f"{scenario.sensors.step_s:g}"),
            ("program", (f"{len(seg)} segments, {cov.duration_s / units.HOUR:g} h, "
                         f"{cov.steps} steps")),
            ("maximum tilt [deg]", f"{cov.max_tilt_deg:.2f}"),
            ("tilt at the end [deg]", f"{seg['end_tilt_deg'].iloc[-1]:.2f}"),
            ("calibration scheme", getattr(getattr(scenario, "calibration", None), "scheme",
                                           "open-loop")),
            ("Monte Carlo", f"{mc.seeds} seeds, master seed {mc.master_seed}, {mc.truth} "
                            f"truth, estimators {', '.join(mc.estimators)}"),
            ("flight", f"{fl.duration_h:g} h snake, settings from {fl.config_source}")]
    return pd.DataFrame(rows, columns=["item", "value"])


def observability_table(obs):
    """Per parameter: the three views, their verdicts and the noise sensitivity."""
    rows = []
    sens = obs.noise_sensitivity
    for i, p in enumerate(obs.parameters):
        ci = p.mc_ratio_ci or [None, None]
        row = {"label": p.label, "unit": LAYOUT.units[i], "ratio_cov": p.ratio,
               "verdict_cov": p.verdict, "verdict_info": p.verdict_information,
               "ratio_mc": p.mc_ratio, "ratio_mc_ci_low": ci[0], "ratio_mc_ci_high": ci[1],
               "verdict_mc": p.verdict_montecarlo, "views_agree": p.views_agree,
               "t_half_prior_h": None if p.below_half_prior_s is None
               else p.below_half_prior_s / units.HOUR,
               "t_tenth_prior_h": None if p.below_tenth_prior_s is None
               else p.below_tenth_prior_s / units.HOUR}
        for f, v in sens.items():
            row[f"verdict_noise_{f}"] = v.verdicts[i]
        rows.append(row)
    return pd.DataFrame(rows)


def consistency_tables(steps):
    """ANEES verdicts, per-group NEES, and per-parameter error-to-sigma ratios."""
    mc = steps["montecarlo"].doc
    post = dict(zip(steps["covariance"].frames["parameters"]["label"],
                    steps["covariance"].frames["parameters"]["posterior_sd"]))
    anees, groups, params = [], {}, {}
    for n, e in mc["estimators"].items():
        anees.append({"estimator": n, "seeds": mc["seeds"], "anees": e["anees"],
                      "band_low": e["anees_band"][0], "band_high": e["anees_band"][1],
                      "consistent": e["consistent"], "expected_consistent":
                      e["expected_consistent"], "diverged_seeds": e["diverged"],
                      "mean_iterations": e["mean_iterations"]})
        for g, v in e["groups"].items():
            sl = LAYOUT.group_slices[g]
            row = groups.setdefault(g, {"group": g, "dof": sl.stop - sl.start,
                                        "band_low": v["anees_band"][0],
                                        "band_high": v["anees_band"][1]})
            row[f"{n}_anees"] = v["anees"]
            row[f"{n}_consistent"] = v["consistent"]
        for p in e["parameters"]:
            row = params.setdefault(p["label"], {"label": p["label"], "unit": p["unit"]})
            row[f"{n}_rms_over_sd"] = p["rms_over_sd"]
            row[f"{n}_rms_over_sd_ci_low"] = p["rms_over_sd_ci"][0]
            row[f"{n}_rms_over_sd_ci_high"] = p["rms_over_sd_ci"][1]
            row[f"{n}_mean_sd_over_covariance_sd"] = p["mean_sd"] / post[p["label"]]
    for row, e in zip(anees, mc["estimators"].values()):     # issue 14: appended columns
        row.update(effect_columns(e))
        j = e.get("joint") or {}
        row.update({"joint_consistent": j.get("consistent"), "joint_method": j.get("method"),
                    "joint_false_alarm": j.get("false_alarm")})
    for n, e in mc["estimators"].items():
        for g, v in e["groups"].items():
            groups[g].update({f"{n}_{k}": x for k, x in effect_columns(v).items()})
    return (pd.DataFrame(anees), pd.DataFrame(list(groups.values())),
            pd.DataFrame(list(params.values())))


def effect_columns(v):
    """The effect size and the stated rates of one ANEES verdict (an estimator's or a
    group's document of :func:`mcstudy.studies.montecarlo.summary_dict`), as table
    columns: the NEES inflation factor (ANEES / dof) with its 95% interval, the
    equivalence verdict against its margin (TOST), and the 95% band's false-alarm rate
    and power against a NEES inflation of 0.9 and 1.1 (missing fields: None)."""
    ci = v.get("inflation_ci") or [None, None]
    eq = v.get("equivalence") or {}
    margin = eq.get("margin") or [None, None]
    power = v.get("power") or {}
    return {"inflation": v.get("inflation"), "inflation_ci_low": ci[0],
            "inflation_ci_high": ci[1], "equivalent": v.get("equivalent"),
            "equivalence_margin_low": margin[0], "equivalence_margin_high": margin[1],
            "equivalence_false_alarm": eq.get("false_alarm"),
            "band_false_alarm": v.get("false_alarm"),
            "band_power_inflation_0.9": power.get("inflation_0.9"),
            "band_power_inflation_1.1": power.get("inflation_1.1")}


def effect_frame(steps):
    """The consistency section's leading table: per estimator, overall and per group,
    the NEES inflation factor with its 95% interval and the equivalence verdict, then the
    band verdict with its false-alarm rate and power."""
    mc = steps["montecarlo"].doc
    rows = []
    for n, e in mc["estimators"].items():
        for scope, v in [("overall", e)] + list(e["groups"].items()):
            c = effect_columns(v)
            rows.append({"estimator": n, "scope": scope, "dof": v.get("dof"),
                         "inflation": c["inflation"], "inflation_ci_low": c["inflation_ci_low"],
                         "inflation_ci_high": c["inflation_ci_high"],
                         "equivalent": c["equivalent"],
                         "margin_low": c["equivalence_margin_low"],
                         "margin_high": c["equivalence_margin_high"],
                         "anees": v["anees"], "band_low": v["anees_band"][0],
                         "band_high": v["anees_band"][1], "in_band": v["consistent"],
                         "band_false_alarm": c["band_false_alarm"],
                         "band_power_inflation_0.9": c["band_power_inflation_0.9"],
                         "band_power_inflation_1.1": c["band_power_inflation_1.1"]})
    return pd.DataFrame(rows)


def flight_tables(steps):
    """Flight cases, assumption variants, budget, end-to-end figures."""
    from mcstudy.studies.flight import CASES, PAPER_FIGURES_KM
    fl = steps["flight"].result
    a = fl.assumptions
    cases = pd.DataFrame([
        {"case": c, "take_off_attitude": a.attitude(c), "platform_azimuth": a.platform_azimuth,
         "rms_position_end_km": fl.rms_position_km.case(c), "paper_1h_km": PAPER_FIGURES_KM[c]}
        for c in CASES])
    groups = list(dict.fromkeys(list(fl.budget_km.uncalibrated) + list(fl.budget_km.calibrated)))
    budget = pd.DataFrame([{"source": g, **{f"{c}_km": fl.budget_km.case(c).get(g)
                                            for c in CASES}}
                           for g in groups])
    mc = steps["montecarlo"].doc
    e2e = []
    for n, e in mc["estimators"].items():
        f = e["flight"]
        e2e.append({"estimator": n, "seeds": mc["seeds"], "rms_position_km":
                    f["rms_position_km"], "rms_ci_low_km": f["rms_position_ci_km"][0],
                    "rms_ci_high_km": f["rms_position_ci_km"][1],
                    "predicted_km": f["predicted_km"],
                    "prediction_inside_ci": f["prediction_inside_ci"],
                    "median_km": f["percentiles_km"]["50"], "p95_km": f["percentiles_km"]["95"],
                    "threshold_km": f["reliability"]["threshold_km"],
                    "reliability": f["reliability"]["fraction"],
                    "reliability_ci_low": f["reliability"]["ci"][0],
                    "reliability_ci_high": f["reliability"]["ci"][1]})
    return cases, budget, pd.DataFrame(e2e)


def sweep_points_frame(steps):
    """One row per sweep point: axes, tilt, flight figures, the three weakest ratios."""
    frame, axes = sweep_points(steps)
    names = list(axes)
    rows = []
    for _, sub in frame.groupby(names, sort=False):
        r = sub.set_index("label")["ratio"].sort_values(ascending=False)
        first = sub.iloc[0]
        rows.append({**{n: first[n] for n in names},
                     "max_tilt_deg": round(float(first["max_tilt_deg"]), 6),
                     "end_tilt_deg": round(float(first["end_tilt_deg"]), 6),
                     "slewed_to_level": first["slewed_to_level"],
                     "flight_uncalibrated_km": first["flight_uncalibrated_km"],
                     "flight_calibrated_km": first["flight_calibrated_km"],
                     "weakest_ratios": ", ".join(f"{k} {v:.2f}" for k, v in r.iloc[:3].items())})
    return pd.DataFrame(rows)


def closed_loop_frame(figures):
    """One row per scheme and prior case: residual and ANEES of each estimator
    (``figures``: :class:`mcstudy.studies.schemes.SchemesFigures`)."""
    rows = []
    for scheme, d in figures.schemes.items():
        for case, res, an in (("paper priors", d.residual_rms_mgal, d.anees),
                              ("small initial tilts", d.small_tilts.residual_rms_mgal,
                               d.small_tilts.anees)):
            row = {"scheme": scheme, "priors": case, "residual_rms_mgal": res}
            for name, a in an.items():
                row[f"{name}_anees"] = a.anees
                row[f"{name}_consistent"] = a.consistent
            row["band_low"], row["band_high"] = next(iter(an.values())).anees_band
            rows.append(row)
    return pd.DataFrame(rows)




def weak_directions_frame(obs):
    """The information matrix's weak directions (``ratio, exact_null, combination``)."""
    return pd.DataFrame(
        [{"ratio": d.ratio, "exact_null": d.exact_null,
          "combination_of_prior_normalized_parameters": d.combination}
         for d in obs.weak_directions],
        columns=["ratio", "exact_null", "combination_of_prior_normalized_parameters"])


def earth_rate_off_frame(obs):
    """The exact null directions with Earth rate off."""
    return pd.DataFrame({"exact_null_direction": [
        d.combination for d in obs.earth_rate_off.exact_null_directions]})


def observability_budget_frame(obs):
    """Per parameter, the share of its posterior variance from each group's prior and
    from the noise [1]."""
    return pd.DataFrame([{"label": p.label, **{f"share_{k}": v for k, v in
                                               p.budget.items()}}
                         for p in obs.parameters])


def sweep_ratios_frame(steps):
    """Posterior/prior sigma, one row per parameter, one column per sweep point."""
    frame, axes = sweep_points(steps)
    names = list(axes)
    wide = frame.assign(point=frame[names].astype(str).agg(", ".join, axis=1)).pivot_table(
        index="label", columns="point", values="ratio", sort=False).reindex(list(LAYOUT.labels))
    return wide.reset_index()
