"""Reports: tables (CSV, Markdown), seaborn figures and the self-contained HTML report.

A report is assembled in a temporary folder beside its destination and moved into
place at the end, so an interrupted run never leaves a half-written report.

The full report (:func:`build_report`, ``mcstudy report``) runs the scenario end to end
in steps -- covariance analysis, Monte Carlo with every estimator, observability, flight,
sweeps -- and writes ``index.html`` (figures embedded as data URIs, no external URL),
the figures as PNG in ``figures/``, every table as CSV in ``tables/`` and the raw
results as JSON in ``data/``. Each step's results are cached as JSON and CSV in
``<out>/.cache/report/<key>/<step>/`` and each figure as PNG beside them; the key holds
the scenario hash, the package version, the number of seeds and a fingerprint of the
package's source (so results computed by other code are never reused).
"""

import base64
import difflib
import hashlib
import html
import io
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from mcstudy import __version__, units  # noqa: E402
from mcstudy.config.scenario import ScenarioError  # noqa: E402
from mcstudy.model.errormodel import LAYOUT  # noqa: E402

PACKAGE_DIR = Path(__file__).resolve().parents[1]  #: the mcstudy package folder
DPI = 100


def parameter_table(result):
    """Per-parameter table of a covariance analysis, in scenario-file units.

    Returns
    -------
    pandas.DataFrame
        Columns ``label, group, unit, prior_sd, posterior_sd, ratio`` in state order.
    """
    return pd.DataFrame({
        "label": LAYOUT.labels,
        "group": [LAYOUT.group_of(lbl) for lbl in LAYOUT.labels],
        "unit": LAYOUT.units,
        "prior_sd": result.prior_sd / LAYOUT.to_si,
        "posterior_sd": result.posterior_sd / LAYOUT.to_si,
        "ratio": result.ratio,
    })


def ratio_history_frame(result, every_s=60.0):
    """Tidy sigma/prior history on a grid of ``every_s`` (plus the end).

    Columns ``time_s, time_h, label, group, ratio``.
    """
    t = result.times_s
    step = max(1, int(round(every_s / (t[1] - t[0]))))
    idx = np.unique(np.r_[np.arange(0, len(t), step), len(t) - 1])
    wide = pd.DataFrame(result.ratio_history[idx], columns=LAYOUT.labels)
    wide["time_s"] = t[idx]
    tidy = wide.melt(id_vars="time_s", var_name="label", value_name="ratio")
    tidy["time_h"] = tidy["time_s"] / units.HOUR
    tidy["group"] = tidy["label"].map({lbl: LAYOUT.group_of(lbl) for lbl in LAYOUT.labels})
    return tidy


def ratio_history_figure(tidy, boundaries_s):
    """Figure: sigma/prior of every parameter versus time, one panel per group.

    Parameters
    ----------
    tidy : pandas.DataFrame
        :func:`ratio_history_frame`.
    boundaries_s : sequence of float
        Segment start times and the end time, s.
    """
    sns.set_theme(style="whitegrid", context="notebook")
    grid = sns.relplot(data=tidy, x="time_h", y="ratio", hue="label", col="group",
                       col_wrap=4, kind="line", height=2.8, aspect=1.2,
                       facet_kws={"sharey": True, "legend_out": True})
    grid.set(yscale="log")
    tidy_log_axis(grid.axes.flat[0])
    for ax in grid.axes.flat:
        for b in list(boundaries_s)[1:-1]:
            ax.axvline(b / units.HOUR, color="0.4", ls="--", lw=0.8)
        for level in (0.5, 0.9):
            ax.axhline(level, color="0.6", ls=":", lw=0.8)
    grid.set_axis_labels("time [h]", "filter sigma / prior sigma [1]")
    grid.set_titles("{col_name}")
    grid.figure.suptitle("How far the calibration shrinks each parameter's uncertainty "
                         "(dashed: segment boundaries; dotted: 0.5 and 0.9; lower is better)",
                         y=1.02)
    return grid.figure


def markdown_table(df, floatfmt=".4g"):
    """A pandas frame as a GitHub Markdown table (no optional dependency needed)."""
    def fmt(v):
        return format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


@contextmanager
def atomic_directory(dest, carry_over=False):
    """Yield a temporary folder that replaces ``dest`` only if the block succeeds.

    With ``carry_over``, entries of the old ``dest`` that the new content does not have
    (caches, the outputs of other commands) are moved into the new folder first.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)          # mkdtemp's 0700 would hide the report
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if dest.exists():
        if carry_over:
            for entry in dest.iterdir():
                if not (tmp / entry.name).exists():
                    os.replace(entry, tmp / entry.name)
        old = dest.parent / f".{dest.name}.old.{os.getpid()}"
        os.replace(dest, old)
    os.replace(tmp, dest)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_legacy_files(scenario, table, tidy, doc, folder, png=None):
    """``covariance.csv``, ``covariance.md`` and ``sigma_over_prior.png`` into ``folder``.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`parameter_table`.
    tidy : pandas.DataFrame
        :func:`ratio_history_frame`.
    doc : dict
        :func:`analysis_doc`.
    png : bytes, optional
        The ratio-history figure, when it is already drawn.
    """
    folder = Path(folder)
    table.to_csv(folder / "covariance.csv", index=False)
    head = (f"# Covariance analysis: {scenario.name}\n\n{scenario.description}\n\n"
            f"- duration: {doc['duration_s']:g} s ({doc['steps']} steps)\n"
            f"- maximum tilt: {doc['max_tilt_deg']:.2f} deg\n"
            f"- scenario hash: `{scenario.hash}`\n\n"
            "Sigmas in scenario-file units; ratio = posterior / prior sigma.\n\n")
    (folder / "covariance.md").write_text(head + markdown_table(table))
    if png is None:
        fig = ratio_history_figure(tidy, doc["segment_boundaries_s"])
        fig.savefig(folder / "sigma_over_prior.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    else:
        (folder / "sigma_over_prior.png").write_bytes(png)


def analysis_doc(scenario, result):
    """The ``mcstudy analyze --json`` object plus the program's segment boundaries."""
    params = [{"label": lbl, "unit": LAYOUT.units[i],
               "prior_sd": float(result.prior_sd[i] / LAYOUT.to_si[i]),
               "posterior_sd": float(result.posterior_sd[i] / LAYOUT.to_si[i]),
               "ratio": float(result.ratio[i])} for i, lbl in enumerate(LAYOUT.labels)]
    return {"scenario": scenario.name, "duration_s": result.duration_s, "steps": result.steps,
            "max_tilt_deg": float(np.degrees(result.max_tilt_rad)), "parameters": params,
            "segment_boundaries_s": [float(b) for b in result.segment_boundaries_s]}


def montecarlo_tables(result):
    """Tidy tables of a Monte Carlo result, in scenario-file units.

    Returns
    -------
    dict of pandas.DataFrame
        ``parameters`` (final time, one row per estimator and parameter), ``timegrid``
        (one row per estimator, grid time and parameter), ``nees`` (ANEES per estimator,
        grid time and group, with its band), ``seeds`` (one row per estimator and seed:
        final NEES, group NEES, iterations, status), ``nees_by_seed`` (one row per
        estimator and seed, one column per grid time: the NEES of that seed).
    """
    from mcstudy.estimation.consistency import anees_band, rms_ratio_interval
    from mcstudy.studies.montecarlo import summary_dict

    doc = summary_dict(result)
    rows = []
    for name, e in doc["estimators"].items():
        for p in e["parameters"]:
            rows.append({"estimator": name, "group": LAYOUT.group_of(p["label"]), **{
                k: v for k, v in p.items() if k != "rms_over_sd_ci"},
                "rms_over_sd_ci_low": p["rms_over_sd_ci"][0],
                "rms_over_sd_ci_high": p["rms_over_sd_ci"][1]})
    parameters = pd.DataFrame(rows)
    grid, nees_rows, seed_frames, by_seed = [], [], [], []
    t = result.times_s
    sizes = {g: s.stop - s.start for g, s in LAYOUT.group_slices.items()}
    for name, s in result.estimators.items():
        lo, hi = rms_ratio_interval(s.rms_over_sd, s.n_seeds)
        for i, label in enumerate(LAYOUT.labels):
            f = LAYOUT.to_si[i]
            grid.append(pd.DataFrame({
                "estimator": name, "time_s": t, "label": label, "group": LAYOUT.group_of(label),
                "mean_error": s.mean_error[:, i] / f, "rms_error": s.rms_error[:, i] / f,
                "mean_sd": s.mean_sd[:, i] / f, "rms_over_sd": s.rms_over_sd[:, i],
                "rms_over_sd_ci_low": lo[:, i], "rms_over_sd_ci_high": hi[:, i]}))
        band = anees_band(s.n_seeds, LAYOUT.n)
        nees_rows.append(pd.DataFrame({"estimator": name, "time_s": t, "group": "all",
                                       "dof": LAYOUT.n, "anees": s.anees,
                                       "band_low": band[0], "band_high": band[1]}))
        for j, g in enumerate(LAYOUT.groups):
            b = anees_band(s.n_seeds, sizes[g])
            nees_rows.append(pd.DataFrame({"estimator": name, "time_s": t, "group": g,
                                           "dof": sizes[g], "anees": s.group_anees[:, j],
                                           "band_low": b[0], "band_high": b[1]}))
        sf = pd.DataFrame({"estimator": name, "seed": np.arange(s.n_seeds),
                           "nees_final": s.nees_final, "iterations": s.iterations,
                           "converged": s.converged, "finite": s.finite})
        for j, g in enumerate(LAYOUT.groups):
            sf[f"nees_{g}"] = s.group_nees_final[:, j]
        seed_frames.append(sf)
        wide = pd.DataFrame(s.nees_grid, columns=[f"t_{x:g}s" for x in t])
        wide.insert(0, "seed", np.arange(s.n_seeds))
        wide.insert(0, "estimator", name)
        by_seed.append(wide)
    nees_t = pd.concat(nees_rows, ignore_index=True)
    nees_t["inside_band"] = (nees_t["anees"] >= nees_t["band_low"]) & (
        nees_t["anees"] <= nees_t["band_high"])
    return {"parameters": parameters, "timegrid": pd.concat(grid, ignore_index=True),
            "nees": nees_t, "seeds": pd.concat(seed_frames, ignore_index=True),
            "nees_by_seed": pd.concat(by_seed, ignore_index=True)}


def flight_seeds_frame(flight):
    """Each seed's end-to-end flight error per estimator (``flight_seeds.csv``)."""
    return pd.concat([pd.DataFrame({
        "estimator": name, "rank": np.arange(len(f["ecdf"]["error_km"])),
        "error_km": f["ecdf"]["error_km"], "ecdf": f["ecdf"]["probability"]})
        for name, f in flight.items()], ignore_index=True)


def write_montecarlo(result, out_dir, flight=None):
    """Write a Monte Carlo result: ``summary.json`` and the tables of
    :func:`montecarlo_tables` as CSV, atomically into ``out_dir``; with end-to-end
    ``flight`` figures also ``flight_seeds.csv`` (each seed's 1-h error, per estimator)."""
    from mcstudy.studies.montecarlo import summary_dict

    tables = montecarlo_tables(result)
    if flight is not None:
        tables["flight_seeds"] = flight_seeds_frame(flight)
    with atomic_directory(out_dir) as tmp:
        (tmp / "summary.json").write_text(json.dumps(summary_dict(result, flight), indent=1)
                                          + "\n")
        for name, df in tables.items():
            df.to_csv(tmp / f"{name}.csv", index=False)


AXIS_LABELS = {"tilt_deg": "maximum tilt [deg]", "segments": "segments kept [count]"}


def plot_sweep(frame, axes, out_dir):
    """Figures of a sweep: ratios heat map, ratio lines per group, flight payoff (and a
    flight heat map for two-axis grids). Returns the file names written."""
    names = list(axes)
    first = names[0]
    xlabel = AXIS_LABELS.get(first, first)
    hours = f"{frame['flight_duration_h'].iloc[0]:g}-h " if "flight_duration_h" in frame else ""
    out_dir = Path(out_dir)
    written = []
    sns.set_theme(style="whitegrid", context="notebook")
    pts = frame.drop_duplicates(subset=names)
    point_label = pts[names].astype(str).agg(", ".join, axis=1)
    key = frame[names].astype(str).agg(", ".join, axis=1)
    wide = frame.assign(point=key).pivot_table(index="label", columns="point", values="ratio",
                                               sort=False)
    wide = wide.reindex(index=list(LAYOUT.labels), columns=list(point_label))
    fig, ax = plt.subplots(figsize=(1.2 + 0.55 * wide.shape[1], 7.5))
    sns.heatmap(np.log10(wide), ax=ax, cmap="viridis_r", vmin=-3, vmax=0,
                cbar_kws={"label": "log10(posterior / prior sigma) [1]"})
    ax.set_xlabel(", ".join(names))
    ax.set_ylabel("parameter")
    ax.set_title("Observability over the grid (dark: well estimated)")
    fig.savefig(out_dir / "ratios_heatmap.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    written.append("ratios_heatmap.png")
    numeric = np.issubdtype(frame[first].dtype, np.number)
    if numeric:
        g = sns.relplot(data=frame, x=first, y="ratio", hue="label", col="group", col_wrap=4,
                        kind="line", height=2.6, aspect=1.2,
                        style=names[1] if len(names) > 1 else None, marker="o")
        g.set(yscale="log")
        g.set_axis_labels(xlabel, "posterior / prior sigma [1]")
        g.figure.suptitle(f"Posterior/prior sigma against {xlabel} (lower is better)", y=1.02)
        g.figure.savefig(out_dir / "ratios_lines.png", dpi=110, bbox_inches="tight")
        plt.close(g.figure)
        written.append("ratios_lines.png")
    fl = pts.melt(id_vars=names, value_vars=["flight_uncalibrated_km", "flight_calibrated_km"],
                  var_name="case", value_name="km")
    fl["case"] = fl["case"].str.replace("flight_", "").str.replace("_km", "")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    sns.lineplot(data=fl, x=first, y="km", hue="case",
                 style=names[1] if len(names) > 1 else None, marker="o", ax=ax)
    ax.set_yscale("log")
    sns.move_legend(ax, "upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{hours}RMS horizontal position error at the end [km]")
    ax.set_title("Flight payoff of the calibration across the grid")
    fig.savefig(out_dir / "flight.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    written.append("flight.png")
    if len(names) == 2:
        hm = pts.pivot_table(index=names[1], columns=first, values="flight_calibrated_km")
        fig, ax = plt.subplots(figsize=(1.5 + 0.9 * hm.shape[1], 1.2 + 0.6 * hm.shape[0]))
        sns.heatmap(hm, annot=True, fmt=".3g", cmap="magma_r", ax=ax,
                    cbar_kws={"label": f"calibrated {hours}RMS position error [km]"})
        ax.set(xlabel=xlabel, ylabel=AXIS_LABELS.get(names[1], names[1]))
        ax.set_title("Calibrated flight error over the grid (lower is better)")
        fig.savefig(out_dir / "flight_heatmap.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append("flight_heatmap.png")
    return written


def write_sweep(frame, doc, axes, out_dir):
    """Write a sweep: ``sweep.csv`` (tidy), ``summary.json`` and its figures, atomically."""
    with atomic_directory(out_dir) as tmp:
        frame.to_csv(tmp / "sweep.csv", index=False)
        (tmp / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
        plot_sweep(frame, axes, tmp)


# ======================================================================================
# The full report (``mcstudy report``): settings read from the scenario's [report]
# ======================================================================================

REPORT_KEYS = ("sweep_tilt_deg", "sweep_segments", "flight_validate_draws")
DEFAULT_TILTS_DEG = (5.0, 10.0, 20.0, 30.0, 45.0, 60.0)
DEFAULT_MAX_SEGMENTS = 3
DEFAULT_VALIDATE_DRAWS = 3
CLOSED_LOOP_NOTE = "Closed-loop comparison left out of this report."
CLOSED_LOOP_SEEDS = 100  #: seeds per scheme and prior case of the closed-loop comparison


@dataclass(frozen=True)
class ReportSettings:
    """What the report runs beyond the scenario's own sections.

    Attributes
    ----------
    tilts_deg : tuple of float
        Maximum tilts of the tilt sweep, deg (empty: no tilt axis).
    segments : tuple of int
        Segment counts of the segment sweep (empty: no segment axis).
    validate_draws : int
        Nonlinear navigation runs that check the flight error model (0: none).
    user_sweep : bool
        True when a sweep axis was given in ``[report]`` (its errors are then input
        errors; default axes that cannot be built are left out with a note).
    notes : tuple of str
        Why a default part was left out.
    """

    tilts_deg: tuple = DEFAULT_TILTS_DEG
    segments: tuple = (1, 2, 3)
    validate_draws: int = DEFAULT_VALIDATE_DRAWS
    user_sweep: bool = False
    notes: tuple = ()


def _report_error(scenario, key, what):
    return ScenarioError(f"{scenario.source or '<scenario>'}: [report] {key}: {what}")


def _numbers(scenario, key, value, integer=False):
    """A list of finite numbers (whole numbers with ``integer``), booleans refused."""
    kind = "whole numbers" if integer else "numbers"
    if not isinstance(value, list):
        raise _report_error(scenario, key, f"expected a list of {kind}, got "
                                           f"{type(value).__name__} {value!r}")
    for v in value:
        ok = (isinstance(v, int) if integer else isinstance(v, (int, float)))
        if isinstance(v, bool) or not ok or not math.isfinite(v):
            raise _report_error(scenario, key, f"expected a list of {kind}, got {v!r}")
    if len(set(value)) != len(value):
        raise _report_error(scenario, key, "values must not repeat")
    return tuple(value)


def report_settings(scenario):
    """Validate the scenario's ``[report]`` section and fill in the defaults.

    Keys: ``sweep_tilt_deg`` (maximum tilts, deg, in (0, 180); ``[]`` switches the tilt
    sweep off), ``sweep_segments`` (segment counts within 1..number of segments; ``[]``
    switches it off), ``flight_validate_draws`` (whole number >= 0).

    Raises
    ------
    ScenarioError
        One line naming the file, ``[report]`` and the key.
    """
    from mcstudy.studies.sweep import tilting
    table = scenario.sections.get("report", {})
    for key in table:
        if key not in REPORT_KEYS:
            close = difflib.get_close_matches(str(key), REPORT_KEYS, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise _report_error(scenario, key, f"unknown key{hint}")
    segs = scenario.program.segments
    n, tilts_ok = len(segs), any(tilting(s) for s in segs)
    notes = []
    if "sweep_tilt_deg" in table:
        tilts = _numbers(scenario, "sweep_tilt_deg", table["sweep_tilt_deg"])
        if any(not 0.0 < t < 180.0 for t in tilts):
            raise _report_error(scenario, "sweep_tilt_deg", f"tilts must lie in (0, 180) deg, "
                                                            f"got {list(tilts)}")
        if tilts and not tilts_ok:
            raise _report_error(scenario, "sweep_tilt_deg", "the program has no tilting "
                                                            "segment (no x or y rate) to scale")
    else:
        tilts = DEFAULT_TILTS_DEG if tilts_ok else ()
        if not tilts_ok:
            notes.append("tilt sweep left out: the program has no tilting segment")
    if "sweep_segments" in table:
        counts = _numbers(scenario, "sweep_segments", table["sweep_segments"], integer=True)
        if any(not 1 <= c <= n for c in counts):
            raise _report_error(scenario, "sweep_segments", f"segment counts must lie in "
                                                            f"1..{n}, got {list(counts)}")
    else:
        counts = tuple(range(1, min(DEFAULT_MAX_SEGMENTS, n) + 1)) if n >= 2 else ()
        if n < 2:
            notes.append("segment sweep left out: the program has a single segment")
    draws = table.get("flight_validate_draws", DEFAULT_VALIDATE_DRAWS)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 0:
        raise _report_error(scenario, "flight_validate_draws",
                            f"expected a whole number >= 0, got {draws!r}")
    user = "sweep_tilt_deg" in table or "sweep_segments" in table
    return ReportSettings(tuple(float(t) for t in tilts), tuple(int(c) for c in counts),
                          int(draws), user, tuple(notes))


def plan_sweep(scenario, settings):
    """Build the sweep grid before anything is written.

    Returns
    -------
    (grid, note) : ((dict, list) or None, str or None)
        The axes and points of :func:`mcstudy.scenario.sweep_grid`, or None with the
        reason when there is nothing to sweep.

    Raises
    ------
    ScenarioError
        When axes given in ``[report]`` cannot be built.
    """
    from mcstudy.studies.sweep import sweep_grid
    if not settings.tilts_deg and not settings.segments:
        return None, "no sweep axis applies to this program"
    if not scenario.source:
        return None, "the scenario was not read from a file, so it cannot be rebuilt"
    try:
        grid = sweep_grid(scenario.source, list(settings.tilts_deg) or None,
                          list(settings.segments) or None)
    except ScenarioError as e:
        if settings.user_sweep:
            raise
        return None, f"the default sweep cannot be built for this program: {e}"
    return grid, None


# ======================================================================================
# Cache: each step's results as JSON + CSV, each figure as PNG
# ======================================================================================

def source_fingerprint(names=None, exclude=("cli", "bench.py", "__main__.py")):
    """SHA-256 of the package's source files (paths relative to the package: ``names``,
    or all but those under ``exclude``)."""
    h = hashlib.sha256()
    for p in sorted(PACKAGE_DIR.rglob("*.py")):
        rel = p.relative_to(PACKAGE_DIR).as_posix()
        top = rel.split("/")[0]
        if (names is not None and rel not in names) or (names is None and top in exclude):
            continue
        h.update(rel.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def cache_key(scenario):
    """Key of a scenario's cached results: scenario hash, package version, seeds and the
    fingerprint of the computing modules' source (this one included: it holds the steps)."""
    return (f"{scenario.hash[:24]}-v{__version__}-seeds{scenario.montecarlo.seeds}"
            f"-src{source_fingerprint()[:12]}")


def figure_key():
    """Fingerprint of what draws the figures: this module and the plotting libraries."""
    text = source_fingerprint(names=("report/core.py",)) + matplotlib.__version__ + sns.__version__
    return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass
class StepData:
    """Results of one step: a JSON-ready document, tables, and where they came from.

    ``meta`` holds ``wall_time_s`` (of the computation), ``computed_at`` (UTC),
    ``git`` and ``version`` of the code that computed them, and ``source``
    (``computed`` or ``cache``).
    """

    doc: dict
    frames: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)


def _write_bytes_atomic(path, data):
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


class ReportCache:
    """Step results and figures under ``root / key``; every entry is written atomically.

    Parameters
    ----------
    root : path
        ``<out>/.cache/report``.
    key : str
        :func:`cache_key`.
    """

    def __init__(self, root, key):
        self.root = Path(root)
        self.dir = self.root / key
        self.figures = self.dir / f"figures-{figure_key()}"

    def load(self, step):
        """The cached :class:`StepData` of ``step``, or None."""
        d = self.dir / step
        try:
            meta = json.loads((d / "meta.json").read_text())
            doc = json.loads((d / "doc.json").read_text())
            frames = {n: pd.read_csv(d / f"{n}.csv") for n in meta["frames"]}
        except (OSError, ValueError, KeyError):
            return None
        return StepData(doc, frames, {**meta, "source": "cache"})

    def save(self, step, data):
        """Store a step; its folder appears whole or not at all."""
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{step}.", dir=self.dir))
        try:
            (tmp / "doc.json").write_text(json.dumps(data.doc))
            for name, df in data.frames.items():
                df.to_csv(tmp / f"{name}.csv", index=False)
            meta = {**data.meta, "frames": list(data.frames)}
            (tmp / "meta.json").write_text(json.dumps(meta))
            final = self.dir / step
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    def load_figures(self, spec):
        """PNG bytes of a figure spec's files, or None."""
        d = self.figures / spec
        try:
            names = json.loads((d / "manifest.json").read_text())
            return {n: (d / f"{n}.png").read_bytes() for n in names}
        except (OSError, ValueError):
            return None

    def save_figures(self, spec, pngs):
        d = self.figures / spec
        d.mkdir(parents=True, exist_ok=True)
        for name, data in pngs.items():
            _write_bytes_atomic(d / f"{name}.png", data)
        _write_bytes_atomic(d / "manifest.json", json.dumps(list(pngs)).encode())

    def prune(self, keep=3):
        """Remove all but the ``keep`` most recent keys (and stale figure folders)."""
        if not self.root.is_dir():
            return
        others = sorted((p for p in self.root.iterdir() if p.is_dir() and p != self.dir
                         and not p.name.startswith(".")),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for p in others[keep - 1:]:
            shutil.rmtree(p, ignore_errors=True)
        if self.dir.is_dir():
            for p in self.dir.glob("figures-*"):
                if p != self.figures:
                    shutil.rmtree(p, ignore_errors=True)


# ======================================================================================
# Steps: each computes one part of the report from the library's public functions
# ======================================================================================

@dataclass(frozen=True)
class RunContext:
    """How steps run: worker processes, progress bars, the sweep's point cache."""

    jobs: int = 1
    progress: bool = False
    sweep_cache: Path = None


def _bar(ctx, total, unit, desc):
    from tqdm import tqdm
    return tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, disable=not ctx.progress)


def program_path_frame(program, points=1500):
    """Tilt and the gravity direction in platform (model-frame) axes over the program.

    Returns
    -------
    pandas.DataFrame
        ``time_s, time_h, segment, tilt_deg, gravity_1, gravity_2, gravity_3`` (the unit
        vector of gravity, pointing down, in platform axes ``y``: ``-L e3``).
    """
    from mcstudy.model.program import model_attitude, segment_index, tilt_rad
    t = np.unique(np.r_[np.linspace(0.0, program.duration_s, points), program.boundaries_s])
    L = model_attitude(program, t)
    g = -L[:, :, 2]
    return pd.DataFrame({"time_s": t, "time_h": t / units.HOUR,
                         "segment": segment_index(program, t) + 1,
                         "tilt_deg": np.degrees(tilt_rad(L)), "gravity_1": g[:, 0],
                         "gravity_2": g[:, 1], "gravity_3": g[:, 2]})


def segment_frame(program):
    """One row per segment: rate vector, duration and the tilt at its end."""
    from mcstudy.model.program import model_attitude, tilt_rad
    b = program.boundaries_s
    end_tilt = np.round(np.degrees(tilt_rad(model_attitude(program, b[1:]))), 6)
    rates = program.rates / units.DEG_PER_H
    return pd.DataFrame({"segment": np.arange(1, len(program.segments) + 1),
                         "rate_x_deg_per_h": rates[:, 0], "rate_y_deg_per_h": rates[:, 1],
                         "rate_z_deg_per_h": rates[:, 2], "start_h": b[:-1] / units.HOUR,
                         "duration_h": np.diff(b) / units.HOUR, "end_tilt_deg": end_tilt})


def step_covariance(scenario, settings, ctx, steps):
    """Covariance analysis of the program (the paper's filter), and the program's path."""
    from mcstudy.estimation.covariance import analyze
    ca = analyze(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    return StepData(analysis_doc(scenario, ca), {
        "parameters": parameter_table(ca), "ratio_history": ratio_history_frame(ca),
        "program_path": program_path_frame(scenario.program),
        "segments": segment_frame(scenario.program)})


def step_montecarlo(scenario, settings, ctx, steps):
    """Monte Carlo with the scenario's ``[montecarlo]`` settings and the end-to-end flight."""
    from mcstudy.studies.montecarlo import run_montecarlo, summary_dict
    cfg = scenario.montecarlo
    with _bar(ctx, cfg.seeds, "seed", f"Monte Carlo {scenario.name}") as bar:
        result = run_montecarlo(scenario, cfg, jobs=ctx.jobs, progress=bar.update)
    from mcstudy.studies.flight import scenario_end_to_end
    flight = scenario_end_to_end(scenario, result)
    tables = montecarlo_tables(result)
    frames = {k: tables[k] for k in ("parameters", "timegrid", "nees", "seeds")}
    frames["flight_seeds"] = flight_seeds_frame(flight)
    doc = summary_dict(result, flight)
    doc["estimators_run"] = list(cfg.estimators)
    return StepData(doc, frames)


def montecarlo_view(scenario, mc_doc):
    """RMS error / prior sigma of the estimator expected to be consistent, its seeds and
    name (or three Nones)."""
    from mcstudy.studies.observability import montecarlo_ratios
    return montecarlo_ratios(scenario, mc_doc)


def step_observability(scenario, settings, ctx, steps):
    """The three observability views (the Monte Carlo one from this report's run) and
    the structural case with Earth rate off."""
    from mcstudy.studies.observability import (
        analyze_observability,
        earth_rate_off,
        observability_dict,
    )
    rms, seeds, name = montecarlo_view(scenario, steps["montecarlo"].doc)
    res = analyze_observability(scenario, rms, seeds)
    doc = observability_dict(scenario, res, analyze_observability(earth_rate_off(scenario)))
    doc["mc_estimator"], doc["mc_seeds"] = name, seeds
    return StepData(doc)


def flight_variants(scenario, res, L_end):
    """Final RMS position error under each take-off and azimuth assumption.

    Returns
    -------
    pandas.DataFrame
        ``case, assumption, setting, rms_position_km, scenario_setting``.
    """
    from mcstudy.config.scenario import ATTITUDES_CAL, ATTITUDES_UNCAL, AZIMUTHS
    from mcstudy.studies.flight import flight_analysis
    cfg, memo = res.config, {}

    def final_km(c, case):
        key = (c.uncalibrated_attitude, c.calibrated_attitude, c.platform_azimuth)
        if key not in memo:
            memo[key] = res if c == cfg else flight_analysis(
                c, scenario.site, scenario.prior.sd_si, res.posterior_cov, L_end)
        return float(getattr(memo[key], case).rms_position_m[-1] / units.KM)

    rows = []
    for case, field_name, options in (("uncalibrated", "uncalibrated_attitude", ATTITUDES_UNCAL),
                                      ("calibrated", "calibrated_attitude", ATTITUDES_CAL)):
        for opt in options:
            rows.append({"case": case, "assumption": "take-off attitude", "setting": opt,
                         "rms_position_km": final_km(replace(cfg, **{field_name: opt}), case),
                         "scenario_setting": opt == getattr(cfg, field_name)})
    for az in AZIMUTHS:
        for case in ("uncalibrated", "calibrated"):
            rows.append({"case": case, "assumption": "platform azimuth", "setting": az,
                         "rms_position_km": final_km(replace(cfg, platform_azimuth=az), case),
                         "scenario_setting": az == cfg.platform_azimuth})
    return pd.DataFrame(rows)


def step_flight(scenario, settings, ctx, steps):
    """Flight covariance analysis, its assumptions' variants and the model check."""
    from mcstudy.studies.flight import flight_dict, scenario_flight, validate
    res, L_end = scenario_flight(scenario)
    val = (validate(res.config, scenario.site, res.model, scenario.prior.sd_si,
                    draws=settings.validate_draws) if settings.validate_draws else None)
    doc = flight_dict(scenario, res, val)
    doc["duration_h"] = res.config.duration_h
    doc["config_source"] = ("the scenario's [flight]" if scenario.flight
                            else "the defaults (the scenario has no [flight] section)")
    return StepData(doc, {"variants": flight_variants(scenario, res, L_end)})


def step_sweep(scenario, settings, ctx, steps, grid):
    """Covariance and flight analyses over the tilt x segment grid."""
    from mcstudy.studies.sweep import run_sweep, sweep_dict, sweep_frame
    axes, points = grid
    with _bar(ctx, len(points), "point", f"sweep {scenario.name}") as bar:
        res = run_sweep(axes, points, jobs=ctx.jobs, cache_dir=ctx.sweep_cache,
                        progress=bar.update)
    return StepData(sweep_dict(scenario.name, res), {"sweep": sweep_frame(res)})


def git_revision():
    """Commit of the source tree mcstudy runs from (read-only git calls), or a note."""
    root = str(PACKAGE_DIR.parent)
    try:
        rev = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10)
        if rev.returncode != 0:
            return "unknown (not a git checkout)"
        dirty = subprocess.run(["git", "--no-optional-locks", "-C", root, "status",
                                "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    return rev.stdout.strip()[:12] + (" with uncommitted changes" if dirty.stdout.strip() else "")


def run_step(name, func, cache, *args):
    """Load a step from the cache or compute and store it; times either way."""
    t0 = time.perf_counter()
    data = cache.load(name)
    if data is None:
        data = func(*args)
        data.meta = {"wall_time_s": time.perf_counter() - t0, "version": __version__,
                     "git": git_revision(),
                     "computed_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        cache.save(name, data)
        data.meta["source"] = "computed"
    data.meta["this_run_s"] = time.perf_counter() - t0
    return data


def run_steps(scenario, settings, cache, ctx, grid, sweep_cached=False):
    """Every computing step, in dependency order (the sweep when there is a ``grid`` to
    evaluate or a cached result).

    Returns
    -------
    dict
        Step name to :class:`StepData`.
    """
    steps = {}
    for name, func in (("covariance", step_covariance), ("montecarlo", step_montecarlo),
                       ("observability", step_observability), ("flight", step_flight)):
        steps[name] = run_step(name, func, cache, scenario, settings, ctx, steps)
    if grid is not None or sweep_cached:
        steps["sweep"] = run_step("sweep", step_sweep, cache, scenario, settings, ctx, steps,
                                  grid)
    steps["closedloop"] = run_step("closedloop", step_closed_loop, cache, scenario, settings,
                                   ctx, steps)
    return steps


# ======================================================================================
# Figures (seaborn): each spec draws one or more figures from the steps' results
# ======================================================================================

def png_bytes(fig, dpi=DPI):
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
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


def _boundaries_h(steps):
    return [b / units.HOUR for b in steps["covariance"].doc["segment_boundaries_s"][1:-1]]


def fig_program(steps):
    """Tilt and the path of gravity in platform axes over the program."""
    path = steps["covariance"].frames["program_path"]
    sns.set_theme(style="whitegrid", context="notebook")
    fig, axs = plt.subplots(1, 3, figsize=(16, 4.4), gridspec_kw={"width_ratios": [1.2, 1.2, 1]})
    axs[0].plot(path["time_h"], path["tilt_deg"], color="C0")
    axs[0].set(xlabel="time [h]", ylabel="tilt of the platform from level [deg]",
               title="Tilt from level")
    for i in range(3):
        axs[1].plot(path["time_h"], path[f"gravity_{i + 1}"], label=f"platform axis {i + 1}")
    axs[1].set(xlabel="time [h]", ylabel="gravity direction in platform axes [1]",
               ylim=(-1.08, 1.08), title="Gravity (unit vector, down) in platform axes")
    axs[1].legend(loc="best", fontsize="small")
    for ax in axs[:2]:
        for b in _boundaries_h(steps):
            ax.axvline(b, color="0.4", ls="--", lw=0.8)
    ax = axs[2]
    sc = ax.scatter(path["gravity_1"], path["gravity_2"], c=path["time_h"], cmap="viridis", s=5)
    ax.plot(path["gravity_1"].iloc[0], path["gravity_2"].iloc[0], "ko", ms=7, label="start")
    ax.plot(path["gravity_1"].iloc[-1], path["gravity_2"].iloc[-1], "ks", ms=7, mfc="none",
            label="end")
    circle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(circle), np.sin(circle), color="0.7", lw=0.8)
    ax.set(xlim=(-1.05, 1.05), ylim=(-1.05, 1.05), aspect="equal",
           xlabel="gravity along platform axis 1 [1]", ylabel="gravity along platform axis 2 [1]",
           title="Path of gravity's tip (centre: level)")
    ax.legend(loc="upper right", fontsize="small")
    fig.colorbar(sc, ax=ax, label="time [h]", shrink=0.85)
    fig.suptitle("The calibration program: how far the platform tilts and where gravity points "
                 "in its axes (dashed: segment boundaries)", y=1.03)
    return {"program": fig}


def fig_ratio_bars(steps):
    """Posterior/prior sigma per parameter (log), coloured by group, with the Monte Carlo
    view when there is one."""
    table = steps["covariance"].frames["parameters"]
    obs = steps["observability"].doc
    sns.set_theme(style="whitegrid", context="notebook")
    fig, ax = plt.subplots(figsize=(14, 5))
    sns.barplot(data=table, x="label", y="ratio", hue="group", dodge=False, ax=ax,
                palette="tab10")
    mc = [p["mc_ratio"] for p in obs["parameters"]]
    if obs.get("mc_estimator") and None not in mc:
        lo = np.array([p["mc_ratio_ci"][0] for p in obs["parameters"]])
        hi = np.array([p["mc_ratio_ci"][1] for p in obs["parameters"]])
        mc = np.array(mc)
        ax.errorbar(np.arange(len(mc)), mc, yerr=[mc - lo, hi - mc], fmt="o", color="black",
                    ms=4, capsize=2, label=f"Monte Carlo RMS error / prior sigma "
                                           f"({obs['mc_estimator']}, {obs['mc_seeds']} seeds, "
                                           f"95% interval)")
    trans = matplotlib.transforms.blended_transform_factory(ax.transAxes, ax.transData)
    for level, text, va in ((0.5, "0.5: estimated below", "top"),
                            (0.9, "0.9: not estimated above", "bottom")):
        ax.axhline(level, color="0.3", ls=":", lw=1)
        ax.text(1.005, level, text, ha="left", va=va, fontsize="small", color="0.3",
                transform=trans)
    ax.set_yscale("log")
    ax.set_ylim(min(table["ratio"].min(), 1.0) * 0.4, 1.6)
    ax.set(xlabel="parameter", ylabel="posterior sigma / prior sigma [1]")
    ax.tick_params(axis="x", rotation=60)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.27), fontsize="small", ncol=8,
              frameon=False)
    tidy_log_axis(ax)
    ax.set_title("Which parameters the program pins down: posterior/prior sigma at the end "
                 "(short bars: well estimated; log scale)")
    return {"ratio_bars": fig}


def fig_ratio_history(steps):
    cov = steps["covariance"]
    return {"sigma_over_prior": ratio_history_figure(cov.frames["ratio_history"],
                                                     cov.doc["segment_boundaries_s"])}


def fig_correlation(steps):
    """Posterior correlation matrix at the end."""
    corr = pd.DataFrame(steps["observability"].doc["correlation"], index=LAYOUT.labels,
                        columns=LAYOUT.labels)
    sns.set_theme(style="white", context="notebook")
    fig, ax = plt.subplots(figsize=(10, 8.5))
    sns.heatmap(corr, cmap="RdBu_r", vmin=-1, vmax=1, center=0, square=True, ax=ax,
                xticklabels=True, yticklabels=True, linewidths=0.3, linecolor="white",
                cbar_kws={"label": "posterior correlation coefficient [1]", "shrink": 0.8})
    ax.set(xlabel="parameter", ylabel="parameter")
    ax.set_title("Posterior correlations at the end (deep red or blue: pairs the record "
                 "cannot tell apart)")
    return {"correlation": fig}


def consistency_frame(steps, estimator):
    """RMS error (with its 95% interval) and mean filter sigma over time, divided by the
    prior sigma, for one estimator."""
    from mcstudy.estimation.consistency import rms_ratio_interval
    mc = steps["montecarlo"]
    prior = dict(zip(steps["covariance"].frames["parameters"]["label"],
                     steps["covariance"].frames["parameters"]["prior_sd"]))
    df = mc.frames["timegrid"]
    df = df[df["estimator"] == estimator].copy()
    scale = df["label"].map(prior)
    df["rms_error_over_prior"] = df["rms_error"] / scale
    df["mean_sd_over_prior"] = df["mean_sd"] / scale
    lo, hi = rms_ratio_interval(df["rms_error_over_prior"].to_numpy(), mc.doc["seeds"])
    df["ci_low"], df["ci_high"] = lo, hi
    df["time_h"] = df["time_s"] / units.HOUR
    return df


def _facet_axes(n, ncols, width=2.6, height=2.0, sharey=True):
    """A grid of ``n`` panels (unused ones removed), shared axes, seaborn's theme."""
    nrows = int(np.ceil(n / ncols))
    fig, axs = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows),
                            sharex=True, sharey=sharey, squeeze=False)
    for ax in axs.flat[n:]:
        ax.remove()
    return fig, axs.flat[:n]


def fig_consistency(steps):
    """Per estimator: empirical RMS error with its band against the filter sigma."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    out = {}
    seeds = steps["montecarlo"].doc["seeds"]
    bounds = _boundaries_h(steps)
    for est in steps["montecarlo"].doc["estimators"]:
        df = consistency_frame(steps, est)
        sns.set_theme(style="whitegrid", context="notebook", font_scale=0.85)
        fig, axs = _facet_axes(LAYOUT.n, 6)
        for ax, (label, d) in zip(axs, df.groupby("label", sort=False)):
            ax.fill_between(d["time_h"], d["ci_low"], d["ci_high"], color="C0", alpha=0.25,
                            lw=0)
            ax.plot(d["time_h"], d["rms_error_over_prior"], color="C0", lw=1.4)
            ax.plot(d["time_h"], d["mean_sd_over_prior"], color="C3", lw=1.4, ls="--")
            for b in bounds:
                ax.axvline(b, color="0.6", ls=":", lw=0.7)
            ax.set_title(label, fontsize="medium", pad=3)
        axs[0].set_yscale("log")
        tidy_log_axis(axs[0])
        for ax in axs:
            if ax.get_subplotspec().is_first_col():
                ax.set_ylabel("value / prior sigma [1]")
            if ax.get_subplotspec().is_last_row() or ax is axs[-1] or ax in axs[-6:]:
                ax.set_xlabel("time [h]")
                ax.xaxis.set_tick_params(labelbottom=True)
        handles = [Line2D([], [], color="C0", lw=1.4), Patch(color="C0", alpha=0.25),
                   Line2D([], [], color="C3", lw=1.4, ls="--")]
        fig.legend(handles, [f"empirical RMS error ({seeds} seeds)", "its 95% interval",
                             "filter sigma (mean over seeds)"],
                   loc="lower center", ncol=3, bbox_to_anchor=(0.5, 0.925), frameon=False)
        fig.suptitle(f"{est}: does the filter's own sigma (red, dashed) match its real error "
                     "(blue)? Where the band covers the dashed line it does",
                     y=0.99, fontsize="large")
        fig.subplots_adjust(hspace=0.35, wspace=0.12, top=0.88)
        out[f"consistency_{est}"] = fig
    return out


def fig_nees(steps):
    """ANEES (all 23 states) over time against the chi-square band, per estimator."""
    mc = steps["montecarlo"]
    nees = mc.frames["nees"]
    nees = nees[nees["group"] == "all"]
    ests = list(mc.doc["estimators"])
    sns.set_theme(style="whitegrid", context="notebook")
    fig, axs = plt.subplots(1, len(ests), figsize=(6.5 * len(ests), 4.2), squeeze=False)
    for ax, est in zip(axs[0], ests):
        d = nees[nees["estimator"] == est]
        t = d["time_s"] / units.HOUR
        ax.fill_between(t, d["band_low"], d["band_high"], color="C2", alpha=0.35,
                        label="95% chi-square band")
        ax.plot(t, d["anees"], color="C0", label=f"ANEES over {mc.doc['seeds']} seeds")
        ax.axhline(LAYOUT.n, color="C2", lw=0.8, ls=":")
        ax.set_yscale("log")
        tidy_log_axis(ax)
        e = mc.doc["estimators"][est]
        word = "consistent" if e["consistent"] else "INCONSISTENT"
        ax.set(xlabel="time [h]", ylabel="average NEES (23 states) [1]",
               title=f"{est}: final ANEES {e['anees']:.4g} vs [{e['anees_band'][0]:.2f}, "
                     f"{e['anees_band'][1]:.2f}]: {word}")
        for b in _boundaries_h(steps):
            ax.axvline(b, color="0.4", ls="--", lw=0.8)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle("Average NEES over time against its 95% chi-square band (inside the band: "
                 "the filter's covariance can be trusted)", y=1.03)
    return {"nees": fig}


def fig_group_nees(steps):
    """Per-group ANEES over time with each group's band."""
    mc = steps["montecarlo"]
    nees = mc.frames["nees"]
    nees = nees[nees["group"] != "all"].copy()
    nees["time_h"] = nees["time_s"] / units.HOUR
    sns.set_theme(style="whitegrid", context="notebook")
    g = sns.FacetGrid(nees, col="group", col_wrap=4, col_order=list(LAYOUT.groups),
                      height=2.6, aspect=1.3, sharey=False)

    def draw(data, **kw):
        ax = plt.gca()
        first = data[data["estimator"] == data["estimator"].iloc[0]]
        ax.fill_between(first["time_h"], first["band_low"], first["band_high"], color="C2",
                        alpha=0.35, lw=0)
        for k, (est, d) in enumerate(data.groupby("estimator", sort=False)):
            ax.plot(d["time_h"], d["anees"], color=f"C{k}", lw=1.3, label=est)
        ax.set_yscale("log")
    g.map_dataframe(draw)
    for ax in g.axes.flat:
        tidy_log_axis(ax)
    g.set_titles("{col_name}")
    g.set_axis_labels("time [h]", "group ANEES [1]")
    g.axes.flat[0].legend(fontsize="small")
    g.figure.suptitle("NEES of each parameter group with its marginal covariance, against the "
                      "group's 95% band (green): which groups are inconsistent", y=1.03)
    return {"group_nees": g.figure}


def fig_flight_rms(steps):
    """RMS horizontal position error along the flight, uncalibrated and calibrated."""
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    fl = steps["flight"].doc
    s = fl["series"]
    t = np.array(s["time_s"]) / units.HOUR
    sns.set_theme(style="whitegrid", context="notebook")
    fig, ax = plt.subplots(figsize=(10, 5))
    a = fl["assumptions"]
    ax.plot(t, s["uncalibrated_km"], color="C3", lw=2,
            label=f"uncalibrated ({a['uncalibrated_attitude']} take-off)")
    ax.plot(t, s["calibrated_km"], color="C0", lw=2,
            label=f"calibrated ({a['calibrated_attitude']} take-off), covariance")
    if t[-1] >= 1.0 - 1e-9:
        ax.plot([1.0], [PAPER_FIGURES_KM["uncalibrated"]], "*", color="C3", ms=14,
                mec="k", label=f"paper, uncalibrated: {PAPER_FIGURES_KM['uncalibrated']:g} km")
        ax.plot([1.0], [PAPER_FIGURES_KM["calibrated"]], "v", color="C0", ms=11, mec="k",
                label=f"paper, calibrated: at most {PAPER_FIGURES_KM['calibrated']:g} km")
    mc = steps["montecarlo"].doc
    for k, (est, e) in enumerate(mc["estimators"].items()):
        f = e["flight"]
        lo, hi = f["rms_position_ci_km"]
        ax.errorbar([t[-1] * (1.0 + 0.012 * (k + 1))], [f["rms_position_km"]],
                    yerr=[[f["rms_position_km"] - lo], [hi - f["rms_position_km"]]], fmt="o",
                    color=f"C{k + 4}", capsize=3,
                    label=f"end to end, {est} ({mc['seeds']} seeds, 95% interval)")
    ax.set_yscale("log")
    ax.set_ylim(bottom=min(s["calibrated_km"][-1], s["uncalibrated_km"][-1]) / 50)
    tidy_log_axis(ax)
    ax.set(xlabel="flight time [h]", ylabel="RMS horizontal position error [km]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    ax.set_title("What calibration buys in flight: RMS horizontal position error along the "
                 "snake (log scale)")
    return {"flight_rms": fig}


def fig_flight_budget(steps):
    """Each instrument group's share of the final flight error, alone."""
    b = steps["flight"].doc["budget_km"]
    rows = [{"group": g, "case": case, "km": v} for case in ("uncalibrated", "calibrated")
            for g, v in b[case].items() if v > 0]
    df = pd.DataFrame(rows)
    sns.set_theme(style="whitegrid", context="notebook")
    fig, ax = plt.subplots(figsize=(10, 4.5))
    sns.barplot(data=df, x="group", y="km", hue="case", ax=ax,
                palette={"uncalibrated": "C3", "calibrated": "C0"})
    ax.set_yscale("log")
    tidy_log_axis(ax)
    ax.set(xlabel="error source", ylabel="RMS position error at the end, alone [km]")
    ax.set_title("Flight error budget: what each instrument group alone costs at the end "
                 "(after calibration the groups partly cancel)")
    return {"flight_budget": fig}


def fig_end_to_end(steps):
    """ECDF of each seed's flight error and the reliability figure per estimator."""
    mc = steps["montecarlo"]
    seeds = mc.frames["flight_seeds"]
    ests = list(mc.doc["estimators"])
    f0 = mc.doc["estimators"][ests[0]]["flight"]
    thr = f0["reliability"]["threshold_km"]
    sns.set_theme(style="whitegrid", context="notebook")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(14, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    for k, est in enumerate(ests):
        d = seeds[seeds["estimator"] == est]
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
        r = mc.doc["estimators"][est]["flight"]["reliability"]
        a2.errorbar([r["fraction"]], [k], xerr=[[r["fraction"] - r["ci"][0]],
                                                [r["ci"][1] - r["fraction"]]],
                    fmt="o", color=f"C{k}", capsize=4, ms=7)
    a2.set_yticks(range(len(ests)), ests)
    a2.set_ylim(-0.6, len(ests) - 0.4)
    lows = [mc.doc["estimators"][e]["flight"]["reliability"]["ci"][0] for e in ests]
    a2.set_xlim(max(0.0, min(lows) - 0.05), 1.01)
    a2.set(xlabel=f"fraction of seeds under {thr:g} km [1] (95% interval)",
           title="Reliability")
    fig.suptitle(f"End to end over {mc.doc['seeds']} seeds: each seed's flight error after "
                 "compensating its own calibration estimates", y=1.03)
    return {"end_to_end": fig}


def fig_sweep(steps):
    """The sweep's heat maps and line plots (:func:`plot_sweep`), as PNG bytes."""
    sw = steps["sweep"]
    with tempfile.TemporaryDirectory() as d:
        frame = sw.frames["sweep"].assign(flight_duration_h=steps["flight"].doc["duration_h"])
        names = plot_sweep(frame, sw.doc["axes"], d)
        return {f"sweep_{Path(n).stem}": (Path(d) / n).read_bytes() for n in names}


def figure_specs(steps):
    """The report's figure specs ``(name, function)``; each function maps the steps to
    ``{figure name: matplotlib Figure or PNG bytes}``."""
    specs = [("program", fig_program), ("ratio_bars", fig_ratio_bars),
             ("sigma_over_prior", fig_ratio_history), ("correlation", fig_correlation),
             ("consistency", fig_consistency), ("nees", fig_nees),
             ("group_nees", fig_group_nees), ("flight_rms", fig_flight_rms),
             ("flight_budget", fig_flight_budget), ("end_to_end", fig_end_to_end)]
    if "sweep" in steps:
        specs.append(("sweep", fig_sweep))
    return specs


def render_figures(steps, cache, ctx=None):
    """Every figure as PNG bytes, from the cache where it is there.

    Returns
    -------
    dict
        Figure name to PNG bytes, in report order.
    """
    out = {}
    specs = figure_specs(steps)
    with _bar(ctx or RunContext(), len(specs), "figure", "figures") as bar:
        for spec, func in specs:
            pngs = cache.load_figures(spec)
            if pngs is None:
                pngs = {n: f if isinstance(f, bytes) else png_bytes(f)
                        for n, f in func(steps).items()}
                cache.save_figures(spec, pngs)
            out.update(pngs)
            bar.update(1)
    return out


# ======================================================================================
# The paper's claims against ours (every number computed from the steps)
# ======================================================================================

#: The paper's own statements, quoted (its figures: :data:`mcstudy.flight.PAPER_FIGURES_KM`).
PAPER_CLAIMS = {
    "estimated": "all parameters are estimated except the accelerometer zero offsets",
    "tilt": "smaller tilts degrade observability",
    "segments": "fewer rotations degrade observability",
}
CHANGE = 1.1   #: a ratio counts as changed when it moves by more than this factor


def labels_text(labels):
    """Labels in state order, a whole group written as ``all of <group> (n)``."""
    labels = set(labels)
    if not labels:
        return "none"
    parts = []
    for g in LAYOUT.groups:
        members = [lbl for lbl in LAYOUT.labels if LAYOUT.group_of(lbl) == g]
        chosen = [lbl for lbl in members if lbl in labels]
        if len(chosen) == len(members) and len(members) > 1:
            parts.append(f"all of {g} ({len(members)})")
        else:
            parts += chosen
    return ", ".join(parts)


def _noise_mgal(scenario):
    return scenario.sensors.accel_noise_m_per_s2_per_rthz / units.MGAL_PER_RTHZ


def _claim(topic, paper, ours, assumptions, verdict, explanation):
    return {"topic": topic, "paper": paper, "mcstudy": ours, "assumptions": assumptions,
            "verdict": verdict, "explanation": explanation}


def claim_estimated(scenario, steps):
    """Which parameters are estimated: the paper's sentence against our verdicts."""
    from mcstudy.studies.observability import VERDICTS
    obs = steps["observability"].doc
    params = obs["parameters"]
    ratio = {p["label"]: p["ratio"] for p in params}
    by = {v: [p["label"] for p in params if p["verdict"] == v] for v in VERDICTS}
    ranked = sorted(ratio, key=ratio.get, reverse=True)
    offsets = {"df_1", "df_2"}
    least = set(ranked[:2]) == offsets
    if set(by["not estimated"]) == offsets and not by["partly"]:
        verdict = "agrees"
    elif least or offsets <= set(by["not estimated"]):
        verdict = "partly agrees"
    else:
        verdict = "differs"
    thr = obs["rules"]["thresholds"]
    ours = (f"estimated: {labels_text(by['estimated'])}; partly: {labels_text(by['partly'])}; "
            f"not estimated: {labels_text(by['not estimated'])}")
    nxt = ", ".join(f"{lbl} {ratio[lbl]:.2f}" for lbl in ranked[2:5] if lbl not in offsets)
    expl = [f"The zero offsets {'are' if least else 'are not'} the least estimated "
            f"(posterior/prior sigma df_1 {ratio['df_1']:.2f}, df_2 {ratio['df_2']:.2f}; "
            f"next: {nxt})."]
    if by["partly"]:
        expl.append(f"By posterior/prior sigma, {labels_text(by['partly'])} are only partly "
                    f"estimated at {_noise_mgal(scenario):g} mGal/sqrt(Hz).")
    expl.append("The paper gives no noise level and no threshold for 'estimated'.")
    low = obs["noise_sensitivity"].get("0.1x")
    if low:
        lv = dict(zip(LAYOUT.labels, low["verdicts"]))
        expl.append(f"At 0.1x the noise the verdicts change for {labels_text(low['changed'])}: "
                    "not estimated "
                    f"{labels_text([k for k, v in lv.items() if v == 'not estimated'])}, partly "
                    f"{labels_text([k for k, v in lv.items() if v == 'partly'])}.")
    agree = [p["label"] for p in params if p["views_agree"]]
    views = "covariance, information" + (f" and Monte Carlo ({obs['mc_estimator']}, "
                                          f"{obs['mc_seeds']} seeds)" if obs["mc_estimator"]
                                          else "")
    expl.append(f"The {views} views agree for {len(agree)} of {LAYOUT.n} parameters"
                + (f" (not for {labels_text(set(LAYOUT.labels) - set(agree))})."
                   if len(agree) < LAYOUT.n else "."))
    assumptions = (f"accelerometer noise {_noise_mgal(scenario):g} mGal/sqrt(Hz) (not in the "
                   f"paper); 'estimated' below {thr[0]:g}, 'not estimated' from {thr[1]:g} of "
                   "the prior sigma; the prior units as we read them (README)")
    return _claim("Which parameters are estimated", PAPER_CLAIMS["estimated"], ours,
                  assumptions, verdict, " ".join(expl))


def _sweep_points(steps):
    sw = steps["sweep"]
    return sw.frames["sweep"], dict(sw.doc["axes"])


def _ratios_at(frame, **where):
    sub = frame
    for k, v in where.items():
        sub = sub[np.isclose(sub[k].astype(float), float(v))]
    return sub.set_index("label")["ratio"].reindex(list(LAYOUT.labels)), sub


def _reference_tilt(steps, tilts):
    """The grid tilt closest to the scenario's own maximum tilt."""
    own = steps["covariance"].doc["max_tilt_deg"]
    return min(tilts, key=lambda t: abs(t - own))


def _changes(labels, before, after, k=3):
    order = sorted(labels, key=lambda lbl: -abs(np.log(after[lbl] / before[lbl])))[:k]
    return ", ".join(f"{lbl} {before[lbl]:.2g} -> {after[lbl]:.2g}" for lbl in order)


def _not_checked(topic, paper, why):
    return _claim(topic, paper, f"not computed: {why}", "-", "not checked", "-")


def _flight_km(sub):
    return float(sub["flight_calibrated_km"].iloc[0])


def claim_tilt(scenario, steps):
    """Effect of tilt on observability and on the flight payoff (from the sweep)."""
    topic, paper = "Effect of tilt", PAPER_CLAIMS["tilt"]
    if "sweep" not in steps or "tilt_deg" not in steps["sweep"].doc["axes"]:
        return _not_checked(topic, paper, "no tilt sweep for this program")
    frame, axes = _sweep_points(steps)
    where = {"segments": max(axes["segments"])} if "segments" in axes else {}
    tilts = sorted(float(t) for t in axes["tilt_deg"])
    if len(tilts) < 2:
        return _not_checked(topic, paper, "the tilt sweep has a single tilt")
    small = tilts[0]
    ref = _reference_tilt(steps, tilts)
    ref = tilts[-1] if ref == small else ref
    r_ref, s_ref = _ratios_at(frame, tilt_deg=ref, **where)
    r_small, s_small = _ratios_at(frame, tilt_deg=small, **where)
    worse = [lbl for lbl in LAYOUT.labels if r_small[lbl] > CHANGE * r_ref[lbl]]
    better = [lbl for lbl in LAYOUT.labels if r_small[lbl] < r_ref[lbl] / CHANGE]
    f_ref, f_small = _flight_km(s_ref), _flight_km(s_small)
    segs = f"{where['segments']} segments" if where else "the full program"
    ours = (f"At {small:g} deg instead of {ref:g} deg ({segs}): {len(worse)} of {LAYOUT.n} "
            f"parameters estimated worse ({_changes(worse, r_ref, r_small) or 'none'}), "
            f"{len(better)} better ({_changes(better, r_ref, r_small) or 'none'}); calibrated "
            f"flight RMS {f_ref:.3g} km -> {f_small:.3g} km.")
    obs_worse, flight_worse = len(worse) > len(better), f_small > CHANGE * f_ref
    flight_better = f_small < f_ref / CHANGE
    verdict = ("confirmed" if obs_worse and not flight_better else
               "confirmed for observability, not for the flight payoff" if obs_worse else
               "confirmed for the flight payoff only" if flight_worse else "not confirmed")
    budget = steps["flight"].doc["budget_km"]["calibrated"]
    top = sorted(budget, key=budget.get, reverse=True)[:2]
    limits = " and ".join(f"{g} ({budget[g]:.3g} km alone)" for g in top)
    expl = [f"What limits the calibrated flight is {limits} (flight budget)."]
    for g in top:
        grp = "beta" if g == "attitude" else g
        if grp in LAYOUT.groups:
            members = [lbl for lbl in LAYOUT.labels if LAYOUT.group_of(lbl) == grp]
            lbl = max(members, key=lambda m: r_ref[m])
            word = "better" if r_small[lbl] < r_ref[lbl] else "worse"
            expl.append(f"At {small:g} deg the weakest of {grp}, {lbl}, is estimated {word}: "
                        f"{r_ref[lbl]:.3f} -> {r_small[lbl]:.3f}.")
    if obs_worse and flight_better:
        expl.append("So the tilt buys observability of the parameters that need it, but the "
                    "flight payoff improves with less tilt: in our reading the tilting motion, "
                    "through Gamma W_y, adds drift-like errors that the filter must separate.")
    assumptions = ("the rates of the tilting segments scaled together to reach each maximum "
                   "tilt, durations and the azimuth rate kept; flight as in the Flight section")
    return _claim(topic, paper, ours, assumptions, verdict, " ".join(expl))


def claim_segments(scenario, steps):
    """Effect of the number of segments (rotations), from the sweep."""
    topic, paper = "Effect of segment count", PAPER_CLAIMS["segments"]
    if "sweep" not in steps or "segments" not in steps["sweep"].doc["axes"]:
        return _not_checked(topic, paper, "no segment sweep for this program")
    frame, axes = _sweep_points(steps)
    counts = sorted(int(c) for c in axes["segments"])
    if len(counts) < 2:
        return _not_checked(topic, paper, "the segment sweep has a single count")
    where = {}
    if "tilt_deg" in axes:
        where["tilt_deg"] = _reference_tilt(steps, [float(t) for t in axes["tilt_deg"]])
    thr = steps["observability"].doc["rules"]["thresholds"][1]
    parts, gm, fl = [], {}, {}
    for c in counts:
        r, sub = _ratios_at(frame, segments=c, **where)
        gm[c] = float(np.exp(np.mean(np.log(r))))
        fl[c] = _flight_km(sub)
        slew = " (slewed to level)" if bool(sub["slewed_to_level"].iloc[0]) else ""
        parts.append(f"{c} segment{'s' if c > 1 else ''}{slew}: not estimated "
                     f"{labels_text(r.index[r >= thr])}, geometric-mean ratio {gm[c]:.3f}, "
                     f"calibrated flight RMS {fl[c]:.3g} km")
    few, full = counts[0], counts[-1]
    obs_worse = gm[few] > CHANGE * gm[full]
    flight_worse = fl[few] > CHANGE * fl[full]
    verdict = ("confirmed" if obs_worse and flight_worse else
               "confirmed for observability only" if obs_worse else
               "confirmed for the flight payoff only" if flight_worse else "not confirmed")
    at = f" at {where['tilt_deg']:g} deg maximum tilt" if where else ""
    ours = f"{'; '.join(parts)}{at}."
    expl = (f"With {few} segment{'s' if few > 1 else ''} the geometric mean of posterior/prior "
            f"sigma is {gm[few] / gm[full]:.2f} times that of {full}, and the calibrated "
            f"flight error {fl[few] / fl[full]:.2f} times.")
    assumptions = ("the first k segments, then a stationary hold for the rest of the duration "
                   "(same total); a program that does not end level is assumed slewed back to "
                   "level before the flight, the slew's own errors neglected")
    return _claim(topic, paper, ours, assumptions, verdict, expl)


def _variant(variants, case, assumption, setting):
    v = variants[(variants["case"] == case) & (variants["assumption"] == assumption)
                 & (variants["setting"] == setting)]
    return float(v["rms_position_km"].iloc[0]) if len(v) else float("nan")


def _duration_note(fl):
    h = fl["duration_h"]
    return "" if abs(h - 1.0) < 1e-9 else (f" This scenario flies {h:g} h, the paper's figure "
                                           "is for 1 h: compare with care.")


def claim_flight_uncalibrated(scenario, steps):
    """The uncalibrated flight RMS at the end (the paper: 30 km at 1 h)."""
    from mcstudy.config.scenario import ATTITUDES_UNCAL
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    fl = steps["flight"].doc
    var = steps["flight"].frames["variants"]
    paper_km = PAPER_FIGURES_KM["uncalibrated"]
    ours_km = fl["rms_position_km"]["uncalibrated"]
    att = fl["assumptions"]["uncalibrated_attitude"]
    alts = {a: _variant(var, "uncalibrated", "take-off attitude", a) for a in ATTITUDES_UNCAL}
    closest = min(alts, key=lambda a: abs(np.log(alts[a] / paper_km)))
    ours = (f"{ours_km:.3g} km ({att} take-off, the scenario's setting); by take-off attitude: "
            + ", ".join(f"{a} {v:.3g} km" for a, v in alts.items()))
    verdict = "agrees" if abs(np.log(ours_km / paper_km)) < np.log(1.5) else "differs"
    budget = fl["budget_km"]["uncalibrated"]
    expl = (f"The uncalibrated figure depends on the take-off attitude, which the paper does "
            f"not state. Closest to the paper's {paper_km:g} km: '{closest}' "
            f"({alts[closest]:.3g} km). Budget of the {att} case, each group alone: "
            + ", ".join(f"{g} {v:.3g} km" for g, v in sorted(budget.items(),
                                                              key=lambda kv: -kv[1])) + "."
            + _duration_note(fl))
    assumptions = (f"{fl['duration_h']:g}-h snake, local-level platform INS, horizontal "
                   f"channels; take-off attitude '{att}'; platform azimuth "
                   f"{fl['assumptions']['platform_azimuth']}")
    return _claim("Flight RMS, uncalibrated", f"{paper_km:g} km at 1 h", ours, assumptions,
                  verdict, expl)


def claim_flight_calibrated(scenario, steps):
    """The calibrated flight RMS at the end (the paper: at most 1.2 km at 1 h)."""
    from mcstudy.config.scenario import ATTITUDES_CAL
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    fl = steps["flight"].doc
    var = steps["flight"].frames["variants"]
    mc = steps["montecarlo"].doc
    paper_km = PAPER_FIGURES_KM["calibrated"]
    cal = fl["rms_position_km"]["calibrated"]
    a = fl["assumptions"]
    e2e = []
    for est, e in mc["estimators"].items():
        f = e["flight"]
        lo, hi = f["rms_position_ci_km"]
        r = f["reliability"]
        e2e.append(f"{est} {f['rms_position_km']:.3g} km (95% {lo:.3g}-{hi:.3g} km), "
                   f"{100 * r['fraction']:.1f}% of seeds under {r['threshold_km']:g} km")
    alts = [f"{s} take-off {_variant(var, 'calibrated', 'take-off attitude', s):.3g} km"
            for s in ATTITUDES_CAL if s != a["calibrated_attitude"]]
    alts += [f"platform {s} {_variant(var, 'calibrated', 'platform azimuth', s):.3g} km"
             for s in var.loc[var["assumption"] == "platform azimuth", "setting"].unique()
             if s != a["platform_azimuth"]]
    ours = (f"{cal:.3g} km (covariance, {a['calibrated_attitude']} take-off, platform "
            f"{a['platform_azimuth']}); end to end over {mc['seeds']} seeds: "
            + "; ".join(e2e) + (f"; other assumptions: {', '.join(alts)}" if alts else ""))
    trusted = [n for n, e in mc["estimators"].items()
               if e["expected_consistent"] and e["consistent"]]
    inside = cal <= paper_km and all(
        mc["estimators"][n]["flight"]["rms_position_ci_km"][1] <= paper_km for n in trusted)
    verdict = "agrees (within the paper's bound)" if inside else "differs"
    expl = []
    for n, e in mc["estimators"].items():
        word = "consistent" if e["consistent"] else "inconsistent"
        f = e["flight"]
        inside_ci = "inside" if f["prediction_inside_ci"] else "outside"
        expl.append(f"{n} ({word}, ANEES {e['anees']:.4g}): its seeds fly to "
                    f"{f['rms_position_km']:.3g} km against the predicted "
                    f"{f['predicted_km']:.3g} km ({inside_ci} the 95% interval).")
    assumptions = (f"the calibration's full posterior (cross-covariances included) at take-off, "
                   f"attitude '{a['calibrated_attitude']}', platform azimuth "
                   f"{a['platform_azimuth']}" + ("; the program does not end level, so the "
                                                "platform is slewed back to level" if
                                                a["slewed_to_level"] else ""))
    return _claim("Flight RMS, calibrated", f"at most {paper_km:g} km at 1 h", ours,
                  assumptions, verdict, " ".join(expl) + _duration_note(fl))


def claims_frame(scenario, steps):
    """The paper's claims against ours, one row per claim."""
    return pd.DataFrame([f(scenario, steps) for f in (
        claim_estimated, claim_tilt, claim_segments, claim_flight_uncalibrated,
        claim_flight_calibrated)])


def divergence_text(e):
    """``N seeds counted as diverged (causes)`` for an estimator's summary, or ''."""
    if not e["diverged"]:
        return ""
    d = e.get("divergence")
    if not d:
        return f"{e['diverged']} seeds counted as diverged"
    causes = [f"{d['non_finite']} non-finite", f"{d['not_converged']} not converged",
              f"{d['nees_beyond_limit']} with a final NEES beyond {d['nees_limit']:.4g}"]
    return f"{e['diverged']} seeds counted as diverged ({', '.join(causes)})"


def headline_findings(scenario, steps, claims):
    """A few sentences: consistency, observability, flight payoff, sensitivity."""
    from mcstudy.studies.observability import VERDICTS
    mc = steps["montecarlo"].doc
    out = []
    for n, e in mc["estimators"].items():
        lo, hi = e["anees_band"]
        out.append(f"Consistency: the {n} estimator is "
                   f"{'consistent' if e['consistent'] else 'INCONSISTENT'} over {mc['seeds']} "
                   f"seeds (ANEES {e['anees']:.4g} against the 95% band [{lo:.2f}, {hi:.2f}])"
                   + (f"; {divergence_text(e)}." if e["diverged"] else "."))
    obs = steps["observability"].doc["parameters"]
    by = {v: [p["label"] for p in obs if p["verdict"] == v] for v in VERDICTS}
    out.append(f"Observability: {len(by['estimated'])} of {LAYOUT.n} parameters estimated, "
               f"{len(by['partly'])} partly, {len(by['not estimated'])} not estimated "
               f"({labels_text(by['not estimated'])}).")
    fl = steps["flight"].doc
    best = min(mc["estimators"].items(), key=lambda kv: kv[1]["flight"]["rms_position_km"])
    out.append(f"Flight: calibration cuts the {fl['duration_h']:g}-h RMS position error from "
               f"{fl['rms_position_km']['uncalibrated']:.3g} km to "
               f"{fl['rms_position_km']['calibrated']:.3g} km ({fl['improvement']:.1f}x); end "
               f"to end the {best[0]} estimator's seeds fly to "
               f"{best[1]['flight']['rms_position_km']:.3g} km.")
    for _, row in claims.iterrows():
        if row["topic"].startswith("Effect"):
            out.append(f"{row['topic']} (paper: \"{row['paper']}\"): {row['verdict']}.")
    return out


# ======================================================================================
# HTML
# ======================================================================================

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",Arial,sans-serif;
margin:0 auto;max-width:1200px;padding:0 1.2em 3em;color:#1b1b1b;line-height:1.45}
h1{margin-top:.8em}h2{border-top:2px solid #ccc;padding-top:.6em;margin-top:1.6em}
nav ul{display:flex;flex-wrap:wrap;gap:.4em 1.2em;list-style:none;padding:0}
figure{margin:1.2em 0}figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:.9em;color:#444}
.tablewrap{overflow-x:auto;margin:1em 0}.caption{font-weight:600;margin:.2em 0}
table.data{border-collapse:collapse;font-size:.85em}
table.data th,table.data td{border:1px solid #ccc;padding:.2em .5em;vertical-align:top}
table.data th{background:#eef2f6;text-align:left}
table.data tr:nth-child(even) td{background:#fafafa}
table.claims td{min-width:9em}
.note{background:#fff6d6;border-left:4px solid #e0b000;padding:.5em .8em}
.small{font-size:.85em;color:#555}
"""

#: Marks every image as loaded or not (``data-loaded``) once the page has loaded; the
#: browser test reads the marks from the DOM.
IMAGE_CHECK_JS = """
window.addEventListener("load", function () {
  var imgs = document.querySelectorAll("img"), ok = 0;
  imgs.forEach(function (im) {
    var good = im.complete && im.naturalWidth > 0;
    im.setAttribute("data-loaded", good ? "yes" : "no");
    if (good) { ok += 1; }
  });
  document.body.setAttribute("data-images-loaded", ok + "/" + imgs.length);
});
"""


def esc(text):
    return html.escape(str(text), quote=True)


def png_size(data):
    """Width and height of a PNG from its header."""
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def note_html(text):
    return f'<p class="note">{esc(text)}</p>'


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
        """HTML of a table with a link to its CSV (``tables/<name>.csv``)."""
        import re
        self.tables[name] = df
        body = df.to_html(index=False, na_rep="-", escape=True, border=0, classes=classes,
                          float_format=lambda v: f"{v:.{digits}g}")
        body = re.sub(r'\s+border="\d+"', "", body)
        return (f'<div class="tablewrap"><p class="caption">{esc(caption)} '
                f'<a href="tables/{name}.csv">({name}.csv)</a></p>{body}</div>')

    def figure(self, name, caption):
        """An embedded figure (data URI) with its caption, or a note when it is missing."""
        data = self.figures.get(name)
        if data is None:
            return note_html(f"Figure '{name}' is not available for this scenario.")
        w, h = png_size(data)
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        return (f'<figure><img src="{uri}" alt="{esc(caption)}" width="{w}" height="{h}">'
                f'<figcaption>{esc(caption)} <a href="figures/{name}.png">(PNG)</a>'
                f'</figcaption></figure>')


def _section(sid, title, parts):
    return f'<section id="{sid}">\n<h2>{esc(title)}</h2>\n' + "\n".join(parts) + "\n</section>"


def _p(text):
    return f"<p>{esc(text)}</p>"


def _ul(items):
    return "<ul>" + "".join(f"<li>{esc(i)}</li>" for i in items) + "</ul>"


def facts_frame(scenario, steps):
    """Key facts of the scenario (item, value)."""
    cov = steps["covariance"].doc
    seg = steps["covariance"].frames["segments"]
    mc = scenario.montecarlo
    fl = steps["flight"].doc
    rows = [("scenario", scenario.name), ("description", scenario.description or "-"),
            ("scenario file", scenario.source or "-"),
            ("latitude [deg]", f"{np.degrees(scenario.site.latitude_rad):g}"),
            ("gravity [m/s^2]", f"{scenario.site.gravity_m_per_s2:.6g}"),
            ("Earth rate [rad/s]", f"{scenario.site.earth_rate_rad_per_s:.7g}"),
            ("accelerometer noise [mGal/sqrt(Hz)]", f"{_noise_mgal(scenario):g}"),
            ("filter step [s]", f"{scenario.sensors.step_s:g}"),
            ("program", f"{len(seg)} segments, {cov['duration_s'] / units.HOUR:g} h, "
                        f"{cov['steps']} steps"),
            ("maximum tilt [deg]", f"{cov['max_tilt_deg']:.2f}"),
            ("tilt at the end [deg]", f"{seg['end_tilt_deg'].iloc[-1]:.2f}"),
            ("calibration scheme", getattr(getattr(scenario, "calibration", None), "scheme",
                                           "open-loop")),
            ("Monte Carlo", f"{mc.seeds} seeds, master seed {mc.master_seed}, {mc.truth} "
                            f"truth, estimators {', '.join(mc.estimators)}"),
            ("flight", f"{fl['duration_h']:g} h snake, settings from {fl['config_source']}")]
    return pd.DataFrame(rows, columns=["item", "value"])


def summary_section(page, scenario, steps, claims, notes):
    parts = [_p(f"{scenario.name}: {scenario.description}"),
             "<h3>Headline findings</h3>", _ul(headline_findings(scenario, steps, claims))]
    if notes:
        parts += ["<h3>Left out</h3>", _ul(notes)]
    parts += [page.table("scenario", facts_frame(scenario, steps), "The scenario"),
              page.table("program", steps["covariance"].frames["segments"],
                         "Program segments (rates of the model frame in its own axes)"),
              page.figure("program", "Platform tilt over time, and the gravity vector's "
                                     "direction and path in platform axes.")]
    return _section("summary", "1. Summary", parts)


def claims_section(page, claims):
    parts = [_p("Each row quotes the paper, gives what this run computes, the assumptions our "
                "figure rests on, whether the two agree, and our measured explanation where "
                "they differ."),
             page.table("claims", claims, "The paper's claims against ours",
                        classes="data claims")]
    return _section("claims", "2. The paper's claims against ours", parts)


def observability_table(obs):
    """Per parameter: the three views, their verdicts and the noise sensitivity."""
    rows = []
    sens = obs["noise_sensitivity"]
    for i, p in enumerate(obs["parameters"]):
        ci = p["mc_ratio_ci"] or [None, None]
        row = {"label": p["label"], "unit": LAYOUT.units[i], "ratio_cov": p["ratio"],
               "verdict_cov": p["verdict"], "verdict_info": p["verdict_information"],
               "ratio_mc": p["mc_ratio"], "ratio_mc_ci_low": ci[0], "ratio_mc_ci_high": ci[1],
               "verdict_mc": p["verdict_montecarlo"], "views_agree": p["views_agree"],
               "t_half_prior_h": None if p["below_half_prior_s"] is None
               else p["below_half_prior_s"] / units.HOUR,
               "t_tenth_prior_h": None if p["below_tenth_prior_s"] is None
               else p["below_tenth_prior_s"] / units.HOUR}
        for f, v in sens.items():
            row[f"verdict_noise_{f}"] = v["verdicts"][i]
        rows.append(row)
    return pd.DataFrame(rows)


def observability_section(page, steps):
    obs = steps["observability"].doc
    thr = obs["rules"]["thresholds"]
    mc = (f"the Monte Carlo RMS error over prior sigma of {obs['mc_estimator']} "
          f"({obs['mc_seeds']} seeds, 95% interval)" if obs["mc_estimator"] else
          "no Monte Carlo view (no estimator is expected to be consistent)")
    st = obs["stationary"]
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
             page.table("weak_directions", pd.DataFrame(
                 [{"ratio": d["ratio"], "exact_null": d["exact_null"],
                   "combination_of_prior_normalized_parameters": d["combination"]}
                  for d in obs["weak_directions"]], columns=[
                     "ratio", "exact_null", "combination_of_prior_normalized_parameters"]),
                 f"Weak directions of the information matrix (posterior/prior sigma >= "
                 f"{obs['rules']['weak_direction_ratio']:g} along them)", digits=3),
             _p(f"Stationary platform (no motion): observability rank {st['rank']} of "
                f"{st['n_states']}. With Earth rate off (the structural case) the program has "
                f"{len(obs['earth_rate_off']['exact_null_directions'])} exact null directions:"),
             page.table("earth_rate_off_nulls", pd.DataFrame(
                 {"exact_null_direction": [d["combination"] for d in
                                           obs["earth_rate_off"]["exact_null_directions"]]}),
                 "Exact null directions with Earth rate off"),
             page.figure("correlation", "Posterior correlation matrix at the end of the "
                                        "calibration."),
             page.table("strongest_correlations", pd.DataFrame(obs["strongest_correlations"]),
                        "Strongest posterior correlations", digits=3),
             page.table("observability_budget", pd.DataFrame(
                 [{"label": p["label"], **{f"share_{k}": v for k, v in p["budget"].items()}}
                  for p in obs["parameters"]]),
                 "Posterior variance budget: share from each group's prior and from the noise "
                 "[1]", digits=2)]
    return _section("observability", "3. Observability", parts)


def consistency_tables(steps):
    """ANEES verdicts, per-group NEES, and per-parameter error-to-sigma ratios."""
    mc = steps["montecarlo"].doc
    post = dict(zip(steps["covariance"].frames["parameters"]["label"],
                    steps["covariance"].frames["parameters"]["posterior_sd"]))
    anees, groups, params = [], {}, {}
    for n, e in mc["estimators"].items():
        anees.append({"estimator": n, "seeds": mc["seeds"], "anees": e["anees"],
                      "band_low": e["anees_band"][0], "band_high": e["anees_band"][1],
                      "consistent": e["consistent"], "expected_consistent":
                      e["expected_consistent"], "diverged_seeds": e["diverged"],
                      "mean_iterations": e["mean_iterations"]})
        for g, v in e["groups"].items():
            sl = LAYOUT.group_slices[g]
            row = groups.setdefault(g, {"group": g, "dof": sl.stop - sl.start,
                                        "band_low": v["anees_band"][0],
                                        "band_high": v["anees_band"][1]})
            row[f"{n}_anees"] = v["anees"]
            row[f"{n}_consistent"] = v["consistent"]
        for p in e["parameters"]:
            row = params.setdefault(p["label"], {"label": p["label"], "unit": p["unit"]})
            row[f"{n}_rms_over_sd"] = p["rms_over_sd"]
            row[f"{n}_rms_over_sd_ci_low"] = p["rms_over_sd_ci"][0]
            row[f"{n}_rms_over_sd_ci_high"] = p["rms_over_sd_ci"][1]
            row[f"{n}_mean_sd_over_covariance_sd"] = p["mean_sd"] / post[p["label"]]
    return (pd.DataFrame(anees), pd.DataFrame(list(groups.values())),
            pd.DataFrame(list(params.values())))


def consistency_section(page, steps):
    mc = steps["montecarlo"].doc
    anees, groups, params = consistency_tables(steps)
    sentences = []
    for n, e in mc["estimators"].items():
        bad = [g for g, v in e["groups"].items() if not v["consistent"]]
        dev = np.max(np.abs(params[f"{n}_mean_sd_over_covariance_sd"] - 1.0))
        sentences.append(f"{n}: ANEES {e['anees']:.4g} against [{e['anees_band'][0]:.2f}, "
                         f"{e['anees_band'][1]:.2f}]: "
                         f"{'consistent' if e['consistent'] else 'INCONSISTENT'}; groups "
                         f"outside their band: {', '.join(bad) or 'none'}; its mean sigma "
                         f"differs from the covariance analysis' posterior sigma by at most "
                         f"{100 * dev:.1f}%" + (f"; {divergence_text(e)}." if e["diverged"]
                                                else "."))
    parts = [_p(f"{mc['seeds']} seeds, master seed {mc['master_seed']}, {mc['truth']} truth. "
                "Does each estimator's own covariance tell the truth about its error?"),
             _ul(sentences),
             page.table("anees", anees, "ANEES verdicts at the end (95% chi-square band)"),
             page.table("group_nees", groups, "Per-group ANEES at the end (marginal "
                                              "covariance of each group)", digits=4)]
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
    return _section("consistency", "4. Consistency", parts)


def flight_tables(steps):
    """Flight cases, assumption variants, budget, end-to-end figures."""
    from mcstudy.studies.flight import PAPER_FIGURES_KM
    fl = steps["flight"].doc
    a = fl["assumptions"]
    cases = pd.DataFrame([
        {"case": c, "take_off_attitude": a[f"{c}_attitude"],
         "platform_azimuth": a["platform_azimuth"],
         "rms_position_end_km": fl["rms_position_km"][c], "paper_1h_km": PAPER_FIGURES_KM[c]}
        for c in ("uncalibrated", "calibrated")])
    groups = list(dict.fromkeys(list(fl["budget_km"]["uncalibrated"])
                                + list(fl["budget_km"]["calibrated"])))
    budget = pd.DataFrame([{"source": g, **{f"{c}_km": fl["budget_km"][c].get(g)
                                            for c in ("uncalibrated", "calibrated")}}
                           for g in groups])
    mc = steps["montecarlo"].doc
    e2e = []
    for n, e in mc["estimators"].items():
        f = e["flight"]
        e2e.append({"estimator": n, "seeds": mc["seeds"], "rms_position_km":
                    f["rms_position_km"], "rms_ci_low_km": f["rms_position_ci_km"][0],
                    "rms_ci_high_km": f["rms_position_ci_km"][1],
                    "predicted_km": f["predicted_km"],
                    "prediction_inside_ci": f["prediction_inside_ci"],
                    "median_km": f["percentiles_km"]["50"], "p95_km": f["percentiles_km"]["95"],
                    "threshold_km": f["reliability"]["threshold_km"],
                    "reliability": f["reliability"]["fraction"],
                    "reliability_ci_low": f["reliability"]["ci"][0],
                    "reliability_ci_high": f["reliability"]["ci"][1]})
    return cases, budget, pd.DataFrame(e2e)


def flight_section(page, steps):
    fl = steps["flight"].doc
    a = fl["assumptions"]
    cases, budget, e2e = flight_tables(steps)
    text = (f"A {fl['duration_h']:g}-h snake (settings from {fl['config_source']}); platform "
            f"held level at azimuth {a['platform_azimuth']} "
            f"({a['platform_azimuth_deg']:.1f} deg)"
            + ("; the program does not end level, so the platform is assumed slewed back to "
               "level before the flight" if a["slewed_to_level"] else "") + ".")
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
    if "validation" in fl:
        v = fl["validation"]
        parts.append(_p(f"Error model check: against {v['draws']} nonlinear navigation runs "
                        f"(prior draws), the largest relative difference of the position error "
                        f"is {100 * v['max_relative_difference']:.2f}%."))
    return _section("flight", "5. Flight", parts)


def sweep_points_frame(steps):
    """One row per sweep point: axes, tilt, flight figures, the three weakest ratios."""
    frame, axes = _sweep_points(steps)
    names = list(axes)
    rows = []
    for _, sub in frame.groupby(names, sort=False):
        r = sub.set_index("label")["ratio"].sort_values(ascending=False)
        first = sub.iloc[0]
        rows.append({**{n: first[n] for n in names},
                     "max_tilt_deg": round(float(first["max_tilt_deg"]), 6),
                     "end_tilt_deg": round(float(first["end_tilt_deg"]), 6),
                     "slewed_to_level": first["slewed_to_level"],
                     "flight_uncalibrated_km": first["flight_uncalibrated_km"],
                     "flight_calibrated_km": first["flight_calibrated_km"],
                     "weakest_ratios": ", ".join(f"{k} {v:.2f}" for k, v in r.iloc[:3].items())})
    return pd.DataFrame(rows)


def sensitivity_section(page, steps, sweep_note):
    if "sweep" not in steps:
        return _section("sensitivity", "6. Sensitivity",
                        [note_html(f"Sweeps left out: {sweep_note}.")])
    axes = steps["sweep"].doc["axes"]
    frame = steps["sweep"].frames["sweep"]
    names = list(axes)
    wide = frame.assign(point=frame[names].astype(str).agg(", ".join, axis=1)).pivot_table(
        index="label", columns="point", values="ratio", sort=False).reindex(list(LAYOUT.labels))
    page.tables["sweep_ratios"] = wide.reset_index()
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
    return _section("sensitivity", "6. Sensitivity", parts)


def step_closed_loop(scenario, settings, ctx, steps):
    """Open loop against closed loop on the scenario's program (``compare_schemes``)."""
    from mcstudy.studies.schemes import compare_schemes
    seeds = min(scenario.montecarlo.seeds, CLOSED_LOOP_SEEDS)
    doc = compare_schemes(scenario, seeds=seeds, jobs=ctx.jobs)
    o, c = doc["schemes"]["open-loop"], doc["schemes"]["closed-loop"]
    ratios = pd.DataFrame({"label": list(LAYOUT.labels),
                           "open_loop_ratio": [o["ratios"][k] for k in LAYOUT.labels],
                           "closed_loop_ratio": [c["ratios"][k] for k in LAYOUT.labels]})
    ratios["relative_difference"] = ratios["closed_loop_ratio"] / ratios["open_loop_ratio"] - 1
    return StepData(doc, {"ratios": ratios})


def closed_loop_frame(doc):
    """One row per scheme and prior case: residual and ANEES of each estimator."""
    rows = []
    for scheme, d in doc["schemes"].items():
        for case, res, an in (("paper priors", d["residual_rms_mgal"], d["anees"]),
                              ("small initial tilts", d["small_tilts"]["residual_rms_mgal"],
                               d["small_tilts"]["anees"])):
            row = {"scheme": scheme, "priors": case, "residual_rms_mgal": res}
            for name, a in an.items():
                row[f"{name}_anees"] = a["anees"]
                row[f"{name}_consistent"] = a["consistent"]
            row["band_low"], row["band_high"] = next(iter(an.values()))["anees_band"]
            rows.append(row)
    return pd.DataFrame(rows)


def closed_loop_section(page, scenario, steps):
    """The comparison of the two schemes, with a recommendation computed from it."""
    if "closedloop" not in steps:
        return note_html(CLOSED_LOOP_NOTE)
    doc = steps["closedloop"].doc
    o, c = doc["schemes"]["open-loop"], doc["schemes"]["closed-loop"]
    info = doc["information"]
    lin_o, lin_c = o["anees"]["linear"]["anees"], c["anees"]["linear"]["anees"]
    it_ok = all(an["iterated"]["consistent"] for d in doc["schemes"].values()
                for an in (d["anees"], d["small_tilts"]["anees"]))
    loop = doc["loop"]
    better = c["residual_rms_mgal"] < o["residual_rms_mgal"]
    rec = (f"Closed loop costs at most {info['max_relative_difference']:.1%} of any sigma "
           f"({info['worst_parameter']}) and {'reduces' if better else 'raises'} the "
           f"linearization residual from {o['residual_rms_mgal']:.1f} to "
           f"{c['residual_rms_mgal']:.1f} mGal RMS; the paper's linear filter stays "
           f"{'inconsistent' if not c['anees']['linear']['consistent'] else 'consistent'} "
           f"(ANEES {lin_o:.3g} open, {lin_c:.3g} closed), while the iterated estimator is "
           f"{'consistent in every case' if it_ok else 'not consistent in every case'}. "
           + ("Recommendation: the closed loop is a sound way to calibrate an INS that keeps "
              "its loops closed (azimuth " + loop["azimuth"] + "), but it does not cure the "
              "linearization problem: use the relinearizing estimator in either scheme."
              if better and info["max_relative_difference"] < 0.1 else
              "Recommendation: prefer the open-loop scheme with these loop settings."))
    return "\n".join([
        _p(f"The paper calls its closed-loop variant informationally equivalent. Here both "
           f"schemes ran on the same program, noise and {doc['seeds']} seeds, with a "
           f"leveling loop of period {loop['leveling_period_s']:g} s (damping "
           f"{loop['damping']:g}) and the azimuth {loop['azimuth']}. In the linear model the "
           f"loop's correction is a known input: it leaves the covariance recursion alone, "
           f"except through Gamma (the correction reaches the platform through the gyros), "
           f"so the schemes are equivalent to first order and differ by what Gamma u adds."),
        page.table("closed_loop", closed_loop_frame(doc),
                   "Linearization residual (noise-free truth minus the linear model) and "
                   "ANEES per estimator, per scheme, on the paper's priors and on small "
                   f"initial tilts (sigma {doc['small_tilt_rad']:g} rad)", digits=4),
        page.table("closed_loop_ratios", steps["closedloop"].frames["ratios"],
                   "Posterior/prior sigma of the linear filter at the end, open against "
                   "closed loop", digits=4),
        _p(rec)])


def dependency_versions():
    """Versions of Python and of the libraries the results depend on."""
    from importlib import metadata
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "scipy", "pandas", "matplotlib", "seaborn", "numba", "joblib",
                "control", "tqdm", "tomli-w"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def file_sha256(path):
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return "-"


def provenance_frames(scenario, steps, timing, key, jobs):
    """Provenance (item, value) and the wall time of each step."""
    mc = scenario.montecarlo
    rows = [("mcstudy version", __version__), ("git revision", git_revision()),
            ("scenario file", scenario.source or "-"),
            ("scenario file SHA-256", file_sha256(scenario.source) if scenario.source else "-"),
            ("scenario hash (physical content)", scenario.hash),
            ("master seed", mc.master_seed), ("seeds", mc.seeds),
            ("estimators", ", ".join(mc.estimators)), ("truth", mc.truth),
            ("worker processes", jobs), ("cache key", key),
            ("written at (UTC)", datetime.now(timezone.utc).isoformat(timespec="seconds")),
            ("platform", platform.platform())]
    rows += [(f"version of {k}", v) for k, v in dependency_versions().items()]
    prov = pd.DataFrame([(k, str(v)) for k, v in rows], columns=["item", "value"])
    return prov, pd.DataFrame(timing)


def provenance_section(page, prov, times):
    parts = [page.table("provenance", prov, "Provenance"),
             page.table("step_times", times, "Wall time of each step: 'compute_wall_s' is the "
                                             "time the result took to compute (in this run or "
                                             "when it was cached), 'this_run_s' the time in "
                                             "this run", digits=3)]
    return _section("provenance", "7. Provenance", parts)


SECTIONS = (("summary", "Summary"), ("claims", "Paper vs ours"),
            ("observability", "Observability"), ("consistency", "Consistency"),
            ("flight", "Flight"), ("sensitivity", "Sensitivity"),
            ("closed-loop", "Closed loop"), ("provenance", "Provenance"))


def html_document(scenario, sections):
    """The HTML5 page around the sections."""
    nav = "".join(f'<li><a href="#{sid}">{esc(t)}</a></li>' for sid, t in SECTIONS)
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>mcstudy report: {esc(scenario.name)}</title>\n<style>{CSS}</style>\n"
            f"<script>{IMAGE_CHECK_JS}</script>\n</head>\n<body>\n<header>\n"
            f"<h1>mcstudy report: {esc(scenario.name)}</h1>\n"
            f"<p class=\"small\">Platform INS calibration on a stationary base: Monte Carlo "
            f"reliability and observability (mcstudy {esc(__version__)}).</p>\n"
            f"<nav><ul>{nav}</ul></nav>\n</header>\n<main>\n" + "\n".join(sections)
            + "\n</main>\n</body>\n</html>\n")


# ======================================================================================
# Building the report
# ======================================================================================

@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote and how long each step took."""

    out: Path
    wall_time_s: float
    steps: pd.DataFrame
    figures: int
    tables: int


def _timing_row(step, meta):
    return {"step": step, "source": meta["source"], "compute_wall_s": meta["wall_time_s"],
            "this_run_s": meta["this_run_s"], "computed_at": meta.get("computed_at", "-")}


def write_outputs(folder, scenario, steps, page, figures, html_text, extra):
    """Write the report's files into ``folder`` (the temporary folder)."""
    folder = Path(folder)
    for sub in ("figures", "tables", "data"):
        (folder / sub).mkdir()
    for name, data in figures.items():
        (folder / "figures" / f"{name}.png").write_bytes(data)
    for name, df in page.tables.items():
        df.to_csv(folder / "tables" / f"{name}.csv", index=False)
    names = {"covariance": "analyze", "montecarlo": "montecarlo",
             "observability": "observability", "flight": "flight", "sweep": "sweep",
             "closedloop": "closedloop"}
    for step, data in steps.items():
        (folder / "data" / f"{names[step]}.json").write_text(json.dumps(data.doc, indent=1))
    (folder / "data" / "report.json").write_text(json.dumps(extra, indent=1, default=str))
    cov = steps["covariance"]
    write_legacy_files(scenario, cov.frames["parameters"], cov.frames["ratio_history"],
                       cov.doc, folder, figures.get("sigma_over_prior"))
    (folder / "index.html").write_text(html_text, encoding="utf-8")


def build_report(scenario, out, settings=None, jobs=1, progress=False):
    """Run the scenario end to end and write its report to ``out``.

    Parameters
    ----------
    scenario : mcstudy.scenario.Scenario
    out : path
        Report folder (``index.html``, ``figures/``, ``tables/``, ``data/``); its
        ``.cache/`` holds the cached results, and entries the report does not write
        (caches, other commands' outputs) are kept.
    settings : ReportSettings, optional
        From :func:`report_settings` (validated before anything is written).
    jobs : int
        Worker processes for the Monte Carlo and the sweep.
    progress : bool
        Progress bars on stderr for the long steps.

    Returns
    -------
    ReportResult

    Raises
    ------
    ScenarioError
        Bad ``[report]`` settings or sweep axes; raised before anything is written.
    """
    t0 = time.perf_counter()
    settings = settings or report_settings(scenario)
    out = Path(out)
    key = cache_key(scenario)
    cache = ReportCache(out / ".cache" / "report", key)
    # a cached sweep was built from this very scenario, so its grid was valid: skip
    # rebuilding it (the tilt root-finding is most of a warm report's time)
    sweep_cached = cache.load("sweep") is not None
    grid, sweep_note = (None, None) if sweep_cached else plan_sweep(scenario, settings)
    ctx = RunContext(jobs, progress, out / ".cache" / "sweep")
    steps = run_steps(scenario, settings, cache, ctx, grid, sweep_cached)
    timing = [_timing_row(k, v.meta) for k, v in steps.items()]
    t1 = time.perf_counter()
    n_cached = sum(cache.load_figures(s) is not None for s, _ in figure_specs(steps))
    figures = render_figures(steps, cache, ctx)
    dt = time.perf_counter() - t1
    all_cached = n_cached == len(figure_specs(steps))
    timing.append({"step": "figures", "source": "cache" if all_cached else "computed",
                   "compute_wall_s": float("nan") if all_cached else dt, "this_run_s": dt,
                   "computed_at": "-"})
    t2 = time.perf_counter()
    page = HtmlPage(figures)
    claims = claims_frame(scenario, steps)
    notes = list(settings.notes) + ([f"sweeps: {sweep_note}"] if sweep_note else [])
    body = [summary_section(page, scenario, steps, claims, notes),
            claims_section(page, claims), observability_section(page, steps),
            consistency_section(page, steps), flight_section(page, steps),
            sensitivity_section(page, steps, sweep_note),
            _section("closed-loop", "Closed-loop against open-loop calibration",
                     [closed_loop_section(page, scenario, steps)])]
    dt = time.perf_counter() - t2
    timing.append({"step": "page", "source": "computed", "compute_wall_s": dt,
                   "this_run_s": dt, "computed_at": "-"})
    prov, times = provenance_frames(scenario, steps, timing, key, jobs)
    body.append(provenance_section(page, prov, times))
    html_text = html_document(scenario, body)
    extra = {"settings": settings.__dict__, "sweep_note": sweep_note,
             "provenance": dict(zip(prov["item"], prov["value"])), "steps": timing,
             "claims": claims.to_dict(orient="records")}
    with atomic_directory(out, carry_over=True) as tmp:
        write_outputs(tmp, scenario, steps, page, figures, html_text, extra)
    cache.prune()
    return ReportResult(out, time.perf_counter() - t0, times, len(figures), len(page.tables))
