"""``mcstudy run`` and ``mcstudy check``: Monte Carlo runs and their consistency verdict."""

import json
import sys
from pathlib import Path

from mcstudy.cli.common import (
    EXIT_FAILED,
    add_jobs,
    add_json,
    add_scenario,
    positive_int,
    writable_parent,
)
from mcstudy.config.scenario import ScenarioError
from mcstudy.io.scenario import load_scenario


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
    writable_parent(out)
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


def register(sub):
    from mcstudy.config.scenario import ESTIMATORS, TRUTHS
    for name, func, text in (("run", cmd_run, "Monte Carlo run with consistency statistics"),
                             ("check", cmd_check, "exit 0 when the expected estimators are "
                                                  "consistent, 1 otherwise")):
        p = sub.add_parser(name, help=text)
        add_scenario(p)
        p.add_argument("--seeds", type=positive_int, help="number of seeds (default: scenario)")
        add_jobs(p)
        p.add_argument("--estimator", action="append", choices=ESTIMATORS,
                       help="estimator to run (repeatable; default: scenario)")
        p.add_argument("--truth", choices=TRUTHS, help="truth model (default: scenario)")
        p.add_argument("--chunk-size", type=positive_int, help="seeds per unit of work")
        p.add_argument("--backend", choices=("local", "dask"), default="local",
                       help="where the chunks run: local processes, or a Dask cluster")
        p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT "
                                           "(with --backend dask)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.set_defaults(func=func)
        if name == "run":
            p.add_argument("--out", help="output folder (default reports/<scenario>/montecarlo)")
            add_json(p)
            p.add_argument("--fresh", action="store_true",
                           help="discard the saved chunks of an interrupted run")
