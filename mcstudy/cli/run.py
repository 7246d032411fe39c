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
    from mcstudy.cli.errors import cap_jobs, check_scheduler
    from mcstudy.config.limits import check_budget
    if args.backend == "dask" and not args.scheduler:
        raise ScenarioError("--backend dask needs --scheduler tcp://HOST:PORT")
    check_budget(scenario, seeds=cfg.seeds, chunk_size=cfg.chunk_size, jobs=args.jobs,
                 what=f"mcstudy {args.command}")
    cap_jobs(args, cfg.seeds, cfg.chunk_size)
    if args.backend == "dask":
        check_scheduler(args.scheduler)
    if checkpoint is not None and getattr(args, "fresh", False):
        shutil.rmtree(checkpoint, ignore_errors=True)
    if checkpoint is not None:
        cfg = _resume_settings(checkpoint, scenario, cfg)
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
        if all("NumericalHealthError" in why or "FloatingPointError" in why
               for _, why in e.failures):
            kept += " (numerical failures repeat on a rerun: the scenario is at the edge of " \
                    "what the model handles)"
        print(f"mcstudy: error: {len(e.failures)} chunk(s) failed{kept}", file=sys.stderr)
        raise SystemExit(EXIT_FAILED) from None
    except KeyboardInterrupt:
        kept = f"; finished chunks are saved in {checkpoint}, rerun the same command to " \
               "resume" if checkpoint else ""
        print(f"mcstudy: interrupted{kept}", file=sys.stderr)
        raise SystemExit(130) from None


def _resume_settings(checkpoint, scenario, cfg):
    """The settings to resume with: a saved partial run that differs from ``cfg`` only in
    the chunk size is resumed with its own chunk size (results do not depend on it);
    chunk files that cannot be read (a truncated write) are removed, to be recomputed."""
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
    _drop_unreadable_chunks(checkpoint)
    return cfg


def _drop_unreadable_chunks(checkpoint):
    """Remove chunk files of a checkpoint that cannot be read whole (they are recomputed)."""
    from mcstudy.studies.montecarlo import load_chunk
    for p in sorted(Path(checkpoint).glob("chunk-*.npz")):
        try:
            chunk = load_chunk(p)
            for d in chunk.per_estimator.values():
                for v in d.values():
                    v.sum()
        except Exception:                  # noqa: BLE001 - any damage means recompute
            print(f"mcstudy: note: {p} is damaged (a truncated write?); recomputing it",
                  file=sys.stderr)
            p.unlink()


def cmd_run(args):
    import shutil

    from mcstudy.io.outdir import check_writable, claim
    from mcstudy.report.core import write_montecarlo
    from mcstudy.studies.flight import scenario_end_to_end
    from mcstudy.studies.montecarlo import summary_dict
    scenario = load_scenario(args.scenario)
    cfg = _montecarlo_config(scenario, args)
    from mcstudy.cli.errors import out_path
    out = out_path(args.out, Path("reports") / scenario.name / "montecarlo")
    folder = claim(out, "run", scenario.hash, force=args.force)
    resolved = out.resolve()
    partial = resolved.parent / f"{resolved.name}.partial"
    check_writable(partial, "checkpoint folder")
    if partial.exists() and (not partial.is_dir() or (
            any(partial.iterdir()) and not (partial / "manifest.json").is_file())):
        raise ScenarioError(f"{partial}: exists and mcstudy did not write it (the checkpoint "
                            "of this --out would go there); rename it or choose another --out")
    result = _run_with_progress(scenario, cfg, args, checkpoint=partial)
    flight = scenario_end_to_end(scenario, result) if scenario.flight else None
    folder.commit(lambda tmp: write_montecarlo(result, tmp, flight))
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
            p.add_argument("--force", action="store_true",
                           help="write into a folder holding other files or results (files "
                                "mcstudy did not write are kept, never overwritten)")
