"""Monte Carlo engine: random truths, every estimator on the same measurements, and
consistency statistics accumulated over seeds.

Work is split into chunks of seed indices. A chunk draws each seed's parameters and
noise from its own stream (:mod:`mcstudy.rng`), simulates the truth for the whole chunk,
runs each estimator, and returns per-seed errors, sigmas and NEES on the time grid. The
parent folds chunks in seed order, one seed at a time, into running sums, so the
statistics are bit-identical for any number of workers and any chunk size, and full
time histories are never kept.

Locally the chunks run on a thread pool: the compiled kernels release the GIL, so the
workers start at once and share one copy of the compiled code and of the seed-independent
setup; at most a few chunks are in flight ahead of the fold, so memory stays flat in the
number of seeds.
"""

import dataclasses
import json
import threading
import time
from dataclasses import dataclass, field, replace
from itertools import chain

import numpy as np

from mcstudy import __version__
from mcstudy.config.budget import workers
from mcstudy.config.estimators import estimator
from mcstudy.config.scenario import MonteCarloConfig
from mcstudy.estimation.consistency import (
    anees_band,
    band_false_alarm,
    equivalence,
    inflation_interval,
    joint_verdict,
    power_dict,
    rms_ratio_interval,
    verdict,
)
from mcstudy.estimation.gate import ALPHA, gate
from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.estimators import grid_steps
from mcstudy.estimation.fastnees import nees_and_groups
from mcstudy.estimation.registry import Batch, runner
from mcstudy.io.checkpoint import (  # noqa: F401 (re-exported)
    CheckpointMismatch,
    Unproven,
    load_arrays,
    note_on_stderr,
    save_arrays,
)
from mcstudy.io.checkpoint import open_checkpoint as _open_checkpoint
from mcstudy.model.errormodel import LAYOUT
from mcstudy.studies.chunks import (  # noqa: F401 (re-exported)
    ChunkResult,
    chunk_file,
    proven_chunks,
    chunk_identity,
    load_chunk,
    save_chunk,
)
from mcstudy.sim.processes import draw_truth_errors, scenario_processes
from mcstudy.sim.rng import draw_batch
from mcstudy.sim.truth import simulate_linear, simulate_nonlinear, truth_inputs

#: a seed diverged when its final NEES exceeds the chi-square quantile of this
#: probability for 23 degrees of freedom (a false alarm rate of 1e-12 per seed when the
#: estimator is consistent), or when its estimate is non-finite or did not converge
DIVERGENCE_PROBABILITY = 1.0 - 1e-12
GROUP_SLICES = tuple(LAYOUT.group_slices[g] for g in LAYOUT.groups)
GROUP_DOFS = tuple(s.stop - s.start for s in GROUP_SLICES)




@dataclass(frozen=True)
class _Setup:
    model: object
    inputs: object
    steps: np.ndarray
    #: estimator name -> its runner's ``prepare(model, steps)``, for each one run so far
    prepared: dict = field(default_factory=dict)


_SETUPS = {}
_SETUP_LOCK = threading.Lock()


def _setup(scenario, config):
    """Seed-independent preparation, cached per process (workers reuse it across chunks):
    the model, the inputs, the grid and each of ``config.estimators``' ``prepare``."""
    key = (scenario.hash, config.grid_every_s)
    # (the hash covers the calibration scheme: closed-loop setups are cached apart)
    with _SETUP_LOCK:                 # worker threads share it
        if key not in _SETUPS:
            model = normalized_model(scenario.site, scenario.sensors, scenario.prior,
                                     scenario.program)
            n = model.phi_dyn.shape[0]
            steps = grid_steps(n, round(config.grid_every_s / scenario.sensors.step_s))
            inputs = truth_inputs(scenario.site, scenario.program, scenario.sensors.step_s)
            _SETUPS.clear()
            _SETUPS[key] = _Setup(model, inputs, steps)
        st = _SETUPS[key]
        for name in config.estimators:
            if name not in st.prepared:
                st.prepared[name] = runner(name).prepare(st.model, st.steps)
        return st


_AUGMENTED = {}


def _augmented(scenario, st):
    """The scenario's augmented filter (cached per process), or None."""
    if not (scenario.filter.consider or scenario.filter.estimate):
        return None                      # (the filter ignores every process: not imported)
    key = (scenario.hash, tuple(st.steps))
    if key in _AUGMENTED:                # (thread-safe: the value is returned, not looked up)
        return _AUGMENTED[key]
    from mcstudy.estimation.augmented import prepare_augmented
    value = prepare_augmented(scenario, st.model, st.steps)
    _AUGMENTED.clear()
    _AUGMENTED[key] = value
    return value


def run_chunk(scenario, config, indices):
    """Simulate and estimate the seeds ``indices``; see :class:`ChunkResult`."""
    st = _setup(scenario, config)
    m = st.model
    n = m.phi_dyn.shape[0]
    params, noise = draw_batch(m.prior_sd, scenario.truth.noise_sd_m_per_s2(scenario.sensors), n,
                               config.master_seed, indices)
    accel_err, gyro_err = draw_truth_errors(scenario_processes(scenario), config.master_seed,
                                            indices)             # [truth] processes, if any
    gains = scenario.calibration.gains(scenario.site)
    if config.truth == "nonlinear":
        rec = simulate_nonlinear(st.inputs, params, noise, record_steps=st.steps,
                                 loop_gains=gains, accel_err=accel_err, gyro_err=gyro_err)
    else:
        rec = simulate_linear(m.disc, params, noise, record_steps=st.steps, loop_gains=gains,
                              gravity=scenario.site.gravity_m_per_s2, accel_err=accel_err,
                              gyro_err=gyro_err)
    x_true = rec.all_states() / m.prior_sd                      # (S, G, 23)
    out = {}
    aug = _augmented(scenario, st)       # [filter] consider/estimate: None when absent
    for name in config.estimators:
        run = runner(name)
        batch = Batch(m, st.inputs, st.steps, st.prepared[name], config.max_iterations)
        est = (run.run(batch, rec.z, rec.u) if aug is None else
               run.run_augmented(batch, aug, rec.z))
        err = est.x - x_true
        cov = np.broadcast_to(est.cov, err.shape + (LAYOUT.n,))
        sd = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
        finite = np.all(np.isfinite(err), axis=(1, 2)) & np.all(np.isfinite(sd), axis=(1, 2))
        e_nees, e_group = nees_and_groups(err, est.cov, GROUP_SLICES)
        out[name] = {
            "err": err, "sd": sd, "nees": e_nees, "group_nees": e_group,
            "estimate_final": est.x[:, -1] * m.prior_sd, "iterations": est.iterations,
            "converged": est.converged, "finite": finite,
        }
    return ChunkResult(np.asarray(indices), rec.all_states()[:, -1], out)


@dataclass
class _Accumulator:
    """Running sums over seeds on the time grid (folded one seed at a time)."""

    shape: tuple
    n: int = 0
    sum_err: np.ndarray = None
    sum_err2: np.ndarray = None
    sum_sd: np.ndarray = None
    sum_z2: np.ndarray = None
    sum_nees: np.ndarray = None
    sum_group: np.ndarray = None
    finals: dict = field(default_factory=lambda: {k: [] for k in (
        "nees", "group_nees", "nees_grid", "estimate_final", "iterations", "converged",
        "finite")})

    def add(self, r, i):
        g, n = self.shape
        if self.n == 0:
            self.sum_err, self.sum_err2 = np.zeros((g, n)), np.zeros((g, n))
            self.sum_sd, self.sum_z2 = np.zeros((g, n)), np.zeros((g, n))
            self.sum_nees, self.sum_group = np.zeros(g), np.zeros((g, len(GROUP_SLICES)))
        e, s = r["err"][i], r["sd"][i]
        self.sum_err += e
        self.sum_err2 += e * e
        self.sum_sd += s
        self.sum_z2 += (e / s) ** 2
        self.sum_nees += r["nees"][i]
        self.sum_group += r["group_nees"][i]
        f = self.finals
        f["nees"].append(r["nees"][i, -1])
        # copies: a view would keep its chunk's arrays alive (memory growing with seeds)
        f["group_nees"].append(r["group_nees"][i, -1].copy())
        f["nees_grid"].append(r["nees"][i].astype(np.float32))
        f["estimate_final"].append(r["estimate_final"][i].copy())
        f["iterations"].append(r["iterations"][i])
        f["converged"].append(r["converged"][i])
        f["finite"].append(r["finite"][i])
        self.n += 1


@dataclass(frozen=True)
class EstimatorSummary:
    """Statistics of one estimator over all seeds (SI unless normalized by sigma).

    Grid arrays have shape (G, 23) or (G,); per-seed arrays have the seed axis first.
    """

    name: str
    mean_error: np.ndarray
    rms_error: np.ndarray
    mean_sd: np.ndarray
    rms_over_sd: np.ndarray
    anees: np.ndarray
    group_anees: np.ndarray
    nees_final: np.ndarray
    group_nees_final: np.ndarray
    nees_grid: np.ndarray
    estimate_final: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    finite: np.ndarray

    @property
    def n_seeds(self):
        return len(self.nees_final)

    @property
    def anees_final(self):
        return float(self.anees[-1])

    def band(self, dof=LAYOUT.n):
        return anees_band(self.n_seeds, dof)

    @property
    def consistent(self):
        return verdict(self.anees_final, self.band())

    @property
    def nees_limit(self):
        """NEES beyond which a seed counts as diverged (see DIVERGENCE_PROBABILITY)."""
        from mcstudy.estimation.consistency import chi2_ppf
        return float(chi2_ppf(DIVERGENCE_PROBABILITY, LAYOUT.n))

    @property
    def divergence(self):
        """Counts of diverged seeds by cause (a seed may have several)."""
        beyond = ~(self.nees_final <= self.nees_limit)
        return {"non_finite": int(np.sum(~self.finite)),
                "not_converged": int(np.sum(~self.converged)),
                "nees_beyond_limit": int(np.sum(beyond)), "nees_limit": self.nees_limit,
                "seeds": [int(i) for i in np.flatnonzero(
                    ~self.finite | ~self.converged | beyond)][:50]}

    @property
    def diverged(self):
        """Seeds whose estimate is non-finite, did not converge, or whose final NEES is
        beyond :attr:`nees_limit`."""
        return int(np.sum(~self.finite | ~self.converged | ~(self.nees_final <= self.nees_limit)))


@dataclass(frozen=True)
class MonteCarloResult:
    """A Monte Carlo run: settings, provenance and per-estimator statistics."""

    scenario: str
    scenario_hash: str
    version: str
    config: MonteCarloConfig
    times_s: np.ndarray
    true_final: np.ndarray
    estimators: dict
    wall_time_s: float
    scheme: str = "open-loop"
    #: the same run's first ``keep_prefix`` seeds (``run_montecarlo(keep_prefix=...)``),
    #: bit for bit the result of a run of that many seeds; None unless asked for
    prefix: "MonteCarloResult" = None


class MonteCarloIncomplete(RuntimeError):
    """Some chunks failed; the others are saved. ``failures``: (seed indices, reason)."""

    def __init__(self, failures, saved):
        self.failures, self.saved = failures, saved
        first = failures[0]
        super().__init__(f"{len(failures)} chunk(s) failed, first seeds "
                         f"{first[0][0]}-{first[0][-1]}: {first[1]}")


@dataclass(frozen=True)
class ChunkFailure:
    indices: np.ndarray
    reason: str


def _guarded_chunk(scenario, config, indices):
    """:func:`run_chunk` that returns a :class:`ChunkFailure` instead of raising, so one
    failing chunk does not stop the others."""
    try:
        return run_chunk(scenario, config, indices)
    except Exception as e:                       # noqa: BLE001 - reported per chunk
        return ChunkFailure(np.asarray(indices), f"{type(e).__name__}: {e}")


#: most chunks whose seeds one call of the estimators takes together (the local
#: backend, with an estimator whose batched kernel's seeds are the lanes of its inner
#: loops, :attr:`mcstudy.config.estimators.Estimator.lanes`: the iterated one): more
#: lanes run a seed in less time. Each seed's numbers do not
#: depend on the seeds beside it (the identity tests across chunk sizes), so the results
#: are the same bits.
GROUP_CHUNKS = 2


def _chunk_groups(todo, config, backend, workers):
    """``todo``'s chunks in consecutive groups run by one call each: groups of up to
    :data:`GROUP_CHUNKS` chunks for the local backend with an estimator that runs seeds
    as lanes (the iterated one), as long as every worker still gets two groups; single
    chunks otherwise."""
    size = 1
    if backend == "local" and any(estimator(n).lanes for n in config.estimators):
        size = max(1, min(GROUP_CHUNKS, len(todo) // (2 * max(1, workers))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


def _guarded_group(scenario, config, group):
    """The :class:`ChunkResult` or :class:`ChunkFailure` of each chunk of ``group``, in
    order, from one :func:`run_chunk` of all their seeds; when that fails, each chunk
    alone (so that only a failing chunk fails)."""
    if len(group) == 1:
        return [_guarded_chunk(scenario, config, group[0])]
    try:
        whole = run_chunk(scenario, config, np.concatenate(group))
    except Exception:                            # noqa: BLE001 - isolated below
        return [_guarded_chunk(scenario, config, idx) for idx in group]
    out, a = [], 0
    for idx in group:
        b = a + len(idx)
        out.append(ChunkResult(whole.indices[a:b], whole.true_final[a:b].copy(), {
            name: {k: v[a:b].copy() for k, v in d.items()}
            for name, d in whole.per_estimator.items()}))
        a = b
    return out


def _manifest(scenario, config):
    return {"scenario": scenario.name, "scenario_hash": scenario.hash, "version": __version__,
            "config": json.loads(json.dumps(dataclasses.asdict(config)))}


def open_checkpoint(folder, scenario, config):
    """Create a checkpoint folder, or check that an existing one is for the same run
    (:func:`mcstudy.io.checkpoint.open_checkpoint` with this run's manifest).

    Raises
    ------
    CheckpointMismatch
        When the folder holds chunks of another scenario, settings or package version.
    """
    return _open_checkpoint(folder, _manifest(scenario, config))


def chunks(n_seeds, chunk_size):
    """Consecutive seed-index ranges of at most ``chunk_size``."""
    return [np.arange(a, min(a + chunk_size, n_seeds)) for a in range(0, n_seeds, chunk_size)]


def run_montecarlo(scenario, config, jobs=1, progress=None, checkpoint=None,
                   backend="local", scheduler=None, keep_prefix=None, note=None):
    """Run a Monte Carlo study.

    Parameters
    ----------
    scenario : mcstudy.scenario.Scenario
    config : MonteCarloConfig
    jobs : int
        Worker threads for the local backend (capped at the number of chunks and cores;
        ``"loky"``: worker processes); results do not depend on it.
    progress : callable or None
        Called with the number of seeds finished after each chunk.
    checkpoint : path or None
        Folder where each finished chunk is saved atomically as it completes; chunks
        already there (from an interrupted run of the same scenario and settings) are
        loaded instead of recomputed when they prove what they hold (their seeds, the
        scenario hash, the settings, the random streams and a checksum of their arrays:
        :func:`chunk_identity`); any other is recomputed, with a note. See
        :func:`open_checkpoint`.
    backend : {"local", "loky", "dask"}
        ``"local"`` runs the chunks on threads of this process, ``"loky"`` on joblib's
        worker processes (the engine before issue 17, kept for benchmarks); ``"dask"`` runs the chunks on the Dask cluster at ``scheduler`` through joblib's
        dask backend; results are bit-identical to the local backend.
    scheduler : str
        Address of the Dask scheduler (``tcp://HOST:PORT``) for ``backend="dask"``.
    keep_prefix : int, optional
        Also keep the result of the first ``keep_prefix`` seeds (``result.prefix``, the
        result of a run of ``keep_prefix`` seeds bit for bit: seeds are folded in order).
    note : callable, optional
        Called with one line naming a saved chunk that is recomputed and why (default:
        ``mcstudy: note: ...`` on stderr).

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    MonteCarloIncomplete
        When chunks failed: every other chunk is computed (and saved, with a checkpoint),
        and a rerun computes only the missing ones.
    CheckpointMismatch
    """
    t0 = time.perf_counter()
    st = _setup(scenario, config)
    accs = {name: _Accumulator((len(st.steps), LAYOUT.n)) for name in config.estimators}
    true_final = []
    work = chunks(config.seeds, config.chunk_size)
    folder = open_checkpoint(checkpoint, scenario, config) if checkpoint else None
    note = note or note_on_stderr
    ids = [chunk_identity(scenario, config, idx) for idx in work] if folder else None
    done = proven_chunks(folder, work, ids, note) if folder else set()
    todo = [idx for i, idx in enumerate(work) if i not in done]
    failures = []
    prefix = None
    with _executor(backend, scheduler, jobs, len(todo)) as parallel:
        groups = _chunk_groups(todo, config, backend, _workers(jobs, len(todo)))
        computed = chain.from_iterable(
            parallel(_guarded_group, ((scenario, config, g) for g in groups)) if parallel
            else (_guarded_group(scenario, config, g) for g in groups))
        for i, idx in enumerate(work):
            fresh = i not in done
            if fresh:
                chunk = next(computed)
            else:
                try:
                    chunk = load_chunk(chunk_file(folder, idx), ids[i], config.estimators)
                except Unproven as e:    # changed since it was checked: computed here
                    note(f"{chunk_file(folder, idx)}: {e}; recomputing it")
                    chunk, fresh = _guarded_group(scenario, config, [idx])[0], True
            if isinstance(chunk, ChunkFailure):
                failures.append((chunk.indices.tolist(), chunk.reason))
                continue
            if folder and fresh:
                save_chunk(chunk_file(folder, idx), chunk, ids[i])
            if not failures:
                for j in range(len(chunk.indices)):
                    for name, acc in accs.items():
                        acc.add(chunk.per_estimator[name], j)
                    true_final.append(chunk.true_final[j].copy())
                    if len(true_final) == keep_prefix and keep_prefix < config.seeds:
                        prefix = _result(scenario, replace(config, seeds=keep_prefix), st,
                                         accs, true_final, time.perf_counter() - t0)
            if progress is not None:
                progress(len(chunk.indices))
    if failures:
        raise MonteCarloIncomplete(failures, len(work) - len(failures))
    return replace(_result(scenario, config, st, accs, true_final, time.perf_counter() - t0),
                   prefix=prefix)


def _result(scenario, config, st, accs, true_final, wall_time_s):
    """The :class:`MonteCarloResult` of the seeds folded into ``accs`` so far."""
    sd = st.model.prior_sd
    summaries = {}
    for name, a in accs.items():
        n, f = a.n, a.finals
        summaries[name] = EstimatorSummary(
            name=name, mean_error=a.sum_err / n * sd, rms_error=np.sqrt(a.sum_err2 / n) * sd,
            mean_sd=a.sum_sd / n * sd, rms_over_sd=np.sqrt(a.sum_z2 / n),
            anees=a.sum_nees / n, group_anees=a.sum_group / n,
            nees_final=np.array(f["nees"]), group_nees_final=np.array(f["group_nees"]),
            nees_grid=np.array(f["nees_grid"]), estimate_final=np.array(f["estimate_final"]),
            iterations=np.array(f["iterations"]), converged=np.array(f["converged"]),
            finite=np.array(f["finite"]))
    times = st.model.disc.times_s[st.steps]
    return MonteCarloResult(scenario.name, scenario.hash, __version__, config, times,
                            np.array(true_final), summaries, wall_time_s,
                            scenario.calibration.scheme)


def _workers(jobs, n_chunks):
    """Threads worth starting: at most ``jobs``, the chunks and the cores
    (:func:`mcstudy.config.budget.workers`)."""
    return workers(jobs, max(1, n_chunks))


def _in_order(pool, fn, args, window):
    """Results of ``fn(*a)`` for ``a`` in ``args``, in order, with at most ``window``
    chunks in flight (so finished chunks never pile up: memory stays flat in seeds)."""
    from collections import deque
    args = iter(args)
    pending = deque(pool.submit(fn, *a) for _, a in zip(range(window), args))
    while pending:
        result = pending.popleft().result()
        nxt = next(args, None)
        if nxt is not None:
            pending.append(pool.submit(fn, *nxt))
        yield result


class _executor:
    """Context manager yielding a function ``map(fn, args)`` whose results come in order
    (or None for in-process work).

    ``local``: a thread pool; the compiled kernels release the GIL (``nogil=True``), so
    threads run them in parallel with no worker start-up and one copy of the compiled
    code. ``loky``: joblib's worker processes (the engine before issue 17; kept for the
    side-by-side benchmark). ``dask``: a Dask cluster through joblib's dask backend.
    """

    def __init__(self, backend, scheduler, jobs, n_chunks=None):
        self.backend, self.scheduler, self.jobs = backend, scheduler, jobs
        self.n_chunks = n_chunks if n_chunks is not None else jobs
        self.client = None
        self.cfg = None
        self.pool = None
        self.blas = None

    def __enter__(self):
        if self.backend in ("dask", "loky"):
            from joblib import Parallel, delayed, parallel_config
        if self.backend == "dask":
            from distributed import Client
            self.client = Client(self.scheduler)
            self.cfg = parallel_config(backend="dask")
            self.cfg.__enter__()
            par = Parallel(n_jobs=-1, return_as="generator")
            return lambda fn, args: par(delayed(fn)(*a) for a in args)
        if self.backend == "loky":
            if _workers(self.jobs, self.n_chunks) <= 1:
                return None
            par = Parallel(n_jobs=_workers(self.jobs, self.n_chunks), return_as="generator")
            return lambda fn, args: par(delayed(fn)(*a) for a in args)
        # the parallelism is ours: BLAS threads on 3 x 3 and 23 x 23 products only contend
        # with the workers (results do not depend on them)
        from threadpoolctl import threadpool_limits
        self.blas = threadpool_limits(limits=1, user_api="blas")
        workers = _workers(self.jobs, self.n_chunks)
        if workers <= 1:
            return None
        from concurrent.futures import ThreadPoolExecutor
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mcstudy")
        return lambda fn, args: _in_order(self.pool, fn, args, 2 * workers)

    def __exit__(self, *exc):
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
        if self.blas is not None:
            self.blas.restore_original_limits()
        if self.cfg is not None:
            self.cfg.__exit__(*exc)
        if self.client is not None:
            self.client.close()
        return False


def summary_dict(result, flight=None):
    """The part of the ``mcstudy run`` document that the result alone gives (errors and
    sds in scenario-file units).

    The document itself (``summary.json`` and ``run --json``) is
    :meth:`mcstudy.studies.results.MonteCarloStudy.to_dict`: this, and ``mismatch`` when
    the scenario's truth differs from the filter's model.

    ``flight``, when given, maps estimator names to their end-to-end flight figures,
    added to each estimator as ``"flight"``.
    """
    to_user = LAYOUT.to_si
    cfg = result.config
    doc = {"scenario": result.scenario, "seeds": cfg.seeds, "master_seed": cfg.master_seed,
           "truth": cfg.truth, "estimators": {}, "scheme": result.scheme,
           "scenario_hash": result.scenario_hash,
           "version": result.version, "wall_time_s": result.wall_time_s,
           "final_time_s": float(result.times_s[-1])}
    for name, s in result.estimators.items():
        lo, hi = rms_ratio_interval(s.rms_over_sd[-1], s.n_seeds)
        params = []
        for i, label in enumerate(LAYOUT.labels):
            params.append({
                "label": label, "unit": LAYOUT.units[i],
                "mean_error": float(s.mean_error[-1, i] / to_user[i]),
                "rms_error": float(s.rms_error[-1, i] / to_user[i]),
                "mean_sd": float(s.mean_sd[-1, i] / to_user[i]),
                "rms_over_sd": float(s.rms_over_sd[-1, i]),
                "rms_over_sd_ci": [float(lo[i]), float(hi[i])],
            })
        groups = {}
        for j, g in enumerate(LAYOUT.groups):
            sl = LAYOUT.group_slices[g]
            band = s.band(sl.stop - sl.start)
            groups[g] = {"anees": float(s.group_anees[-1, j]), "anees_band": list(band),
                         "consistent": verdict(s.group_anees[-1, j], band),
                         **effect_fields(float(s.group_anees[-1, j]), s.n_seeds,
                                         sl.stop - sl.start)}
        doc["estimators"][name] = {
            "anees": s.anees_final, "anees_band": list(s.band()), "consistent": s.consistent,
            "parameters": params, "groups": groups, "diverged": s.diverged,
            "divergence": s.divergence,
            "mean_iterations": float(np.mean(s.iterations)),
            "expected_consistent": name in cfg.expected(),
            **effect_fields(s.anees_final, s.n_seeds, LAYOUT.n),
            "joint": joint_verdict(s.anees_final, s.group_anees[-1], s.n_seeds, LAYOUT.n,
                                   GROUP_DOFS),
            "gate": gate_summary(s).to_dict(),
        }
        if flight is not None:
            doc["estimators"][name]["flight"] = flight[name]
    return doc


def effect_fields(anees, n_seeds, dof):
    """The statistical fields of one ANEES verdict in the JSON documents (added beside
    ``anees``, ``anees_band`` and ``consistent``).

    ``dof``; ``false_alarm`` of the 95 % band (0.05, exact for Gaussian errors);
    ``power`` against a NEES inflation of 0.9 and 1.1 (exact, see
    :func:`mcstudy.estimation.consistency.band_power`); the effect size ``inflation``
    (ANEES / dof) with its 95 % interval ``inflation_ci``; and the equivalence verdict
    ``equivalent`` (TOST at 5 % against the margin [0.9025, 1.1025]: sigmas right within
    5 %) with its details in ``equivalence``.
    """
    eq = equivalence(anees, n_seeds, dof)
    return {"dof": int(dof), "false_alarm": band_false_alarm(), "power": power_dict(n_seeds, dof),
            "inflation": float(anees) / dof,
            "inflation_ci": list(inflation_interval(anees, n_seeds, dof)),
            "equivalent": eq["equivalent"], "equivalence": eq}


#: the statistical fields a confirmation (sweep point, design, scheme comparison) copies
#: from an estimator's document beside ``anees``, ``anees_band`` and ``consistent``
VERDICT_KEYS = ("false_alarm", "power", "inflation", "inflation_ci", "equivalent")


def verdict_fields(e):
    """``{k: e[k] for k in VERDICT_KEYS}`` of an estimator document of :func:`summary_dict`:
    the band's false-alarm rate (0.05), its power against NEES inflation 0.9 and 1.1, the
    inflation factor with its 95 % interval and the equivalence verdict."""
    return {k: e[k] for k in VERDICT_KEYS}


def gate_summary(summary, alpha=ALPHA):
    """The CI gate (:func:`mcstudy.estimation.gate.gate`) of one estimator's summary:
    overall and group NEES averaged over seeds and the whole time grid, and divergence."""
    return gate(summary.anees, summary.group_anees, summary.n_seeds, LAYOUT.n, GROUP_DOFS,
                LAYOUT.groups, diverged=summary.diverged, alpha=alpha)
