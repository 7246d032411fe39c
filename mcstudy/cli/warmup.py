"""Compile the numerical kernels once: ``python -m mcstudy.cli.warmup`` (``make venv``).

The numba kernels (``cache=True``) compile on their first call, about 150 CPU seconds
for all of them, and are cached on disk: in the ``__pycache__`` folders beside their
modules, or under ``NUMBA_CACHE_DIR`` when it is set. The warm-up calls every kernel the
commands and the tests call, through the library's own functions on a tiny scenario (so
with the argument types they see), checks (when it found the cache empty) that every
compiled function of :data:`KERNEL_MODULES` was reached, and then writes a stamp file
beside the cache.

The stamp holds :func:`kernels_key`: what numba's cache depends on, read without
importing numba (a ``stat`` of each kernel module, as numba's cache index records it,
of numba's and llvmlite's installed packages, the Python version, the processor and the
``NUMBA_*`` variables that change the compiled code or where it is kept). A command
run from the console script whose stamp is missing or stale says so on stderr in one
line, runs the warm-up, then does its work (:func:`ensure_compiled`); with a current
stamp it reads one small file and goes on. Commands that a test starts compile what they
use as they go (:func:`mcstudy.cli.main.console`).
"""

import hashlib
import json
import os
import sys
import time
from pathlib import Path

__all__ = ["KERNEL_MODULES", "NOTICE", "ensure_compiled", "kernels_key", "kernels_ready",
           "stamp_path", "warm_up"]

PACKAGE_DIR = Path(__file__).resolve().parents[1]       #: the mcstudy package folder

#: the modules that define numba-compiled functions, relative to the package (a test
#: checks the list against the sources)
KERNEL_MODULES = (
    "estimation/augmented.py", "estimation/estimators.py", "estimation/fastnees.py",
    "estimation/gauss_newton.py", "estimation/kalman.py", "estimation/loopfilter.py",
    "estimation/suboptimal.py", "sim/batched.py", "sim/processes.py", "sim/truth.py",
)

#: the environment variables of numba that change the compiled code or its cache
NUMBA_VARIABLES = ("NUMBA_CACHE_DIR", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_OPT",
                   "NUMBA_BOUNDSCHECK", "NUMBA_FASTMATH")

STAMP_NAME = "mcstudy-kernels.json"

#: the one line a command prints before it compiles
NOTICE = ("mcstudy: first run: compiling the numerical kernels (about 150 CPU seconds, "
          "once)...")


def _stat(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return [st.st_mtime_ns, st.st_size]


def _package_init(name):
    """The ``__init__.py`` of an installed package, found without importing it."""
    for entry in sys.path:
        candidate = Path(entry or ".") / name / "__init__.py"
        if candidate.is_file():
            return candidate
    return None


def _processor():
    """The processor's model name (Linux: ``/proc/cpuinfo``; elsewhere the platform's)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return f"{platform.machine()} {platform.processor()}"


def kernels_key():
    """SHA-256 of what the compiled kernels' cache depends on (see the module's text).

    numba's cache index is valid while each kernel's source file keeps its modification
    time and size, for the same numba, Python and processor; the key changes when any of
    them does, and when this module (the warm-up's calls) changes.
    """
    parts = {
        "sources": {rel: _stat(PACKAGE_DIR / rel)
                    for rel in (*KERNEL_MODULES, "cli/warmup.py")},
        "packages": {name: [str(p), _stat(p)] if (p := _package_init(name)) else None
                     for name in ("numba", "llvmlite")},
        "python": list(sys.version_info[:3]),
        "implementation": sys.implementation.cache_tag,
        "processor": _processor(),
        "environment": {k: os.environ.get(k) for k in NUMBA_VARIABLES},
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def stamp_path():
    """Where the stamp goes: ``NUMBA_CACHE_DIR`` when set, else the package's
    ``__pycache__`` (beside the kernels' own cache files), else, when the package folder
    is read-only, ``$XDG_CACHE_HOME/mcstudy`` (default ``~/.cache/mcstudy``)."""
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    if cache_dir:
        return Path(cache_dir) / STAMP_NAME
    if os.access(PACKAGE_DIR, os.W_OK):
        return PACKAGE_DIR / "__pycache__" / STAMP_NAME
    home = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(home) / "mcstudy" / STAMP_NAME


def kernels_ready(path=None, key=None):
    """True when the stamp at ``path`` (default :func:`stamp_path`) holds ``key``
    (default :func:`kernels_key`): the kernels load from the cache, nothing compiles.
    Also True when numba compiles nothing (``NUMBA_DISABLE_JIT``)."""
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return True
    try:
        doc = json.loads(Path(path or stamp_path()).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("key") == (key or kernels_key())


def _write_stamp(path, key, seconds, cpu_seconds):
    import llvmlite.binding
    import numba
    doc = {"key": key, "numba": numba.__version__, "cpu": llvmlite.binding.get_host_cpu_name(),
           "wall_s": round(seconds, 1), "cpu_s": round(cpu_seconds, 1),
           "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, path)


#: a tiny open-loop scenario: the CI program's three turns at 20 times its rate (three
#: 90 s segments), 30 s grid
_TINY = """\
schema_version = 1
name = "warm-up"
[site]
latitude_deg = 50.0
[sensors]
step_s = 1.0
accel_noise_mgal_per_rthz = 10.0
[[program]]
axis = "x"
rate_deg_per_h = 1800.0
duration_s = 90
[[program]]
axis = "z"
rate_deg_per_h = 1800.0
duration_s = 180
[[program]]
axis = "y"
rate_deg_per_h = 1800.0
duration_s = 90
[montecarlo]
seeds = 2
master_seed = 7
grid_every_s = 30
estimators = ["linear", "iterated"]
"""

_CLOSED = """
[calibration]
scheme = "closed-loop"
leveling_period_s = 600.0
damping = 1.0
azimuth = "free"
azimuth_time_constant_s = 1800.0
"""

#: every [truth] source at a small level: each process of mcstudy.sim.processes
_TRUTH = """
[truth]
accel_bias_instability_mgal = 1.0
accel_bias_correlation_time_s = 600.0
accel_bias_random_walk_mgal_per_rth = 1.0
accel_bias_trend_mgal_per_h = 1.0
accel_scale_nonlinearity_per_g = 1e-6
gyro_drift_instability_deg_per_h = 0.001
gyro_drift_correlation_time_s = 100.0
gyro_rate_random_walk_deg_per_h_per_rth = 0.001
gyro_angle_random_walk_deg_per_rth = 0.0001
base_tilt_random_walk_arcsec_per_rth = 0.1
base_sway_arcsec = 0.1
base_sway_period_s = 30.0
"""


def _scenario(extra=""):
    import tomllib

    from mcstudy.io.scenario import parse_scenario
    return parse_scenario(tomllib.loads(_TINY + extra), "warm-up.toml")


def _exercises():
    """The calls that reach every kernel, each with the argument types the commands and
    the tests give it: name -> callable."""
    import numpy as np

    from mcstudy.estimation.covariance import normalized_model
    from mcstudy.estimation.estimators import (
        grid_steps,
        prepare_linear,
        run_iterated,
        run_linear,
    )
    from mcstudy.estimation.loopfilter import run_linear_closed
    from mcstudy.sim.rng import draw_batch
    from mcstudy.sim.truth import simulate_linear, simulate_nonlinear, truth_inputs
    from mcstudy.studies import api
    from mcstudy.studies.records import estimate_record, simulate_record

    sc = _scenario()
    closed = _scenario(_CLOSED)
    mismatch = _scenario(_TRUTH + '[filter]\nconsider = ["accel_bias_trend_mgal_per_h"]\n'
                         'estimate = ["accel_bias_instability_mgal"]\n')
    batch = 13                 # a larger batch, its lanes padded past a multiple of 4

    def kernels_directly():
        m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
        n = m.phi_dyn.shape[0]
        steps = grid_steps(n, 30)
        ti = truth_inputs(sc.site, sc.program, sc.sensors.step_s)
        params, noise = draw_batch(m.prior_sd, sc.sensors.noise_sd_m_per_s2, n, 7, range(2))
        simulate_linear(m.disc, params, noise, record_steps=steps)
        z = simulate_nonlinear(ti, params, noise, record_steps=steps).z
        run_iterated(ti, m.prior_sd, m.r, z, steps)
        run_iterated(ti, m.prior_sd, m.r, np.repeat(z, batch // 2 + 1, axis=0), steps)
        lin = prepare_linear(m, steps)
        run_linear(lin, z)
        rec = simulate_nonlinear(ti, params, noise, record_steps=steps,
                                 loop_gains=closed.calibration.gains(closed.site))
        run_linear_closed(lin, rec.z, rec.u)
        run_linear(lin, rec.z, u=rec.u)

    def tests_direct_calls():                  # (tests/test_kernels.py)
        from mcstudy.estimation.gauss_newton import BLOCK, normal_equations
        n, lanes = 23, 2
        for one in ((), (False,)):
            normal_equations(np.zeros((n, BLOCK, 2, lanes)), np.zeros((BLOCK, 2, lanes)), 1,
                             np.ones(2), np.zeros((n, n, lanes)), np.zeros((n, lanes)), *one)

    def records():
        for estimator in ("linear", "iterated"):
            estimate_record(sc, simulate_record(sc, 0), estimator=estimator)

    return {
        "covariance analysis": lambda: api.analyze(sc),
        "Monte Carlo, linear and iterated": lambda: api.run_montecarlo(sc, seeds=2),
        "Monte Carlo, seed-batched": lambda: api.run_montecarlo(
            sc, seeds=batch, chunk_size=batch, estimators=["iterated"]),
        "Monte Carlo, linear truth": lambda: api.run_montecarlo(sc, seeds=2, truth="linear"),
        "closed loop": lambda: api.run_montecarlo(closed, seeds=2),
        "closed loop, linear truth": lambda: api.run_montecarlo(closed, seeds=2,
                                                                truth="linear"),
        "unmodeled processes": lambda: (api.analyze(mismatch),
                                        api.run_montecarlo(mismatch, seeds=2)),
        "records": records,
        "kernels called directly": kernels_directly,
        "the tests' direct calls": tests_direct_calls,
    }


def _compiled_functions():
    """Every numba dispatcher defined in :data:`KERNEL_MODULES` (imported), but those
    inlined into their callers (``inline="always"``: never compiled on their own)."""
    import importlib

    from numba.extending import is_jitted
    found = {}
    for rel in KERNEL_MODULES:
        name = "mcstudy." + rel[:-3].replace("/", ".")
        module = importlib.import_module(name)
        for attr, obj in vars(module).items():
            if (is_jitted(obj) and obj.py_func.__module__ == name
                    and obj.targetoptions.get("inline", "never") == "never"):
                found[f"{name}.{attr}"] = obj
    return found


def warm_up(verbose=False):
    """Run :func:`_exercises` and return the stamp's key and the number of signatures
    compiled (not loaded from the cache).

    When nothing came from the cache (a cold one), every function of
    :func:`_compiled_functions` must have compiled; a kernel loaded from the cache brings
    no dispatcher of the kernels it calls, so the check needs the cold case.

    Raises
    ------
    RuntimeError
        Cold cache: a compiled function that no exercise reached.
    """
    import warnings
    key = kernels_key()
    for name, call in _exercises().items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")      # (the tiny runs' statistics)
            call()
        if verbose:
            print(f"  {name}", file=sys.stderr, flush=True)
    functions = _compiled_functions()
    hits = sum(sum(f.stats.cache_hits.values()) for f in functions.values())
    missed = sorted(name for name, f in functions.items() if not f.signatures)
    if hits == 0 and missed:
        raise RuntimeError(f"the warm-up calls no function that compiles {', '.join(missed)}; "
                           "add a call to mcstudy.cli.warmup._exercises")
    return key, sum(sum(f.stats.cache_misses.values()) for f in functions.values())


def ensure_compiled(stream=None):
    """When the kernels' stamp is missing or stale: print :data:`NOTICE` on ``stream``
    (default stderr), compile every kernel and write the stamp; otherwise nothing.
    True when it compiled."""
    if kernels_ready():
        return False
    stream = sys.stderr if stream is None else stream
    print(NOTICE, file=stream, flush=True)
    _timed_warm_up()
    return True


def _timed_warm_up(verbose=False):
    t0, c0 = time.perf_counter(), time.process_time()
    key, misses = warm_up(verbose)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    _write_stamp(stamp_path(), key, wall, cpu)
    return wall, cpu, misses


def main(argv=None):
    """``python -m mcstudy.cli.warmup [--force] [--verbose]``: compile the kernels unless
    the stamp is current (``--force``: run the calls anyway, compiling whatever is
    missing; ``--verbose``: name each group of calls as it ends)."""
    argv = sys.argv[1:] if argv is None else argv
    force = "--force" in argv
    if not force and kernels_ready():
        print(f"mcstudy: the numerical kernels are compiled already ({stamp_path()})",
              flush=True)
        return 0
    print("mcstudy: compiling the numerical kernels once (about 150 CPU seconds, 2-6 "
          "minutes)...", flush=True)
    wall, cpu, misses = _timed_warm_up("--verbose" in argv)
    print(f"mcstudy: kernels compiled in {wall:.0f} s ({cpu:.0f} CPU seconds, "
          f"{misses} signatures compiled, the rest loaded from the cache)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
