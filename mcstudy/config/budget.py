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
:class:`Part`, :func:`program`, :func:`montecarlo`, :func:`check`, :func:`workers` and
:class:`BudgetError` are defined in :mod:`mcstudy.config.limits` (below the scenario,
which needs the limits) and re-exported here.

Every pool, thread or process, takes its size from :func:`workers`: ``jobs`` capped at
the tasks and at the cores this process may use.

The cost coefficients below are measured on the development machine (2 cores shared
with other work, so on the slow side) and multiplied by a safety factor of about 1.5 to
2.5, stated beside each: an estimate is meant to be an upper bound of the real cost
within a factor of about 3, enough to refuse what could never finish or fit, not a
forecast. Measured with ``resource.getrusage`` (peak RSS) and ``time.perf_counter``; see
``docs/guide/input-ranges.md`` for the figures.
"""

from mcstudy.config.limits import (  # noqa: F401 (re-exported)
    BYTES_PER_STEP,
    CHECKED,
    SECONDS_PER_STEP,
    BudgetError,
    Estimate,
    Part,
    _up,
    check,
    forget,
    montecarlo,
    program,
    program_steps,
    workers,
)
from mcstudy.config.scenario import FlightConfig

# --- cost coefficients (one core), measured x safety factor ---------------------------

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


