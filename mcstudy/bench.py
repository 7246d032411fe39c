"""Benchmarks (``make bench``): wall times and ratios measured side by side in one run.

Timings on shared machines are noisy; each figure is the best of several repeats, and
every comparison is made within the same process and run.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from .covariance import analyze, normalized_model
from .kalman import covariance_pass, joseph_loop_dense
from .scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, repeats):
    """Best wall time of ``repeats`` calls of ``fn``, s."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_covariance(scenario, repeats=5):
    """Covariance pass of a scenario against a plain per-step numpy Joseph loop."""
    m = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    n = m.phi_dyn.shape[0]
    phi = np.broadcast_to(np.eye(23), (n, 23, 23)).copy()
    phi[:, :3, :] = m.phi_dyn
    covariance_pass(m.phi_dyn[:2], m.h[:2], m.r, np.eye(23))  # load the compiled kernel
    t_pass = best_of(lambda: covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23)), repeats)
    t_loop = best_of(lambda: joseph_loop_dense(phi, m.h, m.r, np.eye(23)), max(2, repeats // 2))
    t_full = best_of(lambda: analyze(scenario.site, scenario.sensors, scenario.prior,
                                     scenario.program), repeats)
    print(f"covariance pass, {scenario.name} ({n} steps, 23 states):")
    print(f"  mcstudy pass (compiled Joseph)      {t_pass * 1e3:8.1f} ms")
    print(f"  plain per-step numpy Joseph loop    {t_loop * 1e3:8.1f} ms")
    print(f"  ratio loop / pass                   {t_loop / t_pass:8.1f} x   (target >= 3)")
    print(f"  full analysis (discretize + pass)   {t_full * 1e3:8.1f} ms")
    return {"pass_s": t_pass, "loop_s": t_loop, "ratio": t_loop / t_pass, "analyze_s": t_full}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m mcstudy.bench", description=__doc__)
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    bench_covariance(scenario, args.repeats)


if __name__ == "__main__":
    main()
