"""``mcstudy design``: search for a program better than the scenario's."""

import json
from pathlib import Path

import numpy as np

from mcstudy import __version__
from mcstudy.cli.common import (
    add_jobs,
    add_json,
    add_scenario,
)
from mcstudy.config.scenario import ScenarioError
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT


def cmd_design(args):
    from dataclasses import replace as dreplace

    from mcstudy import units
    from mcstudy.io.scenario import load_document, write_variant
    from mcstudy.model.program import max_tilt_rad
    from mcstudy.studies.design import Constraints, constraints_tag, search
    from mcstudy.studies.sweep import evaluate_point
    from mcstudy.cli.errors import cap_jobs
    from mcstudy.config.limits import check_budget
    from mcstudy.io.outdir import claim_file
    from mcstudy.studies.design import DesignInfeasible
    scenario = load_scenario(args.scenario)
    prog = scenario.program
    c = Constraints(
        duration_s=(args.duration_h * units.HOUR if args.duration_h is not None
                    else prog.duration_s),
        max_rate_rad_per_s=(args.max_rate_deg_per_h * units.DEG_PER_H
                            if args.max_rate_deg_per_h is not None
                            else max(float(np.linalg.norm(r)) for r in prog.rates)),
        max_tilt_rad=(np.radians(args.max_tilt_deg) if args.max_tilt_deg is not None
                      else max_tilt_rad(prog)),
        step_s=scenario.sensors.step_s)
    steps = c.duration_s / c.step_s
    if steps < 1:
        raise ScenarioError(f"--duration-h {args.duration_h}: shorter than one step of "
                            f"{c.step_s:g} s")
    from dataclasses import replace as _replace
    from mcstudy.config.scenario import Program, Segment
    check_budget(_replace(scenario, program=Program((Segment((0.0, 0.0, 0.0), c.duration_s),))),
                 seeds=args.seeds, jobs=args.jobs, passes=args.budget, what="mcstudy design")
    cap_jobs(args, points=args.budget)
    if c.max_rate_rad_per_s <= 0 or c.max_tilt_rad <= 0:
        raise ScenarioError(f"{args.scenario}: design: the constraints leave no motion "
                            "(maximum rate or tilt is zero)")
    tag = constraints_tag(c)
    from mcstudy.cli.errors import out_path
    out = out_path(args.out_scenario, Path("scenarios") / f"best-{tag}.toml", "--out-scenario")
    claim_file(out, "# Found by `mcstudy design")
    try:
        res = search(scenario, c, budget=args.budget, polish=args.polish, jobs=args.jobs)
    except DesignInfeasible as e:
        raise ScenarioError(f"{args.scenario}: design under {tag}: {e}") from None
    header = (f"Found by `mcstudy design {args.scenario}` (mcstudy {__version__}): the best of "
              f"{res.evaluated} programs\nunder: duration {c.duration_s / 3600:g} h, rate <= "
              f"{c.max_rate_rad_per_s / units.DEG_PER_H:g} deg/h, tilt <= "
              f"{np.degrees(c.max_tilt_rad):g} deg, ending level.\nObjective: calibrated 1-h "
              f"flight RMS {res.best_km:.4f} km (the scenario's own program: "
              f"{res.baseline_km:.4f} km).")
    best_sc = write_variant(out, load_document(args.scenario), f"best-{tag}",
                            f"Program search result under {tag} (from {scenario.name})",
                            res.best_program, header)
    best = evaluate_point(best_sc)
    base = evaluate_point(scenario)
    doc = {"scenario": scenario.name, "constraints": {
        "duration_s": c.duration_s, "max_rate_deg_per_h": c.max_rate_rad_per_s / units.DEG_PER_H,
        "max_tilt_deg": float(np.degrees(c.max_tilt_rad)), "ends_level": True},
        "objective": "calibrated 1-h flight RMS, km (covariance analysis)",
        "evaluated": res.evaluated, "scenario_file": str(out),
        "baseline": {**base, "objective_km": res.baseline_km, "feasible": res.baseline_feasible},
        "best": {**best, "objective_km": res.best_km,
                 "is_baseline": res.best_blocks == "baseline",
                 "program": [{"rate_vector_deg_per_h": [v / units.DEG_PER_H
                                                        for v in sg.rate_rad_per_s],
                              "duration_s": sg.duration_s} for sg in res.best_program.segments]}}
    if args.seeds:
        from mcstudy.studies.flight import scenario_end_to_end
        from mcstudy.studies.montecarlo import run_montecarlo, summary_dict
        cfg = dreplace(best_sc.montecarlo, seeds=args.seeds, estimators=("iterated",))
        r = run_montecarlo(best_sc, cfg, jobs=args.jobs)
        flight = scenario_end_to_end(best_sc, r)
        e = summary_dict(r, flight)["estimators"]["iterated"]
        doc["montecarlo"] = {"seeds": args.seeds, "estimator": "iterated", "anees": e["anees"],
                             "anees_band": e["anees_band"], "consistent": e["consistent"],
                             "flight": {k: e["flight"][k] for k in (
                                 "rms_position_km", "rms_position_ci_km", "predicted_km",
                                 "reliability")}}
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
