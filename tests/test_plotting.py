"""Figures on matplotlib's object API: importing mcstudy leaves the backend alone, drawing
a figure leaves rcParams and pyplot alone, and every figure function draws into the
``ax`` or ``fig`` it is given.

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
    "ratio_bars": lambda ax: calibration.ratio_bars_figure(_frame("covariance", "parameters"),
                                                           _doc("observability"), ax=ax),
    "correlation": lambda ax: calibration.correlation_figure(
        _doc("observability")["correlation"], ax=ax),
    "flight_rms": lambda ax: flight.flight_rms_figure(_doc("flight"), _doc("montecarlo"),
                                                      ax=ax),
    "flight_budget": lambda ax: flight.flight_budget_figure(_doc("flight")["budget_km"],
                                                            ax=ax),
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
