"""Figures of the Monte Carlo consistency study: each estimator's empirical error against
its own sigma, and the (group) average NEES against its chi-square band."""

import numpy as np
import seaborn as sns
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from mcstudy import units
from mcstudy.model.errormodel import LAYOUT
from mcstudy.plotting.style import (
    boundary_lines,
    facet_axes,
    finish,
    label_facets,
    new_figure,
    theme,
    tidy_log_axis,
)


def consistency_frame(timegrid, prior_sd, seeds, estimator):
    """RMS error (with its 95% interval) and mean filter sigma over time, divided by the
    prior sigma, for one estimator.

    Parameters
    ----------
    timegrid : pandas.DataFrame
        The Monte Carlo ``timegrid`` table (:func:`mcstudy.studies.tables.montecarlo_tables`).
    prior_sd : dict
        Label to prior sigma, file units.
    seeds : int
        Number of seeds.
    estimator : str

    Returns
    -------
    pandas.DataFrame
        The estimator's rows with ``rms_error_over_prior``, ``mean_sd_over_prior``,
        ``ci_low``, ``ci_high`` and ``time_h``.
    """
    from mcstudy.estimation.consistency import rms_ratio_interval
    df = timegrid[timegrid["estimator"] == estimator].copy()
    scale = df["label"].map(prior_sd)
    df["rms_error_over_prior"] = df["rms_error"] / scale
    df["mean_sd_over_prior"] = df["mean_sd"] / scale
    lo, hi = rms_ratio_interval(df["rms_error_over_prior"].to_numpy(), seeds)
    df["ci_low"], df["ci_high"] = lo, hi
    df["time_h"] = df["time_s"] / units.HOUR
    return df


def consistency_figure(frame, seeds, boundaries_h, estimator, fig=None):
    """Empirical RMS error with its band against the filter sigma, one panel per parameter.

    Parameters
    ----------
    frame : pandas.DataFrame
        :func:`consistency_frame`.
    seeds : int
    boundaries_h : sequence of float
        Inner segment boundaries, h.
    estimator : str
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    ncols = 6
    with theme(font_scale=0.85):
        fig = new_figure((2.6 * ncols, 2.0 * int(np.ceil(LAYOUT.n / ncols))), fig,
                         font_scale=0.85)
        axs = facet_axes(fig, LAYOUT.n, ncols)
        for ax, (label, d) in zip(axs, frame.groupby("label", sort=False)):
            ax.fill_between(d["time_h"], d["ci_low"], d["ci_high"], color="C0", alpha=0.25,
                            lw=0)
            ax.plot(d["time_h"], d["rms_error_over_prior"], color="C0", lw=1.4)
            ax.plot(d["time_h"], d["mean_sd_over_prior"], color="C3", lw=1.4, ls="--")
            boundary_lines(ax, boundaries_h, color="0.6", ls=":", lw=0.7)
            ax.set_title(label, fontsize="medium", pad=3)
        axs[0].set_yscale("log")
        tidy_log_axis(axs[0])
        label_facets(fig, axs, "time [h]", "", ncols, every_bottom=False)
        fig.supylabel("value / prior sigma [1]", fontsize="medium")
        handles = [Line2D([], [], color="C0", lw=1.4), Patch(color="C0", alpha=0.25),
                   Line2D([], [], color="C3", lw=1.4, ls="--")]
        fig.legend(handles, [f"empirical RMS error ({seeds} seeds)", "its 95% interval",
                             "filter sigma (mean over seeds)"],
                   loc="outside lower center", ncol=3, frameon=False)
        fig.suptitle(f"{estimator}: does the filter's own sigma (red, dashed) match its real "
                     "error (blue)? Where the band covers the dashed line it does",
                     fontsize="large")
        return finish(fig)


def nees_figure(nees, montecarlo, boundaries_h, fig=None):
    """ANEES (all 23 states) over time against the chi-square band, per estimator.

    Parameters
    ----------
    nees : pandas.DataFrame
        The Monte Carlo ``nees`` table.
    montecarlo : dict
        The ``run --json`` document (``seeds``, ``estimators``).
    boundaries_h : sequence of float
        Inner segment boundaries, h.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    mc = montecarlo
    nees = nees[nees["group"] == "all"]
    ests = list(mc["estimators"])
    with theme():
        fig = new_figure((6.5 * len(ests), 4.2), fig)
        axs = fig.subplots(1, len(ests), squeeze=False)
        for ax, est in zip(axs[0], ests):
            d = nees[nees["estimator"] == est]
            t = d["time_s"] / units.HOUR
            ax.fill_between(t, d["band_low"], d["band_high"], color="C2", alpha=0.35,
                            label="95% chi-square band")
            ax.plot(t, d["anees"], color="C0", label=f"ANEES over {mc['seeds']} seeds")
            ax.axhline(LAYOUT.n, color="C2", lw=0.8, ls=":")
            ax.set_yscale("log")
            tidy_log_axis(ax)
            e = mc["estimators"][est]
            word = "consistent" if e["consistent"] else "INCONSISTENT"
            ax.set(xlabel="time [h]", ylabel="average NEES (23 states) [1]",
                   title=f"{est}: final ANEES {e['anees']:.4g} vs [{e['anees_band'][0]:.2f}, "
                         f"{e['anees_band'][1]:.2f}]: {word}")
            boundary_lines(ax, boundaries_h)
            ax.legend(loc="best", fontsize="small")
        fig.suptitle("Average NEES over time against its 95% chi-square band (inside the "
                     "band: the filter's covariance can be trusted)")
        return finish(fig)


def group_nees_figure(nees, fig=None):
    """Per-group ANEES over time with each group's band, one panel per group.

    Parameters
    ----------
    nees : pandas.DataFrame
        The Monte Carlo ``nees`` table.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    nees = nees[nees["group"] != "all"].copy()
    nees["time_h"] = nees["time_s"] / units.HOUR
    groups = list(LAYOUT.groups)
    ncols = 4
    with theme():
        fig = new_figure((ncols * 2.6 * 1.3, int(np.ceil(len(groups) / ncols)) * 2.6), fig)
        axs = facet_axes(fig, len(groups), ncols, sharey=False)
        for ax, g in zip(axs, groups):
            data = nees[nees["group"] == g]
            first = data[data["estimator"] == data["estimator"].iloc[0]]
            ax.fill_between(first["time_h"], first["band_low"], first["band_high"],
                            color="C2", alpha=0.35, lw=0)
            for k, (est, d) in enumerate(data.groupby("estimator", sort=False)):
                ax.plot(d["time_h"], d["anees"], color=f"C{k}", lw=1.3, label=est)
            ax.set_yscale("log")
            tidy_log_axis(ax)
            ax.set_title(g)
        label_facets(fig, axs, "time [h]", "group ANEES [1]", ncols)
        axs[0].legend(fontsize="small")
        sns.despine(fig=fig)
        fig.suptitle("NEES of each parameter group with its marginal covariance, against the "
                     "group's 95% band (green): which groups are inconsistent")
        return finish(fig)
