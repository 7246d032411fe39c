"""The report's HTML page: sections of parts (paragraphs, lists, notes, tables, figures)
rendered through the Jinja2 templates in ``templates/`` (``report.html.j2``, the page;
``parts.html.j2``, its parts), self-contained (figures embedded as data URIs)."""

import base64
import html
import re
from functools import lru_cache
from pathlib import Path

import jinja2
import numpy as np
import pandas as pd
from markupsafe import Markup

from mcstudy import __version__
from mcstudy.report.claims import divergence_text
from mcstudy.report.tables import (
    closed_loop_frame,
    consistency_tables,
    earth_rate_off_frame,
    effect_frame,
    facts_frame,
    flight_tables,
    observability_budget_frame,
    observability_table,
    sweep_points_frame,
    sweep_ratios_frame,
    weak_directions_frame,
)

TEMPLATES = Path(__file__).resolve().with_name("templates")
CLOSED_LOOP_NOTE = "Closed-loop comparison left out of this report."


def _escape(value):
    """Every value not already HTML is escaped as :func:`html.escape` does."""
    return value if hasattr(value, "__html__") else Markup(html.escape(str(value), quote=True))


@lru_cache(maxsize=1)
def environment():
    """The Jinja2 environment of the report's templates (autoescaping, strict)."""
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                              finalize=_escape, keep_trailing_newline=True,
                              undefined=jinja2.StrictUndefined)


def _macros():
    return environment().get_template("parts.html.j2").module


def _p(text):
    return {"kind": "p", "text": text}


def _h3(text):
    return {"kind": "h3", "text": text}


def _ul(items):
    return {"kind": "ul", "items": list(items)}


def note(text):
    """A highlighted note part."""
    return {"kind": "note", "text": text}


def section(sid, title, parts):
    """A section of the page (its id, title and parts) as HTML."""
    return _macros().section(sid, title, parts)


def png_size(data):
    """Width and height of a PNG from its header, px."""
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


class HtmlPage:
    """Collects the tables (written as CSV too) and embeds the figures of a report.

    Parameters
    ----------
    figures : dict
        Figure name to PNG bytes.
    """

    def __init__(self, figures):
        self.figures = figures
        self.tables = {}

    def table(self, name, df, caption, digits=4, classes="data"):
        """A table part with a link to its CSV (``tables/<name>.csv``)."""
        self.tables[name] = df
        body = df.to_html(index=False, na_rep="-", escape=True, border=0, classes=classes,
                          float_format=lambda v: f"{v:.{digits}g}")
        body = re.sub(r'\s+border="\d+"', "", body)
        return {"kind": "table", "name": name, "caption": caption, "body": Markup(body)}

    def figure(self, name, caption):
        """An embedded figure part (data URI) with its caption, or a note when it is
        missing."""
        data = self.figures.get(name)
        if data is None:
            return note(f"Figure '{name}' is not available for this scenario.")
        w, h = png_size(data)
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        return {"kind": "figure", "name": name, "caption": caption, "uri": uri, "width": w,
                "height": h}


def html_document(scenario, sections, nav):
    """The HTML5 page around the rendered sections (``nav``: ``(id, label)`` pairs,
    :func:`mcstudy.report.sections.navigation`)."""
    return environment().get_template("report.html.j2").render(
        name=scenario.name, version=__version__, nav=nav, sections=sections)


def summary_parts(ctx):
    """The summary: the scenario, the headline findings (``ctx.headlines``), what was left
    out, the scenario and program tables and the program's figure."""
    page, scenario, steps = ctx.page, ctx.scenario, ctx.steps
    parts = [_p(f"{scenario.name}: {scenario.description}"),
             _h3("Headline findings"), _ul(ctx.headlines)]
    if ctx.notes:
        parts += [_h3("Left out"), _ul(ctx.notes)]
    parts += [page.table("scenario", facts_frame(scenario, steps), "The scenario"),
              page.table("program", steps["covariance"].frames["segments"],
                         "Program segments (rates of the model frame in its own axes)"),
              page.figure("program", "Platform tilt over time, and the gravity vector's "
                                     "direction and path in platform axes.")]
    return parts


def claims_parts(ctx):
    """The paper's claims against ours, one table row each."""
    return [_p("Each row quotes the paper, gives what this run computes, the assumptions "
               "our figure rests on, whether the two agree, and our measured explanation "
               "where they differ."),
            ctx.page.table("claims", ctx.claims, "The paper's claims against ours",
                           classes="data claims")]


def observability_parts(ctx):
    """The three views per parameter, the weak and null directions, the correlations and
    the variance budget."""
    page, obs = ctx.page, ctx.steps["observability"].result
    thr = obs.rules.thresholds
    mc = (f"the Monte Carlo RMS error over prior sigma of {obs.mc_estimator} "
          f"({obs.mc_seeds} seeds, 95% interval)" if obs.mc_estimator else
          "no Monte Carlo view (no estimator is expected to be consistent)")
    st = obs.stationary
    parts = [_p(f"Three views per parameter: the covariance (posterior/prior sigma), the "
                f"information matrix's eigen-directions, and {mc}. Verdicts: estimated below "
                f"{thr[0]:g}, partly from {thr[0]:g} to {thr[1]:g}, not estimated from "
                f"{thr[1]:g} (ratio: posterior/prior sigma; Monte Carlo: RMS error/prior sigma). "
                "'t_half_prior_h' and 't_tenth_prior_h' are when the filter sigma first falls "
                "under a half and a tenth of the prior; the last columns give the covariance "
                "verdict at other noise levels."),
             page.table("observability", observability_table(obs),
                        "Observability per parameter: three views, verdicts, time to half and "
                        "a tenth of the prior, noise sensitivity", digits=3),
             page.figure("ratio_bars", "Posterior/prior sigma per parameter (log scale, "
                                       "colour: group) with the Monte Carlo view."),
             page.figure("sigma_over_prior", "Filter sigma / prior sigma versus time, one "
                                             "panel per group; dashed: segment boundaries."),
             page.table("weak_directions", weak_directions_frame(obs),
                 f"Weak directions of the information matrix (posterior/prior sigma >= "
                 f"{obs.rules.weak_direction_ratio:g} along them)", digits=3),
             _p(f"Stationary platform (no motion): observability rank {st.rank} of "
                f"{st.n_states}. With Earth rate off (the structural case) the program has "
                f"{len(obs.earth_rate_off.exact_null_directions)} exact null directions:"),
             page.table("earth_rate_off_nulls", earth_rate_off_frame(obs),
                 "Exact null directions with Earth rate off"),
             page.figure("correlation", "Posterior correlation matrix at the end of the "
                                        "calibration."),
             page.table("strongest_correlations",
                        pd.DataFrame([c.to_dict() for c in obs.strongest_correlations]),
                        "Strongest posterior correlations", digits=3),
             page.table("observability_budget", observability_budget_frame(obs),
                 "Posterior variance budget: share from each group's prior and from the noise "
                 "[1]", digits=2)]
    return parts


def effect_sentence(name, e, seeds):
    """One estimator's consistency in words, leading with the effect size: the NEES
    inflation factor with its 95% interval, overall and per group, and the equivalence
    verdict against its margin; then the band verdict with its false-alarm rate and
    power, and the family-wise joint verdict."""
    eq = e["equivalence"]
    lo_m, hi_m = eq["margin"]
    lo, hi = e["inflation_ci"]
    groups = "; ".join(f"{g} {v['inflation']:.3g} ({v['inflation_ci'][0]:.3g}-"
                       f"{v['inflation_ci'][1]:.3g})" for g, v in e["groups"].items())
    pw = e["power"]
    j = e["joint"]
    bad = [g for g, v in e["groups"].items() if not v["consistent"]]
    return (f"{name}: NEES inflation {e['inflation']:.3g} (95% interval {lo:.3g}-{hi:.3g}); "
            f"sigmas right within 5% (inflation inside [{lo_m:g}, {hi_m:g}], TOST at "
            f"{eq['alpha']:g}): {'shown' if e['equivalent'] else 'not shown'}. Per group: "
            f"{groups}. Band verdict: ANEES {e['anees']:.4g} against the 95% band "
            f"[{e['anees_band'][0]:.2f}, {e['anees_band'][1]:.2f}] over {seeds} seeds: "
            f"{'consistent' if e['consistent'] else 'INCONSISTENT'} (false-alarm rate "
            f"{e['false_alarm']:g}; power {100 * pw['inflation_1.1']:.0f}% against a NEES "
            f"inflation of 1.1 and {100 * pw['inflation_0.9']:.0f}% against 0.9); groups "
            f"outside their band: {', '.join(bad) or 'none'}; joint verdict of the overall and "
            f"group ANEES ({j['method'].capitalize()}, family-wise false-alarm rate "
            f"{j['false_alarm']:g}): {'consistent' if j['consistent'] else 'INCONSISTENT'}")


def consistency_parts(ctx):
    """Each estimator's effect size and verdicts, with the NEES over time."""
    page, steps = ctx.page, ctx.steps
    mc = steps["montecarlo"].doc
    anees, groups, params = consistency_tables(steps)
    sentences = []
    for n, e in mc["estimators"].items():
        dev = np.max(np.abs(params[f"{n}_mean_sd_over_covariance_sd"] - 1.0))
        sentences.append(effect_sentence(n, e, mc["seeds"])
                         + f"; its mean sigma differs from the covariance analysis' posterior "
                           f"sigma by at most {100 * dev:.1f}%"
                         + (f"; {divergence_text(e)}." if e["diverged"] else "."))
    parts = [_p(f"{mc['seeds']} seeds, master seed {mc['master_seed']}, {mc['truth']} truth. "
                "Does each estimator's own covariance tell the truth about its error? The "
                "effect size first: the NEES inflation factor (ANEES / dof; 1 when the "
                "sigmas are right, 1.1 when the true error variance is 10% above the "
                "claimed one) with its exact 95% chi-square interval, and whether the "
                "interval shows the sigmas right within 5%; then the 95% band test, with "
                "its false-alarm rate and its power at the seeds run."),
             _ul(sentences),
             page.table("consistency_effect", effect_frame(steps),
                        "Effect size per estimator, overall and per group: NEES inflation "
                        "with its 95% interval, equivalence within the margin, and the band "
                        "verdict with its false-alarm rate and power against an inflation of "
                        "0.9 and 1.1", digits=5),
             page.table("anees", anees, "ANEES verdicts at the end (95% chi-square band), "
                                        "with the effect size, the rates and the joint "
                                        "verdict"),
             page.table("group_nees", groups, "Per-group ANEES at the end (marginal "
                                              "covariance of each group), with each "
                                              "group's effect size", digits=4)]
    for n in mc["estimators"]:
        parts.append(page.figure(f"consistency_{n}", f"{n}: empirical RMS error with its 95% "
                                                     "interval against the filter sigma over "
                                                     "time, both over the prior sigma."))
    parts += [page.figure("nees", "Average NEES over time with the 95% chi-square band."),
              page.figure("group_nees", "Per-group average NEES over time with each group's "
                                        "band."),
              page.table("consistency_parameters", params, "Per parameter at the end: RMS "
                         "error / filter sigma with its 95% interval (1 = consistent), and the "
                         "estimator's mean sigma over the covariance analysis' sigma",
                         digits=3)]
    return parts


def flight_parts(ctx):
    """The flight: RMS error uncalibrated and calibrated, variants, budget, end to end."""
    page, steps = ctx.page, ctx.steps
    fl = steps["flight"].result
    a = fl.assumptions
    cases, budget, e2e = flight_tables(steps)
    text = (f"A {fl.duration_h:g}-h snake (settings from {fl.config_source}); platform "
            f"held level at azimuth {a.platform_azimuth} "
            f"({a.platform_azimuth_deg:.1f} deg)"
            + ("; the program does not end level, so the platform is assumed slewed back to "
               "level before the flight" if a.slewed_to_level else "") + ".")
    parts = [_p(text), page.table("flight_cases", cases, "RMS horizontal position error at the "
                                                         "end of the flight"),
             page.figure("flight_rms", "RMS horizontal position error versus flight time, "
                                       "uncalibrated and calibrated."),
             page.table("flight_variants", steps["flight"].frames["variants"],
                        "The same figure under other take-off and azimuth assumptions", digits=3),
             page.table("flight_budget", budget, "Error budget: each source alone [km]",
                        digits=3),
             page.figure("flight_budget", "Error budget of the flight per instrument group."),
             page.table("end_to_end", e2e, "End to end: every seed flown with its own residual "
                                           "errors", digits=3),
             page.figure("end_to_end", "Distribution of the seeds' flight errors and the "
                                       "reliability figure.")]
    if fl.validation is not None:
        v = fl.validation
        parts.append(_p(f"Error model check: against {v.draws} nonlinear navigation runs "
                        f"(prior draws), the largest relative difference of the position error "
                        f"is {100 * v.max_relative_difference:.2f}%."))
    return parts


def sensitivity_parts(ctx):
    """The sweep over the ``[report]`` axes, or a note saying why it was left out."""
    page, steps = ctx.page, ctx.steps
    if "sweep" not in steps:
        return [note(f"Sweeps left out: {ctx.sweep_note}.")]
    axes = steps["sweep"].result.axes
    frame = steps["sweep"].frames["sweep"]
    names = list(axes)
    page.tables["sweep_ratios"] = sweep_ratios_frame(steps)
    page.tables["sweep"] = frame
    parts = [_p("Grid: " + "; ".join(f"{k} = {', '.join(f'{v:g}' for v in vals)}"
                                     for k, vals in axes.items())
                + ". Every point: the covariance analysis and the flight analysis. All ratios "
                  "per point: tables/sweep_ratios.csv; tidy: tables/sweep.csv."),
             page.table("sweep_points", sweep_points_frame(steps), "Sweep points", digits=3),
             page.figure("sweep_ratios_heatmap", "Posterior/prior sigma of every parameter at "
                                                 "every grid point (log colour scale)."),
             page.figure("sweep_ratios_lines", f"Posterior/prior sigma against {names[0]}, one "
                                               "panel per group."),
             page.figure("sweep_flight", "Uncalibrated and calibrated flight RMS over the grid.")]
    if len(names) == 2:
        parts.append(page.figure("sweep_flight_heatmap", "Calibrated flight RMS over the "
                                                         "two-axis grid."))
    return parts


def closed_loop_parts(ctx):
    """The comparison of the two schemes, with a recommendation computed from it, or a
    note when the comparison was left out."""
    page, steps = ctx.page, ctx.steps
    if "closedloop" not in steps:
        return [note(CLOSED_LOOP_NOTE)]
    cl = steps["closedloop"].result
    o, c = cl.schemes.open_loop, cl.schemes.closed_loop
    info = cl.information
    lin_o, lin_c = o.anees["linear"].anees, c.anees["linear"].anees
    it_ok = all(an["iterated"].consistent for _, d in cl.schemes.items()
                for an in (d.anees, d.small_tilts.anees))
    loop = cl.loop
    better = c.residual_rms_mgal < o.residual_rms_mgal
    rec = (f"Closed loop costs at most {info.max_relative_difference:.1%} of any sigma "
           f"({info.worst_parameter}) and {'reduces' if better else 'raises'} the "
           f"linearization residual from {o.residual_rms_mgal:.1f} to "
           f"{c.residual_rms_mgal:.1f} mGal RMS; the paper's linear filter stays "
           f"{'inconsistent' if not c.anees['linear'].consistent else 'consistent'} "
           f"(ANEES {lin_o:.3g} open, {lin_c:.3g} closed), while the iterated estimator is "
           f"{'consistent in every case' if it_ok else 'not consistent in every case'}. "
           + ("Recommendation: the closed loop is a sound way to calibrate an INS that keeps "
              "its loops closed (azimuth " + loop.azimuth + "), but it does not cure the "
              "linearization problem: use the relinearizing estimator in either scheme."
              if better and info.max_relative_difference < 0.1 else
              "Recommendation: prefer the open-loop scheme with these loop settings."))
    return [
        _p(f"The paper calls its closed-loop variant informationally equivalent. Here both "
           f"schemes ran on the same program, noise and {cl.seeds} seeds, with a "
           f"leveling loop of period {loop.leveling_period_s:g} s (damping "
           f"{loop.damping:g}) and the azimuth {loop.azimuth}. In the linear model the "
           f"loop's correction is a known input: it leaves the covariance recursion alone, "
           f"except through Gamma (the correction reaches the platform through the gyros), "
           f"so the schemes are equivalent to first order and differ by what Gamma u adds."),
        page.table("closed_loop", closed_loop_frame(cl),
                   "Linearization residual (noise-free truth minus the linear model) and "
                   "ANEES per estimator, per scheme, on the paper's priors and on small "
                   f"initial tilts (sigma {cl.small_tilt_rad:g} rad)", digits=4),
        page.table("closed_loop_ratios", steps["closedloop"].frames["ratios"],
                   "Posterior/prior sigma of the linear filter at the end, open against "
                   "closed loop", digits=4),
        _p(rec)]

