"""Figures of a sweep: the ratios over the grid (heat map, lines per group) and the flight
payoff (lines, and a heat map for two-axis grids)."""

import numpy as np
import seaborn as sns

from mcstudy.model.errormodel import LAYOUT
from mcstudy.plotting.style import (
    facet_lines,
    figure_axes,
    finish,
    label_facets,
    new_figure,
    theme,
)

AXIS_LABELS = {"tilt_deg": "maximum tilt [deg]", "segments": "segments kept [count]"}
DPI = 110  #: resolution of the sweep's PNG figures, dots per inch


def _point_labels(frame, names):
    return frame[names].astype(str).agg(", ".join, axis=1)


def ratios_heatmap_figure(frame, names, ax=None):
    """Posterior/prior sigma of every parameter at every grid point (log colour scale).

    Parameters
    ----------
    frame : pandas.DataFrame
        The tidy sweep table (:func:`mcstudy.studies.sweep.sweep_frame`).
    names : list of str
        The sweep's axes (columns of ``frame``), in grid order.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    pts = frame.drop_duplicates(subset=names)
    wide = frame.assign(point=_point_labels(frame, names)).pivot_table(
        index="label", columns="point", values="ratio", sort=False)
    wide = wide.reindex(index=list(LAYOUT.labels), columns=list(_point_labels(pts, names)))
    with theme():
        fig, ax = figure_axes(ax, (1.2 + 0.55 * wide.shape[1], 7.5))
        sns.heatmap(np.log10(wide), ax=ax, cmap="viridis_r", vmin=-3, vmax=0,
                    cbar_kws={"label": "log10(posterior / prior sigma) [1]"})
        ax.set_xlabel(", ".join(names))
        ax.set_ylabel("parameter")
        ax.set_title("Observability over the grid (dark: well estimated)")
        return finish(fig)


def ratios_lines_figure(frame, names, fig=None):
    """Posterior/prior sigma against the first (numeric) axis, one panel per group, a
    line style per value of the second axis.

    Returns
    -------
    matplotlib.figure.Figure
    """
    first = names[0]
    xlabel = AXIS_LABELS.get(first, first)
    groups = list(dict.fromkeys(frame["group"]))
    with theme():
        fig = new_figure((4 * 2.6 * 1.2, int(np.ceil(len(groups) / 4)) * 2.6), fig)
        axs = facet_lines(fig, frame, first, "ratio", "label", "group", groups,
                          style=names[1] if len(names) > 1 else None, marker="o",
                          title="{col_var} = {col_name}")
        axs[0].set_yscale("log")
        label_facets(fig, axs, xlabel, "posterior / prior sigma [1]", 4)
        fig.suptitle(f"Posterior/prior sigma against {xlabel} (lower is better)")
        return finish(fig)


def flight_payoff_figure(frame, names, ax=None):
    """Uncalibrated and calibrated flight RMS over the grid.

    Returns
    -------
    matplotlib.figure.Figure
    """
    first = names[0]
    hours = f"{frame['flight_duration_h'].iloc[0]:g}-h " if "flight_duration_h" in frame else ""
    pts = frame.drop_duplicates(subset=names)
    fl = pts.melt(id_vars=names, value_vars=["flight_uncalibrated_km", "flight_calibrated_km"],
                  var_name="case", value_name="km")
    fl["case"] = fl["case"].str.replace("flight_", "").str.replace("_km", "")
    with theme():
        fig, ax = figure_axes(ax, (7, 4.2))
        sns.lineplot(data=fl, x=first, y="km", hue="case",
                     style=names[1] if len(names) > 1 else None, marker="o", ax=ax)
        ax.set_yscale("log")
        sns.move_legend(ax, "upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
        ax.set_xlabel(AXIS_LABELS.get(first, first))
        ax.set_ylabel(f"{hours}RMS horizontal position error at the end [km]")
        ax.set_title("Flight payoff of the calibration across the grid")
        return finish(fig)


def flight_heatmap_figure(frame, names, ax=None):
    """Calibrated flight RMS over a two-axis grid.

    Returns
    -------
    matplotlib.figure.Figure
    """
    hours = f"{frame['flight_duration_h'].iloc[0]:g}-h " if "flight_duration_h" in frame else ""
    pts = frame.drop_duplicates(subset=names)
    hm = pts.pivot_table(index=names[1], columns=names[0], values="flight_calibrated_km")
    with theme():
        fig, ax = figure_axes(ax, (1.5 + 0.9 * hm.shape[1], 1.2 + 0.6 * hm.shape[0]))
        sns.heatmap(hm, annot=True, fmt=".3g", cmap="magma_r", ax=ax,
                    cbar_kws={"label": f"calibrated {hours}RMS position error [km]"})
        ax.set(xlabel=AXIS_LABELS.get(names[0], names[0]),
               ylabel=AXIS_LABELS.get(names[1], names[1]))
        ax.set_title("Calibrated flight error over the grid (lower is better)")
        return finish(fig)


def sweep_figures(frame, axes):
    """Every figure of a sweep.

    Parameters
    ----------
    frame : pandas.DataFrame
        The tidy sweep table, optionally with a ``flight_duration_h`` column.
    axes : dict
        Axis name to its values, in grid order.

    Returns
    -------
    dict
        ``ratios_heatmap``, ``ratios_lines`` (numeric first axis only), ``flight`` and
        ``flight_heatmap`` (two-axis grids only) to :class:`matplotlib.figure.Figure`.
    """
    names = list(axes)
    out = {"ratios_heatmap": ratios_heatmap_figure(frame, names)}
    if np.issubdtype(frame[names[0]].dtype, np.number):
        out["ratios_lines"] = ratios_lines_figure(frame, names)
    out["flight"] = flight_payoff_figure(frame, names)
    if len(names) == 2:
        out["flight_heatmap"] = flight_heatmap_figure(frame, names)
    return out
