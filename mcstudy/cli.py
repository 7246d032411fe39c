"""Command-line interface: ``mcstudy COMMAND SCENARIO [options]``.

Errors in input (scenario files, arguments) print one line on stderr and exit with
status 2; nothing is written.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .covariance import analyze
from .errormodel import LAYOUT
from .scenario import ScenarioError, load_scenario

EXIT_INPUT = 2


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
            "parameters": params}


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
    print(f"{'label':<10} {'unit':<16} {'prior':>11} {'posterior':>11} {'ratio':>8}")
    for p in doc["parameters"]:
        print(f"{p['label']:<10} {p['unit']:<16} {p['prior_sd']:>11.4g} "
              f"{p['posterior_sd']:>11.4g} {p['ratio']:>8.4f}")
    return 0


def _writable_parent(path):
    """Refuse an output folder that cannot be created or written."""
    p = Path(path).resolve()
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ScenarioError(f"{path}: output path is inside a file, not a folder")
    import os
    if not os.access(probe, os.W_OK):
        raise ScenarioError(f"{path}: output folder is not writable")


def cmd_report(args):
    from .report import write_report
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("reports") / scenario.name
    _writable_parent(out)
    result = _analysis(scenario)
    write_report(scenario, result, out)
    print(f"wrote {out}/")
    return 0


def build_parser():
    parser = _Parser(prog="mcstudy", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mcstudy {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("analyze", help="covariance analysis of the calibration program")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_analyze)
    p = sub.add_parser("report", help="write the report of a scenario to reports/<name>/")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", help="output folder (default reports/<scenario name>)")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"mcstudy: error: {e}", file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":
    sys.exit(main())
