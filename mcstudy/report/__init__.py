"""The report: renders a study (:func:`mcstudy.studies.pipeline.study`) as a
self-contained HTML page with its figures, tables and raw results.

Modules: :mod:`~mcstudy.report.build` (:func:`build_report`), :mod:`~mcstudy.report.claims`
(the paper against ours), :mod:`~mcstudy.report.sections` (the sections, in page
order), :mod:`~mcstudy.report.tables`, :mod:`~mcstudy.report.html` (Jinja2 templates),
:mod:`~mcstudy.report.figures`, :mod:`~mcstudy.report.cache`,
:mod:`~mcstudy.report.provenance`, and :mod:`~mcstudy.report.files` (the output folders
of ``run`` and ``sweep``).
"""

__all__ = ["ReportResult", "build_report", "build_report_for_scenario"]


def __getattr__(name):
    """The entry points, imported on first use (so that ``mcstudy.report.files`` loads
    without matplotlib)."""
    if name in __all__:
        from mcstudy.report import build
        return getattr(build, name)
    raise AttributeError(f"module 'mcstudy.report' has no attribute {name!r}")
