"""Figures of the calibration itself: the program's path, how far it shrinks each
parameter's uncertainty (over time and at the end), and the posterior correlations."""

import matplotlib as mpl
import numpy as np
import pandas as pd
import seaborn as sns

from mcstudy import units
from mcstudy.model.errormodel import LAYOUT
from mcstudy.plotting.style import (
    boundary_lines,
    facet_lines,
    figure_axes,
    finish,
    label_facets,
    new_figure,
    theme,
    tidy_log_axis,
)


def ratio_history_figure(tidy, boundaries_s, fig=None):
    """Sigma/prior of every parameter versus time, one panel per group.

    Parameters
    ----------
    tidy : pandas.DataFrame
        :func:`mcstudy.studies.analysis.ratio_history_frame` (``time_h, label, group,
        ratio``).
    boundaries_s : sequence of float
        Segment start times and the end time, s.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (a new one by default).

    Returns
    -------
    matplotlib.figure.Figure
    """
    with theme():
        groups = list(dict.fromkeys(tidy["group"]))
        nrows = int(np.ceil(len(groups) / 4))
        fig = new_figure((4 * 2.8 * 1.2, nrows * 2.8), fig)
        axs = facet_lines(fig, tidy, "time_h", "ratio", "label", "group", groups)
        axs[0].set_yscale("log")
        tidy_log_axis(axs[0])
        for ax in axs:
            boundary_lines(ax, [b / units.HOUR for b in list(boundaries_s)[1:-1]])
            for level in (0.5, 0.9):
                ax.axhline(level, color="0.6", ls=":", lw=0.8)
        label_facets(fig, axs, "time [h]", "filter sigma / prior sigma [1]", 4)
        fig.suptitle("How far the calibration shrinks each parameter's uncertainty "
                     "(dashed: segment boundaries; dotted: 0.5 and 0.9; lower is better)")
        return finish(fig)


def program_figure(path, boundaries_s, fig=None):
    """Tilt and the path of gravity in platform axes over the program.

    Parameters
    ----------
    path : pandas.DataFrame
        :func:`mcstudy.studies.tables.program_path_frame`.
    boundaries_s : sequence of float
        Segment start times and the end time, s.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    with theme():
        fig = new_figure((16, 4.4), fig)
        axs = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.2, 1.2, 1]})
        axs[0].plot(path["time_h"], path["tilt_deg"], color="C0")
        axs[0].set(xlabel="time [h]", ylabel="tilt of the platform from level [deg]",
                   title="Tilt from level")
        for i in range(3):
            axs[1].plot(path["time_h"], path[f"gravity_{i + 1}"],
                        label=f"platform axis {i + 1}")
        axs[1].set(xlabel="time [h]", ylabel="gravity direction in platform axes [1]",
                   ylim=(-1.08, 1.08), title="Gravity (unit vector, down) in platform axes")
        axs[1].legend(loc="best", fontsize="small")
        for ax in axs[:2]:
            boundary_lines(ax, [b / units.HOUR for b in list(boundaries_s)[1:-1]])
        ax = axs[2]
        sc = ax.scatter(path["gravity_1"], path["gravity_2"], c=path["time_h"], cmap="viridis",
                        s=5)
        ax.plot(path["gravity_1"].iloc[0], path["gravity_2"].iloc[0], "ko", ms=7,
                label="start")
        ax.plot(path["gravity_1"].iloc[-1], path["gravity_2"].iloc[-1], "ks", ms=7,
                mfc="none", label="end")
        circle = np.linspace(0, 2 * np.pi, 200)
        ax.plot(np.cos(circle), np.sin(circle), color="0.7", lw=0.8)
        ax.set(xlim=(-1.05, 1.05), ylim=(-1.05, 1.05), aspect="equal",
               xlabel="gravity along platform axis 1 [1]",
               ylabel="gravity along platform axis 2 [1]",
               title="Path of gravity's tip (centre: level)")
        ax.legend(loc="upper right", fontsize="small")
        fig.colorbar(sc, ax=ax, label="time [h]", shrink=0.85)
        fig.suptitle("The calibration program: how far the platform tilts and where gravity "
                     "points in its axes (dashed: segment boundaries)")
        return finish(fig)


def ratio_bars_figure(table, observability, ax=None):
    """Posterior/prior sigma per parameter (log), coloured by group, with the Monte Carlo
    view when there is one.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`mcstudy.studies.analysis.parameter_frame`.
    observability : mcstudy.studies.observability.ObservabilityFigures
        The observability figures (each parameter's ``mc_ratio`` and ``mc_ratio_ci``,
        ``mc_estimator``, ``mc_seeds``).
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    obs = observability
    with theme():
        fig, ax = figure_axes(ax, (14, 5))
        sns.barplot(data=table, x="label", y="ratio", hue="group", dodge=False, ax=ax,
                    palette="tab10")
        mc = [p.mc_ratio for p in obs.parameters]
        if obs.mc_estimator and None not in mc:
            lo = np.array([p.mc_ratio_ci[0] for p in obs.parameters])
            hi = np.array([p.mc_ratio_ci[1] for p in obs.parameters])
            mc = np.array(mc)
            ax.errorbar(np.arange(len(mc)), mc, yerr=[mc - lo, hi - mc], fmt="o",
                        color="black", ms=4, capsize=2,
                        label=f"Monte Carlo RMS error / prior sigma ({obs.mc_estimator}, "
                              f"{obs.mc_seeds} seeds, 95% interval)")
        trans = mpl.transforms.blended_transform_factory(ax.transAxes, ax.transData)
        for level, text, va in ((0.5, "0.5: estimated below", "top"),
                                (0.9, "0.9: not estimated above", "bottom")):
            ax.axhline(level, color="0.3", ls=":", lw=1)
            ax.text(1.005, level, text, ha="left", va=va, fontsize="small", color="0.3",
                    transform=trans)
        ax.set_yscale("log")
        ax.set_ylim(min(table["ratio"].min(), 1.0) * 0.4, 1.6)
        ax.set(xlabel="parameter", ylabel="posterior sigma / prior sigma [1]")
        ax.tick_params(axis="x", rotation=60)
        ax.get_legend().remove()                # (seaborn's, inside the axes)
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center",
                   fontsize="small", ncol=8, frameon=False)
        tidy_log_axis(ax)
        ax.set_title("Which parameters the program pins down: posterior/prior sigma at the "
                     "end (short bars: well estimated; log scale)")
        return finish(fig)


def correlation_figure(correlation, ax=None):
    """Posterior correlation matrix at the end.

    Parameters
    ----------
    correlation : array_like, (23, 23)
        Posterior correlation coefficients in state order.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    corr = pd.DataFrame(correlation, index=LAYOUT.labels, columns=LAYOUT.labels)
    with theme("white"):
        fig, ax = figure_axes(ax, (10, 8.5), style="white")
        sns.heatmap(corr, cmap="RdBu_r", vmin=-1, vmax=1, center=0, square=True, ax=ax,
                    xticklabels=True, yticklabels=True, linewidths=0.3, linecolor="white",
                    cbar_kws={"label": "posterior correlation coefficient [1]", "shrink": 0.8})
        ax.set(xlabel="parameter", ylabel="parameter")
        ax.set_title("Posterior correlations at the end (deep red or blue: pairs the record "
                     "cannot tell apart)")
        return finish(fig)
