"""``mcstudy simulate`` (one seed's calibration record) and ``mcstudy estimate`` (the 23
parameters and a residual verdict from a record)."""

import json
import sys

from mcstudy.cli.common import EXIT_INPUT, add_json, add_scenario
from mcstudy.io.records import RecordError, check_writable, read_record, write_record
from mcstudy.io.scenario import load_scenario


def _fail(e):
    print(f"mcstudy: error: {e}", file=sys.stderr)
    return EXIT_INPUT


def _rate(text):
    import argparse
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a rate in Hz, got {text!r}")
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a rate > 0 Hz, got {text!r}")
    return v


def _seed(text):
    import argparse
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a seed index >= 0, got {text!r}")
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a seed index >= 0, got {text!r}")
    return v


def cmd_simulate(args):
    from mcstudy.studies.records import simulate_record
    scenario = load_scenario(args.scenario)
    try:
        check_writable(args.out, args.force)
        rec = simulate_record(scenario, args.seed, rate_hz=args.rate_hz,
                              increments=args.increments, master_seed=args.master_seed)
        write_record(args.out, rec, force=args.force)
    except RecordError as e:
        return _fail(e)
    print(f"wrote {args.out} ({len(rec.times_s)} {rec.kind} every "
          f"{rec.sample_interval_s:g} s, seed {args.seed}) and its sidecar")
    return 0


def print_estimate(doc):
    """The human-readable form of ``estimate --json``."""
    s = doc["record_summary"]
    print(f"record {doc['record']}: {s['rows']} rows, {s['rows_per_step']} per filter step; "
          f"{s['missing_rows']} missing, {s['nan_rows']} with NaN; {s['gap_steps']} gap "
          f"steps predicted through, {s['steps_used']} used")
    print(f"estimator {doc['estimator']} ({doc['iterations']} iterations"
          f"{'' if doc['converged'] else ', NOT converged'}); state at the end of the program")
    print(f"{'label':<10} {'unit':<16} {'estimate':>12} {'sd':>11} {'prior sd':>11}")
    for p in doc["parameters"]:
        print(f"{p['label']:<10} {p['unit']:<16} {p['estimate']:>12.5g} {p['sd']:>11.4g} "
              f"{p['prior_sd']:>11.4g}")
    if "nees" in doc:
        n = doc["nees"]
        print(f"NEES against the sidecar's truth: {n['value']:.2f} (23 dof, 95% band "
              f"{n['band'][0]:.1f}..{n['band'][1]:.1f})")
    v = doc["verdict"]
    print(f"residual tests on the {v['residuals']} (each at false-alarm rate "
          f"{v['tests'][0]['false_alarm_rate']:g}; family-wise <= "
          f"{v['family_false_alarm_rate']:g}):")
    for t in v["tests"]:
        thr = ", ".join(f"{x:.4g}" for x in t["threshold"])
        print(f"  {t['name']:<12} {'pass' if t['passed'] else 'REJECT':<7} statistic "
              f"{t['statistic']:.4g}  threshold [{thr}]  ({t['description']})")
    print(v["line"])


def cmd_estimate(args):
    from mcstudy.studies.records import estimate_record
    scenario = load_scenario(args.scenario)
    try:
        if args.report:
            from mcstudy.report.record_page import check_report_dir
            check_report_dir(args.report, args.force)
        rec = read_record(args.record)
        res = estimate_record(scenario, rec, args.estimator, force=args.force)
    except RecordError as e:
        return _fail(e)
    doc = res.to_dict()
    if args.report:
        from mcstudy.report.record_page import write_record_page
        page = write_record_page(res, args.report, force=args.force)
        doc["report"] = str(page)
    if args.json:
        print(json.dumps(doc))
    else:
        print_estimate(doc)
        if args.report:
            print(f"wrote {doc['report']}")
    return 0


def register(sub):
    p = sub.add_parser("simulate", help="write one seed's calibration record (CSV or "
                       "Parquet, and a JSON sidecar)")
    add_scenario(p)
    p.add_argument("--seed", type=_seed, required=True,
                   help="seed index K: the data seed K sees in `mcstudy run`")
    p.add_argument("--rate-hz", type=_rate, default=None,
                   help="sample rate, a whole multiple of the filter rate (default: it)")
    p.add_argument("--increments", action="store_true",
                   help="velocity increments dv_*_m_per_s instead of samples")
    p.add_argument("--master-seed", type=int, default=None,
                   help="default: the scenario's [montecarlo] master_seed")
    p.add_argument("--out", required=True, help="record file, .csv or .parquet")
    p.add_argument("--force", action="store_true", help="overwrite an existing record")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("estimate", help="estimate the 23 parameters from a record and "
                       "judge the record by its residuals")
    add_scenario(p)
    p.add_argument("record", help="record file (.csv or .parquet) with its .json sidecar")
    p.add_argument("--estimator", choices=("iterated", "linear"), default="iterated")
    add_json(p)
    p.add_argument("--report", metavar="DIR", default=None,
                   help="write a self-contained HTML page DIR/index.html")
    p.add_argument("--force", action="store_true",
                   help="process a record made for another scenario hash; overwrite the "
                   "report page")
    p.set_defaults(func=cmd_estimate)
