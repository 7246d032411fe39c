"""Figures of the flight: RMS position error along the snake, the error budget, and the
end-to-end distribution of the seeds' errors with the reliability figure."""

import numpy as np
import pandas as pd
import seaborn as sns

from mcstudy import units
from mcstudy.plotting.style import figure_axes, finish, new_figure, theme, tidy_log_axis


def flight_rms_figure(flight, montecarlo=None, ax=None):
    """RMS horizontal position error along the flight, uncalibrated and calibrated, with
    the paper's figures and each estimator's end-to-end result.

    Parameters
    ----------
    flight : mcstudy.studies.flight.FlightFigures
        The flight analysis' figures (its series and assumptions).
    montecarlo : dict, optional
        The ``run --json`` document with its ``flight`` figures per estimator.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    un, ca = flight.series.uncalibrated_km, flight.series.calibrated_km
    t = np.array(flight.series.time_s) / units.HOUR
    a = flight.assumptions
    with theme():
        fig, ax = figure_axes(ax, (10, 5))
        ax.plot(t, un, color="C3", lw=2,
                label=f"uncalibrated ({a.uncalibrated_attitude} take-off)")
        ax.plot(t, ca, color="C0", lw=2,
                label=f"calibrated ({a.calibrated_attitude} take-off), covariance")
        if t[-1] >= 1.0 - 1e-9:
            ax.plot([1.0], [PAPER_FIGURES_KM["uncalibrated"]], "*", color="C3", ms=14,
                    mec="k",
                    label=f"paper, uncalibrated: {PAPER_FIGURES_KM['uncalibrated']:g} km")
            ax.plot([1.0], [PAPER_FIGURES_KM["calibrated"]], "v", color="C0", ms=11, mec="k",
                    label=f"paper, calibrated: at most {PAPER_FIGURES_KM['calibrated']:g} km")
        mc = montecarlo or {"estimators": {}}
        for k, (est, e) in enumerate(mc["estimators"].items()):
            f = e["flight"]
            lo, hi = f["rms_position_ci_km"]
            ax.errorbar([t[-1] * (1.0 + 0.012 * (k + 1))], [f["rms_position_km"]],
                        yerr=[[f["rms_position_km"] - lo], [hi - f["rms_position_km"]]],
                        fmt="o", color=f"C{k + 4}", capsize=3,
                        label=f"end to end, {est} ({mc['seeds']} seeds, 95% interval)")
        ax.set_yscale("log")
        ax.set_ylim(bottom=min(ca[-1], un[-1]) / 50)
        tidy_log_axis(ax)
        ax.set(xlabel="flight time [h]", ylabel="RMS horizontal position error [km]")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
                  frameon=False)
        ax.set_title("What calibration buys in flight: RMS horizontal position error along "
                     "the snake (log scale)")
        return finish(fig)


def flight_budget_figure(flight, ax=None):
    """Each instrument group's share of the final flight error, alone.

    Parameters
    ----------
    flight : mcstudy.studies.flight.FlightFigures
        The flight analysis' figures (each case's ``budget_km``).
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from mcstudy.studies.flight import CASES
    rows = [{"group": g, "case": case, "km": v} for case in CASES
            for g, v in flight.budget_km.case(case).items() if v > 0]
    df = pd.DataFrame(rows)
    with theme():
        fig, ax = figure_axes(ax, (10, 4.5))
        sns.barplot(data=df, x="group", y="km", hue="case", ax=ax,
                    palette={"uncalibrated": "C3", "calibrated": "C0"})
        ax.set_yscale("log")
        tidy_log_axis(ax)
        ax.set(xlabel="error source", ylabel="RMS position error at the end, alone [km]")
        ax.set_title("Flight error budget: what each instrument group alone costs at the end "
                     "(after calibration the groups partly cancel)")
        return finish(fig)


def end_to_end_figure(flight_seeds, montecarlo, fig=None):
    """ECDF of each seed's flight error and the reliability figure per estimator.

    Parameters
    ----------
    flight_seeds : pandas.DataFrame
        :func:`mcstudy.studies.tables.flight_seeds_frame`.
    montecarlo : dict
        The ``run --json`` document with its ``flight`` figures per estimator.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    mc = montecarlo
    ests = list(mc["estimators"])
    f0 = mc["estimators"][ests[0]]["flight"]
    thr = f0["reliability"]["threshold_km"]
    with theme():
        fig = new_figure((14, 4.5), fig)
        a1, a2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2, 1]})
        for k, est in enumerate(ests):
            d = flight_seeds[flight_seeds["estimator"] == est]
            a1.step(d["error_km"], d["ecdf"], where="post", color=f"C{k}", lw=1.6, label=est)
        a1.axvline(thr, color="k", ls="--", lw=1, label=f"threshold {thr:g} km")
        a1.axvline(f0["predicted_km"], color="0.5", ls=":", lw=1.5,
                   label=f"predicted RMS {f0['predicted_km']:.3g} km (covariance)")
        a1.set_xscale("log")
        tidy_log_axis(a1, "x")
        a1.set(xlabel="horizontal position error at the end of the flight [km]",
               ylabel="fraction of seeds at or below [1]", ylim=(0, 1.02),
               title="Distribution over seeds (ECDF)")
        a1.legend(loc="upper left", fontsize="small")
        for k, est in enumerate(ests):
            r = mc["estimators"][est]["flight"]["reliability"]
            a2.errorbar([r["fraction"]], [k], xerr=[[r["fraction"] - r["ci"][0]],
                                                    [r["ci"][1] - r["fraction"]]],
                        fmt="o", color=f"C{k}", capsize=4, ms=7)
        a2.set_yticks(range(len(ests)), ests)
        a2.set_ylim(-0.6, len(ests) - 0.4)
        lows = [mc["estimators"][e]["flight"]["reliability"]["ci"][0] for e in ests]
        a2.set_xlim(max(0.0, min(lows) - 0.05), 1.01)
        a2.set(xlabel=f"fraction of seeds under {thr:g} km [1] (95% interval)",
               title="Reliability")
        fig.suptitle(f"End to end over {mc['seeds']} seeds: each seed's flight error after "
                     "compensating its own calibration estimates")
        return finish(fig)
