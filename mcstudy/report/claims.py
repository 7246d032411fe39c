"""The paper's claims against ours: each claim quotes the paper, gives what the study
computed, the assumptions our figure rests on, a verdict and our measured explanation
(every number from the study's steps), and the report's headline findings."""

import numpy as np
import pandas as pd

from mcstudy.model.errormodel import LAYOUT
from mcstudy.report.tables import noise_mgal, sweep_points

#: The paper's own statements, quoted (its figures:
#: :data:`mcstudy.studies.flight.PAPER_FIGURES_KM`).
PAPER_CLAIMS = {
    "estimated": "all parameters are estimated except the accelerometer zero offsets",
    "tilt": "smaller tilts degrade observability",
    "segments": "fewer rotations degrade observability",
}
CHANGE = 1.1   #: a ratio counts as changed when it moves by more than this factor


def labels_text(labels):
    """Labels in state order, a whole group written as ``all of <group> (n)``."""
    labels = set(labels)
    if not labels:
        return "none"
    parts = []
    for g in LAYOUT.groups:
        members = [lbl for lbl in LAYOUT.labels if LAYOUT.group_of(lbl) == g]
        chosen = [lbl for lbl in members if lbl in labels]
        if len(chosen) == len(members) and len(members) > 1:
            parts.append(f"all of {g} ({len(members)})")
        else:
            parts += chosen
    return ", ".join(parts)


def _claim(topic, paper, ours, assumptions, verdict, explanation):
    return {"topic": topic, "paper": paper, "mcstudy": ours, "assumptions": assumptions,
            "verdict": verdict, "explanation": explanation}


def claim_estimated(scenario, steps):
    """Which parameters are estimated: the paper's sentence against our verdicts."""
    from mcstudy.studies.observability import VERDICTS
    obs = steps["observability"].result
    params = obs.parameters
    ratio = {p.label: p.ratio for p in params}
    by = {v: [p.label for p in params if p.verdict == v] for v in VERDICTS}
    ranked = sorted(ratio, key=ratio.get, reverse=True)
    offsets = {"df_1", "df_2"}
    least = set(ranked[:2]) == offsets
    if set(by["not estimated"]) == offsets and not by["partly"]:
        verdict = "agrees"
    elif least or offsets <= set(by["not estimated"]):
        verdict = "partly agrees"
    else:
        verdict = "differs"
    thr = obs.rules.thresholds
    ours = (f"estimated: {labels_text(by['estimated'])}; partly: {labels_text(by['partly'])}; "
            f"not estimated: {labels_text(by['not estimated'])}")
    nxt = ", ".join(f"{lbl} {ratio[lbl]:.2f}" for lbl in ranked[2:5] if lbl not in offsets)
    expl = [f"The zero offsets {'are' if least else 'are not'} the least estimated "
            f"(posterior/prior sigma df_1 {ratio['df_1']:.2f}, df_2 {ratio['df_2']:.2f}; "
            f"next: {nxt})."]
    if by["partly"]:
        expl.append(f"By posterior/prior sigma, {labels_text(by['partly'])} are only partly "
                    f"estimated at {noise_mgal(scenario):g} mGal/sqrt(Hz).")
    expl.append("The paper gives no noise level and no threshold for 'estimated'.")
    low = obs.noise_sensitivity.get("0.1x")
    if low:
        lv = dict(zip(LAYOUT.labels, low.verdicts))
        expl.append(f"At 0.1x the noise the verdicts change for {labels_text(low.changed)}: "
                    "not estimated "
                    f"{labels_text([k for k, v in lv.items() if v == 'not estimated'])}, partly "
                    f"{labels_text([k for k, v in lv.items() if v == 'partly'])}.")
    agree = [p.label for p in params if p.views_agree]
    views = "covariance, information" + (f" and Monte Carlo ({obs.mc_estimator}, "
                                          f"{obs.mc_seeds} seeds)" if obs.mc_estimator
                                          else "")
    expl.append(f"The {views} views agree for {len(agree)} of {LAYOUT.n} parameters"
                + (f" (not for {labels_text(set(LAYOUT.labels) - set(agree))})."
                   if len(agree) < LAYOUT.n else "."))
    assumptions = (f"accelerometer noise {noise_mgal(scenario):g} mGal/sqrt(Hz) (not in the "
                   f"paper); 'estimated' below {thr[0]:g}, 'not estimated' from {thr[1]:g} of "
                   "the prior sigma; the prior units as we read them (README)")
    return _claim("Which parameters are estimated", PAPER_CLAIMS["estimated"], ours,
                  assumptions, verdict, " ".join(expl))


def _ratios_at(frame, **where):
    sub = frame
    for k, v in where.items():
        sub = sub[np.isclose(sub[k].astype(float), float(v))]
    return sub.set_index("label")["ratio"].reindex(list(LAYOUT.labels)), sub


def _reference_tilt(steps, tilts):
    """The grid tilt closest to the scenario's own maximum tilt."""
    own = steps["covariance"].result.max_tilt_deg
    return min(tilts, key=lambda t: abs(t - own))


def _changes(labels, before, after, k=3):
    order = sorted(labels, key=lambda lbl: -abs(np.log(after[lbl] / before[lbl])))[:k]
    return ", ".join(f"{lbl} {before[lbl]:.2g} -> {after[lbl]:.2g}" for lbl in order)


def _not_checked(topic, paper, why):
    return _claim(topic, paper, f"not computed: {why}", "-", "not checked", "-")


def _flight_km(sub):
    return float(sub["flight_calibrated_km"].iloc[0])


def claim_tilt(scenario, steps):
    """Effect of tilt on observability and on the flight payoff (from the sweep)."""
    topic, paper = "Effect of tilt", PAPER_CLAIMS["tilt"]
    if "sweep" not in steps or "tilt_deg" not in steps["sweep"].result.axes:
        return _not_checked(topic, paper, "no tilt sweep for this program")
    frame, axes = sweep_points(steps)
    where = {"segments": max(axes["segments"])} if "segments" in axes else {}
    tilts = sorted(float(t) for t in axes["tilt_deg"])
    if len(tilts) < 2:
        return _not_checked(topic, paper, "the tilt sweep has a single tilt")
    small = tilts[0]
    ref = _reference_tilt(steps, tilts)
    ref = tilts[-1] if ref == small else ref
    r_ref, s_ref = _ratios_at(frame, tilt_deg=ref, **where)
    r_small, s_small = _ratios_at(frame, tilt_deg=small, **where)
    worse = [lbl for lbl in LAYOUT.labels if r_small[lbl] > CHANGE * r_ref[lbl]]
    better = [lbl for lbl in LAYOUT.labels if r_small[lbl] < r_ref[lbl] / CHANGE]
    f_ref, f_small = _flight_km(s_ref), _flight_km(s_small)
    segs = f"{where['segments']} segments" if where else "the full program"
    ours = (f"At {small:g} deg instead of {ref:g} deg ({segs}): {len(worse)} of {LAYOUT.n} "
            f"parameters estimated worse ({_changes(worse, r_ref, r_small) or 'none'}), "
            f"{len(better)} better ({_changes(better, r_ref, r_small) or 'none'}); calibrated "
            f"flight RMS {f_ref:.3g} km -> {f_small:.3g} km.")
    obs_worse, flight_worse = len(worse) > len(better), f_small > CHANGE * f_ref
    flight_better = f_small < f_ref / CHANGE
    verdict = ("confirmed" if obs_worse and not flight_better else
               "confirmed for observability, not for the flight payoff" if obs_worse else
               "confirmed for the flight payoff only" if flight_worse else "not confirmed")
    budget = steps["flight"].result.budget_km.calibrated
    top = sorted(budget, key=budget.get, reverse=True)[:2]
    limits = " and ".join(f"{g} ({budget[g]:.3g} km alone)" for g in top)
    expl = [f"What limits the calibrated flight is {limits} (flight budget)."]
    for g in top:
        grp = "beta" if g == "attitude" else g
        if grp in LAYOUT.groups:
            members = [lbl for lbl in LAYOUT.labels if LAYOUT.group_of(lbl) == grp]
            lbl = max(members, key=lambda m: r_ref[m])
            word = "better" if r_small[lbl] < r_ref[lbl] else "worse"
            expl.append(f"At {small:g} deg the weakest of {grp}, {lbl}, is estimated {word}: "
                        f"{r_ref[lbl]:.3f} -> {r_small[lbl]:.3f}.")
    if obs_worse and flight_better:
        expl.append("So the tilt buys observability of the parameters that need it, but the "
                    "flight payoff improves with less tilt: in our reading the tilting motion, "
                    "through Gamma W_y, adds drift-like errors that the filter must separate.")
    assumptions = ("the rates of the tilting segments scaled together to reach each maximum "
                   "tilt, durations and the azimuth rate kept; flight as in the Flight section")
    return _claim(topic, paper, ours, assumptions, verdict, " ".join(expl))


def claim_segments(scenario, steps):
    """Effect of the number of segments (rotations), from the sweep."""
    topic, paper = "Effect of segment count", PAPER_CLAIMS["segments"]
    if "sweep" not in steps or "segments" not in steps["sweep"].result.axes:
        return _not_checked(topic, paper, "no segment sweep for this program")
    frame, axes = sweep_points(steps)
    counts = sorted(int(c) for c in axes["segments"])
    if len(counts) < 2:
        return _not_checked(topic, paper, "the segment sweep has a single count")
    where = {}
    if "tilt_deg" in axes:
        where["tilt_deg"] = _reference_tilt(steps, [float(t) for t in axes["tilt_deg"]])
    thr = steps["observability"].result.rules.thresholds[1]
    parts, gm, fl = [], {}, {}
    for c in counts:
        r, sub = _ratios_at(frame, segments=c, **where)
        gm[c] = float(np.exp(np.mean(np.log(r))))
        fl[c] = _flight_km(sub)
        slew = " (slewed to level)" if bool(sub["slewed_to_level"].iloc[0]) else ""
        parts.append(f"{c} segment{'s' if c > 1 else ''}{slew}: not estimated "
                     f"{labels_text(r.index[r >= thr])}, geometric-mean ratio {gm[c]:.3f}, "
                     f"calibrated flight RMS {fl[c]:.3g} km")
    few, full = counts[0], counts[-1]
    obs_worse = gm[few] > CHANGE * gm[full]
    flight_worse = fl[few] > CHANGE * fl[full]
    verdict = ("confirmed" if obs_worse and flight_worse else
               "confirmed for observability only" if obs_worse else
               "confirmed for the flight payoff only" if flight_worse else "not confirmed")
    at = f" at {where['tilt_deg']:g} deg maximum tilt" if where else ""
    ours = f"{'; '.join(parts)}{at}."
    expl = (f"With {few} segment{'s' if few > 1 else ''} the geometric mean of posterior/prior "
            f"sigma is {gm[few] / gm[full]:.2f} times that of {full}, and the calibrated "
            f"flight error {fl[few] / fl[full]:.2f} times.")
    assumptions = ("the first k segments, then a stationary hold for the rest of the duration "
                   "(same total); a program that does not end level is assumed slewed back to "
                   "level before the flight, the slew's own errors neglected")
    return _claim(topic, paper, ours, assumptions, verdict, expl)


def _variant(variants, case, assumption, setting):
    v = variants[(variants["case"] == case) & (variants["assumption"] == assumption)
                 & (variants["setting"] == setting)]
    return float(v["rms_position_km"].iloc[0]) if len(v) else float("nan")


def _duration_note(fl):
    h = fl.duration_h
    return "" if abs(h - 1.0) < 1e-9 else (f" This scenario flies {h:g} h, the paper's figure "
                                           "is for 1 h: compare with care.")


def claim_flight_uncalibrated(scenario, steps):
    """The uncalibrated flight RMS at the end (the paper: 30 km at 1 h)."""
    from mcstudy.config.scenario import ATTITUDES_UNCAL
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    fl = steps["flight"].result
    var = steps["flight"].frames["variants"]
    paper_km = PAPER_FIGURES_KM["uncalibrated"]
    ours_km = fl.rms_position_km.uncalibrated
    att = fl.assumptions.uncalibrated_attitude
    alts = {a: _variant(var, "uncalibrated", "take-off attitude", a) for a in ATTITUDES_UNCAL}
    closest = min(alts, key=lambda a: abs(np.log(alts[a] / paper_km)))
    ours = (f"{ours_km:.3g} km ({att} take-off, the scenario's setting); by take-off attitude: "
            + ", ".join(f"{a} {v:.3g} km" for a, v in alts.items()))
    verdict = "agrees" if abs(np.log(ours_km / paper_km)) < np.log(1.5) else "differs"
    budget = fl.budget_km.uncalibrated
    expl = (f"The uncalibrated figure depends on the take-off attitude, which the paper does "
            f"not state. Closest to the paper's {paper_km:g} km: '{closest}' "
            f"({alts[closest]:.3g} km). Budget of the {att} case, each group alone: "
            + ", ".join(f"{g} {v:.3g} km" for g, v in sorted(budget.items(),
                                                              key=lambda kv: -kv[1])) + "."
            + _duration_note(fl))
    assumptions = (f"{fl.duration_h:g}-h snake, local-level platform INS, horizontal "
                   f"channels; take-off attitude '{att}'; platform azimuth "
                   f"{fl.assumptions.platform_azimuth}")
    return _claim("Flight RMS, uncalibrated", f"{paper_km:g} km at 1 h", ours, assumptions,
                  verdict, expl)


def claim_flight_calibrated(scenario, steps):
    """The calibrated flight RMS at the end (the paper: at most 1.2 km at 1 h)."""
    from mcstudy.config.scenario import ATTITUDES_CAL
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    fl = steps["flight"].result
    var = steps["flight"].frames["variants"]
    mc = steps["montecarlo"].doc
    paper_km = PAPER_FIGURES_KM["calibrated"]
    cal = fl.rms_position_km.calibrated
    a = fl.assumptions
    e2e = []
    for est, e in mc["estimators"].items():
        f = e["flight"]
        lo, hi = f["rms_position_ci_km"]
        r = f["reliability"]
        e2e.append(f"{est} {f['rms_position_km']:.3g} km (95% {lo:.3g}-{hi:.3g} km), "
                   f"{100 * r['fraction']:.1f}% of seeds under {r['threshold_km']:g} km")
    alts = [f"{s} take-off {_variant(var, 'calibrated', 'take-off attitude', s):.3g} km"
            for s in ATTITUDES_CAL if s != a.calibrated_attitude]
    alts += [f"platform {s} {_variant(var, 'calibrated', 'platform azimuth', s):.3g} km"
             for s in var.loc[var["assumption"] == "platform azimuth", "setting"].unique()
             if s != a.platform_azimuth]
    ours = (f"{cal:.3g} km (covariance, {a.calibrated_attitude} take-off, platform "
            f"{a.platform_azimuth}); end to end over {mc['seeds']} seeds: "
            + "; ".join(e2e) + (f"; other assumptions: {', '.join(alts)}" if alts else ""))
    trusted = [n for n, e in mc["estimators"].items()
               if e["expected_consistent"] and e["consistent"]]
    inside = cal <= paper_km and all(
        mc["estimators"][n]["flight"]["rms_position_ci_km"][1] <= paper_km for n in trusted)
    verdict = "agrees (within the paper's bound)" if inside else "differs"
    expl = []
    for n, e in mc["estimators"].items():
        word = "consistent" if e["consistent"] else "inconsistent"
        f = e["flight"]
        inside_ci = "inside" if f["prediction_inside_ci"] else "outside"
        expl.append(f"{n} ({word}, ANEES {e['anees']:.4g}): its seeds fly to "
                    f"{f['rms_position_km']:.3g} km against the predicted "
                    f"{f['predicted_km']:.3g} km ({inside_ci} the 95% interval).")
    assumptions = (f"the calibration's full posterior (cross-covariances included) at take-off, "
                   f"attitude '{a.calibrated_attitude}', platform azimuth "
                   f"{a.platform_azimuth}" + ("; the program does not end level, so the "
                                              "platform is slewed back to level" if
                                              a.slewed_to_level else ""))
    return _claim("Flight RMS, calibrated", f"at most {paper_km:g} km at 1 h", ours,
                  assumptions, verdict, " ".join(expl) + _duration_note(fl))


def claims_frame(scenario, steps):
    """The paper's claims against ours, one row per claim."""
    return pd.DataFrame([f(scenario, steps) for f in (
        claim_estimated, claim_tilt, claim_segments, claim_flight_uncalibrated,
        claim_flight_calibrated)])


def divergence_text(e):
    """``N seeds counted as diverged (causes)`` for an estimator's summary, or ''."""
    if not e["diverged"]:
        return ""
    d = e.get("divergence")
    if not d:
        return f"{e['diverged']} seeds counted as diverged"
    causes = [f"{d['non_finite']} non-finite", f"{d['not_converged']} not converged",
              f"{d['nees_beyond_limit']} with a final NEES beyond {d['nees_limit']:.4g}"]
    return f"{e['diverged']} seeds counted as diverged ({', '.join(causes)})"


def consistency_headlines(ctx):
    """The summary's sentence per estimator: its effect size and band verdict."""
    mc = ctx.steps["montecarlo"].doc
    out = []
    for n, e in mc["estimators"].items():
        lo, hi = e["anees_band"]
        lead = ""
        if "inflation" in e:                              # the effect size first
            c_lo, c_hi = e["inflation_ci"]
            lead = (f"NEES inflation {e['inflation']:.3g} (95% interval {c_lo:.3g}-{c_hi:.3g}; "
                    f"sigmas right within 5%: {'shown' if e['equivalent'] else 'not shown'}); "
                    "band verdict: ")
        out.append(f"Consistency: the {n} estimator: {lead}"
                   f"{'consistent' if e['consistent'] else 'INCONSISTENT'} over {mc['seeds']} "
                   f"seeds (ANEES {e['anees']:.4g} against the 95% band [{lo:.2f}, {hi:.2f}])"
                   + (f"; {divergence_text(e)}." if e["diverged"] else "."))
    return out


def observability_headlines(ctx):
    """The summary's sentence on how many parameters are estimated."""
    from mcstudy.studies.observability import VERDICTS
    obs = ctx.steps["observability"].result.parameters
    by = {v: [p.label for p in obs if p.verdict == v] for v in VERDICTS}
    return [(f"Observability: {len(by['estimated'])} of {LAYOUT.n} parameters estimated, "
             f"{len(by['partly'])} partly, {len(by['not estimated'])} not estimated "
             f"({labels_text(by['not estimated'])}).")]


def flight_headlines(ctx):
    """The summary's sentence on the flight payoff, covariance and end to end."""
    mc = ctx.steps["montecarlo"].doc
    fl = ctx.steps["flight"].result
    best = min(mc["estimators"].items(), key=lambda kv: kv[1]["flight"]["rms_position_km"])
    return [(f"Flight: calibration cuts the {fl.duration_h:g}-h RMS position error from "
             f"{fl.rms_position_km.uncalibrated:.3g} km to "
             f"{fl.rms_position_km.calibrated:.3g} km ({fl.improvement:.1f}x); end "
             f"to end the {best[0]} estimator's seeds fly to "
             f"{best[1]['flight']['rms_position_km']:.3g} km.")]


def claims_headlines(ctx):
    """The summary's sentence per claim on an effect (tilt, segment count): its verdict."""
    return [f"{row['topic']} (paper: \"{row['paper']}\"): {row['verdict']}."
            for _, row in ctx.claims.iterrows() if row["topic"].startswith("Effect")]
