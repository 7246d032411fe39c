"""``mcstudy run`` and ``mcstudy check``: Monte Carlo runs and their consistency verdict."""

import json
import sys
from pathlib import Path

from mcstudy.cli.common import (
    EXIT_FAILED,
    add_jobs,
    add_json,
    add_scenario,
    api,  # imported on first use
    positive_int,
)
from mcstudy.config import estimators as _estimators
from mcstudy.config.scenario import ScenarioError
from mcstudy.io.scenario import load_scenario


def _run(scenario, args, flight, checkpoint=None, estimators=None, expect_consistent=None):
    """:func:`mcstudy.run_montecarlo` with the command line's overrides and progress bar,
    checkpointing to ``checkpoint``; failures become messages and exit statuses."""
    from mcstudy.cli.errors import cap_jobs, check_scheduler
    from mcstudy.config.limits import check_budget
    from mcstudy.io.outdir import remove_checkpoint
    from mcstudy.studies.montecarlo import CheckpointMismatch, MonteCarloIncomplete
    cfg = api.montecarlo_config(scenario, seeds=args.seeds,
                                estimators=estimators or args.estimator, truth=args.truth,
                                chunk_size=args.chunk_size,
                                expect_consistent=expect_consistent)
    if args.backend == "dask" and not args.scheduler:
        raise ScenarioError("--backend dask needs --scheduler tcp://HOST:PORT")
    if args.scheduler and args.backend != "dask":
        raise ScenarioError("--scheduler is for --backend dask; give both, or neither")
    from mcstudy.config import budget
    with_flight = bool(scenario.flight) if flight is None else flight
    check_budget(scenario, seeds=cfg.seeds, chunk_size=cfg.chunk_size, jobs=args.jobs,
                 what=f"mcstudy {args.command}", estimators=cfg.estimators,
                 parts=[budget.flight(scenario)] if with_flight else ())
    cap_jobs(args, cfg.seeds, cfg.chunk_size)
    if args.backend == "dask":
        check_scheduler(args.scheduler)
    if checkpoint is not None and getattr(args, "fresh", False):
        remove_checkpoint(checkpoint)            # only mcstudy's files in it
    if checkpoint is not None:
        cfg = _resume_settings(checkpoint, scenario, cfg)
    show = not getattr(args, "quiet", False) and sys.stderr.isatty()
    try:
        return api.run_montecarlo(
            scenario, seeds=args.seeds, jobs=args.jobs,
            estimators=estimators or args.estimator, truth=args.truth,
            chunk_size=cfg.chunk_size, progress=show, flight=flight, checkpoint=checkpoint,
            backend=args.backend, scheduler=args.scheduler, expect_consistent=expect_consistent)
    except CheckpointMismatch as e:
        raise ScenarioError(str(e)) from None
    except MonteCarloIncomplete as e:
        for seeds, why in e.failures:
            print(f"mcstudy: seeds {seeds[0]}-{seeds[-1]} failed: {why}", file=sys.stderr)
        kept = f"; {e.saved} chunks are saved in {checkpoint}, rerun to retry only the " \
               "failed ones" if _saved_chunks(checkpoint) else ""
        if all(why.split(":")[0] in _REPEATING for _, why in e.failures):
            kept = (f"; {e.saved} chunks are saved in {checkpoint}" if kept else "") + (
                "; numerical failures repeat on a rerun: the scenario is at the edge of "
                "what the model handles")
        print(f"mcstudy: error: {len(e.failures)} chunk(s) failed{kept}", file=sys.stderr)
        raise SystemExit(EXIT_FAILED) from None
    except KeyboardInterrupt:
        n = _saved_chunks(checkpoint)
        kept = f"; {n} finished chunk(s) are saved in {checkpoint}, rerun the same command " \
               "to resume" if n else "; no chunk had finished"
        print(f"mcstudy: interrupted{kept}", file=sys.stderr)
        raise SystemExit(130) from None


#: failures of a chunk that a rerun repeats (the same seeds give the same numbers)
_REPEATING = ("NumericalHealthError", "FloatingPointError", "OverflowError", "LinAlgError",
              "ZeroDivisionError")


def _saved_chunks(checkpoint):
    """How many chunk files the checkpoint folder holds (0 when there is none)."""
    if checkpoint is None or not Path(checkpoint).is_dir():
        return 0
    return sum(1 for _ in Path(checkpoint).glob("chunk-*.npz"))


def _resume_settings(checkpoint, scenario, cfg):
    """The settings to resume with: a saved partial run that differs from ``cfg`` only in
    the chunk size is resumed with its own chunk size (results do not depend on it).
    Each saved chunk proves what it holds or is recomputed (:mod:`mcstudy.studies.chunks`)."""
    from dataclasses import replace
    f = Path(checkpoint) / "manifest.json"
    if not f.is_file():
        return cfg
    try:
        have = json.loads(f.read_text())
        saved = int(have["config"]["chunk_size"])
        same = {**have["config"], "chunk_size": cfg.chunk_size}
    except (OSError, ValueError, KeyError, TypeError):
        return cfg
    from mcstudy.studies.montecarlo import _manifest
    want = _manifest(scenario, cfg)
    if saved != cfg.chunk_size and {**have, "config": same} == want:
        print(f"mcstudy: note: resuming {checkpoint} with its chunk size of {saved} seeds "
              "(results do not depend on it)", file=sys.stderr)
        cfg = replace(cfg, chunk_size=saved)
    return cfg


def cmd_run(args):
    from mcstudy.cli.errors import out_path
    from mcstudy.io.outdir import check_writable, checkpoint_foreign, claim, remove_checkpoint
    from mcstudy.studies.tables import MONTECARLO_NAMES, write_montecarlo
    scenario = load_scenario(args.scenario)
    out = out_path(args.out, Path("reports") / scenario.name / "montecarlo")
    folder = claim(out, "run", scenario.hash, force=args.force, names=MONTECARLO_NAMES)
    resolved = out.resolve()
    partial = resolved.parent / f"{resolved.name}.partial"
    check_writable(partial, "checkpoint folder")
    foreign = checkpoint_foreign(partial)
    if foreign or (partial.is_dir() and any(partial.iterdir())
                   and not (partial / "manifest.json").is_file()):
        raise ScenarioError(f"{partial}: exists and mcstudy did not write it (the checkpoint "
                            "of this --out would go there); rename it or choose another --out")
    mc = _run(scenario, args, flight=None, checkpoint=partial)
    result, cfg = mc.result, mc.result.config
    doc = mc.to_dict()              # the one document: summary.json and --json
    folder.commit(lambda tmp: write_montecarlo(mc, tmp, doc))
    remove_checkpoint(partial)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"scenario {scenario.name}: {cfg.seeds} seeds, master seed {cfg.master_seed}, "
          f"{cfg.truth} truth, {result.wall_time_s:.1f} s; results in {out}/")
    if "mismatch" in doc:
        m = doc["mismatch"]
        on = [k for k in m["truth"] if k in m["active"]] or ["noise level"]
        print(f"truth differs from the filter's model ({', '.join(on)}); expected "
              f"ANEES from the suboptimal-filter covariance analysis {m['expected_anees']:.4g}")
    for line in effect_lines(doc):
        print(line)
    return 0


def effect_lines(doc):
    """``mcstudy run``'s report of each estimator, leading with the effect size (as
    ``check`` does): the NEES inflation factor at the final time with its 95% interval and
    the equivalence verdict, the group factors, then the band verdict with its stated
    false-alarm rate and power (:func:`verdict_lines`) and the family-wise joint verdict."""
    lines = []
    for (name, e), band in zip(doc["estimators"].items(), verdict_lines(doc)):
        eq, pw, j = e["equivalence"], e["power"], e["joint"]
        lo, hi = e["inflation_ci"]
        groups = ", ".join(f"{g} {v['inflation']:.3f}" for g, v in e["groups"].items())
        lines += [
            f"{name}: NEES inflation {e['inflation']:.3f} (95% interval {lo:.3f}-{hi:.3f}; "
            f"sigmas right within 5%: {'shown' if e['equivalent'] else 'not shown'}, TOST at "
            f"{eq['alpha']:g}) at the final time over {doc['seeds']} seeds; groups: {groups}",
            f"  band (false alarm {e['false_alarm']:g}; power {pw['inflation_1.1']:.1%} "
            f"against inflation 1.1, {pw['inflation_0.9']:.1%} against 0.9): "
            + band.split(": ", 1)[1],
            f"  joint verdict of the overall and group bands ({j['method'].capitalize()}, "
            f"family-wise false alarm {j['false_alarm']:g}): "
            f"{'consistent' if j['consistent'] else 'INCONSISTENT'}"]
    return lines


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


def _expect_config(scenario, args):
    """The check's estimators and expectation: ``--expect`` names the estimators required
    to be consistent (any estimator against any truth); by default only those are run.
    Returns ``(estimators, expect_consistent)`` for :func:`mcstudy.run_montecarlo`."""
    cfg = api.montecarlo_config(scenario, estimators=args.estimator, truth=args.truth)
    if args.expect:
        want = tuple(dict.fromkeys(args.expect))
        runs = cfg.estimators if args.estimator else want
        return tuple(dict.fromkeys(runs + want)), want
    if not args.estimator and cfg.expected():
        return cfg.expected(), None
    return args.estimator, None


def gate_lines(name, g):
    """The check's report of one estimator, leading with the effect size."""
    pw = g["power"]
    eq = g["equivalence"]
    o = g["overall"]
    bad = [k for k, v in g["groups"].items() if not v["inside"]]
    lines = [
        f"{name}: NEES inflation {g['inflation']:.3f} (95% interval {g['inflation_ci'][0]:.3f}"
        f"-{g['inflation_ci'][1]:.3f}; sigmas right within 5%: "
        f"{'shown' if eq['equivalent'] else 'not shown'}, TOST at {eq['alpha']:g}), "
        f"{g['n_seeds']} seeds, NEES averaged over the whole time grid",
        f"  gate (family-wise false alarm {g['false_alarm']:.2g}; power "
        f"{pw['inflation_1.1']:.1%} against inflation 1.1, {pw['inflation_0.9']:.1%} against "
        f"0.9): overall {o['statistic']:.4g} in [{o['band'][0]:.3f}, {o['band'][1]:.3f}]: "
        f"{'inside' if o['inside'] else 'OUTSIDE'}; groups "
        + ("OUTSIDE their bands: " + ", ".join(
            f"{k} {g['groups'][k]['inflation']:.3f}" for k in bad) if bad else
           "all inside their bands")
        + (f"; {g['diverged']} seeds DIVERGED" if g["diverged"] else "; no seed diverged")
        + f": {'passed' if g['passed'] else 'FAILED'}"]
    return lines


def cmd_check(args):
    from mcstudy.studies.montecarlo import gate_summary
    scenario = load_scenario(args.scenario)
    estimators, expect = _expect_config(scenario, args)
    mc = _run(scenario, args, flight=False, estimators=estimators, expect_consistent=expect)
    result, doc = mc.result, mc.to_dict()
    expected = [n for n, e in doc["estimators"].items() if e["expected_consistent"]]
    failed = []
    lines = []
    for n in expected:
        g = gate_summary(result.estimators[n], alpha=args.false_alarm).to_dict()
        doc["estimators"][n]["gate"] = g
        lines += gate_lines(n, g)
        if not g["passed"]:
            failed.append(n)
    lines += verdict_lines(doc)
    if not expected:
        lines.append("check: no estimator is expected to be consistent; nothing to check "
                     "(name one with --expect)")
    else:
        lines.append("check: " + ("FAILED: " + ", ".join(failed) if failed else
                                  "passed: " + ", ".join(expected) + " consistent"))
    doc["check"] = {"passed": bool(expected) and not failed, "expected": expected,
                    "failed": failed, "false_alarm": args.false_alarm}
    if args.json:
        print(json.dumps(doc))
    else:
        for line in lines:
            print(line)
    return 1 if failed or not expected else 0


def _rate(text):
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 < value < 1.0:
        import argparse
        raise argparse.ArgumentTypeError(f"expected a probability between 0 and 1, got {text!r}")
    return value


def register(sub):
    from mcstudy.config.scenario import TRUTHS
    for name, func, text in (("run", cmd_run, "Monte Carlo run with consistency statistics"),
                             ("check", cmd_check, "exit 0 when the expected estimators are "
                                                  "consistent, 1 otherwise")):
        p = sub.add_parser(name, help=text)
        add_scenario(p)
        p.add_argument("--seeds", type=positive_int, help="number of seeds (default: scenario)")
        add_jobs(p)
        p.add_argument("--estimator", action="append", choices=_estimators.ESTIMATORS,
                       help="estimator to run (repeatable; default: scenario)")
        p.add_argument("--truth", choices=TRUTHS, help="truth model (default: scenario)")
        p.add_argument("--chunk-size", type=positive_int, help="seeds per unit of work")
        p.add_argument("--backend", choices=("local", "dask"), default="local",
                       help="where the chunks run: threads of this process, or a Dask cluster")
        p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT "
                                           "(with --backend dask)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.set_defaults(func=func)
        if name == "check":
            from mcstudy.config.limits import GATE_FALSE_ALARM as ALPHA
            p.add_argument("--expect", action="append", choices=_estimators.ESTIMATORS,
                           help="estimator required to be consistent (repeatable; default: "
                                "the scenario's expect_consistent); only these run unless "
                                "--estimator is given")
            p.add_argument("--false-alarm", type=_rate, default=ALPHA, metavar="RATE",
                           help=f"family-wise false-alarm rate of the gate (default {ALPHA})")
            add_json(p)
        if name == "run":
            p.add_argument("--out", help="output folder (default reports/<scenario>/montecarlo)")
            add_json(p)
            p.add_argument("--fresh", action="store_true",
                           help="discard the saved chunks of an interrupted run")
            p.add_argument("--force", action="store_true",
                           help="write into a folder holding other files or results (files "
                                "mcstudy did not write are kept, never overwritten)")
