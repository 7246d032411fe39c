"""What every figure shares: seaborn's theme for one figure at a time, new figures on
matplotlib's object API (no pyplot, no backend) laid out by matplotlib's constrained
layout, readable log axes, PNG bytes.

A figure is built inside :func:`theme` (rcParams are restored afterwards, so a notebook's
own settings and backend are left alone) and remembers its theme, so that
:func:`png_bytes` renders it the way it was styled.
"""

import io
from contextlib import contextmanager, nullcontext

import matplotlib as mpl
import numpy as np
import seaborn as sns
from matplotlib.figure import Figure

DPI = 100  #: resolution of the report's PNG figures, dots per inch
THEME = "mcstudy_theme"  #: attribute under which a figure keeps its theme


@contextmanager
def theme(style="whitegrid", font_scale=1.0):
    """Seaborn's theme (``notebook`` context) inside the block only."""
    with mpl.rc_context():
        sns.set_theme(style=style, context="notebook", font_scale=font_scale)
        yield


def new_figure(figsize, fig=None, style="whitegrid", font_scale=1.0):
    """A :class:`matplotlib.figure.Figure` of ``figsize`` (in), or ``fig``, laid out by
    matplotlib's constrained layout (``fig`` keeps a layout engine of its own); it
    remembers its theme for :func:`png_bytes`.

    The layout runs at each draw, so titles (``ax.set_title``, ``fig.suptitle``),
    colorbars and the legends of axes get their room from matplotlib itself."""
    if fig is None:
        fig = Figure(figsize=figsize, layout="constrained")
    elif fig.get_layout_engine() is None:
        fig.set_layout_engine("constrained")
    setattr(fig, THEME, (style, font_scale))
    return fig


def figure_axes(ax, figsize, style="whitegrid"):
    """``(figure, axes)``: the given ``ax`` and its figure, or a new one-axes figure."""
    if ax is not None:
        setattr(ax.figure, THEME, (style, 1.0))
        return ax.figure, ax
    fig = new_figure(figsize, style=style)
    return fig, fig.subplots()


def finish(fig):
    """Create the figure's ticks while its theme is on (so that drawing it later, outside
    the theme, keeps the style) and return it. Of an axis whose minor ticks draw nothing
    (:func:`_inert_minor`) only the first minor tick is made: :func:`png_bytes` draws no
    other."""
    from matplotlib.ticker import NullLocator
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            axis.get_major_ticks()
            if isinstance(axis.get_minor_locator(), NullLocator):
                continue                            # no minor tick to make
            axis.get_minor_ticks(1)
            if not _inert_minor(axis):
                axis.get_minor_ticks()
    return fig


def _inert_minor(axis):
    """Whether the minor ticks of ``axis`` draw nothing: no tick line, no grid line and
    no label text (a :class:`~matplotlib.ticker.NullFormatter`), as on the log axes of
    seaborn's white themes, whose tick marks are off."""
    from matplotlib.ticker import NullFormatter
    if not isinstance(axis.get_minor_formatter(), NullFormatter) or not axis.minorTicks:
        return False
    tick = axis.minorTicks[0]
    return not any(line.get_visible() for line in (tick.tick1line, tick.tick2line,
                                                  tick.gridline))


@contextmanager
def _one_inert_minor_tick(fig):
    """Inside the block, an axis whose minor ticks draw nothing has one of them only.

    Such ticks still take part in the layout: their empty labels are points at the
    labels' anchor, which matplotlib joins with the tick labels' boxes to place the axis
    label and the offset text. It uses only the coordinate across the axis there, the
    same for every minor tick, so one minor tick in view places them where all of them
    do, and the PNG is the same byte for byte (the golden figures test). Tens of
    log-axis panels' hundreds of minor ticks were a fifth of a figure's drawing time.
    """
    from matplotlib.ticker import FixedLocator
    saved = []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if not _inert_minor(axis):
                continue
            lo, hi = sorted(axis.get_view_interval())
            inside = [v for v in axis.get_minorticklocs() if lo < v < hi]
            if inside:
                saved.append((axis, axis.get_minor_locator(), axis.isDefault_minloc))
                axis.set_minor_locator(FixedLocator([inside[len(inside) // 2]]))
    try:
        yield
    finally:
        for axis, locator, default in saved:
            axis.set_minor_locator(locator)
            axis.isDefault_minloc = default


def png_bytes(fig, dpi=DPI):
    """A figure as PNG bytes (``bbox_inches="tight"``), drawn in its theme (a figure not
    drawn here keeps the rcParams in force)."""
    buf = io.BytesIO()
    kind = getattr(fig, THEME, None)
    with theme(*kind) if kind else nullcontext(), _one_inert_minor_tick(fig):
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def tidy_log_axis(ax, which="y"):
    """Readable ticks on a log axis: 1-2-5 steps with plain numbers over up to two
    decades, the default decades beyond; no minor tick labels."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    axis = ax.yaxis if which == "y" else ax.xaxis
    lo, hi = ax.get_ylim() if which == "y" else ax.get_xlim()
    if lo > 0 and hi > 0 and np.log10(hi / lo) <= 2.2:
        axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def boundary_lines(ax, boundaries_h, color="0.4", ls="--", lw=0.8):
    """Vertical lines at the segment boundaries (h)."""
    for b in boundaries_h:
        ax.axvline(b, color=color, ls=ls, lw=lw)


def facet_axes(fig, n, ncols, sharey=True):
    """A grid of ``n`` panels in ``fig`` (unused ones removed), shared axes."""
    nrows = int(np.ceil(n / ncols))
    axs = fig.subplots(nrows, ncols, sharex=True, sharey=sharey, squeeze=False)
    for ax in axs.flat[n:]:
        ax.remove()
    return list(axs.flat[:n])


def facet_lines(fig, data, x, y, hue, col, col_order, col_wrap=4, style=None,
                marker=None, sharey=True, title="{col_name}"):
    """One panel per ``col`` value, a line per ``hue`` value (colours shared by all
    panels, as seaborn's ``relplot``), one legend beside the panels; panel titles from
    ``title`` (``{col_var}``, ``{col_name}``).

    Returns
    -------
    list of matplotlib.axes.Axes
    """
    hue_order = list(dict.fromkeys(data[hue]))
    palette = dict(zip(hue_order, sns.color_palette(n_colors=len(hue_order))
                       if len(hue_order) <= 10 else sns.color_palette("husl", len(hue_order))))
    axs = facet_axes(fig, len(col_order), col_wrap, sharey=sharey)
    for k, (ax, value) in enumerate(zip(axs, col_order)):
        sub = data[data[col] == value]
        sns.lineplot(data=sub, x=x, y=y, hue=hue, hue_order=hue_order, palette=palette,
                     style=style, marker=marker, ax=ax, legend="full" if k == 0 else False,
                     estimator=None, errorbar=None)
        ax.set_title(title.format(col_var=col, col_name=value))
        ax.set(xlabel="", ylabel="")
    handles, labels = axs[0].get_legend_handles_labels()
    legend = axs[0].get_legend()
    title = legend.get_title().get_text() or None
    legend.remove()
    fig.legend(handles, labels, title=title, loc="center left", bbox_to_anchor=(1.0, 0.5),
               frameon=False)
    sns.despine(fig=fig)
    return axs


def label_facets(fig, axs, xlabel, ylabel, ncols, every_bottom=True):
    """Axis labels on the outer panels only; x tick labels on every panel with no panel
    below it (and its x label too with ``every_bottom``: the shared axes hide it)."""
    n = len(axs)
    for i, ax in enumerate(axs):
        if i % ncols == 0:
            ax.set_ylabel(ylabel)
        if i >= n - ncols:
            ax.set_xlabel(xlabel)
            ax.xaxis.set_tick_params(labelbottom=True)
            if every_bottom:
                ax.xaxis.label.set_visible(True)
