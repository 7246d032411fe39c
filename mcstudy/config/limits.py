"""Stated limits: the input ranges the model is valid for, and the budgets (steps,
memory, workers) a command may ask for, estimated from the scenario and the flags before
any work starts.

Everything here is documented in ``docs/guide/input-ranges.md``; a value outside a range
is refused with one line naming the file, section and key (:class:`ScenarioError`). The
budgets can be raised through environment variables (``MCSTUDY_MAX_STEPS``,
``MCSTUDY_MAX_MEMORY_GB``, ``MCSTUDY_MAX_SEED_STEPS``, ``MCSTUDY_MAX_HOURS``) when a
machine really has the resources; the input ranges cannot, since outside them the results
are not meaningful. :func:`check_budget` is the one check every command and API call
makes before it starts; the estimates of each kind of work are in
:mod:`mcstudy.config.budget`.
"""

import math
import os
from dataclasses import dataclass

from mcstudy.config import mismatch
from mcstudy.config.scenario import ScenarioError

#: default family-wise false-alarm rate of the CI gate (:mod:`mcstudy.estimation.gate`)
GATE_FALSE_ALARM = 0.01
#: most nonlinear flights ``mcstudy flight --validate`` runs
MAX_VALIDATE_DRAWS = 100

#: Valid ranges of scenario keys, in scenario-file units: key -> (low, high, why).
#: ``low`` is inclusive unless the key is a sigma or duration (then > 0 is also required
#: by the loader). A key missing here has no range beyond its type and sign.
RANGES = {
    ("site", "gravity_m_per_s2"): (1.0, 100.0, "the stationary-base model assumes gravity "
                                   "dominates the specific force"),
    ("site", "earth_rate_rad_per_s"): (0.0, 1e-3, "up to about 14 Earth rates"),
    ("sensors", "step_s"): (1e-3, 3600.0, "discretization step"),
    ("sensors", "accel_noise_mgal_per_rthz"): (1.0, 1e5, "about 1 ug/rtHz (the best "
                                               "navigation accelerometers) to 100 mg/rtHz"),
    ("program", "rate_deg_per_h"): (-3.6e5, 3.6e5, "a turntable rate of at most 100 deg/s"),
    ("program", "duration_total_h"): (0.0, 240.0, "a program of at most 10 days"),
    ("prior", "misalignment_rad"): (1e-8, 0.1, "small-angle model"),
    ("prior", "gyro_matrix"): (1e-10, 1e-2, "small scale factors and misalignments"),
    ("prior", "gyro_drift_deg_per_h"): (1e-7, 10.0, "a drift of at most 10 deg/h"),
    ("prior", "debalance_deg_per_h_per_g"): (1e-9, 1.0, "at most 1 deg/h/g"),
    ("prior", "accel_scale"): (1e-10, 1e-2, "small scale-factor errors"),
    ("prior", "accel_bias_mgal"): (1e-5, 1e3, "a bias of at most 1 mg"),
    ("prior", "accel_nonorthogonality_rad"): (1e-10, 1e-2, "small-angle model"),
    ("flight", "speed_m_per_s"): (0.0, 1000.0, "subsonic to low supersonic flight"),
    ("flight", "duration_h"): (0.0, 24.0, "a flight of at most a day"),
    ("flight", "heading_period_s"): (1.0, 1e6, "heading oscillation period"),
    ("flight", "step_s"): (1e-3, 600.0, "flight error model step"),
    ("calibration", "leveling_period_s"): (10.0, 1e5, "leveling loop period"),
    ("calibration", "damping"): (1e-3, 10.0, "leveling loop damping ratio"),
    ("calibration", "azimuth_time_constant_s"): (10.0, 1e6, "azimuth loop time constant"),
    ("calibration", "gain_scale"): (0.0, 10.0, "multiplier of the loop gains"),
    **mismatch.TRUTH_RANGES,        # each source's and shape's valid_range (REGISTRY)
}

#: |latitude| up to which the flight error model (ENU frame, latitude and longitude,
#: tan(latitude) terms) holds; the flight's whole track must stay inside it, deg.
FLIGHT_MAX_LATITUDE_DEG = 80.0
#: |latitude| up to which the held-azimuth (gyrocompass) loop works: its gain grows as
#: 1 / cos(latitude), deg.
HELD_AZIMUTH_MAX_LATITUDE_DEG = 80.0
#: Longest scenario name, characters (it names folders and files).
NAME_MAX_CHARS = 100
#: Largest scenario file, bytes, and deepest nesting of tables and arrays in it.
FILE_MAX_BYTES = 1 << 20
MAX_NESTING = 32

#: Default budgets (see :func:`limits`).
DEFAULT_MAX_STEPS = 2_000_000
DEFAULT_MAX_SEED_STEPS = 1e10
DEFAULT_MAX_MEMORY_GB = 8.0
DEFAULT_MAX_HOURS = 24.0

#: Bytes per program step held by one covariance pass (discretization, gains,
#: variances; measured with tracemalloc: 3.3 kB), with margin.
BYTES_PER_STEP = 5_000
#: Bytes per seed and step held while a chunk runs (measurements, truth inputs;
#: measured: about 270 B), with margin.
BYTES_PER_SEED_STEP = 400


@dataclass(frozen=True)
class Limits:
    """The budgets in force: program steps, seeds x steps of a Monte Carlo, memory
    (bytes), estimated wall time (h), and the cores."""

    max_steps: int
    max_seed_steps: float
    max_memory_bytes: float
    cores: int
    max_hours: float = DEFAULT_MAX_HOURS


def _env_number(name, default):
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        raise ScenarioError(f"environment {name}={text!r}: expected a number") from None
    if not math.isfinite(value) or value <= 0:
        raise ScenarioError(f"environment {name}={text!r}: expected a positive number")
    return value


def physical_memory_bytes():
    """Total RAM of this machine, bytes (None when unknown)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def cores():
    """CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def limits():
    """The budgets: defaults, or the environment's ``MCSTUDY_MAX_STEPS``,
    ``MCSTUDY_MAX_SEED_STEPS``, ``MCSTUDY_MAX_MEMORY_GB`` and ``MCSTUDY_MAX_HOURS``. The
    memory budget is at most half the machine's RAM unless ``MCSTUDY_MAX_MEMORY_GB``
    says otherwise."""
    ram = physical_memory_bytes()
    default_mem = DEFAULT_MAX_MEMORY_GB * 2**30
    if ram:
        default_mem = min(default_mem, ram / 2)
    mem = _env_number("MCSTUDY_MAX_MEMORY_GB", None)
    return Limits(max_steps=int(_env_number("MCSTUDY_MAX_STEPS", DEFAULT_MAX_STEPS)),
                  max_seed_steps=_env_number("MCSTUDY_MAX_SEED_STEPS", DEFAULT_MAX_SEED_STEPS),
                  max_memory_bytes=mem * 2**30 if mem else default_mem, cores=cores(),
                  max_hours=_env_number("MCSTUDY_MAX_HOURS", DEFAULT_MAX_HOURS))


def program_steps(scenario):
    """Steps of the calibration program (duration / step)."""
    return int(round(scenario.program.duration_s / scenario.sensors.step_s))


@dataclass(frozen=True)
class Budget:
    """What a command will ask for (estimated before it starts); memory in bytes, by
    what drives it: the program's steps, the running chunks, the seeds kept."""

    steps: int
    seed_steps: float
    memory_steps: float
    memory_chunks: float
    memory_seeds: float
    workers: int

    @property
    def memory_bytes(self):
        return self.memory_steps + self.memory_chunks + self.memory_seeds


def estimate(scenario, seeds=0, chunk_size=None, jobs=1, passes=1):
    """Estimate the steps, memory and workers of a command.

    Parameters
    ----------
    seeds : int
        Monte Carlo seeds the command runs (0: covariance only).
    chunk_size : int, optional
        Seeds per chunk (default: the scenario's).
    jobs : int
        Workers asked for (capped by :func:`capped_jobs`).
    passes : int
        Covariance passes that may run at once (a sweep's or a search's points).
    """
    n = program_steps(scenario)
    chunk = min(seeds, chunk_size or scenario.montecarlo.chunk_size) if seeds else 0
    workers = capped_jobs(jobs, seeds, chunk) if seeds else max(1, min(jobs, passes, cores()))
    grid = n / max(1.0, scenario.montecarlo.grid_every_s / scenario.sensors.step_s) + 2
    per_seed_kept = (grid * 4 + 23 * 8 * 3 + 64) * len(scenario.montecarlo.estimators)
    return Budget(n, float(seeds) * n, float(n) * BYTES_PER_STEP * (workers if passes > 1 else 1),
                  float(n) * BYTES_PER_SEED_STEP * chunk * workers,
                  float(seeds) * per_seed_kept, workers)


def capped_jobs(jobs, seeds, chunk_size):
    """``jobs`` capped at the number of chunks and at the cores
    (:func:`mcstudy.config.budget.workers`)."""
    from mcstudy.config.budget import workers
    n_chunks = max(1, math.ceil(seeds / max(1, chunk_size))) if seeds else 1
    return workers(jobs, n_chunks)


def check_budget(scenario, seeds=0, chunk_size=None, jobs=1, passes=1, what="this command",
                 parts=(), estimators=None, seeds_key="[montecarlo] seeds"):
    """The one check before work: refuse, with one line naming the key, the limit and
    what to change, a command whose steps, seed-steps, memory or wall time exceed the
    limits.

    Parameters
    ----------
    scenario : Scenario
    seeds, chunk_size, jobs, passes, estimators
        The Monte Carlo run (``seeds`` 0: none) and the covariance passes that may run
        at once.
    what : str
        The command or function, for the message.
    parts : iterable of mcstudy.config.budget.Part
        The command's other work (flight, records, tolerance, grid points, ...).
    seeds_key : str
        The key or flag that sets ``seeds``.

    Returns
    -------
    Budget

    Raises
    ------
    mcstudy.config.budget.BudgetError
        A :class:`ScenarioError` (exit status 2).
    """
    from mcstudy.config import budget
    lim = limits()
    b = estimate(scenario, seeds, chunk_size, jobs, passes)
    src = scenario.source or "<scenario>"
    if b.steps > lim.max_steps:
        raise budget.BudgetError(
            f"{src}: [sensors] step_s: a program of {scenario.program.duration_s:g} s in steps "
            f"of {scenario.sensors.step_s:g} s is {b.steps:.3g} steps, above the limit of "
            f"{lim.max_steps:.3g} (raise it with MCSTUDY_MAX_STEPS)")
    if b.seed_steps > lim.max_seed_steps:
        raise budget.BudgetError(
            f"{src}: {seeds_key}: {seeds:.6g} seeds of {b.steps} steps is "
            f"{b.seed_steps:.3g} seed-steps, above the limit of {lim.max_seed_steps:.3g} "
            "(raise it with MCSTUDY_MAX_SEED_STEPS)")
    prog = budget.program(scenario, passes=max(1, passes))
    prog = budget.Part(prog.key, prog.value, memory=b.memory_steps, seconds=prog.seconds,
                       parallel=b.workers if passes > 1 else 1, inverse=True, unit="s",
                       alternative=prog.alternative)
    budget.check(scenario, [prog, budget.montecarlo(scenario, seeds, jobs, chunk_size,
                                                    estimators, key=seeds_key), parts], what)
    return b


def check_range(fail, section, key, value, unit=""):
    """Call ``fail(section, key, what)`` when ``value`` lies outside :data:`RANGES`."""
    sec = section.split(" #")[0]
    rng = (mismatch.TRUTH_RANGES if sec == "truth" else RANGES).get((sec, key))
    if rng is None:
        return value
    lo, hi, why = rng
    if not lo <= value <= hi:
        fail(section, key, f"{value!r} is outside the valid range {lo:g}..{hi:g}{unit} "
             f"({why}; see docs/guide/input-ranges.md)")
    return value


def die_with_parent(parent=None):
    """Initializer of worker processes: the worker ends when the process that started it
    (pid ``parent``, default the current parent) ends, even by SIGKILL (Linux:
    ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; everywhere: a watcher thread that polls the
    parent's pid twice a second)."""
    import signal
    import threading
    import time
    parent = os.getppid() if parent is None else parent
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)        # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError, ValueError):
        pass
    if os.getppid() != parent:                          # died before prctl took hold
        os._exit(1)

    def watch():
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)
    threading.Thread(target=watch, daemon=True, name="mcstudy-parent-watch").start()
