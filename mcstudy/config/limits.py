"""Stated limits: the input ranges the model is valid for, and the budgets (steps,
memory, workers) a command may ask for, estimated from the scenario and the flags before
any work starts.

Everything here is documented in ``docs/guide/input-ranges.md``; a value outside a range
is refused with one line naming the file, section and key (:class:`ScenarioError`). The
budgets can be raised through environment variables (``MCSTUDY_MAX_STEPS``,
``MCSTUDY_MAX_MEMORY_GB``, ``MCSTUDY_MAX_SEED_STEPS``, ``MCSTUDY_MAX_HOURS``) when a
machine really has the resources; the input ranges cannot, since outside them the results
are not meaningful. :func:`check_budget` is the one check every command and API call
makes before it starts: it describes the program and the Monte Carlo as :class:`Part`
objects (:func:`program`, :func:`montecarlo`) and hands them, with the command's other
parts (the estimates of each kind of work in :mod:`mcstudy.config.budget`), to
:func:`check`.

This module is the lowest of the configuration (it imports only the estimator and
mismatch registries): the scenario, its validation and the budget estimates import it,
so :class:`ScenarioError` and :class:`BudgetError` are defined here and re-exported by
:mod:`mcstudy.config.scenario` and :mod:`mcstudy.config.budget`.
"""

import math
import numbers
import os
import signal
import threading
import time
from dataclasses import dataclass

from mcstudy.config import estimators as _estimators
from mcstudy.config import mismatch


class ScenarioError(ValueError):
    """A scenario file is invalid; the message is one line naming file, section and key."""


class BudgetError(ScenarioError):
    """The work asked for does not fit the budget (input: exit status 2)."""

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
#: s per program step of one covariance pass (measured 10 us on the paper's program; x2)
SECONDS_PER_STEP = 20e-6
# s per seed and program step of a Monte Carlo: each estimator's
# ``seconds_per_seed_step`` (mcstudy.config.estimators.REGISTRY)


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
    (:func:`workers`)."""
    n_chunks = max(1, math.ceil(seeds / max(1, chunk_size))) if seeds else 1
    return workers(jobs, n_chunks)


#: The estimates :func:`check` passed in this process since :func:`forget` (what the
#: out-of-memory message of the command line may refer to).
CHECKED = []


def forget():
    """Clear :data:`CHECKED` (the command line calls it before each command)."""
    CHECKED.clear()


def workers(jobs, tasks=None):
    """Workers of a pool: ``jobs`` capped at ``tasks`` (when given) and at the cores.

    Every thread or process pool of mcstudy takes its size from here.

    Parameters
    ----------
    jobs : int
        Workers asked for (a whole number >= 1).
    tasks : int, optional
        Independent tasks the pool will run.

    Raises
    ------
    BudgetError
        ``jobs`` is not a whole number >= 1.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, numbers.Real) or \
            not math.isfinite(jobs) or not float(jobs).is_integer() or jobs < 1:
        raise BudgetError(f"jobs: expected a whole number >= 1, got {jobs!r}")
    n = min(int(jobs), cores())
    if tasks is not None:
        n = min(n, int(tasks))
    return max(1, n)


@dataclass(frozen=True)
class Part:
    """One piece of a command's work, tied to the key that sets its size.

    Its memory is ``memory`` bytes held at once while its phase runs; its time is
    ``seconds`` on one core, divided among ``parallel`` workers. Both grow in
    proportion to the key's value (or to its inverse, ``inverse``: a step), which lets
    :func:`check` say which value would fit.
    """

    key: str
    value: float
    memory: float = 0.0
    seconds: float = 0.0
    parallel: int = 1
    phase: str = ""
    inverse: bool = False
    unit: str = ""
    alternative: str = ""
    hint: str = ""

    @property
    def wall_s(self):
        return self.seconds / max(1, self.parallel)


@dataclass(frozen=True)
class Estimate:
    """What :func:`check` found: peak memory, bytes, and wall time, s, with the parts."""

    memory_bytes: float
    wall_s: float
    workers: int
    parts: tuple


def program(scenario, key="[sensors] step_s", passes=1, phase=""):
    """``passes`` covariance passes of the scenario's program."""
    n = program_steps(scenario)
    return Part(key, scenario.sensors.step_s, memory=float(n) * BYTES_PER_STEP,
                seconds=passes * n * SECONDS_PER_STEP, phase=phase, inverse=True, unit="s",
                alternative="the program's duration")


def montecarlo(scenario, seeds, jobs=1, chunk_size=None, estimators=None,
               key="[montecarlo] seeds", phase="", runs=1):
    """``runs`` Monte Carlo runs of ``seeds`` seeds (memory of one at a time): the
    parts of the running chunks (memory) and of the seeds (results kept, time)."""
    if not seeds:
        return ()
    chunk = chunk_size or scenario.montecarlo.chunk_size
    b = estimate(scenario, seeds, chunk, jobs)
    est = estimators or scenario.montecarlo.estimators
    costs = {e.name: e.seconds_per_seed_step for e in _estimators.BY_NAME.values()}
    per = sum(costs.get(e, max(costs.values())) for e in est)
    return (Part("[montecarlo] chunk_size", min(seeds, chunk), memory=b.memory_chunks,
                 phase=phase),
            Part(key, seeds, memory=b.memory_seeds, seconds=runs * float(seeds) * b.steps * per,
                 parallel=b.workers, phase=phase))



def _up(x):
    """``x`` rounded up to two significant digits."""
    if x <= 0 or not math.isfinite(x):
        return x
    p = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / p) * p


def _down(x):
    """``x`` rounded down to two significant digits."""
    if x <= 0 or not math.isfinite(x):
        return x
    p = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.floor(x / p) * p


def _fitting(part, share):
    """The value of ``part``'s key at which it costs ``share`` (< 1) of its cost now."""
    if share <= 0:
        return None
    if part.inverse:
        return _up(part.value / share)
    v = part.value * share
    return max(1, math.floor(v)) if float(part.value).is_integer() else _down(v)


def _advice(part, share):
    if part.hint:
        return f"; what fits: {part.hint}"
    fit = _fitting(part, share)
    if fit is None or (not part.inverse and fit >= part.value):
        return ""
    unit = f" {part.unit}" if part.unit else ""
    alt = f" (or a shorter {part.alternative})" if part.alternative else ""
    text = str(fit) if isinstance(fit, int) else f"{fit:g}"
    return f"; what fits: {part.key} {'>=' if part.inverse else '<='} {text}{unit}{alt}"


def check(scenario, parts, what="this command"):
    """Refuse, before any work, what does not fit the memory and time budgets.

    Parameters
    ----------
    scenario : Scenario
        Names the file in the message.
    parts : iterable of Part (None and nested sequences allowed)
    what : str
        The command or function, for the message.

    Returns
    -------
    Estimate

    Raises
    ------
    BudgetError
        Naming the key of the largest part, the limit, its environment variable and the
        value of the key that fits.
    """
    flat = []

    def add(p):
        if p is None:
            return
        if isinstance(p, Part):
            flat.append(p)
        else:
            for q in p:
                add(q)
    add(parts)
    lim = limits()
    src = scenario.source or "<scenario>"
    phases = {}
    for p in flat:
        phases.setdefault(p.phase, []).append(p)
    mem, worst = 0.0, []
    for group in phases.values():
        total = sum(p.memory for p in group)
        if total > mem:
            mem, worst = total, group
    if mem > lim.max_memory_bytes:
        top = max(worst, key=lambda p: p.memory)
        rest = mem - top.memory
        share = (lim.max_memory_bytes - rest) / top.memory
        raise BudgetError(
            f"{src}: {top.key}: {what} would need about {mem / 2**30:.3g} GiB, above the "
            f"limit of {lim.max_memory_bytes / 2**30:.3g} GiB (raise it with "
            f"MCSTUDY_MAX_MEMORY_GB){_advice(top, share)}")
    wall = sum(p.wall_s for p in flat)
    max_s = lim.max_hours * 3600.0
    if wall > max_s:
        top = max(flat, key=lambda p: p.wall_s)
        share = (max_s - (wall - top.wall_s)) / top.wall_s
        raise BudgetError(
            f"{src}: {top.key}: {what} would take about {_duration(wall)}, above the limit "
            f"of {_duration(max_s)} (raise it with MCSTUDY_MAX_HOURS)"
            f"{_advice(top, share)}")
    found = Estimate(mem, wall, max((p.parallel for p in flat), default=1), tuple(flat))
    CHECKED.append(found)
    del CHECKED[:-8]
    return found


def _duration(seconds):
    if seconds < 120:
        return f"{seconds:.3g} s"
    if seconds < 7200:
        return f"{seconds / 60:.3g} min"
    return f"{seconds / 3600:.3g} h"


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
    parts : iterable of Part
        The command's other work (flight, records, tolerance, grid points, ...).
    seeds_key : str
        The key or flag that sets ``seeds``.

    Returns
    -------
    Budget

    Raises
    ------
    BudgetError
        A :class:`ScenarioError` (exit status 2).
    """
    lim = limits()
    b = estimate(scenario, seeds, chunk_size, jobs, passes)
    src = scenario.source or "<scenario>"
    if b.steps > lim.max_steps:
        raise BudgetError(
            f"{src}: [sensors] step_s: a program of {scenario.program.duration_s:g} s in steps "
            f"of {scenario.sensors.step_s:g} s is {b.steps:.3g} steps, above the limit of "
            f"{lim.max_steps:.3g} (raise it with MCSTUDY_MAX_STEPS)")
    if b.seed_steps > lim.max_seed_steps:
        raise BudgetError(
            f"{src}: {seeds_key}: {seeds:.6g} seeds of {b.steps} steps is "
            f"{b.seed_steps:.3g} seed-steps, above the limit of {lim.max_seed_steps:.3g} "
            "(raise it with MCSTUDY_MAX_SEED_STEPS)")
    prog = program(scenario, passes=max(1, passes))
    prog = Part(prog.key, prog.value, memory=b.memory_steps, seconds=prog.seconds,
                parallel=b.workers if passes > 1 else 1, inverse=True, unit="s",
                alternative=prog.alternative)
    check(scenario, [prog, montecarlo(scenario, seeds, jobs, chunk_size, estimators,
                                      key=seeds_key), parts], what)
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
