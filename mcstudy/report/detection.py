"""The report's section "Detection power of the residual verdict": for each unmodeled
source of the ``[truth]`` section, at the level that costs half the flight payoff, the
fraction of simulated records whose residual verdict (``mcstudy estimate``: no truth
known, innovations only) rejects the model; the data come from
:func:`mcstudy.studies.detection.detection_power` through the pipeline's ``detection``
step (``[report] detection_records``)."""

from mcstudy.report.html import _p, _ul


def detection_parts(ctx):
    """The section's parts (``ctx.steps["detection"]`` from the pipeline)."""
    page, d = ctx.page, ctx.steps["detection"]
    doc, table = d.doc, d.frames["detection"]
    ctrl = table[table["source"] == "none"]
    fa = ""
    if len(ctrl):
        c = ctrl.iloc[0]
        fa = (f" Without any mismatch {int(c['rejected'])} of {int(c['records'])} records are "
              f"rejected ({100 * c['rate']:.0f}%, 95% interval {100 * c['rate_ci_low']:.0f}-"
              f"{100 * c['rate_ci_high']:.0f}%; the verdict's family-wise false-alarm rate is "
              f"at most {doc['family_false_alarm_rate']:g}).")
    src = ("the robustness section's tolerance run" if doc.get("limits_from") == "robustness"
           else "the suboptimal-filter covariance analysis (mcstudy tolerance)")
    parts = [
        _p("Would the engineer at the stand notice? Each source of the [truth] section is "
           "switched on alone at its payoff limit (from " + src + ": the level at which the "
           f"calibrated flight's RMS position error is {doc['payoff_factor']:g} times its "
           "mismatch-free value, so calibration's improvement factor is halved), "
           f"{doc['records_per_level']} records (seeds 0-{doc['records_per_level'] - 1}, the "
           f"same for every source) are simulated at {doc['rate_hz']:g} Hz and each is "
           f"estimated with the {doc['estimator']} estimator of the scenario's filter model; "
           "a record is detected when the residual verdict (NIS overall and per window, "
           "Ljung-Box whiteness, noise level, Allan deviation) rejects it. Rates carry their "
           "Clopper-Pearson 95% interval." + fa),
        _ul(s[0].upper() + s[1:] + "." for s in doc["sentences"]),
        page.table("detection", table, "Detection power per source at its payoff limit: "
                                       "records rejected by the residual verdict, with the "
                                       "95% interval (source 'none': the false-alarm control)",
                   digits=3),
        page.figure("detection", "Fraction of records rejected per source at its payoff "
                                 "limit, with 95% intervals; dotted: the mismatch-free "
                                 "false-alarm rate."),
    ]
    return parts
