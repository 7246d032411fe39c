"""``mcstudy tolerance``: which unmodeled instrument errors, and how much of each, the
program and its estimator tolerate (and whether considering or estimating them helps)."""

import argparse
import json

from mcstudy.cli.common import add_jobs, add_json, add_scenario, source_list
from mcstudy.io.scenario import load_scenario


def _factor(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 1, got {text!r}") from None
    if not v > 1.0:
        raise argparse.ArgumentTypeError(f"expected a number > 1, got {text!r}")
    return v


def _seeds(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return v


def _fmt(v):
    return "none found" if v is None else f"{v:.3g}"


def cmd_tolerance(args):
    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    from mcstudy.config.mismatch import SOURCES
    from mcstudy.studies.tolerance import tolerance
    scenario = load_scenario(args.scenario)
    check_budget(scenario, what="mcstudy tolerance", parts=budget.tolerance(
        scenario, len(args.sources or SOURCES), "full",
        scenario.montecarlo.seeds if args.confirm_seeds is None else args.confirm_seeds,
        args.jobs))
    res = tolerance(scenario, args.sources, args.payoff_factor, args.confirm_seeds, args.jobs)
    doc = res.to_dict()
    if args.json:
        print(json.dumps(doc))
        return 0
    lo, hi = doc["anees_band"]
    print(f"tolerance of {scenario.name}: consistency = expected ANEES of "
          f"{doc['consistent_estimator']} inside [{lo:.2f}, {hi:.2f}] ({doc['seeds']} seeds); "
          f"payoff = calibrated flight RMS within {doc['payoff_factor']:g} x "
          f"{doc['mismatch_free_flight_rms_km']:.3g} km")
    print(f"{'source':<40} {'unit':<15} {'consistency':>12} {'payoff':>10} "
          f"{'consider':>10} {'estimate':>10}  Monte Carlo at the limit")
    est = doc["consistent_estimator"]
    for s in doc["sources"]:
        c = s["consistency_limit"].get(est) if est else None
        m = s["confirmed_by_montecarlo"]
        mc = ("-" if m is None else f"ANEES {m['anees']:.2f} vs predicted "
              f"{m['predicted_anees']:.2f}: " + ("agrees" if m["agrees"] else "DISAGREES"))
        con = s["considered"]["payoff_limit"] if s["considered"] else None
        es = s["estimated"]["payoff_limit"] if s["estimated"] else None
        print(f"{s['key']:<40} {s['unit']:<15} {_fmt(c and c['level']):>12} "
              f"{_fmt(s['payoff_limit']):>10} {_fmt(con):>10} {_fmt(es):>10}  {mc}")
    return 0


def register(sub):
    p = sub.add_parser("tolerance", help="largest tolerated level of each unmodeled "
                       "instrument error (covariance analysis, Monte Carlo confirmation)")
    add_scenario(p)
    add_json(p)
    add_jobs(p)
    p.add_argument("--sources", type=source_list, default=None, metavar="KEY,...",
                   help="[truth] keys to examine (default: all)")
    p.add_argument("--payoff-factor", type=_factor, default=2.0, metavar="F",
                   help="the calibrated flight RMS may grow to F times its mismatch-free "
                   "value (default 2)")
    p.add_argument("--confirm-seeds", type=_seeds, default=None, metavar="N",
                   help="seeds of the confirming Monte Carlo run at each limit (default: "
                   "[montecarlo] seeds; 0: skip)")
    p.set_defaults(func=cmd_tolerance)
