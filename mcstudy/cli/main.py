"""Command-line interface: ``mcstudy COMMAND SCENARIO [options]``.

Errors in input (scenario files, arguments) print one line on stderr and exit with
status 2; nothing is written.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mcstudy import __version__
from mcstudy.config.scenario import ScenarioError
from mcstudy.estimation.covariance import analyze
from mcstudy.estimation.kalman import NumericalHealthError
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT

EXIT_INPUT = 2
EXIT_FAILED = 1


class _Parser(argparse.ArgumentParser):
    """Argument parser whose errors are one line on stderr and exit status 2."""

    def error(self, message):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


def _analysis(scenario):
    return analyze(scenario.site, scenario.sensors, scenario.prior, scenario.program)


def analysis_json(scenario, result):
    """The ``analyze --json`` object (SDs in scenario-file units)."""
    params = []
    for i, label in enumerate(LAYOUT.labels):
        params.append({
            "label": label, "unit": LAYOUT.units[i],
            "prior_sd": float(result.prior_sd[i] / LAYOUT.to_si[i]),
            "posterior_sd": float(result.posterior_sd[i] / LAYOUT.to_si[i]),
            "ratio": float(result.ratio[i]),
        })
    return {"scenario": scenario.name, "duration_s": result.duration_s,
            "steps": result.steps, "max_tilt_deg": float(np.degrees(result.max_tilt_rad)),
            "parameters": params, "scheme": scenario.calibration.scheme,
            **({"note": "closed loop: the covariance shown is the expected one (loop "
                        "corrections of zero mean); each seed's own depends on its corrections "
                        "through Gamma, see compare-schemes"}
               if scenario.calibration.closed else {}),
            "health": {"min_eigenvalue_normalized": result.min_eigenvalue,
                       "max_asymmetry_normalized": result.max_asymmetry,
                       "checked_every_s": 60.0}}


def cmd_analyze(args):
    scenario = load_scenario(args.scenario)
    result = _analysis(scenario)
    doc = analysis_json(scenario, result)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"scenario {scenario.name}: {scenario.description}")
    print(f"program: {len(scenario.program.segments)} segments, {result.duration_s:g} s, "
          f"{result.steps} steps of {scenario.sensors.step_s:g} s, "
          f"maximum tilt {doc['max_tilt_deg']:.2f} deg")
    if "note" in doc:
        print(f"scheme: {doc['scheme']}; {doc['note']}")
    h = doc["health"]
    print(f"numerical health: covariance positive definite throughout (smallest eigenvalue "
          f"{h['min_eigenvalue_normalized']:.2e} in prior-normalized units), worst asymmetry "
          f"before symmetrizing {h['max_asymmetry_normalized']:.1e}")
    print(f"{'label':<10} {'unit':<16} {'prior':>11} {'posterior':>11} {'ratio':>8}")
    for p in doc["parameters"]:
        print(f"{p['label']:<10} {p['unit']:<16} {p['prior_sd']:>11.4g} "
              f"{p['posterior_sd']:>11.4g} {p['ratio']:>8.4f}")
    return 0


def _writable_parent(path):
    """Refuse an output folder that cannot be created or written, before computing
    (by really creating and removing a temporary folder where it would go)."""
    import tempfile
    p = Path(path).resolve()
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ScenarioError(f"{path}: output path is inside a file, not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".mcstudy-probe-", dir=probe)).rmdir()
    except OSError as e:
        raise ScenarioError(f"{path}: output folder is not writable ({e.strerror})") from None


def cmd_report(args):
    from mcstudy.report.core import build_report, report_settings
    scenario = load_scenario(args.scenario)
    settings = report_settings(scenario)
    out = Path(args.out) if args.out else Path("reports") / scenario.name
    _writable_parent(out)
    show = not args.quiet and sys.stderr.isatty()
    res = build_report(scenario, out, settings, jobs=args.jobs, progress=show)
    print(f"wrote {out}/ (index.html: {res.figures} figures, {res.tables} tables, also as "
          f"PNG and CSV) in {res.wall_time_s:.1f} s")
    for row in res.steps.itertuples(index=False):
        how = ("computed" if row.source == "computed" else "from cache" + (
            f" (computed in {row.compute_wall_s:.1f} s)" if row.compute_wall_s >= 0 else ""))
        print(f"  {row.step:<14} {row.this_run_s:7.1f} s  {how}")
    return 0


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def _montecarlo_config(scenario, args):
    """The scenario's [montecarlo] settings with the command line's overrides."""
    from dataclasses import replace
    cfg = scenario.montecarlo
    over = {}
    if getattr(args, "seeds", None):
        over["seeds"] = args.seeds
    if getattr(args, "estimator", None):
        over["estimators"] = tuple(dict.fromkeys(args.estimator))
    if getattr(args, "truth", None):
        over["truth"] = args.truth
    if getattr(args, "chunk_size", None):
        over["chunk_size"] = args.chunk_size
    return replace(cfg, **over)


def _run_with_progress(scenario, cfg, args, checkpoint=None):
    """Run the Monte Carlo with a progress bar, checkpointing to ``checkpoint``."""
    import shutil

    from tqdm import tqdm

    from mcstudy.studies.montecarlo import (
        CheckpointMismatch,
        MonteCarloIncomplete,
        run_montecarlo,
    )
    if checkpoint is not None and getattr(args, "fresh", False):
        shutil.rmtree(checkpoint, ignore_errors=True)
    if args.backend == "dask" and not args.scheduler:
        raise ScenarioError("--backend dask needs --scheduler tcp://HOST:PORT")
    show = not getattr(args, "quiet", False) and sys.stderr.isatty()
    try:
        with tqdm(total=cfg.seeds, unit="seed", file=sys.stderr, disable=not show,
                  desc=f"{scenario.name} ({cfg.truth} truth)") as bar:
            return run_montecarlo(scenario, cfg, jobs=args.jobs, progress=bar.update,
                                  checkpoint=checkpoint, backend=args.backend,
                                  scheduler=args.scheduler)
    except CheckpointMismatch as e:
        raise ScenarioError(str(e)) from None
    except MonteCarloIncomplete as e:
        for seeds, why in e.failures:
            print(f"mcstudy: seeds {seeds[0]}-{seeds[-1]} failed: {why}", file=sys.stderr)
        kept = f"; {e.saved} chunks are saved in {checkpoint}, rerun to retry only the " \
               "failed ones" if checkpoint else ""
        print(f"mcstudy: error: {len(e.failures)} chunk(s) failed{kept}", file=sys.stderr)
        raise SystemExit(EXIT_FAILED) from None
    except KeyboardInterrupt:
        kept = f"; finished chunks are saved in {checkpoint}, rerun the same command to " \
               "resume" if checkpoint else ""
        print(f"mcstudy: interrupted{kept}", file=sys.stderr)
        raise SystemExit(130) from None


def cmd_run(args):
    import shutil

    from mcstudy.report.core import write_montecarlo
    from mcstudy.studies.flight import scenario_end_to_end
    from mcstudy.studies.montecarlo import summary_dict
    scenario = load_scenario(args.scenario)
    cfg = _montecarlo_config(scenario, args)
    out = Path(args.out) if args.out else Path("reports") / scenario.name / "montecarlo"
    _writable_parent(out)
    partial = out.parent / f"{out.name}.partial"
    result = _run_with_progress(scenario, cfg, args, checkpoint=partial)
    flight = scenario_end_to_end(scenario, result) if scenario.flight else None
    write_montecarlo(result, out, flight)
    shutil.rmtree(partial, ignore_errors=True)
    doc = summary_dict(result, flight)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"scenario {scenario.name}: {cfg.seeds} seeds, master seed {cfg.master_seed}, "
          f"{cfg.truth} truth, {result.wall_time_s:.1f} s; results in {out}/")
    for line in verdict_lines(doc):
        print(line)
    return 0


def verdict_lines(doc):
    """One line per estimator: ANEES, its band, verdict, and what was expected."""
    lines = []
    for name, e in doc["estimators"].items():
        lo, hi = e["anees_band"]
        word = "consistent" if e["consistent"] else "INCONSISTENT"
        expect = " (expected consistent)" if e["expected_consistent"] else ""
        bad = [g for g, v in e["groups"].items() if not v["consistent"]]
        groups = f"; groups outside their band: {', '.join(bad)}" if bad else ""
        div = f"; {e['diverged']} seeds diverged" if e["diverged"] else ""
        lines.append(f"{name}: ANEES {e['anees']:.4g} vs 95% band [{lo:.3f}, {hi:.3f}] "
                     f"over {doc['seeds']} seeds: {word}{expect}{groups}{div}")
    return lines


def cmd_check(args):
    from mcstudy.studies.montecarlo import summary_dict
    scenario = load_scenario(args.scenario)
    cfg = _montecarlo_config(scenario, args)
    result = _run_with_progress(scenario, cfg, args)
    doc = summary_dict(result)
    for line in verdict_lines(doc):
        print(line)
    failed = [n for n, e in doc["estimators"].items()
              if e["expected_consistent"] and (not e["consistent"] or e["diverged"])]
    expected = [n for n, e in doc["estimators"].items() if e["expected_consistent"]]
    if not expected:
        print("check: no estimator is expected to be consistent; nothing to check")
        return 1
    print("check: " + ("FAILED: " + ", ".join(failed) if failed else
                       "passed: " + ", ".join(expected) + " consistent"))
    return 1 if failed else 0


def _mc_for_observability(scenario, args):
    """Monte Carlo RMS error / prior sigma of the consistent estimator, with its seeds:
    from a run now (``--seeds``), else from a saved run of the same scenario, else None."""
    from mcstudy.studies.montecarlo import run_montecarlo, summary_dict
    if args.seeds:
        from dataclasses import replace
        cfg = replace(scenario.montecarlo, seeds=args.seeds)
        name = (cfg.expected() or ("iterated",))[0]
        cfg = replace(cfg, estimators=(name,))
        doc = summary_dict(run_montecarlo(scenario, cfg, jobs=args.jobs))
    else:
        path = Path(args.montecarlo) if args.montecarlo else (
            Path("reports") / scenario.name / "montecarlo")
        f = path / "summary.json"
        if not f.is_file():
            return None, None, None
        try:
            doc = json.loads(f.read_text())
        except (OSError, ValueError):
            raise ScenarioError(f"{f}: not a readable Monte Carlo summary") from None
        if doc.get("scenario_hash") != scenario.hash:
            print(f"mcstudy: note: {f} is for another version of the scenario; "
                  "Monte Carlo view left out", file=sys.stderr)
            return None, None, None
    from mcstudy.studies.observability import montecarlo_ratios
    return montecarlo_ratios(scenario, doc)


def cmd_observability(args):
    from mcstudy.studies.observability import (
        analyze_observability,
        earth_rate_off,
        observability_dict,
    )
    scenario = load_scenario(args.scenario)
    rms, seeds, mc_name = _mc_for_observability(scenario, args)
    res = analyze_observability(scenario, rms, seeds)
    structural = analyze_observability(earth_rate_off(scenario))
    doc = observability_dict(scenario, res, structural)
    doc["scheme"] = scenario.calibration.scheme
    doc["mc_estimator"] = mc_name
    doc["mc_seeds"] = seeds
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"observability of {scenario.name}: verdicts by posterior/prior sigma "
          f"(estimated < {res_thr(0)}, partly < {res_thr(1)}, else not estimated)")
    mc_head = f"MC ({mc_name}, {seeds} seeds)" if mc_name else "MC (none)"
    print(f"{'label':<10} {'ratio':>7} {'verdict':<14} {'information':<14} {mc_head:<25} "
          f"agree  {'t<0.5 [h]':>9} {'t<0.1 [h]':>9}")

    def hours(x):
        return "-" if x is None else f"{x / 3600:.2f}"
    for p in doc["parameters"]:
        mc = "-" if p["mc_ratio"] is None else f"{p['mc_ratio']:.3f} {p['verdict_montecarlo']}"
        print(f"{p['label']:<10} {p['ratio']:>7.3f} {p['verdict']:<14} "
              f"{p['verdict_information']:<14} {mc:<25} {'yes' if p['views_agree'] else 'NO ':<5}"
              f"  {hours(p['below_half_prior_s']):>9} {hours(p['below_tenth_prior_s']):>9}")
    print("weakest directions of the information matrix (prior-normalized states):")
    for d in doc["weak_directions"]:
        tag = "exact null" if d["exact_null"] else f"ratio {d['ratio']:.3f}"
        print(f"  {tag:>12}: {d['combination']}")
    st = doc["stationary"]
    n_null = sum(d["exact_null"] for d in doc["weak_directions"])
    print(f"stationary platform: observability rank {st['rank']} of {st['n_states']} "
          f"({st['n_states'] - st['rank']} unobservable directions); this program: "
          f"{n_null} exact null directions")
    print("strongest posterior correlations: " + ", ".join(
        f"{c['a']}~{c['b']} {c['correlation']:+.3f}" for c in doc["strongest_correlations"][:5]))
    for f, v in doc["noise_sensitivity"].items():
        print(f"noise {f}: verdicts change for {', '.join(v['changed']) or 'none'}")
    off = doc["earth_rate_off"]
    print("Earth rate off, exact null directions: " + "; ".join(
        d["combination"] for d in off["exact_null_directions"]))
    return 0


def res_thr(i):
    from mcstudy.studies.observability import THRESHOLDS
    return THRESHOLDS[i]


def cmd_flight(args):
    from mcstudy.studies.flight import flight_dict, scenario_flight, validate
    scenario = load_scenario(args.scenario)
    res, _ = scenario_flight(scenario)
    val = validate(res.config, scenario.site, res.model, scenario.prior.sd_si,
                   draws=args.validate) if args.validate else None
    doc = flight_dict(scenario, res, val)
    if args.json:
        print(json.dumps(doc))
        return 0
    a = doc["assumptions"]
    print(f"flight of {scenario.name}: {doc['duration_s'] / 3600:g} h snake, platform azimuth "
          f"{a['platform_azimuth']} ({a['platform_azimuth_deg']:.1f} deg)"
          + (", program slewed back to level before the flight" if a["slewed_to_level"] else ""))
    r = doc["rms_position_km"]
    print(f"RMS horizontal position error at the end: uncalibrated {r['uncalibrated']:.2f} km "
          f"({a['uncalibrated_attitude']}), calibrated {r['calibrated']:.3f} km "
          f"({a['calibrated_attitude']}); improvement {doc['improvement']:.1f}x")
    print(f"paper: {doc['paper_km']['uncalibrated']:g} km and at most "
          f"{doc['paper_km']['calibrated']:g} km")
    for case in ("uncalibrated", "calibrated"):
        b = doc["budget_km"][case]
        print(f"budget ({case}, each group alone, km): " +
              ", ".join(f"{k} {v:.3g}" for k, v in b.items()))
    if val is not None:
        print(f"linear error model vs nonlinear navigation, {len(val)} prior draws: largest "
              f"relative difference of the position error {np.max(val):.2%}")
    return 0


def _number_list(text, kind=float):
    try:
        values = [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one value")
    return values


def _set_arg(text):
    key, sep, vals = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=V1,V2,..., got {text!r}")

    def num(v):
        try:
            return int(v)
        except ValueError:
            return float(v)
    return key.strip(), _number_list(vals, num)


def cmd_sweep(args):
    from tqdm import tqdm

    from mcstudy.report.core import write_sweep
    from mcstudy.studies.sweep import run_sweep, sweep_dict, sweep_frame
    scenario = load_scenario(args.scenario)
    from mcstudy.studies.sweep import sweep_grid
    axes, points = sweep_grid(args.scenario, args.tilt_deg, args.segments, args.set or ())
    out = Path(args.out) if args.out else Path("reports") / scenario.name / "sweep"
    _writable_parent(out)
    cache = Path("reports") / scenario.name / ".cache" / "sweep"
    _writable_parent(cache)
    show = not args.quiet and sys.stderr.isatty()
    with tqdm(total=len(points), unit="point", file=sys.stderr, disable=not show,
              desc=f"sweep {scenario.name}") as bar:
        res = run_sweep(axes, points, seeds=args.seeds, jobs=args.jobs, cache_dir=cache,
                        progress=bar.update)
    doc = sweep_dict(scenario.name, res)
    write_sweep(sweep_frame(res), doc, axes, out)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"sweep of {scenario.name}: {len(points)} points ({res.computed} computed, "
          f"{len(points) - res.computed} from cache); results in {out}/")
    names = list(axes)
    print("  ".join(f"{n:>12}" for n in names) + f"  {'max tilt':>8}  {'uncal km':>8}  "
          f"{'cal km':>8}  worst ratios")
    for p in doc["points"]:
        worst = sorted(p["ratios"].items(), key=lambda kv: -kv[1])[:3]
        note = "  (slewed to level)" if p["slewed_to_level"] else ""
        print("  ".join(f"{p[n]:>12}" for n in names) + f"  {p['max_tilt_deg']:>8.2f}  "
              f"{p['flight_km']['uncalibrated']:>8.2f}  {p['flight_km']['calibrated']:>8.3f}  "
              + ", ".join(f"{k} {v:.2f}" for k, v in worst) + note)
    return 0


def cmd_design(args):
    from dataclasses import replace as dreplace

    from mcstudy import units
    from mcstudy.io.scenario import load_document, write_variant
    from mcstudy.model.program import max_tilt_rad
    from mcstudy.studies.design import Constraints, constraints_tag, search
    from mcstudy.studies.sweep import evaluate_point
    scenario = load_scenario(args.scenario)
    prog = scenario.program
    c = Constraints(
        duration_s=(args.duration_h * units.HOUR if args.duration_h else prog.duration_s),
        max_rate_rad_per_s=(args.max_rate_deg_per_h * units.DEG_PER_H if args.max_rate_deg_per_h
                            else max(float(np.linalg.norm(r)) for r in prog.rates)),
        max_tilt_rad=(np.radians(args.max_tilt_deg) if args.max_tilt_deg
                      else max_tilt_rad(prog)),
        step_s=scenario.sensors.step_s)
    if c.max_rate_rad_per_s <= 0 or c.max_tilt_rad <= 0:
        raise ScenarioError(f"{args.scenario}: design: the constraints leave no motion "
                            "(maximum rate or tilt is zero)")
    tag = constraints_tag(c)
    out = Path(args.out_scenario) if args.out_scenario else Path("scenarios") / f"best-{tag}.toml"
    _writable_parent(out)
    res = search(scenario, c, budget=args.budget, polish=args.polish, jobs=args.jobs)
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


def cmd_compare_schemes(args):
    from mcstudy.studies.schemes import compare_schemes
    scenario = load_scenario(args.scenario)
    doc = compare_schemes(scenario, seeds=args.seeds, jobs=args.jobs)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"open loop against closed loop, {scenario.name}, {args.seeds} seeds, leveling "
          f"period {doc['loop']['leveling_period_s']:g} s, azimuth {doc['loop']['azimuth']}")
    info = doc["information"]
    print(f"information: largest relative difference of the linear filter's sigmas "
          f"{info['max_relative_difference']:.2%} ({info['worst_parameter']})")
    for scheme, d in doc["schemes"].items():
        print(f"{scheme}: linearization residual {d['residual_rms_mgal']:.1f} mGal RMS "
              f"(small initial tilts {d['small_tilts']['residual_rms_mgal']:.1f})")
        for case, an in (("paper priors", d["anees"]), ("small tilts", d["small_tilts"]["anees"])):
            print(f"  {case}: " + "; ".join(
                f"{n} ANEES {a['anees']:.4g} in [{a['anees_band'][0]:.2f}, "
                f"{a['anees_band'][1]:.2f}] {'consistent' if a['consistent'] else 'INCONSISTENT'}"
                for n, a in an.items()))
    return 0


def build_parser():
    parser = _Parser(prog="mcstudy", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mcstudy {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("analyze", help="covariance analysis of the calibration program")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_analyze)
    p = sub.add_parser("report", help="run a scenario end to end and write its HTML "
                                      "report to reports/<name>/")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", help="output folder (default reports/<scenario name>)")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("compare-schemes", help="open-loop against closed-loop calibration")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--seeds", type=_positive_int, default=100, help="Monte Carlo seeds")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_compare_schemes)

    p = sub.add_parser("sweep", help="sensitivity study over tilt, segment count or any key")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--tilt-deg", type=_number_list, help="maximum tilts, e.g. 5,10,20,45")
    p.add_argument("--segments", type=lambda t: _number_list(t, int),
                   help="segment counts, e.g. 1,2,3")
    p.add_argument("--set", action="append", type=_set_arg, metavar="KEY=V1,V2",
                   help="any numeric scenario key, e.g. sensors.accel_noise_mgal_per_rthz=1,10")
    p.add_argument("--seeds", type=_positive_int, help="Monte Carlo seeds per point")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    p.add_argument("--out", help="output folder (default reports/<scenario>/sweep)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("design", help="search for a program better than the scenario's")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--max-tilt-deg", type=float, help="tilt limit (default: the program's)")
    p.add_argument("--duration-h", type=float, help="total duration (default: the program's)")
    p.add_argument("--max-rate-deg-per-h", type=float,
                   help="rate limit (default: the program's largest rate)")
    p.add_argument("--budget", type=_positive_int, default=60, help="random candidates")
    p.add_argument("--polish", type=int, default=20, help="Nelder-Mead evaluations")
    p.add_argument("--seeds", type=int, default=100,
                   help="Monte Carlo seeds confirming the best (0: skip)")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    p.add_argument("--out-scenario", help="scenario file to write (default "
                                          "scenarios/best-<constraints>.toml)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("flight", help="what the calibration buys in flight (covariance)")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--validate", type=int, default=3, metavar="N",
                   help="check the error model against N nonlinear flights (0: skip)")
    p.set_defaults(func=cmd_flight)

    p = sub.add_parser("observability", help="which parameters and combinations the "
                                            "program pins down: three views")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--seeds", type=_positive_int,
                   help="run a Monte Carlo of this many seeds for the third view")
    p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    p.add_argument("--montecarlo", help="folder of a saved run (default "
                                        "reports/<scenario>/montecarlo)")
    p.set_defaults(func=cmd_observability)

    from mcstudy.config.scenario import ESTIMATORS, TRUTHS
    for name, func, text in (("run", cmd_run, "Monte Carlo run with consistency statistics"),
                             ("check", cmd_check, "exit 0 when the expected estimators are "
                                                  "consistent, 1 otherwise")):
        p = sub.add_parser(name, help=text)
        p.add_argument("scenario", help="scenario TOML file")
        p.add_argument("--seeds", type=_positive_int, help="number of seeds (default: scenario)")
        p.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
        p.add_argument("--estimator", action="append", choices=ESTIMATORS,
                       help="estimator to run (repeatable; default: scenario)")
        p.add_argument("--truth", choices=TRUTHS, help="truth model (default: scenario)")
        p.add_argument("--chunk-size", type=_positive_int, help="seeds per unit of work")
        p.add_argument("--backend", choices=("local", "dask"), default="local",
                       help="where the chunks run: local processes, or a Dask cluster")
        p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT "
                                           "(with --backend dask)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.set_defaults(func=func)
        if name == "run":
            p.add_argument("--out", help="output folder (default reports/<scenario>/montecarlo)")
            p.add_argument("--json", action="store_true", help="one JSON object on stdout")
            p.add_argument("--fresh", action="store_true",
                           help="discard the saved chunks of an interrupted run")
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"mcstudy: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:               # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except NumericalHealthError as e:
        print(f"mcstudy: error: numerical failure: {e}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
