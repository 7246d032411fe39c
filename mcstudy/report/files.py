"""The output folders of the ``analyze`` and ``sweep`` commands (and the files the report
writes beside its page), each written atomically (``run``'s, which draws nothing, is
:func:`mcstudy.studies.tables.write_montecarlo`).

- :func:`write_sweep`: ``sweep.csv``, ``summary.json`` and the sweep's figures.
- :func:`write_legacy_files`: ``covariance.csv``, ``covariance.md`` and
  ``sigma_over_prior.png`` of a covariance analysis.

The figures' libraries are imported only when a figure is drawn.
"""

import json
from pathlib import Path

import numpy as np

from mcstudy.io.atomic import atomic_directory

__all__ = ["markdown_table", "plot_sweep", "write_legacy_files", "write_sweep"]


def markdown_table(df, floatfmt=".4g"):
    """A pandas frame as a GitHub Markdown table (no optional dependency needed)."""
    def fmt(v):
        return format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_legacy_files(scenario, table, tidy, figures, folder, png=None):
    """``covariance.csv``, ``covariance.md`` and ``sigma_over_prior.png`` into ``folder``.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`mcstudy.studies.analysis.parameter_frame`.
    tidy : pandas.DataFrame
        :func:`mcstudy.studies.analysis.ratio_history_frame`.
    figures : mcstudy.studies.analysis.AnalysisFigures
        The result of :func:`mcstudy.studies.pipeline.step_covariance`.
    png : bytes, optional
        The ratio-history figure, when it is already drawn.
    """
    folder = Path(folder)
    table.to_csv(folder / "covariance.csv", index=False)
    head = (f"# Covariance analysis: {scenario.name}\n\n{scenario.description}\n\n"
            f"- duration: {figures.duration_s:g} s ({figures.steps} steps)\n"
            f"- maximum tilt: {figures.max_tilt_deg:.2f} deg\n"
            f"- scenario hash: `{scenario.hash}`\n\n"
            "Sigmas in scenario-file units; ratio = posterior / prior sigma.\n\n")
    (folder / "covariance.md").write_text(head + markdown_table(table))
    if png is None:
        from mcstudy.plotting.calibration import ratio_history_figure
        from mcstudy.plotting.style import png_bytes
        png = png_bytes(ratio_history_figure(tidy, figures.segment_boundaries_s), dpi=110)
    (folder / "sigma_over_prior.png").write_bytes(png)


def plot_sweep(frame, axes, out_dir):
    """The figures of a sweep (:func:`mcstudy.plotting.sweep.sweep_figures`) as PNG in
    ``out_dir``. Returns the file names written."""
    from mcstudy.plotting.style import png_bytes
    from mcstudy.plotting.sweep import DPI as SWEEP_DPI
    from mcstudy.plotting.sweep import sweep_figures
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
