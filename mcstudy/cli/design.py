"""``mcstudy design``: search for a program better than the scenario's."""

import json
from pathlib import Path

from mcstudy.cli.common import (
    add_jobs,
    add_json,
    add_scenario,
    api,  # imported on first use
)
from mcstudy.io.scenario import load_scenario


def cmd_design(args):
    from dataclasses import replace

    from mcstudy.cli.errors import cap_jobs, out_path
    from mcstudy.config.limits import check_budget
    from mcstudy.config.scenario import Program, ScenarioError, Segment
    from mcstudy.io.outdir import claim_file
    from mcstudy.model.errormodel import LAYOUT
    from mcstudy.studies.design import DesignInfeasible, constraints_tag
    scenario = load_scenario(args.scenario)
    c = api.design_constraints(scenario, max_tilt_deg=args.max_tilt_deg,
                               duration_h=args.duration_h,
                               max_rate_deg_per_h=args.max_rate_deg_per_h)
    if c.duration_s / c.step_s < 1:
        raise ScenarioError(f"--duration-h {args.duration_h}: shorter than one step of "
                            f"{c.step_s:g} s")
    check_budget(replace(scenario, program=Program((Segment((0.0, 0.0, 0.0), c.duration_s),))),
                 seeds=args.seeds, jobs=args.jobs, passes=args.budget, what="mcstudy design",
                 seeds_key="--seeds")
    api.design_budget(scenario, c, args.budget, args.polish, args.seeds, args.jobs,
                      "mcstudy design")
    cap_jobs(args, points=args.budget)
    if c.max_rate_rad_per_s <= 0 or c.max_tilt_rad <= 0:
        raise ScenarioError(f"{args.scenario}: design: the constraints leave no motion "
                            "(maximum rate or tilt is zero)")
    tag = constraints_tag(c)
    out = out_path(args.out_scenario, Path("scenarios") / f"best-{tag}.toml", "--out-scenario")
    claim_file(out, "# Found by `mcstudy design")
    try:
        d = api.design(scenario, max_tilt_deg=args.max_tilt_deg, duration_h=args.duration_h,
                       max_rate_deg_per_h=args.max_rate_deg_per_h, budget=args.budget,
                       polish=args.polish, seeds=args.seeds, jobs=args.jobs, out_scenario=out)
    except DesignInfeasible as e:
        raise ScenarioError(f"{args.scenario}: design under {tag}: {e}") from None
    res, doc = d.search, d.to_dict()
    base, best = d.baseline_point, d.best_point
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"design under {tag}: {res.evaluated} programs evaluated; wrote {out}")
    print(f"calibrated 1-h flight RMS: best {res.best_km:.3f} km, "
          f"{scenario.name}'s program {res.baseline_km:.3f} km"
          + ("" if res.baseline_feasible else " (it breaks the constraints)"))
    print(f"{'label':<10} {scenario.name:>10} {'best':>10}")
    for lbl in LAYOUT.labels:
        print(f"{lbl:<10} {base['ratios'][lbl]:>10.3f} {best['ratios'][lbl]:>10.3f}")
    if "montecarlo" in doc:
        m = doc["montecarlo"]
        print(f"Monte Carlo of the best ({m['seeds']} seeds, iterated): ANEES {m['anees']:.2f} "
              f"in [{m['anees_band'][0]:.2f}, {m['anees_band'][1]:.2f}]: "
              f"{'consistent' if m['consistent'] else 'INCONSISTENT'}; end-to-end flight RMS "
              f"{m['flight']['rms_position_km']:.3f} km (predicted {m['flight']['predicted_km']:.3f})")
    return 0


def register(sub):
    p = sub.add_parser("design", help="search for a program better than the scenario's")
    add_scenario(p)
    from mcstudy.cli.errors import bounded_float, bounded_int
    p.add_argument("--max-tilt-deg", type=bounded_float(0.0, 90.0, low_open=True,
                                                        what="a tilt in deg"),
                   help="tilt limit (default: the program's)")
    p.add_argument("--duration-h", type=bounded_float(0.0, 240.0, low_open=True,
                                                      what="a duration in h"),
                   help="total duration (default: the program's)")
    p.add_argument("--max-rate-deg-per-h", type=bounded_float(0.0, 3.6e5, low_open=True,
                                                              what="a rate in deg/h"),
                   help="rate limit (default: the program's largest rate)")
    p.add_argument("--budget", type=bounded_int(1, 10000), default=60,
                   help="random candidates")
    p.add_argument("--polish", type=bounded_int(0, 10000), default=20,
                   help="Nelder-Mead evaluations")
    p.add_argument("--seeds", type=bounded_int(0, 10**7), default=100,
                   help="Monte Carlo seeds confirming the best (0: skip)")
    add_jobs(p)
    p.add_argument("--out-scenario", help="scenario file to write (default "
                                          "scenarios/best-<constraints>.toml)")
    add_json(p)
    p.set_defaults(func=cmd_design)
