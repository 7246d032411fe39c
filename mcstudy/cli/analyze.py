"""``mcstudy analyze``: covariance analysis of the calibration program."""

import json

from mcstudy.cli.common import (
    add_json,
    add_scenario,
    api,  # imported on first use
)


def cmd_analyze(args):
    from mcstudy.config.limits import check_budget
    from mcstudy.io.scenario import load_scenario
    scenario = load_scenario(args.scenario)
    check_budget(scenario, what="mcstudy analyze")
    res = api.analyze(scenario)       # with [truth]: true_sd, optimism (issue 15)
    scenario, result, fig = res.scenario, res.covariance, res.figures
    if args.json:
        print(json.dumps(fig.to_dict()))
        return 0
    print(f"scenario {scenario.name}: {scenario.description}")
    print(f"program: {len(scenario.program.segments)} segments, {result.duration_s:g} s, "
          f"{result.steps} steps of {scenario.sensors.step_s:g} s, "
          f"maximum tilt {fig.max_tilt_deg:.2f} deg")
    if fig.note is not None:
        print(f"scheme: {fig.scheme}; {fig.note}")
    h = fig.health
    pd_words = ("positive definite throughout" if h.min_eigenvalue_normalized > 0 else
                "positive semidefinite to working precision (an eigenvalue within round-off "
                "of zero)")
    print(f"numerical health: covariance {pd_words} (smallest eigenvalue "
          f"{h.min_eigenvalue_normalized:.2e} in prior-normalized units), worst asymmetry "
          f"before symmetrizing {h.max_asymmetry_normalized:.1e}")
    if fig.mismatch is None:
        print(f"{'label':<10} {'unit':<16} {'prior':>11} {'posterior':>11} {'ratio':>8}")
        for p in fig.parameters:
            print(f"{p.label:<10} {p.unit:<16} {p.prior_sd:>11.4g} "
                  f"{p.posterior_sd:>11.4g} {p.ratio:>8.4f}")
        return 0
    roles = ", ".join(f"{k} ({v})" for k, v in fig.mismatch.roles.items()) or "none"
    print(f"truth differs from the filter's model: processes {roles}; truth noise "
          f"{fig.mismatch.truth_noise_ratio:.3g} x the filter's; expected ANEES "
          f"{fig.expected_anees:.4g} (23 if the sigmas were honest)")
    print(f"{'label':<10} {'unit':<16} {'prior':>11} {'posterior':>11} {'ratio':>8} "
          f"{'true sd':>11} {'optimism':>9}")
    for p in fig.parameters:
        print(f"{p.label:<10} {p.unit:<16} {p.prior_sd:>11.4g} "
              f"{p.posterior_sd:>11.4g} {p.ratio:>8.4f} {p.true_sd:>11.4g} "
              f"{p.optimism:>9.3f}")
    return 0


def register(sub):
    p = sub.add_parser("analyze", help="covariance analysis of the calibration program")
    add_scenario(p)
    add_json(p)
    p.set_defaults(func=cmd_analyze)
