"""Benchmarks (``make bench``): wall times and ratios measured side by side in one run.

Timings on shared machines are noisy; each figure is the best of several repeats, and
every comparison is made within the same process and run.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from mcstudy.estimation.covariance import analyze, normalized_model
from mcstudy.estimation.kalman import covariance_pass, joseph_loop_dense
from mcstudy.io.scenario import load_scenario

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


def _peak_rss_mb(code):
    """Run ``code`` in a fresh interpreter; peak RSS (MB) of its largest process
    (itself or a joblib worker, reaped before it reports) and wall time (s)."""
    import subprocess
    import sys
    tail = ("\nimport resource\nfrom joblib.externals.loky import get_reusable_executor\n"
            "get_reusable_executor().shutdown(wait=True)\n"
            "print(max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,"
            " resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss))\n")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code + tail], check=True, cwd=ROOT,
                         capture_output=True, text=True)
    return int(out.stdout.split()[-1]) / 1024.0, time.perf_counter() - t0


def bench_montecarlo(scenario, seeds=1000, jobs=2, baseline_seeds=2):
    """Monte Carlo throughput and memory against a plain per-seed filterpy loop."""
    from dataclasses import replace

    from filterpy.kalman import KalmanFilter

    from mcstudy.sim.rng import draw_seed
    from mcstudy.sim.truth import simulate_nonlinear_reference, truth_inputs
    from mcstudy.studies.montecarlo import run_montecarlo

    cfg = scenario.montecarlo
    run_montecarlo(scenario, replace(cfg, seeds=4, chunk_size=2), jobs=1)  # compile/load
    print(f"Monte Carlo, {scenario.name}, nonlinear truth, {jobs} workers:")
    t_lin = t_both = None
    for ests in (("linear",), ("linear", "iterated")):
        c = replace(cfg, seeds=seeds, estimators=ests)
        t0 = time.perf_counter()
        run_montecarlo(scenario, c, jobs=jobs)
        t = time.perf_counter() - t0
        target = 10 if ests == ("linear",) else 60
        print(f"  {seeds} seeds, {' + '.join(ests):<18} {t:8.1f} s   (target < {target} s)")
        if ests == ("linear",):
            t_lin = t
        else:
            t_both = t
    # baseline: per seed, the numpy truth and filterpy's KalmanFilter step by step
    st_model = normalized_model(scenario.site, scenario.sensors, scenario.prior,
                                scenario.program)
    ti = truth_inputs(scenario.site, scenario.program, scenario.sensors.step_s)
    n = st_model.phi_dyn.shape[0]
    phi = np.broadcast_to(np.eye(23), (n, 23, 23)).copy()
    phi[:, :3, :] = st_model.phi_dyn
    t0 = time.perf_counter()
    for i in range(baseline_seeds):
        p, noise = draw_seed(st_model.prior_sd, scenario.sensors.noise_sd_m_per_s2, n,
                             cfg.master_seed, i)
        rec = simulate_nonlinear_reference(ti, p[None], noise[None])
        kf = KalmanFilter(dim_x=23, dim_z=2)
        kf.x, kf.P, kf.R, kf.Q = np.zeros(23), np.eye(23), np.diag(st_model.r), np.zeros((23, 23))
        for k in range(n):
            kf.F, kf.H = phi[k], st_model.h[k]
            kf.predict()
            kf.update(rec.z[0, k])
    t_base = (time.perf_counter() - t0) / baseline_seeds
    ours = t_lin / seeds
    print(f"  per seed: mcstudy (linear) {ours * 1e3:7.2f} ms, plain per-seed loop "
          f"(numpy truth + filterpy) {t_base * 1e3:7.0f} ms on {baseline_seeds} seeds")
    print(f"  throughput ratio                    {t_base / ours:8.0f} x   (target >= 100)")
    # peak memory of a whole run (parent and workers), for two seed counts
    code = ("from dataclasses import replace\n"
            "from mcstudy.scenario import load_scenario\n"
            "from mcstudy.montecarlo import run_montecarlo\n"
            f"s = load_scenario({str(scenario.source)!r})\n"
            "run_montecarlo(s, replace(s.montecarlo, seeds={n}), jobs=%d)\n" % jobs)
    for n_seeds in (seeds // 5, seeds):
        mb, wall = _peak_rss_mb(code.format(n=n_seeds))
        print(f"  peak RSS, {n_seeds:5d} seeds, both estimators   {mb:8.0f} MB  "
              f"({wall:.0f} s; target < 1024 MB, flat in seeds)")
    return {"linear_s": t_lin, "both_s": t_both, "ratio": t_base / ours}


def bench_sweep(scenario, jobs=2):
    """A 6 x 3 grid (tilt x segments) of covariance and flight analyses, no cache."""
    from mcstudy.studies.sweep import run_sweep, sweep_grid
    axes, points = sweep_grid(scenario.source, [5, 10, 20, 30, 45, 60], [1, 2, 3])
    t0 = time.perf_counter()
    run_sweep(axes, points, jobs=jobs)
    t = time.perf_counter() - t0
    print(f"sweep, {scenario.name}, 6 x 3 grid (tilt x segments), {jobs} workers:")
    print(f"  covariance + flight analyses        {t:8.1f} s   (target < 30 s)")
    return {"sweep_s": t}


def bench_report(scenario, jobs=2):
    """Wall time of a cold ``mcstudy report`` (empty cache, fresh output folder) and of the
    warm rerun that follows, each in a fresh interpreter as ``make report`` runs it."""
    import subprocess
    import sys
    import tempfile
    print(f"report, {scenario.name}, {scenario.montecarlo.seeds} seeds, {jobs} workers:")
    walls = {}
    with tempfile.TemporaryDirectory(prefix="mcstudy-bench-report-") as tmp:
        out = Path(tmp) / scenario.name
        for kind in ("cold", "warm"):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "mcstudy", "report", str(scenario.source),
                            "--out", str(out), "--jobs", str(jobs), "--quiet"], check=True,
                           cwd=ROOT, capture_output=True, text=True)
            walls[kind] = time.perf_counter() - t0
    print(f"  cold report (nothing cached)         {walls['cold']:8.1f} s   (target < 300 s)")
    print(f"  warm report (all cached)             {walls['warm']:8.1f} s")
    return {"cold_s": walls["cold"], "warm_s": walls["warm"]}


def bench_records(scenario, rate_hz=10.0, repeats=2):
    """``mcstudy estimate`` of one record of the scenario's program sampled at
    ``rate_hz`` (the paper's 3 h at 10 Hz: 108,000 rows), each estimator: the command as a
    fresh process, and reading plus estimating in process (best of ``repeats``)."""
    import subprocess
    import sys
    import tempfile

    from mcstudy.io.records import read_record, write_record
    from mcstudy.studies.records import estimate_record, simulate_record
    print(f"records, {scenario.name}, one {scenario.program.duration_s / 3600:g} h record "
          f"at {rate_hz:g} Hz:")
    out = {}
    with tempfile.TemporaryDirectory(prefix="mcstudy-bench-records-") as tmp:
        path = Path(tmp) / "run1.csv"
        write_record(path, simulate_record(scenario, 0, rate_hz=rate_hz))
        for name, target in (("linear", 5), ("iterated", 15)):
            estimate_record(scenario, read_record(path), name)          # compile/load
            t_in = best_of(lambda: estimate_record(scenario, read_record(path), name),
                           repeats)
            import resource
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "mcstudy", "estimate", str(scenario.source),
                            str(path), "--estimator", name, "--json"], check=True, cwd=ROOT,
                           capture_output=True, text=True)
            t_cmd = time.perf_counter() - t0
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
            print(f"  estimate --estimator {name:<8}   {t_cmd:8.1f} s command ({cpu:.1f} s CPU),"
                  f" {t_in:6.1f} s in process   (target <= {target} s)")
            out[name] = {"command_s": t_cmd, "command_cpu_s": cpu, "in_process_s": t_in}
    return out


ALL_SOURCES = {"accel_bias_instability_mgal": 1.0, "accel_bias_random_walk_mgal_per_rth": 1.0,
               "accel_bias_trend_mgal_per_h": 1.0, "accel_scale_nonlinearity_per_g": 1e-6,
               "gyro_drift_instability_deg_per_h": 1e-3,
               "gyro_rate_random_walk_deg_per_h_per_rth": 1e-3,
               "gyro_angle_random_walk_deg_per_rth": 1e-4,
               "base_tilt_random_walk_arcsec_per_rth": 1.0, "base_sway_arcsec": 1.0}


def _with_sources(scenario, sources):
    from dataclasses import replace
    truth = scenario.truth
    for k, v in sources.items():
        truth = truth.with_level(k, v)
    return replace(scenario, truth=truth)


def bench_mismatch(scenario, repeats=3, seeds=1000, jobs=2):
    """Issue 15: the suboptimal-filter analysis against the plain covariance analysis
    (one ignored Gauss-Markov bias), and a linear-truth Monte Carlo with every source on
    against one without."""
    from dataclasses import replace

    from mcstudy.estimation.suboptimal import analyze_mismatch
    from mcstudy.studies.montecarlo import run_montecarlo
    one = _with_sources(scenario, {"accel_bias_instability_mgal": 1.0})
    analyze_mismatch(one)                                      # compile / load
    t_plain = best_of(lambda: analyze(scenario.site, scenario.sensors, scenario.prior,
                                      scenario.program), repeats)
    t_sub = best_of(lambda: analyze_mismatch(one), repeats)
    print(f"suboptimal-filter analysis, {scenario.name}:")
    print(f"  plain covariance analysis           {t_plain * 1e3:8.1f} ms")
    print(f"  with one ignored source             {t_sub * 1e3:8.1f} ms")
    print(f"  ratio                               {t_sub / t_plain:8.2f} x   (target <= 2)")
    every = _with_sources(scenario, ALL_SOURCES)
    cfg = replace(scenario.montecarlo, seeds=seeds, truth="linear", estimators=("linear",))
    run_montecarlo(every, replace(cfg, seeds=4, chunk_size=2))  # compile / load
    walls = {}
    for name, sc in (("without", scenario), ("every source", every)):
        t0 = time.perf_counter()
        run_montecarlo(sc, cfg, jobs=jobs)
        walls[name] = time.perf_counter() - t0
    r = walls["every source"] / walls["without"]
    print(f"linear-truth Monte Carlo, {seeds} seeds, linear filter, {jobs} workers:")
    print(f"  without [truth]                     {walls['without']:8.1f} s")
    print(f"  every source on                     {walls['every source']:8.1f} s")
    print(f"  ratio                               {r:8.2f} x   (target <= 1.5)")
    return {"plain_s": t_plain, "suboptimal_s": t_sub, "analysis_ratio": t_sub / t_plain,
            "mc_without_s": walls["without"], "mc_every_s": walls["every source"],
            "mc_ratio": r}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m mcstudy.bench", description=__doc__)
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=1000)
    parser.add_argument("--only", choices=("covariance", "montecarlo", "sweep", "report",
                                           "records", "mismatch"))
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    if args.only in (None, "covariance"):
        bench_covariance(scenario, args.repeats)
    if args.only in (None, "montecarlo"):
        bench_montecarlo(scenario, seeds=args.seeds)
    if args.only in (None, "sweep"):
        bench_sweep(scenario)
    if args.only in (None, "report"):
        bench_report(scenario)
    if args.only in (None, "records"):
        bench_records(scenario)
    if args.only in (None, "mismatch"):
        bench_mismatch(scenario, seeds=args.seeds)


if __name__ == "__main__":
    main()
