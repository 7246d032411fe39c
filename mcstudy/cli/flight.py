"""``mcstudy flight``: what the calibration buys in flight (covariance)."""

import json

from mcstudy.cli.common import (
    add_json,
    add_scenario,
    api,  # imported on first use
)


def cmd_flight(args):
    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    from mcstudy.io.scenario import load_scenario
    from mcstudy.studies.flight import CASES
    scenario = load_scenario(args.scenario)
    check_budget(scenario, what="mcstudy flight", parts=[
        budget.flight(scenario), budget.validation(scenario, args.validate)])
    res = api.flight(scenario, validate=args.validate)
    fl = res.figures
    if args.json:
        print(json.dumps(fl.to_dict()))
        return 0
    a, r = fl.assumptions, fl.rms_position_km
    print(f"flight of {res.scenario.name}: {fl.duration_s / 3600:g} h snake, platform azimuth "
          f"{a.platform_azimuth} ({a.platform_azimuth_deg:.1f} deg)"
          + (", program slewed back to level before the flight" if a.slewed_to_level else ""))
    print(f"RMS horizontal position error at the end: uncalibrated {r.uncalibrated:.2f} km "
          f"({a.uncalibrated_attitude}), calibrated {r.calibrated:.3f} km "
          f"({a.calibrated_attitude}); improvement {fl.improvement:.1f}x")
    print(f"paper: {fl.paper_km.uncalibrated:g} km and at most "
          f"{fl.paper_km.calibrated:g} km")
    for case in CASES:
        b = fl.budget_km.case(case)
        print(f"budget ({case}, each group alone, km): " +
              ", ".join(f"{k} {v:.3g}" for k, v in b.items()))
    if fl.validation is not None:
        v = fl.validation
        print(f"linear error model vs nonlinear navigation, {v.draws} prior draws: largest "
              f"relative difference of the position error {v.max_relative_difference:.2%}")
    return 0


def register(sub):
    p = sub.add_parser("flight", help="what the calibration buys in flight (covariance)")
    add_scenario(p)
    add_json(p)
    from mcstudy.cli.errors import bounded_int
    from mcstudy.config.limits import MAX_VALIDATE_DRAWS
    p.add_argument("--validate", type=bounded_int(0, MAX_VALIDATE_DRAWS), default=3,
                   metavar="N",
                   help="check the error model against N nonlinear flights (0: skip)")
    p.set_defaults(func=cmd_flight)
