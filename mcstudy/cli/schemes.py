"""``mcstudy compare-schemes``: open-loop against closed-loop calibration."""

import json

from mcstudy.cli.common import (
    add_jobs,
    add_json,
    add_scenario,
    api,  # imported on first use
    positive_int,
)


def cmd_compare_schemes(args):
    from mcstudy.cli.errors import cap_jobs
    from mcstudy.config.limits import check_budget
    from mcstudy.io.scenario import load_scenario
    scenario = load_scenario(args.scenario)
    check_budget(scenario, seeds=4 * args.seeds, jobs=args.jobs, what="mcstudy compare-schemes",
                 seeds_key="--seeds")
    cap_jobs(args, 4 * args.seeds, scenario.montecarlo.chunk_size)
    res = api.compare_schemes(scenario, seeds=args.seeds, jobs=args.jobs)
    scenario, fig = res.scenario, res.figures
    if args.json:
        print(json.dumps(fig.to_dict()))
        return 0
    print(f"open loop against closed loop, {scenario.name}, {args.seeds} seeds, leveling "
          f"period {fig.loop.leveling_period_s:g} s, azimuth {fig.loop.azimuth}")
    info = fig.information
    print(f"information: largest relative difference of the linear filter's sigmas "
          f"{info.max_relative_difference:.2%} ({info.worst_parameter})")
    for scheme, d in fig.schemes.items():
        print(f"{scheme}: linearization residual {d.residual_rms_mgal:.1f} mGal RMS "
              f"(small initial tilts {d.small_tilts.residual_rms_mgal:.1f})")
        for case, an in (("paper priors", d.anees), ("small tilts", d.small_tilts.anees)):
            print(f"  {case}: " + "; ".join(
                f"{n} ANEES {a.anees:.4g} in [{a.anees_band[0]:.2f}, "
                f"{a.anees_band[1]:.2f}] {'consistent' if a.consistent else 'INCONSISTENT'}"
                for n, a in an.items()))
    return 0


def register(sub):
    p = sub.add_parser("compare-schemes", help="open-loop against closed-loop calibration")
    add_scenario(p)
    p.add_argument("--seeds", type=positive_int, default=100, help="Monte Carlo seeds")
    add_jobs(p)
    add_json(p)
    p.set_defaults(func=cmd_compare_schemes)
