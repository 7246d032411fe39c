"""The output folders of the ``analyze``, ``run`` and ``sweep`` commands (and the files
the report writes beside its page), each written atomically.

- :func:`write_montecarlo`: ``summary.json`` and the Monte Carlo tables as CSV.
- :func:`write_sweep`: ``sweep.csv``, ``summary.json`` and the sweep's figures.
- :func:`write_legacy_files`: ``covariance.csv``, ``covariance.md`` and
  ``sigma_over_prior.png`` of a covariance analysis.
"""

import json
from pathlib import Path

import numpy as np

from mcstudy.io.folders import atomic_directory
from mcstudy.plotting.calibration import ratio_history_figure
from mcstudy.plotting.style import png_bytes
from mcstudy.plotting.sweep import DPI as SWEEP_DPI
from mcstudy.plotting.sweep import sweep_figures
from mcstudy.studies.tables import flight_seeds_frame, montecarlo_tables

__all__ = ["markdown_table", "plot_sweep", "write_legacy_files", "write_montecarlo",
           "write_sweep"]


def markdown_table(df, floatfmt=".4g"):
    """A pandas frame as a GitHub Markdown table (no optional dependency needed)."""
    def fmt(v):
        return format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_legacy_files(scenario, table, tidy, doc, folder, png=None):
    """``covariance.csv``, ``covariance.md`` and ``sigma_over_prior.png`` into ``folder``.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`mcstudy.studies.tables.parameter_table`.
    tidy : pandas.DataFrame
        :func:`mcstudy.studies.tables.ratio_history_frame`.
    doc : dict
        :func:`mcstudy.studies.tables.analysis_doc`.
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
        png = png_bytes(ratio_history_figure(tidy, doc["segment_boundaries_s"]), dpi=110)
    (folder / "sigma_over_prior.png").write_bytes(png)


def write_montecarlo(result, out_dir, flight=None):
    """Write a Monte Carlo result atomically into ``out_dir``: ``summary.json`` and the
    tables of :func:`mcstudy.studies.tables.montecarlo_tables` as CSV; with end-to-end
    ``flight`` figures also ``flight_seeds.csv`` (each seed's error, per estimator)."""
    from mcstudy.studies.montecarlo import summary_dict

    tables = montecarlo_tables(result)
    if flight is not None:
        tables["flight_seeds"] = flight_seeds_frame(flight)
    with atomic_directory(out_dir) as tmp:
        (tmp / "summary.json").write_text(json.dumps(summary_dict(result, flight), indent=1)
                                          + "\n")
        for name, df in tables.items():
            df.to_csv(tmp / f"{name}.csv", index=False)


def plot_sweep(frame, axes, out_dir):
    """The figures of a sweep (:func:`mcstudy.plotting.sweep.sweep_figures`) as PNG in
    ``out_dir``. Returns the file names written."""
    written = []
    for name, fig in sweep_figures(frame, axes).items():
        (Path(out_dir) / f"{name}.png").write_bytes(png_bytes(fig, SWEEP_DPI))
        written.append(f"{name}.png")
    return written


def write_sweep(frame, doc, axes, out_dir):
    """Write a sweep atomically: ``sweep.csv`` (tidy), ``summary.json`` and its figures."""
    with atomic_directory(out_dir) as tmp:
        frame.to_csv(tmp / "sweep.csv", index=False)
        (tmp / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
        plot_sweep(frame, axes, tmp)
