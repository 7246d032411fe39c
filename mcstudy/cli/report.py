"""``mcstudy report``: run a scenario end to end and write its HTML report."""

import sys
from pathlib import Path

from mcstudy.cli.common import add_jobs, add_scenario, writable_parent
from mcstudy.io.scenario import load_scenario


def cmd_report(args):
    from mcstudy.studies.settings import report_settings
    scenario = load_scenario(args.scenario)
    settings = report_settings(scenario)           # (before the report's modules load)
    from mcstudy.studies.settings import check_report_budget
    check_report_budget(scenario, settings, args.jobs)
    from mcstudy.cli.errors import out_path
    from mcstudy.report.build import build_report_for_scenario as build_report
    from mcstudy.report.build import claim_report
    out = out_path(args.out, Path("reports") / scenario.name)
    # refused here, before any work, when the folder holds files mcstudy did not write
    # (unless --force) or one at a path the report writes (even with --force)
    folder = claim_report(out, scenario, force=args.force)
    writable_parent(out)
    show = not args.quiet and sys.stderr.isatty()
    res = build_report(scenario, out, settings, jobs=args.jobs, progress=show, folder=folder)
    print(f"wrote {out}/ (index.html: {res.figures} figures, {res.tables} tables, also as "
          f"PNG and CSV) in {res.wall_time_s:.1f} s")
    for row in res.steps.itertuples(index=False):
        how = ("computed" if row.source == "computed" else "from cache" + (
            f" (computed in {row.compute_wall_s:.1f} s)" if row.compute_wall_s >= 0 else ""))
        print(f"  {row.step:<14} {row.this_run_s:7.1f} s  {how}")
    return 0


def register(sub):
    p = sub.add_parser("report", help="run a scenario end to end and write its HTML "
                                      "report to reports/<name>/")
    add_scenario(p)
    p.add_argument("--out", help="output folder (default reports/<scenario name>)")
    add_jobs(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files or results (files "
                        "mcstudy did not write are kept, never overwritten)")
    p.set_defaults(func=cmd_report)
