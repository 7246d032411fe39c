"""``mcstudy simulate`` (one seed's calibration record), ``mcstudy estimate`` (the 23
parameters and a residual verdict from a record) and ``mcstudy detection`` (how often
that verdict rejects records of a mismatched truth)."""

import json
import sys

from mcstudy.cli.common import EXIT_INPUT, add_json, add_scenario, positive_int, source_list
from mcstudy.cli.errors import bounded_float, bounded_int
from mcstudy.io.records import RecordError, check_writable, read_record, write_record
from mcstudy.io.scenario import load_scenario

#: the names of :data:`mcstudy.studies.records.RECORD_ESTIMATORS`, in its order (a test
#: holds them equal: the studies are imported only by the commands that use them)
RECORD_ESTIMATORS = ("iterated", "linear")


def _fail(e):
    print(f"mcstudy: error: {e}", file=sys.stderr)
    return EXIT_INPUT


#: argparse types of the record commands (:mod:`mcstudy.cli.errors`)
_rate = bounded_float(0.0, 1e6, low_open=True, what="a rate in Hz")
_seed = bounded_int(0, 10**12, what="a seed index")


def cmd_simulate(args):
    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    from mcstudy.studies.records import simulate_record
    scenario = load_scenario(args.scenario)
    check_budget(scenario, what="mcstudy simulate",
                 parts=budget.records(scenario, 1, args.rate_hz, key="--seed"))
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
    from pathlib import Path

    from mcstudy.config import budget
    from mcstudy.config.limits import check_budget
    from mcstudy.studies.records import estimate_record
    scenario = load_scenario(args.scenario)
    path = Path(args.record)
    size = path.stat().st_size if path.is_file() else 0    # (read_record names the others)
    check_budget(scenario, what="mcstudy estimate", parts=[
        budget.program(scenario, phase="records"),
        budget.record_file(size, path.suffix, key=f"{args.record} (its size)")])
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


def cmd_detection(args):
    import io
    from pathlib import Path

    from mcstudy.config import budget
    from mcstudy.config.mismatch import SOURCES
    from mcstudy.studies.detection import N_LEVELS, detection_power
    scenario = load_scenario(args.scenario)
    sources = args.sources
    from mcstudy.config.limits import check_budget
    n = len(SOURCES) if sources is None else len(sources)
    check_budget(scenario, what="mcstudy detection", parts=[
        budget.tolerance(scenario, n, "limits"),
        budget.records(scenario, args.records, args.rate_hz, 1 + N_LEVELS * n, args.jobs)])
    files, folder = {}, None
    if args.out:
        from mcstudy.config.scenario import ScenarioError
        from mcstudy.io.outdir import claim
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            return _fail(f"{out}: --out must be a folder, this is a file")
        files = {n: out / n for n in ("detection.json", "detection.csv", "detection.png")}
        try:                       # refused before the work, through the one output layer
            folder = claim(out, "detection", scenario.hash, force=args.force, names=files)
        except ScenarioError as e:
            return _fail(e)
    res = detection_power(scenario, sources=sources, records=args.records,
                          rate_hz=args.rate_hz, estimator=args.estimator, jobs=args.jobs)
    doc = res.to_dict()             # the one document: detection.json and --json
    if folder is not None:
        def write(tmp):
            (tmp / "detection.json").write_bytes((json.dumps(doc, indent=1) + "\n").encode())
            (tmp / "detection.csv").write_bytes(res.to_frame().drop(
                columns=["rejected_by_test"]).to_csv(index=False).encode())
            buf = io.BytesIO()
            res.plot().savefig(buf, format="png", dpi=110, bbox_inches="tight")
            (tmp / "detection.png").write_bytes(buf.getvalue())
        folder.commit(write)
    if args.json:
        print(json.dumps(doc))
        return 0
    df = res.to_frame()
    print(f"detection power of the residual verdict, {res.scenario}, {res.estimator}, "
          f"{res.records} records per level at {res.rate_hz:g} Hz (family-wise false-alarm "
          f"rate <= {res.alpha:g}):")
    print(f"{'source':<42} {'level':>11} {'/payoff':>8} {'rejected':>9}  95% CI")
    for r in df.itertuples(index=False):
        rel = "" if r.of_payoff_limit != r.of_payoff_limit or r.of_payoff_limit is None \
            else f"{r.of_payoff_limit:8.3g}"
        print(f"{r.source:<42} {r.level:>11.4g} {rel:>8} {r.rate:>8.0%}  "
              f"{r.rate_ci_low:.0%}-{r.rate_ci_high:.0%}")
    for line in res.sentences():
        print(line)
    if files:
        print(f"wrote {', '.join(str(f) for f in files.values())}")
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
    p.add_argument("--master-seed", type=bounded_int(0, 2**128 - 1, what="a master seed"),
                   default=None,
                   help="default: the scenario's [montecarlo] master_seed")
    p.add_argument("--out", required=True, help="record file, .csv or .parquet")
    p.add_argument("--force", action="store_true",
                   help="overwrite a record mcstudy wrote (never a file it did not write)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("estimate", help="estimate the 23 parameters from a record and "
                       "judge the record by its residuals")
    add_scenario(p)
    p.add_argument("record", help="record file (.csv or .parquet) with its .json sidecar")
    p.add_argument("--estimator", choices=RECORD_ESTIMATORS, default="iterated")
    add_json(p)
    p.add_argument("--report", metavar="DIR", default=None,
                   help="write a self-contained HTML page DIR/index.html")
    p.add_argument("--force", action="store_true",
                   help="process a record made for another scenario hash; overwrite the "
                   "report page")
    p.set_defaults(func=cmd_estimate)

    p = sub.add_parser("detection", help="how often the residual verdict rejects records "
                       "of a truth with each [truth] source, by level")
    add_scenario(p)
    p.add_argument("--sources", type=source_list, default=None, metavar="KEY,...",
                   help="comma-separated [truth] source keys (default: all)")
    p.add_argument("--records", type=positive_int, default=40, help="records per level")
    p.add_argument("--rate-hz", type=_rate, default=None, help="record rate")
    p.add_argument("--estimator", choices=RECORD_ESTIMATORS, default="iterated")
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")
    add_json(p)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write detection.json, detection.csv and detection.png there")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files, or replace its results "
                        "of another scenario (files mcstudy did not write are kept)")
    p.set_defaults(func=cmd_detection)
