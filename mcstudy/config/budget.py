"""Budgets before work: the one check of workers, memory and time that every command and
every call of the Python API makes before it starts.

A command describes its work as :class:`Part` objects (each tied to the key, flag or
argument the user gave: ``[montecarlo] seeds``, ``--records``, ``[flight] step_s``) with
the helpers below (:func:`program`, :func:`montecarlo`, :func:`flight`,
:func:`validation`, :func:`records`, :func:`tolerance`, :func:`points`), and hands them
to :func:`check`. The check refuses (:class:`BudgetError`, a
:class:`~mcstudy.config.scenario.ScenarioError`: exit status 2 on the command line, the
same exception from the API) when the estimated peak memory or wall time is above the
limits of :func:`mcstudy.config.limits.limits`, naming the key that drives it, the limit,
the environment variable that raises it and the largest (or smallest) value of the key
that fits. It costs microseconds: nothing is imported or computed but arithmetic.

Every pool, thread or process, takes its size from :func:`workers`: ``jobs`` capped at
the tasks and at the cores this process may use.

The cost coefficients below are measured on the development machine (2 cores shared
with other work, so on the slow side) and multiplied by a safety factor of about 1.5 to
2.5, stated beside each: an estimate is meant to be an upper bound of the real cost
within a factor of about 3, enough to refuse what could never finish or fit, not a
forecast. Measured with ``resource.getrusage`` (peak RSS) and ``time.perf_counter``; see
``docs/guide/input-ranges.md`` for the figures.
"""

import math
import numbers
from dataclasses import dataclass

from mcstudy.config import estimators as _estimators
from mcstudy.config import limits as _limits
from mcstudy.config.limits import BYTES_PER_STEP, estimate, program_steps
from mcstudy.config.scenario import FlightConfig, ScenarioError

# --- cost coefficients (one core), measured x safety factor ---------------------------

#: s per program step of one covariance pass (measured 10 us on the paper's program; x2)
SECONDS_PER_STEP = 20e-6
# s per seed and program step of a Monte Carlo: each estimator's
# ``seconds_per_seed_step`` (mcstudy.config.estimators.REGISTRY)
#: bytes per step of the flight error model (27 x 27 transitions at two Gauss nodes,
#: their Magnus exponents and expm's work arrays; measured 31-36 kB peak RSS per step at
#: 3,600 to 28,800 steps; x1.25)
FLIGHT_BYTES_PER_STEP = 45_000
#: s per step of the flight error model (measured 0.9-2.0 ms; x1.5)
FLIGHT_SECONDS_PER_STEP = 3e-3
#: flight models one flight analysis computes
FLIGHT_MODELS = 1
#: right-hand-side evaluations of the nonlinear flight check per heading period of the
#: snake (DOP853 at rtol 1e-11: measured 340-390 per period at periods of 10 to 900 s;
#: x1.3), and per flight besides
NAV_EVALUATIONS_PER_PERIOD = 500.0
NAV_EVALUATIONS_FIXED = 2_000.0
#: s per evaluation (measured 0.55-0.87 ms; x1.5)
NAV_SECONDS_PER_EVALUATION = 1.3e-3
#: the integrator of the nonlinear flight check stops (as a numerical failure) beyond
#: this many evaluations per second of flight plus :data:`NAV_MIN_EVALUATIONS`
#: (:func:`mcstudy.sim.navigation.simulate_navigation`)
NAV_MAX_EVALUATIONS_PER_S = 200.0
NAV_MIN_EVALUATIONS = 10000
#: bytes per row of a simulated record (the fine noise, truth inputs, the states kept and
#: the values; measured 1,055 B per row of peak RSS at 54,000 and 216,000 rows; x1.4)
RECORD_BYTES_PER_ROW = 1_500
#: s per row of simulating a record and writing it as CSV (measured 20-25 us; x1.3)
RECORD_SECONDS_PER_ROW = 30e-6
#: bytes of memory per byte of a record file read, CSV and Parquet (measured: 7.5 B per
#: byte of CSV between records of 54,000 and 216,000 rows, and the same rows as Parquet in
#: half the bytes; x1.6), and s per byte (measured 1 us per byte of CSV; x1.5)
RECORD_FILE_BYTES_PER_BYTE = {"csv": 12.0, "parquet": 25.0}
RECORD_FILE_SECONDS_PER_BYTE = {"csv": 1.5e-6, "parquet": 3e-6}
#: s per filter step of estimating a record and its residual tests (measured 80-105 us,
#: iterated and linear; x2)
ESTIMATE_SECONDS_PER_STEP = 200e-6
#: s per program step and [truth] source of the tolerance search: the ignoring filter's
#: limits only, and with the considered / estimated limits (measured 20 us and 1.2 ms on
#: the paper's program; x2)
TOLERANCE_SECONDS_PER_STEP = {"limits": 40e-6, "full": 2.5e-3}

#: Default wall-time budget, h (``MCSTUDY_MAX_HOURS``).
DEFAULT_MAX_HOURS = 24.0


class BudgetError(ScenarioError):
    """The work asked for does not fit the budget (input: exit status 2)."""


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
    n = min(int(jobs), _limits.cores())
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


def flight(scenario, cfg=None, key="[flight] step_s", models=FLIGHT_MODELS, phase="flight",
           analyses=1):
    """``analyses`` flight analyses (each of ``models`` flight models) of the scenario's
    ``[flight]`` (or ``cfg``, or the defaults)."""
    cfg = cfg or scenario.flight or FlightConfig()
    m = max(1.0, cfg.duration_s / cfg.step_s)
    return Part(key, cfg.step_s, memory=m * FLIGHT_BYTES_PER_STEP,
                seconds=analyses * models * m * FLIGHT_SECONDS_PER_STEP, phase=phase,
                inverse=True, unit="s", alternative="[flight] duration_h")


def validation(scenario, draws, key="--validate", cfg=None, phase="flight"):
    """``draws`` nonlinear flights checking the flight error model.

    Raises
    ------
    BudgetError
        When the snake turns so fast that the integrator would give up (its step
        collapses below what :data:`NAV_MAX_EVALUATIONS_PER_S` allows) after minutes:
        refused at once, naming ``[flight] heading_period_s``.
    """
    if not draws:
        return None
    cfg = cfg or scenario.flight or FlightConfig()
    evals = cfg.duration_s * NAV_EVALUATIONS_PER_PERIOD / cfg.heading_period_s \
        + NAV_EVALUATIONS_FIXED
    most = NAV_MAX_EVALUATIONS_PER_S * cfg.duration_s + NAV_MIN_EVALUATIONS
    if evals > most:
        shortest = cfg.duration_s * NAV_EVALUATIONS_PER_PERIOD / (most - NAV_EVALUATIONS_FIXED)
        sep = " = " if key.startswith("[") else " "
        raise BudgetError(
            f"{scenario.source or '<scenario>'}: [flight] heading_period_s: the nonlinear "
            f"flight check ({key}{sep}{draws}) would need about {evals:.3g} integrator steps "
            f"per flight for a period of {cfg.heading_period_s:g} s, more than its limit of "
            f"{most:.3g}; what fits: heading_period_s >= {_up(shortest):g} s, or "
            f"{key}{sep}0")
    return Part(key, draws, seconds=draws * evals * NAV_SECONDS_PER_EVALUATION, phase=phase)


def records(scenario, count, rate_hz=None, tasks=1, jobs=1, key="--records",
            rate_key="--rate-hz", phase="records"):
    """``tasks`` x ``count`` records simulated at ``rate_hz`` (default: the filter rate)
    and estimated, on :func:`workers` workers; returns the parts of the rate (memory of
    each running record) and of the count (time)."""
    if not count:
        return ()
    n = program_steps(scenario)
    rate = rate_hz or 1.0 / scenario.sensors.step_s
    rows = n * max(1.0, rate * scenario.sensors.step_s)
    w = workers(jobs, tasks * count)
    per_record = rows * RECORD_SECONDS_PER_ROW + n * ESTIMATE_SECONDS_PER_STEP
    memory = w * (rows * RECORD_BYTES_PER_ROW + 2 * n * BYTES_PER_STEP)
    if rate_hz:
        mem = Part(rate_key, rate, memory=memory, phase=phase, unit="Hz")
    else:                            # at the filter rate: the program's steps drive it
        prog = program(scenario, phase=phase)
        mem = Part(prog.key, prog.value, memory=memory, phase=phase, inverse=True, unit="s",
                   alternative=prog.alternative)
    time = Part(key, count, seconds=tasks * count * per_record, parallel=w, phase=phase)
    return mem, time


def record_file(size_bytes, suffix, key="the record file", phase="records"):
    """Reading and estimating a record file of ``size_bytes`` (``suffix`` ``.csv`` or
    ``.parquet``)."""
    kind = "parquet" if str(suffix).lower() == ".parquet" else "csv"
    return Part(key, float(size_bytes), memory=size_bytes * RECORD_FILE_BYTES_PER_BYTE[kind],
                seconds=size_bytes * RECORD_FILE_SECONDS_PER_BYTE[kind], phase=phase,
                unit="bytes")


def tolerance(scenario, sources, detail="full", confirm_seeds=0, jobs=1,
              key="--sources", seeds_key="--confirm-seeds", phase="tolerance", hint=""):
    """The tolerance search over ``sources`` [truth] sources (``detail`` ``"full"``: with
    the considered and estimated limits), its flight model and its confirming Monte
    Carlo runs."""
    n = program_steps(scenario)
    parts = [Part(key, sources, memory=float(n) * BYTES_PER_STEP * 4,
                  seconds=sources * n * TOLERANCE_SECONDS_PER_STEP[detail],
                  parallel=workers(jobs, sources) if detail == "full" else 1, phase=phase,
                  unit="sources", hint=hint),
             flight(scenario, phase=phase)]
    expected = scenario.montecarlo.expected()
    if confirm_seeds and expected and sources:
        parts.append(montecarlo(scenario, confirm_seeds, jobs, estimators=expected[:1],
                                key=seeds_key, phase=phase, runs=sources))
    return parts


def points(scenario, count, jobs=1, seeds=0, key="grid points", seeds_key="--seeds",
           phase="points", flight_too=True, extra=0):
    """``count`` evaluations of a program like the scenario's (covariance and flight
    analyses, and ``seeds`` Monte Carlo seeds each) on :func:`workers` workers: the
    parts of the program and the flight (memory of the ``w`` running evaluations, named
    by their steps) and of the count (time)."""
    if not count:
        return ()
    w = workers(jobs, count)
    n = program_steps(scenario)
    fl = flight(scenario, phase=phase) if flight_too else None
    per_s = n * SECONDS_PER_STEP + (fl.seconds if fl else 0.0)
    prog = program(scenario, phase=phase)
    parts = [Part(prog.key, prog.value, memory=w * prog.memory, phase=phase, inverse=True,
                  unit="s", alternative=prog.alternative),
             Part(key, count, seconds=(count + extra) * per_s, parallel=w, phase=phase)]
    if fl:
        parts.append(Part(fl.key, fl.value, memory=w * fl.memory, phase=phase, inverse=True,
                          unit="s", alternative=fl.alternative))
    if seeds:
        parts.append(montecarlo(scenario, seeds, jobs, key=seeds_key, phase=phase + " mc",
                                runs=count))
    return parts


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
    lim = _limits.limits()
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
