"""``mcstudy analyze``: covariance analysis of the calibration program."""

import json

import numpy as np

from mcstudy.cli.common import add_json, add_scenario
from mcstudy.estimation.covariance import analyze
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT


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
    from mcstudy.config.limits import check_budget
    scenario = load_scenario(args.scenario)
    check_budget(scenario, what="mcstudy analyze")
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
    pd_words = ("positive definite throughout" if h["min_eigenvalue_normalized"] > 0 else
                "positive semidefinite to working precision (an eigenvalue within round-off "
                "of zero)")
    print(f"numerical health: covariance {pd_words} (smallest eigenvalue "
          f"{h['min_eigenvalue_normalized']:.2e} in prior-normalized units), worst asymmetry "
          f"before symmetrizing {h['max_asymmetry_normalized']:.1e}")
    print(f"{'label':<10} {'unit':<16} {'prior':>11} {'posterior':>11} {'ratio':>8}")
    for p in doc["parameters"]:
        print(f"{p['label']:<10} {p['unit']:<16} {p['prior_sd']:>11.4g} "
              f"{p['posterior_sd']:>11.4g} {p['ratio']:>8.4f}")
    return 0


def register(sub):
    p = sub.add_parser("analyze", help="covariance analysis of the calibration program")
    add_scenario(p)
    add_json(p)
    p.set_defaults(func=cmd_analyze)
