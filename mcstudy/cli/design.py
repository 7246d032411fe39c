"""``mcstudy design``: search for a program better than the scenario's."""

import json
from pathlib import Path

from mcstudy.cli.common import (
    add_jobs,
    add_json,
    add_scenario,
    positive_int,
    writable_parent,
)
from mcstudy.io.scenario import load_scenario
from mcstudy.cli.common import api  # imported on first use


def cmd_design(args):
    from mcstudy.model.errormodel import LAYOUT
    from mcstudy.studies.design import constraints_tag
    scenario = load_scenario(args.scenario)
    c = api.design_constraints(scenario, max_tilt_deg=args.max_tilt_deg,
                               duration_h=args.duration_h,
                               max_rate_deg_per_h=args.max_rate_deg_per_h)
    tag = constraints_tag(c)
    out = Path(args.out_scenario) if args.out_scenario else Path("scenarios") / f"best-{tag}.toml"
    writable_parent(out)
    d = api.design(scenario, max_tilt_deg=args.max_tilt_deg, duration_h=args.duration_h,
                   max_rate_deg_per_h=args.max_rate_deg_per_h, budget=args.budget,
                   polish=args.polish, seeds=args.seeds, jobs=args.jobs, out_scenario=out)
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
    p.add_argument("--max-tilt-deg", type=float, help="tilt limit (default: the program's)")
    p.add_argument("--duration-h", type=float, help="total duration (default: the program's)")
    p.add_argument("--max-rate-deg-per-h", type=float,
                   help="rate limit (default: the program's largest rate)")
    p.add_argument("--budget", type=positive_int, default=60, help="random candidates")
    p.add_argument("--polish", type=int, default=20, help="Nelder-Mead evaluations")
    p.add_argument("--seeds", type=int, default=100,
                   help="Monte Carlo seeds confirming the best (0: skip)")
    add_jobs(p)
    p.add_argument("--out-scenario", help="scenario file to write (default "
                                          "scenarios/best-<constraints>.toml)")
    add_json(p)
    p.set_defaults(func=cmd_design)
