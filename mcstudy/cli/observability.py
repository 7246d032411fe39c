"""``mcstudy observability``: which parameters and combinations the program pins down."""

import json
import sys
from pathlib import Path

from mcstudy.cli.common import (
    add_jobs,
    add_json,
    add_scenario,
    api,  # imported on first use
    positive_int,
)
from mcstudy.io.scenario import load_scenario


def cmd_observability(args):
    from mcstudy.cli.errors import cap_jobs
    from mcstudy.config.limits import check_budget
    scenario = load_scenario(args.scenario)
    check_budget(scenario, seeds=args.seeds or 0, jobs=args.jobs, what="mcstudy observability",
                 seeds_key="--seeds")
    if args.seeds:
        cap_jobs(args, args.seeds, scenario.montecarlo.chunk_size)
    saved = Path(args.montecarlo) if args.montecarlo else (
        Path("reports") / scenario.name / "montecarlo")
    obs = api.observability(scenario, montecarlo=saved, seeds=args.seeds, jobs=args.jobs,
                            montecarlo_required=args.montecarlo is not None)
    for note in obs.notes:
        print(f"mcstudy: note: {note}", file=sys.stderr)
    seeds, mc_name, figures = obs.mc_seeds, obs.mc_estimator, obs.figures
    if args.json:
        print(json.dumps(figures.to_dict()))
        return 0
    print(f"observability of {scenario.name}: verdicts by posterior/prior sigma "
          f"(estimated < {res_thr(0)}, partly < {res_thr(1)}, else not estimated)")
    mc_head = f"MC ({mc_name}, {seeds} seeds)" if mc_name else "MC (none)"
    print(f"{'label':<10} {'ratio':>7} {'verdict':<14} {'information':<14} {mc_head:<25} "
          f"agree  {'t<0.5 [h]':>9} {'t<0.1 [h]':>9}")

    def hours(x):
        return "-" if x is None else f"{x / 3600:.2f}"
    for p in figures.parameters:
        mc = "-" if p.mc_ratio is None else f"{p.mc_ratio:.3f} {p.verdict_montecarlo}"
        print(f"{p.label:<10} {p.ratio:>7.3f} {p.verdict:<14} "
              f"{p.verdict_information:<14} {mc:<25} {'yes' if p.views_agree else 'NO ':<5}"
              f"  {hours(p.below_half_prior_s):>9} {hours(p.below_tenth_prior_s):>9}")
    print("weakest directions of the information matrix (prior-normalized states):")
    for d in figures.weak_directions:
        tag = "exact null" if d.exact_null else f"ratio {d.ratio:.3f}"
        print(f"  {tag:>12}: {d.combination}")
    st = figures.stationary
    n_null = sum(d.exact_null for d in figures.weak_directions)
    print(f"stationary platform: observability rank {st.rank} of {st.n_states} "
          f"({st.n_states - st.rank} unobservable directions); this program: "
          f"{n_null} exact null directions")
    print("strongest posterior correlations: " + ", ".join(
        f"{c.a}~{c.b} {c.correlation:+.3f}" for c in figures.strongest_correlations[:5]))
    for f, v in figures.noise_sensitivity.items():
        print(f"noise {f}: verdicts change for {', '.join(v.changed) or 'none'}")
    print("Earth rate off, exact null directions: " + "; ".join(
        d.combination for d in figures.earth_rate_off.exact_null_directions))
    return 0


def res_thr(i):
    from mcstudy.studies.observability import THRESHOLDS
    return THRESHOLDS[i]


def register(sub):
    p = sub.add_parser("observability", help="which parameters and combinations the "
                                            "program pins down: three views")
    add_scenario(p)
    add_json(p)
    p.add_argument("--seeds", type=positive_int,
                   help="run a Monte Carlo of this many seeds for the third view")
    add_jobs(p)
    p.add_argument("--montecarlo", help="folder of a saved run (default "
                                        "reports/<scenario>/montecarlo)")
    p.set_defaults(func=cmd_observability)
