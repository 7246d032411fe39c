"""Benchmarks (``make bench``): wall times and ratios measured side by side in one run.

Timings on shared machines are noisy; each figure is the best of several repeats, and
every comparison is made within the same process and run.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from mcstudy.config import mismatch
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
            "from mcstudy.io.scenario import load_scenario\n"
            "from mcstudy.studies.montecarlo import run_montecarlo\n"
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
    warm rerun that follows, each in a fresh interpreter as ``make report`` runs it; the
    cold run's CPU time, its step times and the load average (other work on the machine
    shows in the wall time)."""
    import os
    import resource
    import subprocess
    import sys
    import tempfile
    print(f"report, {scenario.name}, {scenario.montecarlo.seeds} seeds, {jobs} workers:")
    walls, cpu, lines = {}, {}, {}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="mcstudy-bench-report-") as tmp:
        out = Path(tmp) / scenario.name
        for kind in ("cold", "warm"):
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "mcstudy", "report",
                                   str(scenario.source), "--out", str(out), "--jobs", str(jobs),
                                   "--quiet"], check=True, cwd=ROOT, capture_output=True,
                                  text=True)
            walls[kind] = time.perf_counter() - t0
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[kind] = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
            lines[kind] = proc.stdout.splitlines()[1:]
    print(f"  cold report (nothing cached)         {walls['cold']:8.1f} s   (target <= 40 s, "
          f"issue 17; {cpu['cold']:.1f} s CPU, load {load0:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after)")
    for line in lines["cold"]:
        print(f"    {line.strip()}")
    print(f"  warm report (all cached)             {walls['warm']:8.1f} s")
    return {"cold_s": walls["cold"], "warm_s": walls["warm"], "cold_cpu_s": cpu["cold"]}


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


#: Every process source at the level its tolerance search starts from.
ALL_SOURCES = {s.key: s.start for s in mismatch.REGISTRY if s.kind != "noise"}


def _with_sources(scenario, sources):
    from dataclasses import replace
    truth = scenario.truth
    for k, v in sources.items():
        truth = truth.with_level(k, v)
    return replace(scenario, truth=truth)


def _cold(fn):
    """``fn`` with the process's remembered covariance passes forgotten first, so each
    call computes its passes (kalman.covariance_pass remembers its last inputs)."""
    from mcstudy.estimation import kalman

    def run():
        with kalman._PASSES_LOCK:
            kalman._PASSES.clear()
        return fn()
    return run


def _interleaved_best(fns, repeats, cpu=None):
    """Best wall time of each of ``fns`` (name -> callable) over ``repeats`` rounds, the
    calls alternating within a round so slow spells of a shared machine hit all alike.
    With a dict ``cpu``, also the best CPU time of the process (all its threads) per
    name: less sensitive to other work on the machine than the wall time."""
    import os
    best = {k: float("inf") for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0 = os.times()
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
            c1 = os.times()
            if cpu is not None:
                used = c1.user + c1.system - c0.user - c0.system
                cpu[k] = min(cpu.get(k, float("inf")), used)
    return best


def bench_mismatch(scenario, repeats=5, seeds=1000, jobs=2, mc_repeats=5):
    """Issue 15: the suboptimal-filter analysis against the plain covariance analysis
    (one ignored Gauss-Markov bias), and a linear-truth Monte Carlo with every source on
    against one without.

    Both analyses run cold (no remembered pass: each computes its own passes, as a
    command does), alternating, best of ``repeats``; the compiled recursions alone are
    timed too. The Monte Carlo runs, with the same seeds, run, state and workers,
    alternate ``mc_repeats`` times; each figure is the best (the load average is printed,
    since two cores are shared)."""
    import os
    from dataclasses import replace

    from mcstudy.estimation.suboptimal import (
        analyze_mismatch,
        filter_model,
        joint_model,
    )
    from mcstudy.estimation.suboptimal import run_pass as sub_pass
    from mcstudy.sim.processes import process_model
    from mcstudy.studies.montecarlo import run_montecarlo
    one = _with_sources(scenario, {"accel_bias_instability_mgal": 1.0})
    analyze_mismatch(one)                                      # compile / load
    t = _interleaved_best({
        "plain": _cold(lambda: analyze(scenario.site, scenario.sensors, scenario.prior,
                                       scenario.program)),
        "sub": _cold(lambda: analyze_mismatch(one))}, repeats)
    t_plain, t_sub = t["plain"], t["sub"]
    model = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    procs = process_model(one.truth, one.site, one.program, one.sensors.step_s)
    none = procs.select(())
    fm = filter_model(model, none, none)
    jm = joint_model(model, fm, procs)
    _, _, gains = sub_pass(fm, model.r)
    given = np.zeros((gains.shape[0], jm.n, 2))
    given[:, :fm.n] = gains
    tp = _interleaved_best({"filter": lambda: sub_pass(fm, model.r),
                            "joint": lambda: sub_pass(jm, model.r, given)}, repeats)
    print(f"suboptimal-filter analysis, {scenario.name}:")
    print(f"  plain covariance analysis           {t_plain * 1e3:8.1f} ms")
    print(f"  with one ignored source             {t_sub * 1e3:8.1f} ms")
    print(f"  ratio                               {t_sub / t_plain:8.2f} x   (target <= 2)")
    print(f"  (cold: no remembered pass; best of {repeats}, alternating)")
    print(f"  compiled pass, the filter's {fm.n} states {tp['filter'] * 1e3:8.1f} ms")
    print(f"  compiled pass, joint {jm.n} states      {tp['joint'] * 1e3:8.1f} ms")
    every = _with_sources(scenario, ALL_SOURCES)
    cfg = replace(scenario.montecarlo, seeds=seeds, truth="linear", estimators=("linear",))
    run_montecarlo(every, replace(cfg, seeds=4, chunk_size=2))  # compile / load
    load0 = os.getloadavg()[0]
    cpu = {}
    walls = _interleaved_best({"without": lambda: run_montecarlo(scenario, cfg, jobs=jobs),
                               "every source": lambda: run_montecarlo(every, cfg, jobs=jobs)},
                              mc_repeats, cpu)
    r = walls["every source"] / walls["without"]
    print(f"linear-truth Monte Carlo, {seeds} seeds, linear filter, {jobs} workers:")
    print(f"  without [truth]                     {walls['without']:8.1f} s")
    print(f"  every source on                     {walls['every source']:8.1f} s")
    print(f"  ratio                               {r:8.2f} x   (target <= 1.5)")
    print(f"  (best of {mc_repeats}, alternating; load average {load0:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after)")
    r_cpu = cpu["every source"] / cpu["without"]
    print(f"  CPU time without [truth]            {cpu['without']:8.1f} s")
    print(f"  CPU time every source on            {cpu['every source']:8.1f} s")
    print(f"  CPU time ratio                      {r_cpu:8.2f} x   (all threads; steadier "
          f"under load)")
    return {"plain_s": t_plain, "suboptimal_s": t_sub, "analysis_ratio": t_sub / t_plain,
            "filter_pass_s": tp["filter"], "joint_pass_s": tp["joint"],
            "mc_without_s": walls["without"], "mc_every_s": walls["every source"],
            "mc_ratio": r, "mc_cpu_without_s": cpu["without"],
            "mc_cpu_every_s": cpu["every source"], "mc_cpu_ratio": r_cpu}


def bench_process_draws(scenario, seeds=100, repeats=7):
    """The ``[truth]`` processes' draws, every source on: the compiled loop
    (:func:`mcstudy.sim.processes.draw_truth_errors`: each stream's numpy Generator
    drawn in compiled code, the errors summed as they are drawn) against numpy drawing
    the same numbers in Python (each stream's ``standard_normal((rows, n_states))``,
    nothing summed), alternating, best of ``repeats``."""
    from mcstudy.sim.processes import (
        draw_truth_errors,
        process_generator,
        scenario_processes,
    )
    model = scenario_processes(_with_sources(scenario, ALL_SOURCES))
    n, master = model.d.shape[0], scenario.montecarlo.master_seed
    shapes = [(src, (1 if model.q[model.indices((src,))[0]] == 0.0 else n + 1,
                     len(model.indices((src,))))) for src in model.sources]

    def numpy_draws():
        for i in range(seeds):
            for src, shape in shapes:
                process_generator(master, i, src).standard_normal(shape)
    draw_truth_errors(model, master, range(2))                 # compile / load
    cpu = {}
    t = _interleaved_best({"compiled": lambda: draw_truth_errors(model, master, range(seeds)),
                           "numpy": numpy_draws}, repeats, cpu)
    normals = seeds * sum(r * c for _, (r, c) in shapes)
    print(f"[truth] process draws, {scenario.name}, every source, {seeds} seeds x "
          f"{len(shapes)} streams, {normals / 1e6:.1f} M normals:")
    for k, label in (("compiled", "compiled loop, errors summed"),
                     ("numpy", "numpy in Python, draws only")):
        print(f"  {label:<34}{t[k] * 1e3:8.1f} ms  ({t[k] / normals * 1e9:5.2f} ns per "
              f"normal; CPU {cpu[k] * 1e3:6.0f} ms)")
    print(f"  ratio compiled / numpy             {t['compiled'] / t['numpy']:8.2f} x   "
          f"(best of {repeats}, alternating)")
    return {"compiled_s": t["compiled"], "numpy_s": t["numpy"], "normals": normals,
            "compiled_cpu_s": cpu["compiled"], "numpy_cpu_s": cpu["numpy"]}


# --- issue 17: time to first result ----------------------------------------------------

#: commit whose code path is "today's figure" in the side-by-side table (main before
#: issue 17); the benchmark runs it from a copy made with ``git archive``
OLD_COMMIT = "319daf2"

# Floating-point operations per seed-step, counted from the kernels' loops (a multiply
# and an add count one each; sqrt, sin, arctan2 one each). n = 23 states, p = 3 dynamic,
# m = 2 measurements.
FLOPS = {
    # predict p*n*2, measurement m*(n*2 + 1)
    "linear truth": 3 * 23 * 2 + 2 * (23 * 2 + 1),
    # predict p*n*2, innovation m*(n*2 + 1), update n*(m*2 + 1)
    "linear filter": 3 * 23 * 2 + 2 * (23 * 2 + 1) + 23 * (2 * 2 + 1),
    # Magnus step: two nodes x (rate 27, force 15, two crosses 18, node force 15, debalance
    # cross 9 + 3) = 174; theta 21; Rodrigues 45; C_i update 45; f_z 15; measurement 10
    "nonlinear truth": 174 + 21 + 45 + 45 + 15 + 10,
    # per relinearization pass: the Magnus step 300, Sigma <- rot Sigma 3*18*6 = 324,
    # debalance coupling 18*24 = 432, node inputs 2*350, f_z and residuals 35, Jacobian
    # 185, normal equations 2*(21*3 + 2*276) = 1230
    "iterated pass": 300 + 324 + 432 + 700 + 35 + 185 + 1230,
}
# the seed-batched kernels (seeds innermost) do the per-seed kernels' arithmetic
# closed-loop linear filter, per seed-step: transition rows 108, Joseph pass (P Phi^T rows
# 3174, Phi P Phi^T block 414, P H^T 2116, S 184, K 184, M 2116, M H^T 2116, symmetric
# Joseph sum 276 * 19 = 5244), state update 347
FLOPS["closed-loop filter"] = 108 + 3174 + 414 + 2116 + 184 + 184 + 2116 + 2116 + 5244 + 347
FLOPS["closed-loop filter, per seed"] = FLOPS["closed-loop filter"]


def machine_peak_gflops(n=2000, repeats=3):
    """Measured peak: a large float64 matmul (2 n^3 flops) on all cores, and on one."""
    from threadpoolctl import threadpool_limits
    a = np.random.default_rng(0).standard_normal((n, n))
    out = {}
    for label, limit in (("all cores", None), ("one core", 1)):
        with threadpool_limits(limits=limit, user_api="blas"):
            a @ a
            out[label] = 2.0 * n ** 3 / best_of(lambda: a @ a, repeats) / 1e9
    return out


def bench_kernels(scenario, seeds=20, repeats=3):
    """Seed-steps per second of each compiled kernel on one chunk, the FLOPs per
    seed-step counted from its loops, the GFLOP/s achieved, against the machine's peak."""
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    from mcstudy.estimation.estimators import grid_steps, prepare_linear, run_iterated, run_linear
    from mcstudy.sim.rng import draw_batch
    from mcstudy.sim.truth import simulate_linear, simulate_nonlinear, truth_inputs

    m = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    n = m.phi_dyn.shape[0]
    steps = grid_steps(n, 60)
    ti = truth_inputs(scenario.site, scenario.program, scenario.sensors.step_s)
    lin = prepare_linear(m, steps)
    params, noise = draw_batch(m.prior_sd, scenario.sensors.noise_sd_m_per_s2, n,
                               scenario.montecarlo.master_seed, range(seeds))
    z = simulate_nonlinear(ti, params, noise, record_steps=steps).z
    it = run_iterated(ti, m.prior_sd, m.r, z[:2], steps).iterations      # compile/load
    iters = float(np.mean(run_iterated(ti, m.prior_sd, m.r, z, steps).iterations))
    # the batched kernel's first pass is one lane's (shared by the seeds of an open-loop
    # batch) plus each seed's gradient: 23 * 2 * 2 + 2 per seed-step

    def batched_passes(k):
        return iters - 1.0 + (FLOPS["iterated pass"] / k + 94.0) / FLOPS["iterated pass"]
    kernels = {
        "linear truth": (lambda k: simulate_linear(m.disc, params[:k], noise[:k],
                                                   record_steps=steps), seeds, 1.0),
        "nonlinear truth": (lambda k: simulate_nonlinear(ti, params[:k], noise[:k],
                                                         record_steps=steps), seeds, 1.0),
        "linear filter": (lambda k: run_linear(lin, z[:k]), seeds, 1.0),
        "iterated pass": (lambda k: run_iterated(ti, m.prior_sd, m.r, z[:k], steps), seeds,
                          batched_passes),
    }
    del it
    from mcstudy.estimation.loopfilter import run_linear_closed
    cl = load_scenario(ROOT / "scenarios" / "paper-closed-loop.toml")
    cl_rec = simulate_nonlinear(ti, params, noise, record_steps=steps,
                                loop_gains=cl.calibration.gains(cl.site))
    cl_seeds = min(seeds, 8)
    kernels["closed-loop filter"] = (lambda k: run_linear_closed(lin, cl_rec.z[:k],
                                                                 cl_rec.u[:k]), cl_seeds, 1.0)
    kernels["closed-loop filter, per seed"] = (lambda k: run_linear(
        lin, cl_rec.z[:k], u=cl_rec.u[:k]), cl_seeds, 1.0)
    peak = machine_peak_gflops()
    print(f"kernels, {scenario.name}, {n} steps, one chunk; machine peak (float64 matmul "
          f"2000 x 2000): {peak['all cores']:.1f} GFLOP/s on all cores, "
          f"{peak['one core']:.1f} on one")
    print(f"  {'kernel':<26} {'seed-steps/s':>13} {'flop/seed-step':>15} {'GFLOP/s':>8} "
          f"{'of 1-core peak':>15}   2 threads: {'seed-steps/s':>12} {'GFLOP/s':>8} "
          f"{'of peak':>8}")
    rows = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for name, (fn, k, passes) in kernels.items():
            fn(2)
            t1 = best_of(lambda: fn(k), repeats)
            half = k // 2
            with ThreadPoolExecutor(2) as pool:
                t2 = best_of(lambda: list(pool.map(fn, [half, k - half])), repeats)
            flops = FLOPS[name] * (passes(k) if callable(passes) else passes)
            flops2 = FLOPS[name] * (passes(half) if callable(passes) else passes)
            r1, r2 = k * n / t1, k * n / t2
            rows[name] = {"seed_steps_per_s": r1, "flops_per_seed_step": flops,
                          "gflops": r1 * flops / 1e9, "threads2_seed_steps_per_s": r2}
            print(f"  {name:<26} {r1:13.3g} {flops:15.0f} {r1 * flops / 1e9:8.2f} "
                  f"{r1 * flops / 1e9 / peak['one core']:15.1%}              {r2:12.3g} "
                  f"{r2 * flops2 / 1e9:8.2f} {r2 * flops2 / 1e9 / peak['all cores']:8.1%}")
    print(f"  (iterated: {iters:.1f} passes per seed on average, counted in its flops, the "
          "batched kernel's first pass as one lane's plus each seed's gradient; the "
          "2-thread column splits the chunk in two, as the thread pool does, and the "
          "batched kernel runs each half; the per-seed rows are the kernels before the "
          "seed-batched ones, the same bits)")
    rows["nees"] = bench_nees(run_linear(lin, z), params, m, steps, repeats)
    return {"peak_gflops": peak, "kernels": rows}


def bench_nees(est, params, m, steps, repeats=3):
    """NEES and group NEES of one chunk of linear-filter estimates (covariance shared by
    the seeds): numpy's per-seed solves against one factorization per grid time."""
    from mcstudy.estimation.consistency import group_nees, nees
    from mcstudy.estimation.fastnees import nees_and_groups
    from mcstudy.studies.montecarlo import GROUP_SLICES
    x_true = np.repeat(params[:, None, :] / m.prior_sd, len(steps), axis=1)
    err = est.x - x_true
    cov = np.broadcast_to(est.cov, err.shape + err.shape[-1:])
    S, G = err.shape[:2]
    nees_and_groups(err, est.cov, GROUP_SLICES)                              # compile/load
    t_np = best_of(lambda: (nees(err, cov), group_nees(err, cov, GROUP_SLICES)), repeats)
    t_fast = best_of(lambda: nees_and_groups(err, est.cov, GROUP_SLICES), repeats)
    print(f"  NEES + group NEES, {S} seeds x {G} grid times (shared covariance): numpy "
          f"{t_np / S * 1e3:.2f} ms/seed, one factorization per grid time "
          f"{t_fast / S * 1e3:.2f} ms/seed ({t_np / t_fast:.1f} x)")
    return {"numpy_ms_per_seed": t_np / S * 1e3, "shared_ms_per_seed": t_fast / S * 1e3}


def _old_tree():
    """A copy of the pre-issue-17 code (``git archive OLD_COMMIT``) that keeps its numba
    cache between benchmark runs; None when there is no git checkout."""
    import subprocess
    import tempfile
    dest = Path(tempfile.gettempdir()) / f"mcstudy-bench-{OLD_COMMIT}"
    if (dest / "mcstudy" / "__init__.py").is_file():
        return dest
    try:
        data = subprocess.run(["git", "-C", str(ROOT), "archive", OLD_COMMIT],
                              capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    import io
    import tarfile
    tmp = Path(tempfile.mkdtemp(prefix=dest.name + ".", dir=dest.parent))
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(tmp, filter="data")
    tmp.rename(dest)
    return dest


#: runs ``sys.argv[1:]`` as a subreaper (Linux ``PR_SET_CHILD_SUBREAPER``), so worker
#: processes the command leaves behind (loky's) are reparented to it and waited for:
#: their CPU time is then in ``RUSAGE_CHILDREN`` too. Prints exit status, wall time of the
#: command alone, peak RSS (kB, largest single process) and CPU (user + system, s).
_TIMER = """
import ctypes, os, resource, subprocess, sys, time
try:
    ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)   # PR_SET_CHILD_SUBREAPER
except (OSError, AttributeError):
    pass
t0 = time.perf_counter()
p = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL)
wall = time.perf_counter() - t0
while True:                                 # reap the orphaned workers, if any
    try:
        os.wait()
    except ChildProcessError:
        break
u = resource.getrusage(resource.RUSAGE_CHILDREN)
print(p.returncode, wall, u.ru_maxrss, u.ru_utime + u.ru_stime)
"""


def _timed(cmd, tree, cwd):
    """Wall time (s), peak RSS (MB) and CPU time (user + system, s) of a command and all
    its workers, run in a fresh interpreter with ``tree`` first on PYTHONPATH (the wall
    time is the command's own, measured beside it; the CPU counts every process it
    started, also those that outlive it)."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=str(tree))
    # a user's Python keeps the modules' bytecode (the untimed warm-up run writes it)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    out = subprocess.run([sys.executable, "-c", _TIMER, sys.executable, *cmd], env=env,
                         cwd=cwd, capture_output=True, text=True, check=True)
    code, wall, rss, cpu = out.stdout.split()
    if code != "0":
        raise RuntimeError(f"{' '.join(cmd)} exited {code}")
    return float(wall), int(rss) / 1024.0, float(cpu)


def _load():
    import os
    return os.getloadavg()[0]


def bench_first_result(scenario, suite=False, repeats=2):
    """The issue-17 table: whole-process wall times of today's code against the code
    before issue 17 (a copy of commit OLD_COMMIT), each the best of ``repeats``, in the
    same run; and peak RSS of 200 against 10,000 seeds."""
    import tempfile
    src = str(scenario.source)
    old = _old_tree()
    out = Path(tempfile.mkdtemp(prefix="mcstudy-bench-run-"))
    run = ["-m", "mcstudy", "run", src, "--jobs", "2", "--quiet", "--json", "--out"]
    rows = [("run 10 seeds, linear", run + [str(out / "a"), "--seeds", "10",
                                            "--estimator", "linear"], 1.2),
            ("run 200 seeds, linear", run + [str(out / "b"), "--seeds", "200",
                                             "--estimator", "linear"], 1.8),
            ("run 1000 seeds, linear", run + [str(out / "c"), "--seeds", "1000",
                                              "--estimator", "linear"], 3.0),
            ("run 1000 seeds, linear + iterated", run + [str(out / "d"), "--seeds", "1000",
                                                         "--estimator", "linear",
                                                         "--estimator", "iterated"], 12.0),
            ("mcstudy --help", ["-m", "mcstudy", "--help"], 0.3),
            ("python -c 'import mcstudy'", ["-c", "import mcstudy"], 0.3),
            ("check ci-consistency (200 seeds)", ["-m", "mcstudy", "check", str(
                ROOT / "scenarios" / "ci-consistency.toml"), "--jobs", "2", "--quiet"], None),
            ("analyze --json", ["-m", "mcstudy", "analyze", src, "--json"], None)]
    if suite:                             # as `make test`: the suite, then the CI gate
        make_test = ("import subprocess, sys; sys.exit(subprocess.call([sys.executable, "
                     "'-m', 'pytest', '-q']) or subprocess.call([sys.executable, '-m', "
                     "'mcstudy', 'check', 'scenarios/ci-consistency.toml', '--jobs', '2']))")
        rows.append(("make test (pytest, then the CI gate)", ["-c", make_test], 90.0))
    trees = {"new": ROOT} | ({"old": old} if old is not None else {})
    for tree in trees.values():            # compile or load every kernel once, untimed
        _timed(run + [str(out / "warm"), "--seeds", "4", "--estimator", "linear",
                      "--estimator", "iterated"], tree, tree)
    print(f"time to first result (issue 17), {scenario.name}, whole process, 2 cores, best of "
          f"{repeats}; before = commit {OLD_COMMIT}{'' if old else ' (not available)'}; "
          f"load average {_load():.1f} at the start")
    print(f"  {'what':<36} {'wall before':>11} {'now':>7} {'ratio':>6} {'target':>9}      "
          f"{'CPU before':>10} {'now':>7}   (wall: best of {repeats}; CPU: of that run)")
    figures = {}
    for label, cmd, target in rows:
        got, cpu = {}, {}
        try:
            for name, tree in trees.items():
                runs = [_timed(cmd, tree, tree) for _ in range(repeats)]
                best = min(runs)                 # CPU and wall of the same run
                got[name], cpu[name] = best[0], best[2]
        except RuntimeError as e:            # the command failed: say so, time the rest
            figures[label] = {"failed": f"{name} code: {e}"}
            print(f"  {label:<36} FAILED ({name} code): {e}")
            continue
        before, cpu_before = got.get("old", float("nan")), cpu.get("old", float("nan"))
        figures[label] = {"wall_s": got, "cpu_s": cpu, "target_s": target}
        verdict = ("-" if target is None else "ok" if got["new"] <= target else "MISSED")
        goal = "" if target is None else "<= " + format(target, "g") + " s"
        print(f"  {label:<36} {before:10.2f}s {got['new']:6.2f}s {before / got['new']:5.1f}x "
              f"{goal:>8} {verdict:>6} {cpu_before:9.2f}s {cpu['new']:6.2f}s")
    rss = {}
    for n in (200, 10000):
        rss[n] = _timed(run + [str(out / f"rss{n}"), "--seeds", str(n), "--estimator", "linear"],
                        ROOT, ROOT)[1]
    ratio = rss[10000] / rss[200]
    print(f"  peak RSS, run linear: 200 seeds {rss[200]:.0f} MB, 10,000 seeds {rss[10000]:.0f} "
          f"MB ({ratio - 1:+.1%}; target within 10%)")
    print(f"  load average {_load():.1f} at the end (2 cores; above 2 the wall times are "
          "inflated by other work; CPU = user + system of the process and every worker "
          "process it started, reaped as a subreaper)")
    import shutil
    shutil.rmtree(out, ignore_errors=True)
    return {"figures": figures, "rss_mb": rss}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m mcstudy.bench", description=__doc__)
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=1000)
    parser.add_argument("--only", choices=("covariance", "montecarlo", "sweep", "report",
                                           "kernels", "first-result", "mismatch",
                                           "records", "process-draws"))
    parser.add_argument("--suite", action="store_true",
                        help="also time the test suite, today's and the pre-issue-17 one")
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    if args.only in (None, "kernels"):
        bench_kernels(scenario)
    if args.only in (None, "first-result"):
        bench_first_result(scenario, suite=args.suite)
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
    if args.only in (None, "process-draws"):
        bench_process_draws(scenario)


if __name__ == "__main__":
    main()
