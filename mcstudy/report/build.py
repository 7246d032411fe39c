"""Building the report of a study: figures, the page, the tables and the raw results,
assembled in a staging folder inside the destination and moved into place file by file
at the end (an interrupted build leaves the old report as it was), through
:mod:`mcstudy.io.outdir`: the report replaces only the files it wrote, and never moves,
hides or deletes one it did not write.

The report folder holds ``index.html`` (figures embedded as data URIs, no external URL),
the figures as PNG in ``figures/``, every table as CSV in ``tables/``, the raw results as
JSON in ``data/`` and the covariance files of ``mcstudy analyze``; its ``.cache/`` keeps
the study's steps and the figures (:mod:`mcstudy.report.cache`).
"""

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import pandas as pd

from mcstudy.io.outdir import claim
from mcstudy.report.cache import ReportCache, cache_key
from mcstudy.report.claims import claims_frame
from mcstudy.report.figures import EarlyFigures, figure_specs, render_figures
from mcstudy.report.files import write_legacy_files
from mcstudy.report.html import HtmlPage, html_document
from mcstudy.report.provenance import provenance_frames
from mcstudy.report.sections import ReportContext, render
from mcstudy.studies import pipeline
from mcstudy.studies.pipeline import RunContext, Study
from mcstudy.studies.settings import ReportSettings

#: File name in ``data/`` of each step's document.
DATA_NAMES = {"covariance": "analyze", "montecarlo": "montecarlo",
              "observability": "observability", "flight": "flight", "sweep": "sweep",
              "closedloop": "closedloop", "robustness": "robustness",
              "detection": "detection"}

#: The report's paths known before the work (a file of the user's at one of them, or at
#: ``figures`` or ``tables``, is refused before anything is computed).
REPORT_NAMES = ("index.html", "covariance.csv", "covariance.md", "sigma_over_prior.png",
                "data/report.json", "data/analyze.json", "figures/", "tables/")


def claim_report(out, scenario, force=True):
    """Claim the report folder ``out`` (:func:`mcstudy.io.outdir.claim`) before the work.

    Raises
    ------
    ScenarioError
        An empty or unwritable path, or a folder holding files mcstudy did not write
        (without ``force``) or one at a path the report writes.
    """
    return claim(out, "report", scenario.hash, force=force, names=REPORT_NAMES)


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote and how long each step took.

    Attributes
    ----------
    out : pathlib.Path
    wall_time_s : float
        Wall time of the build (with the study for :func:`build_report_for_scenario`), s.
    steps : pandas.DataFrame
        ``step, source, compute_wall_s, this_run_s, computed_at`` per step.
    figures, tables : int
        Number of figures and tables on the page.
    """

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
    for step, data in steps.items():
        (folder / "data" / f"{DATA_NAMES[step]}.json").write_text(json.dumps(data.doc,
                                                                             indent=1))
    (folder / "data" / "report.json").write_text(json.dumps(extra, indent=1, default=str))
    cov = steps["covariance"]
    write_legacy_files(scenario, cov.frames["parameters"], cov.frames["ratio_history"],
                       cov.result, folder, figures.get("sigma_over_prior"))
    (folder / "index.html").write_text(html_text, encoding="utf-8")


def build_report(study: Study, out_dir: str | Path, *, cache_dir: str | Path | None = None,
                 progress: bool = False, t0: float | None = None,
                 early=None, folder=None) -> ReportResult:
    """Render a study as the report in ``out_dir``.

    Parameters
    ----------
    study : mcstudy.studies.pipeline.Study
        From :func:`mcstudy.studies.pipeline.study`.
    out_dir : path
        Report folder (``index.html``, ``figures/``, ``tables/``, ``data/``); files the
        report did not write (the user's, caches, other commands' outputs) are kept where
        they are, and a report file whose path collides with one of them is refused. The
        report replaces the files it wrote before, whatever their scenario (as
        ``mcstudy report --force``). ``""`` is refused.
    cache_dir : path, optional
        Where figures are cached (``report/<key>/figures-*``); ``<out_dir>/.cache`` by
        default.
    progress : bool
        A progress bar on stderr for the figures.
    t0 : float, optional
        ``time.perf_counter()`` at the start of the whole run (the reported wall time).
    early : mcstudy.report.figures.EarlyFigures, optional
        The figures it drew while the study ran (passed as the study's ``on_step``).
    folder : mcstudy.io.outdir.OutputFolder, optional
        ``out_dir`` as claimed already (:func:`claim_report`); claimed here otherwise.

    Returns
    -------
    ReportResult

    Raises
    ------
    ScenarioError
        ``out_dir`` is empty or not writable, or a report file would replace a file
        mcstudy did not write; raised before anything is written.

    Examples
    --------
    >>> from mcstudy.studies.pipeline import study                 # doctest: +SKIP
    >>> res = build_report(study(scenario, jobs=2), "reports/paper")
    >>> res.figures
    17
    """
    t0 = time.perf_counter() if t0 is None else t0
    out = Path(out_dir)
    scenario, settings, steps = study.scenario, study.settings, study.steps
    if folder is None:
        folder = claim_report(out_dir, scenario)
    cache = ReportCache(Path(cache_dir or out / ".cache") / "report", study.cache_key)
    timing = [_timing_row(k, v.meta) for k, v in steps.items()]
    t1 = time.perf_counter()
    n_cached = sum(cache.load_figures(s) is not None for s, _ in figure_specs(steps))
    figures = render_figures(steps, cache, RunContext(jobs=study.jobs, progress=progress),
                             early)
    dt = time.perf_counter() - t1
    all_cached = n_cached == len(figure_specs(steps))
    timing.append({"step": "figures", "source": "cache" if all_cached else "computed",
                   "compute_wall_s": float("nan") if all_cached else dt, "this_run_s": dt,
                   "computed_at": "-"})
    t2 = time.perf_counter()
    page = HtmlPage(figures)
    claims = claims_frame(scenario, steps)
    sweep_note = study.sweep_note
    notes = list(settings.notes) + ([f"sweeps: {sweep_note}"] if sweep_note else [])
    ctx = ReportContext(page, scenario, steps, claims, tuple(notes), sweep_note)

    def after_page(ctx):
        # the page's wall time: every section but the provenance, which reports it
        dt = time.perf_counter() - t2
        timing.append({"step": "page", "source": "computed", "compute_wall_s": dt,
                       "this_run_s": dt, "computed_at": "-"})
        prov, times = provenance_frames(scenario, timing, study.cache_key, study.jobs)
        return replace(ctx, provenance=prov, step_times=times)

    nav, body, done = render(ctx, after_page)
    prov, times = done.provenance, done.step_times
    html_text = html_document(scenario, body, nav)
    extra = {"settings": asdict(settings), "sweep_note": sweep_note,
             "provenance": dict(zip(prov["item"], prov["value"])), "steps": timing,
             "claims": claims.to_dict(orient="records")}
    folder.commit(lambda tmp: write_outputs(tmp, scenario, steps, page, figures, html_text,
                                            extra))
    cache.prune()
    return ReportResult(out, time.perf_counter() - t0, times, len(figures), len(page.tables))


def build_report_for_scenario(scenario, out: str | Path, settings: ReportSettings | None = None,
                              jobs: int = 1, progress: bool = False,
                              folder=None) -> ReportResult:
    """Run a scenario end to end and write its report to ``out`` (``mcstudy report``):
    :func:`mcstudy.studies.pipeline.study` with its cache in ``<out>/.cache``, then
    :func:`build_report`.

    Parameters
    ----------
    scenario : mcstudy.config.Scenario
    out : path
        Report folder.
    settings : mcstudy.studies.settings.ReportSettings, optional
        From :func:`mcstudy.studies.settings.report_settings` (validated before anything
        is written).
    jobs : int
        Worker processes for the Monte Carlo, the sweep and the closed-loop comparison.
    progress : bool
        Progress bars on stderr for the long steps.
    folder : mcstudy.io.outdir.OutputFolder, optional
        ``out`` as claimed already (:func:`claim_report`); claimed here otherwise, as
        :func:`build_report` does.

    Returns
    -------
    ReportResult

    Raises
    ------
    ScenarioError
        Bad ``[report]`` settings or sweep axes, or an output folder refused by
        :func:`claim_report`; raised before anything is written.
    """
    t0 = time.perf_counter()
    if folder is None:
        folder = claim_report(out, scenario)
    cache_dir = Path(out) / ".cache"
    # the figures of each finished step are drawn while the later steps compute
    with EarlyFigures(ReportCache(cache_dir / "report", cache_key(scenario)), jobs) as early:
        st = pipeline.study(scenario, settings=settings, jobs=jobs, progress=progress,
                            cache_dir=cache_dir, on_step=early)
        return build_report(st, out, cache_dir=cache_dir, progress=progress, t0=t0,
                            early=early, folder=folder)
