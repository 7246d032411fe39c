"""Reports: tables (CSV, Markdown) and seaborn figures written atomically to a folder.

A report is assembled in a temporary folder beside its destination and moved into
place at the end, so an interrupted run never leaves a half-written report.
"""

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from . import units  # noqa: E402
from .errormodel import LAYOUT  # noqa: E402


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


def plot_ratio_history(result, path):
    """Figure: sigma/prior of every parameter versus time, one panel per group."""
    tidy = ratio_history_frame(result)
    sns.set_theme(style="whitegrid", context="notebook")
    grid = sns.relplot(data=tidy, x="time_h", y="ratio", hue="label", col="group",
                       col_wrap=4, kind="line", height=2.8, aspect=1.2,
                       facet_kws={"sharey": True, "legend_out": True})
    grid.set(yscale="log")
    for ax in grid.axes.flat:
        for b in result.segment_boundaries_s[1:-1]:
            ax.axvline(b / units.HOUR, color="0.4", ls="--", lw=0.8)
    grid.set_axis_labels("time [h]", "filter sigma / prior sigma")
    grid.set_titles("{col_name}")
    grid.figure.suptitle("How far the calibration shrinks each parameter's uncertainty "
                         "(dashed: segment boundaries; lower is better)", y=1.02)
    grid.figure.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(grid.figure)


def markdown_table(df, floatfmt=".4g"):
    """A pandas frame as a GitHub Markdown table (no optional dependency needed)."""
    def fmt(v):
        return format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


@contextmanager
def atomic_directory(dest):
    """Yield a temporary folder that replaces ``dest`` only if the block succeeds."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if dest.exists():
        old = dest.parent / f".{dest.name}.old.{os.getpid()}"
        os.replace(dest, old)
    os.replace(tmp, dest)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_report(scenario, result, out_dir):
    """Write the covariance analysis of a scenario to ``out_dir``.

    Files: ``covariance.csv`` and ``covariance.md`` (the per-parameter table) and
    ``sigma_over_prior.png`` (the ratio history).
    """
    table = parameter_table(result)
    with atomic_directory(out_dir) as tmp:
        table.to_csv(tmp / "covariance.csv", index=False)
        head = (f"# Covariance analysis: {scenario.name}\n\n{scenario.description}\n\n"
                f"- duration: {result.duration_s:g} s ({result.steps} steps)\n"
                f"- maximum tilt: {np.degrees(result.max_tilt_rad):.2f} deg\n"
                f"- scenario hash: `{scenario.hash}`\n\n"
                "Sigmas in scenario-file units; ratio = posterior / prior sigma.\n\n")
        (tmp / "covariance.md").write_text(head + markdown_table(table))
        plot_ratio_history(result, tmp / "sigma_over_prior.png")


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
    from .consistency import anees_band, rms_ratio_interval
    from .montecarlo import summary_dict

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


def write_montecarlo(result, out_dir, flight=None):
    """Write a Monte Carlo result: ``summary.json`` and the tables of
    :func:`montecarlo_tables` as CSV, atomically into ``out_dir``; with end-to-end
    ``flight`` figures also ``flight_seeds.csv`` (each seed's 1-h error, per estimator)."""
    import json

    from .montecarlo import summary_dict

    tables = montecarlo_tables(result)
    if flight is not None:
        tables["flight_seeds"] = pd.concat([pd.DataFrame({
            "estimator": name, "rank": np.arange(len(f["ecdf"]["error_km"])),
            "error_km": f["ecdf"]["error_km"], "ecdf": f["ecdf"]["probability"]})
            for name, f in flight.items()], ignore_index=True)
    with atomic_directory(out_dir) as tmp:
        (tmp / "summary.json").write_text(json.dumps(summary_dict(result, flight), indent=1)
                                          + "\n")
        for name, df in tables.items():
            df.to_csv(tmp / f"{name}.csv", index=False)


def plot_sweep(frame, axes, out_dir):
    """Figures of a sweep: ratios heat map, ratio lines per group, flight payoff (and a
    flight heat map for two-axis grids). Returns the file names written."""
    names = list(axes)
    first = names[0]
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
                cbar_kws={"label": "log10(posterior / prior sigma)"})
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
        g.set_axis_labels(first, "posterior / prior sigma")
        g.figure.suptitle(f"Posterior/prior sigma against {first} (lower is better)", y=1.02)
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
    ax.set_xlabel(first)
    ax.set_ylabel("1-h RMS horizontal position error [km]")
    ax.set_title("Flight payoff of the calibration across the grid")
    fig.savefig(out_dir / "flight.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    written.append("flight.png")
    if len(names) == 2:
        hm = pts.pivot_table(index=names[1], columns=first, values="flight_calibrated_km")
        fig, ax = plt.subplots(figsize=(1.5 + 0.9 * hm.shape[1], 1.2 + 0.6 * hm.shape[0]))
        sns.heatmap(hm, annot=True, fmt=".2f", cmap="magma_r", ax=ax,
                    cbar_kws={"label": "calibrated 1-h RMS [km]"})
        ax.set_title("Calibrated flight error over the grid (lower is better)")
        fig.savefig(out_dir / "flight_heatmap.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append("flight_heatmap.png")
    return written


def write_sweep(frame, doc, axes, out_dir):
    """Write a sweep: ``sweep.csv`` (tidy), ``summary.json`` and its figures, atomically."""
    import json
    with atomic_directory(out_dir) as tmp:
        frame.to_csv(tmp / "sweep.csv", index=False)
        (tmp / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
        plot_sweep(frame, axes, tmp)
