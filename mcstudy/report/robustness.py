"""The report's section "Robustness to unmodeled instrument errors": the tolerance table,
the optimism of the sigmas per parameter at a stated level, the flight payoff against
level per source, and ignore / consider / estimate side by side; the data come from
:func:`mcstudy.studies.robustness.robustness_study`."""

from mcstudy.report.html import _p, _ul, note


def robustness_parts(ctx):
    """The section's parts (``ctx.steps["robustness"]`` from the pipeline)."""
    page, rb = ctx.page, ctx.steps["robustness"]
    doc, fr = rb.doc, rb.frames
    lo, hi = doc["anees_band"]
    est = doc["consistent_estimator"]
    parts = [
        _p("How reliable is the calibration when the instrument is not the filter's model? "
           "Each source of the [truth] section is switched on alone (its shape parameters "
           "from the scenario or the defaults) and its level raised until (a) the expected "
           f"ANEES of {est}, trace(P_filter^-1 P_true) from the suboptimal-filter covariance "
           f"analysis, leaves the 95% band [{lo:.2f}, {hi:.2f}] of {doc['seeds']} seeds "
           "(consistency limit: the level a Monte Carlo of that size starts to detect), and "
           f"(b) the calibrated flight RMS at the end exceeds {doc['payoff_factor']:g} times "
           f"its mismatch-free {doc['mismatch_free_flight_rms_km']:.3g} km (payoff limit). "
           + ("" if doc.get("detail") == "limits" else
              "The same payoff limits are given for a filter that considers the source "
              "(Schmidt-Kalman) and one that estimates it (augmented states); those filters' "
              "sigmas are honest at every level. ")
           + "'none found' / empty: no limit within eight decades (ignore) or four "
             "(consider, estimate) of the search start."),
        _ul(doc["sentences"]),
        *_precision(doc, fr["tolerance"]),
        page.table("robustness_tolerance", fr["tolerance"],
                   "Tolerance per source: consistency limit (with the level as a fraction of "
                   "the prior of the constant it resembles, see mcstudy.studies.robustness), "
                   "payoff limits when ignored, considered and estimated, and the Monte Carlo "
                   "run at the consistency limit (ANEES against the predicted one, 99.9% "
                   "interval)", digits=3),
    ]
    if doc.get("detail") == "limits":
        parts.append(note(
            "The considered and estimated filters' limits, the payoff curves, ignore / "
            "consider / estimate side by side and the optimism per parameter are left out "
            "([report] robustness_detail = \"limits\"; \"full\" computes them: about 60 CPU "
            "seconds more of covariance analysis for the paper's 3-h program)."))
        return parts
    parts += [
        page.figure("robustness_payoff", "Calibrated flight RMS against the level of each "
                                         "source, for the filter that ignores, considers "
                                         "and estimates it."),
        page.table("robustness_roles", fr["roles"],
                   "Ignore / consider / estimate side by side at each source's payoff limit "
                   "(of the ignoring filter): expected ANEES, largest optimism, flight RMS",
                   digits=3),
        page.figure("robustness_optimism", "Optimism (true sd / claimed sd) per parameter "
                                           "of the ignoring filter at each source's payoff "
                                           "limit."),
    ]
    page.tables["robustness_optimism"] = fr["optimism"]
    page.tables["robustness_payoff_curves"] = fr["payoff_curves"]
    return parts


def _precision(doc, table):
    """What the Monte Carlo confirmation can tell, stated (one paragraph)."""
    runs = [s["confirmed_by_montecarlo"] for s in doc["sources"]
            if s.get("confirmed_by_montecarlo")]
    if not runs:
        return [_p("The limits come from the suboptimal-filter covariance analysis alone: no "
                   "Monte Carlo run confirms them ([report] robustness_seeds = 0).")]
    n = runs[0]["seeds"]
    ok = sum(bool(m["agrees"]) for m in runs)
    rel = max((m["interval_999"][1] - m["interval_999"][0]) / 2 / m["predicted_anees"]
              for m in runs)
    return [_p(f"Each consistency limit is confirmed by a Monte Carlo run of {n} seeds at the "
               f"limit: {ok} of {len(runs)} runs give an ANEES inside the 99.9% interval of "
               f"the predicted one, an interval of at most +-{100 * rel:.0f}% at {n} seeds; so "
               "the runs check the covariance analysis' prediction to that precision, not the "
               f"limit itself (the level at which a {doc['seeds']}-seed Monte Carlo starts to "
               "see the source in the ANEES, from the covariance analysis).")]
