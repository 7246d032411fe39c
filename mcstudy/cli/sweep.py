"""``mcstudy sweep``: sensitivity study over tilt, segment count or any key."""

import json
import sys
from pathlib import Path

from mcstudy.cli.common import (
    add_jobs,
    add_json,
    add_scenario,
    api,  # imported on first use
    positive_int,
    set_arg,
    writable_parent,
)
from mcstudy.config.scenario import ScenarioError
from mcstudy.io.scenario import load_scenario


def cmd_sweep(args):
    from mcstudy.cli.errors import cap_jobs, out_path
    from mcstudy.config.limits import check_budget
    from mcstudy.io.outdir import claim
    from mcstudy.report.files import write_sweep
    from mcstudy.studies.sweep import sweep_grid
    scenario = load_scenario(args.scenario)
    out = out_path(args.out, Path("reports") / scenario.name / "sweep")
    folder = claim(out, "sweep", scenario.hash, force=args.force,
                   names=("sweep.csv", "summary.json"))
    axes, points = sweep_grid(args.scenario, args.tilt_deg, args.segments, args.set or ())
    if len(points) > 10000:
        raise ScenarioError(f"{args.scenario}: sweep: {len(points)} points, more than 10000")
    for pt in points:
        check_budget(pt.scenario, seeds=args.seeds or 0, jobs=args.jobs, passes=len(points),
                     seeds_key="--seeds",
                     what="mcstudy sweep")
    from mcstudy.config import budget
    from mcstudy.config.limits import program_steps
    big = max(points, key=lambda p: program_steps(p.scenario))     # the costliest point
    check_budget(big.scenario, what="mcstudy sweep", parts=budget.points(
        big.scenario, len(points), args.jobs, args.seeds or 0, key="the sweep's grid points"))
    cap_jobs(args, points=len(points))
    # the cache of a sweep into its own --out folder stays inside that folder
    cache = (out / ".cache" / "sweep" if args.out is not None
             else Path("reports") / scenario.name / ".cache" / "sweep")
    writable_parent(cache)
    sw = api.sweep_over(scenario, axes, points, seeds=args.seeds, jobs=args.jobs,
                        cache_dir=cache, progress=not args.quiet and sys.stderr.isatty())
    res, figures = sw.result, sw.figures
    doc = figures.to_dict()
    folder.commit(lambda tmp: write_sweep(sw.to_frame(), doc, axes, tmp))
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"sweep of {scenario.name}: {len(points)} points ({res.computed} computed, "
          f"{len(points) - res.computed} from cache); results in {out}/")
    names = list(axes)
    print("  ".join(f"{n:>12}" for n in names) + f"  {'max tilt':>8}  {'uncal km':>8}  "
          f"{'cal km':>8}  worst ratios")
    for p in figures.points:
        worst = sorted(p.ratios.items(), key=lambda kv: -kv[1])[:3]
        note = "  (slewed to level)" if p.slewed_to_level else ""
        print("  ".join(f"{p.values[n]:>12}" for n in names) + f"  {p.max_tilt_deg:>8.2f}  "
              f"{p.flight_km.uncalibrated:>8.2f}  {p.flight_km.calibrated:>8.3f}  "
              + ", ".join(f"{k} {v:.2f}" for k, v in worst) + note)
    return 0


def register(sub):
    p = sub.add_parser("sweep", help="sensitivity study over tilt, segment count or any key")
    add_scenario(p)
    from mcstudy.cli.errors import bounded_list
    p.add_argument("--tilt-deg", type=bounded_list(0.0, 90.0, low_open=True,
                                                   what="maximum tilts in deg"),
                   help="maximum tilts, e.g. 5,10,20,45")
    p.add_argument("--segments", type=bounded_list(1, 1000, int, what="segment counts"),
                   help="segment counts, e.g. 1,2,3")
    p.add_argument("--set", action="append", type=set_arg, metavar="KEY=V1,V2",
                   help="any numeric scenario key, e.g. sensors.accel_noise_mgal_per_rthz=1,10")
    p.add_argument("--seeds", type=positive_int, help="Monte Carlo seeds per point")
    add_jobs(p)
    p.add_argument("--out", help="output folder (default reports/<scenario>/sweep)")
    add_json(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files or results (files "
                        "mcstudy did not write are kept, never overwritten)")
    p.set_defaults(func=cmd_sweep)
