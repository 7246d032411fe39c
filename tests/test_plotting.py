"""Figures on matplotlib's object API: importing mcstudy leaves the backend alone (and
imports no python-control, whose import takes a second: the stationary baseline imports
it when it runs), drawing a figure leaves rcParams and pyplot alone, and every figure
function draws into the ``ax`` or ``fig`` it is given.

The inputs are the golden scenario's stored step results (``tests/golden/``).
"""

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from matplotlib.figure import Figure

from mcstudy.plotting import calibration, consistency, flight, sweep
from mcstudy.plotting.style import png_bytes
from mcstudy.studies.flight import FlightFigures
from mcstudy.studies.observability import ObservabilityFigures

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"

PROBE = """
import importlib, pkgutil
import matplotlib
matplotlib.use("svg")
import mcstudy
for m in pkgutil.walk_packages(mcstudy.__path__, "mcstudy."):
    if m.name != "mcstudy.__main__":
        importlib.import_module(m.name)
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
import sys
assert "control" not in sys.modules      # python-control: imported by its one analysis
rc = {k: str(v) for k, v in matplotlib.rcParams.items()}
import pandas as pd
from mcstudy.plotting.calibration import ratio_history_figure
from mcstudy.plotting.style import png_bytes
tidy = pd.read_csv("tests/golden/study/covariance/ratio_history.csv")
png_bytes(ratio_history_figure(tidy, [0.0, 200.0, 400.0, 600.0]))
changed = {k for k, v in matplotlib.rcParams.items() if str(v) != rc[k]}
assert not changed, changed
import matplotlib.pyplot as plt
assert plt.get_fignums() == [], plt.get_fignums()
assert matplotlib.get_backend() == "svg"
print("ok")
"""


def test_imports_and_figures_leave_backend_rcparams_and_pyplot_alone():
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def _doc(name):
    return json.loads((GOLDEN / "data" / f"{name}.json").read_text())


def _frame(step, name):
    return pd.read_csv(GOLDEN / "study" / step / f"{name}.csv")


@pytest.fixture(scope="module")
def sweep_frame():
    return _frame("sweep", "sweep").assign(flight_duration_h=0.25)


AX_FIGURES = {
    "ratio_bars": lambda ax: calibration.ratio_bars_figure(
        _frame("covariance", "parameters"),
        ObservabilityFigures.from_dict(_doc("observability")), ax=ax),
    "correlation": lambda ax: calibration.correlation_figure(
        ObservabilityFigures.from_dict(_doc("observability")).correlation, ax=ax),
    "flight_rms": lambda ax: flight.flight_rms_figure(
        FlightFigures.from_dict(_doc("flight")), _doc("montecarlo"), ax=ax),
    "flight_budget": lambda ax: flight.flight_budget_figure(
        FlightFigures.from_dict(_doc("flight")), ax=ax),
}


@pytest.mark.parametrize("name", sorted(AX_FIGURES))
def test_figure_draws_into_the_given_axes(name):
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    assert AX_FIGURES[name](ax) is fig
    assert ax.has_data() or ax.collections or ax.patches


def test_sweep_figures_draw_into_the_given_axes(sweep_frame):
    names = list(_doc("sweep")["axes"])
    for func in (sweep.ratios_heatmap_figure, sweep.flight_payoff_figure,
                 sweep.flight_heatmap_figure):
        fig = Figure()
        ax = fig.subplots()
        assert func(sweep_frame, names, ax=ax) is fig
        assert ax.get_title()


def test_multi_panel_figures_draw_into_the_given_figure(sweep_frame):
    cov, mc = _doc("analyze"), _doc("montecarlo")
    prior = dict(zip(_frame("covariance", "parameters")["label"],
                     _frame("covariance", "parameters")["prior_sd"]))
    cons = consistency.consistency_frame(_frame("montecarlo", "timegrid"), prior,
                                         mc["seeds"], "linear")
    draws = [
        lambda f: calibration.ratio_history_figure(_frame("covariance", "ratio_history"),
                                                   cov["segment_boundaries_s"], fig=f),
        lambda f: calibration.program_figure(_frame("covariance", "program_path"),
                                             cov["segment_boundaries_s"], fig=f),
        lambda f: consistency.consistency_figure(cons, mc["seeds"], [0.05, 0.1], "linear",
                                                 fig=f),
        lambda f: consistency.nees_figure(_frame("montecarlo", "nees"), mc, [0.05], fig=f),
        lambda f: consistency.group_nees_figure(_frame("montecarlo", "nees"), fig=f),
        lambda f: flight.end_to_end_figure(_frame("montecarlo", "flight_seeds"), mc, fig=f),
        lambda f: sweep.ratios_lines_figure(sweep_frame, list(_doc("sweep")["axes"]), fig=f),
    ]
    for draw in draws:
        fig = Figure()
        assert draw(fig) is fig and fig.axes
        assert png_bytes(fig)[:8] == b"\x89PNG\r\n\x1a\n"


def _log_panels(style):
    """A figure of log-axis panels that exercise the layout of empty minor labels: a
    decade and six decades, shared x with hidden inner labels, an inverted axis, a log
    axis with no major tick in view, axis labels and titles."""
    import numpy as np
    from matplotlib.ticker import NullFormatter

    from mcstudy.plotting.style import finish, new_figure, theme, tidy_log_axis
    with theme(style):
        fig = new_figure((7, 5), style=style)
        axs = fig.subplots(2, 2, sharex="col")
        t = np.linspace(1.0, 9.0, 50)
        axs[0, 0].plot(t, 1 + t / 10)
        axs[0, 1].plot(t, 10.0 ** (t - 3))
        axs[1, 0].plot(t, 2 + 0.7 * t)             # no major tick in view: minor ticks
        axs[1, 0].set_yscale("log")                 # alone place the axis label
        axs[1, 0].set_ylim(2.0, 8.5)
        axs[1, 1].plot(10.0 ** t, t * 1e-3)
        axs[0, 0].set_yscale("log")
        axs[0, 1].set_yscale("log")
        axs[1, 1].set_xscale("log")
        axs[1, 1].invert_xaxis()
        for ax in axs.flat:
            ax.set_ylabel("y (m)")
            ax.set_title("panel")
        axs[1, 0].set_xlabel("time (h)")
        tidy_log_axis(axs[0, 0])
        tidy_log_axis(axs[0, 1])
        tidy_log_axis(axs[1, 1], which="x")
        axs[1, 0].yaxis.set_minor_formatter(NullFormatter())
        return finish(fig)


def _titled_panels(style):
    """Panels whose titles have something above the axes, beside plain ones: a twin x
    axis at the top, x tick labels at the top, a y offset text under a title, a title on
    a pad of 0 with descenders, left and centre titles on one axes; a suptitle and a
    figure legend outside the panels, below them."""
    import numpy as np

    from mcstudy.plotting.style import finish, new_figure, theme
    with theme(style):
        fig = new_figure((7, 4.5), style=style)
        axs = fig.subplots(2, 3)
        t = np.linspace(0.0, 1.0, 20)
        for ax in axs.flat:
            ax.plot(t, t ** 2, label="t squared")
        axs[0, 0].twiny().plot(10 * t, t)
        axs[0, 0].set_title("twin at the top")
        axs[0, 1].tick_params(axis="x", labeltop=True)
        axs[0, 1].set_title("labels at the top")
        axs[0, 2].plot(t, 1e6 + t * 1e-1)
        axs[0, 2].set_title("offset text", loc="left")
        axs[1, 0].set_title("gyp, on no pad", pad=0)
        axs[1, 1].set_title("beta_x", pad=3, fontsize="medium")
        axs[1, 2].set_title("left", loc="left")
        axs[1, 2].set_title("centre")
        fig.legend(*axs[1, 1].get_legend_handles_labels(), loc="outside lower center")
        fig.suptitle("A suptitle above the legend and the panels")
        return finish(fig)


def _reference_png(build, style, dpi=None):
    """The figure ``build(style)`` saved by matplotlib alone: every minor tick made in
    its theme, the titles placed automatically."""
    import io

    from mcstudy.plotting import style as st
    fig = build(style)
    with st.theme(style):
        for ax in fig.axes:
            for a in (ax.xaxis, ax.yaxis):
                a.get_minor_ticks()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi or st.DPI, bbox_inches="tight")
    return buf.getvalue()


@pytest.mark.parametrize("style", ["whitegrid", "ticks"])
def test_drawing_one_inert_minor_tick_is_drawing_them_all(style):
    """png_bytes draws one of the minor ticks that draw nothing (style._one_inert_minor_
    tick): the PNG equals the figure drawn with every minor tick made in its theme, and
    the figure keeps its own minor locators. ``ticks`` shows its minor ticks (nothing is
    dropped); ``whitegrid`` hides them (they are dropped)."""
    from mcstudy.plotting import style as st
    fig = _log_panels(style)
    axes = [a for ax in fig.axes for a in (ax.xaxis, ax.yaxis)]
    locators = [(a.get_minor_locator(), a.isDefault_minloc) for a in axes]
    assert any(st._inert_minor(a) for a in axes) == (style == "whitegrid")
    fast = png_bytes(fig)
    assert [(a.get_minor_locator(), a.isDefault_minloc) for a in axes] == locators
    assert fast == _reference_png(_log_panels, style)


@pytest.mark.parametrize("style", ["whitegrid", "ticks"])
def test_titles_legends_and_panels_do_not_overlap(style):
    """Laid out by matplotlib's constrained layout (:func:`mcstudy.plotting.style.
    new_figure`) and drawn by png_bytes: the suptitle, the figure legend and every
    panel (its title, tick labels and axis labels included) are boxes that overlap
    none of the others, and all lie inside the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = _titled_panels(style)
    assert fig.get_layout_engine() is not None
    assert png_bytes(fig)[:8] == b"\x89PNG\r\n\x1a\n"
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)                        # the layout of the figure's own resolution
    main = fig.axes[:6]                       # (the twin shares its panel's box)
    (suptitle,) = [t for t in fig.texts if t.get_text() == fig.get_suptitle()]
    boxes = ([suptitle.get_window_extent(renderer)]
             + [leg.get_window_extent(renderer) for leg in fig.legends]
             + [ax.get_tightbbox(renderer, bbox_extra_artists=[]) for ax in main])
    boxes[2] = boxes[2].union([boxes[2], fig.axes[6].get_tightbbox(renderer)])
    assert len(boxes) == 8
    for k, a in enumerate(boxes):
        assert a.x0 >= 0 and a.y0 >= 0 and a.x1 <= fig.bbox.x1 and a.y1 <= fig.bbox.y1, k
        for m, b in enumerate(boxes[:k]):
            assert not a.overlaps(b), (m, k, a, b)
