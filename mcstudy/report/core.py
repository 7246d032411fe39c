"""Where the command line finds the report's entry points until it calls their new homes
(kept only for that; new code imports from the modules named here)."""

from mcstudy.report.build import build_report_for_scenario as build_report
from mcstudy.report.files import write_legacy_files, write_montecarlo, write_sweep
from mcstudy.studies.settings import report_settings

__all__ = ["build_report", "report_settings", "write_legacy_files", "write_montecarlo",
           "write_sweep"]
