"""Re-measure the figures of issue 14 on the control case (linear truth, linear filter):
the joint verdict's false-alarm rate over batches of 60 seeds, and the CI gate's
false-alarm rate and power over batches of the CI scenario's seeds, the alternatives
obtained by scaling the NEES (exact for the linear-Gaussian control case: inflating the
true error covariance by c multiplies every NEES by c in distribution).

Usage: ``python tests/measure_verdicts.py [BATCHES] [--jobs 2]`` (prints one JSON).
``--physics NOISE,...`` instead measures the gate on the real case (the ``iterated``
estimator against the nonlinear truth) with the truth's accelerometer noise at each
level (mGal/sqrt(Hz); the filter's is 10): the fraction of batches the gate fails.

Not a test: pytest does not collect this file (it is no ``test_*.py``) and it asserts
nothing; the suite's statistical tests state their own false-alarm rates. It is the
measurement behind the figures quoted in docs/theory/verdicts.md and the closing notes:
every count it prints is over independent batches (master seeds 1.., 5001.., 9001..),
printed with its exact 95% Clopper-Pearson interval (``*_ci``), so a figure is read as a
rate with its own sampling error, not as a pass or a fail.
"""

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mcstudy.estimation.consistency import anees_band, binomial_interval, joint_verdict
from mcstudy.estimation.gate import gate
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT
from mcstudy.studies.montecarlo import GROUP_DOFS, run_montecarlo

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("batches", type=int, nargs="?", default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--joint-seeds", type=int, default=60)
    ap.add_argument("--physics", help="truth noise levels, e.g. 10,11,9")
    a = ap.parse_args(argv)
    ci = load_scenario(ROOT / "scenarios" / "ci-consistency.toml")
    if a.physics:
        return physics(a, ci)
    t0 = time.perf_counter()
    out = {"batches": a.batches, "control": "ci-consistency, linear truth, linear filter"}
    # joint verdict (Holm at 5 %) and the old rule (all 8 bands at 95 %), 60 seeds
    joint = old = overall = 0
    for b in range(a.batches):
        cfg = replace(ci.montecarlo, seeds=a.joint_seeds, master_seed=1 + b, truth="linear",
                      estimators=("linear",))
        s = run_montecarlo(ci, cfg, jobs=a.jobs).estimators["linear"]
        j = joint_verdict(s.anees_final, s.group_anees[-1], s.n_seeds, LAYOUT.n, GROUP_DOFS)
        joint += not j["consistent"]
        inside = [anees_band(s.n_seeds, d)[0] <= x <= anees_band(s.n_seeds, d)[1]
                  for x, d in zip([s.anees_final, *s.group_anees[-1]], (LAYOUT.n, *GROUP_DOFS))]
        old += not all(inside)
        overall += not inside[0]
    out["joint"] = {"seeds": a.joint_seeds, "holm_5pct_rejections": joint,
                    "old_all_bands_rejections": old, "overall_band_rejections": overall,
                    "holm_5pct_rejections_ci": _ci(joint, a.batches)}
    # the gate at the CI scenario's seeds
    factors = (1.0, 1.05, 1.10, 1.15, 0.90)
    rej = {c: 0 for c in factors}
    stated = {}
    for b in range(a.batches):
        cfg = replace(ci.montecarlo, master_seed=5001 + b, truth="linear", estimators=("linear",))
        s = run_montecarlo(ci, cfg, jobs=a.jobs).estimators["linear"]
        limit = s.nees_limit
        for c in factors:
            div = int(np.sum(~(c * s.nees_final <= limit)))
            g = gate(c * s.anees, c * s.group_anees, s.n_seeds, LAYOUT.n, GROUP_DOFS,
                     LAYOUT.groups, diverged=div)
            rej[c] += not g.passed
            stated = g.power
    out["gate"] = {"seeds": ci.montecarlo.seeds, "rejections": {f"{c:g}": rej[c] for c in factors},
                   "rejections_ci": {f"{c:g}": _ci(rej[c], a.batches) for c in factors},
                   "stated_power": stated}
    out["wall_time_s"] = time.perf_counter() - t0
    print(json.dumps(out))
    return 0


def _ci(count, batches):
    """Exact 95% interval of a rate observed ``count`` times in ``batches``."""
    return [float(x) for x in binomial_interval(count, batches)]


def physics(a, ci):
    """Gate failures of ``iterated`` against the nonlinear truth with a mismatched noise."""
    import tempfile

    from mcstudy.studies.montecarlo import gate_summary
    t0 = time.perf_counter()
    out = {"batches": a.batches, "case": "ci-consistency, nonlinear truth, iterated",
           "fails": {}, "inflation": {}}
    text = (ROOT / "scenarios" / "ci-consistency.toml").read_text()
    for level in a.physics.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "ci.toml"
            f.write_text(text + f"\n[truth]\naccel_noise_mgal_per_rthz = {float(level)}\n")
            sc = load_scenario(f)
        fails, infl = 0, []
        for b in range(a.batches):
            cfg = replace(sc.montecarlo, master_seed=9001 + b, estimators=("iterated",))
            g = gate_summary(run_montecarlo(sc, cfg, jobs=a.jobs).estimators["iterated"])
            fails += not g.passed
            infl.append(g.inflation)
        out["fails"][level] = fails
        out.setdefault("fails_ci", {})[level] = _ci(fails, a.batches)
        out["inflation"][level] = float(np.mean(infl))
        out.setdefault("inflation_sd", {})[level] = float(np.std(infl, ddof=1))
    out["wall_time_s"] = time.perf_counter() - t0
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
