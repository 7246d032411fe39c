"""Monte Carlo engine: random truths, every estimator on the same measurements, and
consistency statistics accumulated over seeds.

Work is split into chunks of seed indices. A chunk draws each seed's parameters and
noise from its own stream (:mod:`mcstudy.rng`), simulates the truth for the whole chunk,
runs each estimator, and returns per-seed errors, sigmas and NEES on the time grid. The
parent folds chunks in seed order, one seed at a time, into running sums, so the
statistics are bit-identical for any number of workers and any chunk size, and full
time histories are never kept.
"""

import time
from dataclasses import dataclass, field

import numpy as np
from joblib import Parallel, delayed

from . import __version__
from .consistency import anees_band, group_nees, nees, rms_ratio_interval, verdict
from .covariance import normalized_model
from .errormodel import LAYOUT
from .estimators import ESTIMATORS, grid_steps, prepare_linear, run_iterated, run_linear
from .rng import draw_batch
from .truth import simulate_linear, simulate_nonlinear, truth_inputs

TRUTHS = ("nonlinear", "linear")
GROUP_SLICES = tuple(LAYOUT.group_slices[g] for g in LAYOUT.groups)


@dataclass(frozen=True)
class MonteCarloConfig:
    """Settings of a Monte Carlo run (the ``[montecarlo]`` section of a scenario).

    Attributes
    ----------
    seeds : int
        Number of seeds (indices 0..seeds-1).
    master_seed : int
    estimators : tuple of str
        Names from :data:`mcstudy.estimators.ESTIMATORS`.
    truth : str
        ``"nonlinear"`` (the real platform) or ``"linear"`` (the filter model itself).
    grid_every_s : float
        Interval of the time grid of the statistics, s (the final time is always on it).
    chunk_size : int
        Seeds per unit of work.
    expect_consistent : tuple of str or None
        Estimators ``mcstudy check`` requires to be consistent; None: the estimator whose
        model matches the truth (``iterated`` for the nonlinear truth, ``linear`` for the
        linear one), among those run.
    max_iterations : int
        Iteration limit of the ``iterated`` estimator.
    """

    seeds: int = 200
    master_seed: int = 20091
    estimators: tuple = ("linear", "iterated")
    truth: str = "nonlinear"
    grid_every_s: float = 60.0
    chunk_size: int = 20
    expect_consistent: tuple = None
    max_iterations: int = 8

    def expected(self):
        """Estimators expected to be consistent."""
        if self.expect_consistent is not None:
            return tuple(e for e in self.expect_consistent if e in self.estimators)
        match = "iterated" if self.truth == "nonlinear" else "linear"
        return tuple(e for e in self.estimators if e == match)


@dataclass(frozen=True)
class _Setup:
    model: object
    inputs: object
    steps: np.ndarray
    linear: object


_SETUPS = {}


def _setup(scenario, config):
    """Seed-independent preparation, cached per process (workers reuse it across chunks)."""
    key = (scenario.hash, config.grid_every_s, "linear" in config.estimators)
    if key not in _SETUPS:
        model = normalized_model(scenario.site, scenario.sensors, scenario.prior,
                                 scenario.program)
        n = model.phi_dyn.shape[0]
        steps = grid_steps(n, round(config.grid_every_s / scenario.sensors.step_s))
        inputs = truth_inputs(scenario.site, scenario.program, scenario.sensors.step_s)
        linear = prepare_linear(model, steps) if "linear" in config.estimators else None
        _SETUPS.clear()
        _SETUPS[key] = _Setup(model, inputs, steps, linear)
    return _SETUPS[key]


@dataclass(frozen=True)
class ChunkResult:
    """Per-seed results of one chunk (normalized: divided by the prior sigma)."""

    indices: np.ndarray
    true_final: np.ndarray       # (S, 23), SI
    per_estimator: dict          # name -> dict of arrays


def run_chunk(scenario, config, indices):
    """Simulate and estimate the seeds ``indices``; see :class:`ChunkResult`."""
    st = _setup(scenario, config)
    m = st.model
    n = m.phi_dyn.shape[0]
    params, noise = draw_batch(m.prior_sd, scenario.sensors.noise_sd_m_per_s2, n,
                               config.master_seed, indices)
    if config.truth == "nonlinear":
        rec = simulate_nonlinear(st.inputs, params, noise, record_steps=st.steps)
    else:
        rec = simulate_linear(m.disc, params, noise, record_steps=st.steps)
    x_true = rec.all_states() / m.prior_sd                      # (S, G, 23)
    out = {}
    for name in config.estimators:
        if name == "linear":
            est = run_linear(st.linear, rec.z)
        else:
            est = run_iterated(st.inputs, m.prior_sd, m.r, rec.z, st.steps,
                               max_iter=config.max_iterations)
        err = est.x - x_true
        cov = np.broadcast_to(est.cov, err.shape + (LAYOUT.n,))
        sd = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
        finite = np.all(np.isfinite(err), axis=(1, 2)) & np.all(np.isfinite(sd), axis=(1, 2))
        out[name] = {
            "err": err, "sd": sd, "nees": nees(err, cov), "group_nees": group_nees(err, cov, GROUP_SLICES),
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
        "finite", "z_final")})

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
        f["group_nees"].append(r["group_nees"][i, -1])
        f["nees_grid"].append(r["nees"][i].astype(np.float32))
        f["estimate_final"].append(r["estimate_final"][i])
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
    def diverged(self):
        """Seeds whose estimate is non-finite or whose iterations did not converge."""
        return int(np.sum(~(self.finite & self.converged)))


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


def chunks(n_seeds, chunk_size):
    """Consecutive seed-index ranges of at most ``chunk_size``."""
    return [np.arange(a, min(a + chunk_size, n_seeds)) for a in range(0, n_seeds, chunk_size)]


def run_montecarlo(scenario, config, jobs=1, progress=None):
    """Run a Monte Carlo study.

    Parameters
    ----------
    scenario : mcstudy.scenario.Scenario
    config : MonteCarloConfig
    jobs : int
        Worker processes (joblib); results do not depend on it.
    progress : callable or None
        Called with the number of seeds finished after each chunk.

    Returns
    -------
    MonteCarloResult
    """
    t0 = time.perf_counter()
    st = _setup(scenario, config)
    sd = st.model.prior_sd
    accs = {name: _Accumulator((len(st.steps), LAYOUT.n)) for name in config.estimators}
    true_final = []
    work = chunks(config.seeds, config.chunk_size)
    if jobs == 1:
        results = (run_chunk(scenario, config, idx) for idx in work)
    else:
        results = Parallel(n_jobs=jobs, return_as="generator")(
            delayed(run_chunk)(scenario, config, idx) for idx in work)
    for chunk in results:
        for i in range(len(chunk.indices)):
            for name, acc in accs.items():
                acc.add(chunk.per_estimator[name], i)
            true_final.append(chunk.true_final[i])
        if progress is not None:
            progress(len(chunk.indices))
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
                            np.array(true_final), summaries, time.perf_counter() - t0)


def summary_dict(result, flight=None):
    """The ``mcstudy run --json`` object (errors and sds in scenario-file units).

    ``flight``, when given, maps estimator names to their end-to-end flight figures,
    added to each estimator as ``"flight"``.
    """
    to_user = LAYOUT.to_si
    cfg = result.config
    doc = {"scenario": result.scenario, "seeds": cfg.seeds, "master_seed": cfg.master_seed,
           "truth": cfg.truth, "estimators": {}, "scenario_hash": result.scenario_hash,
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
                         "consistent": verdict(s.group_anees[-1, j], band)}
        doc["estimators"][name] = {
            "anees": s.anees_final, "anees_band": list(s.band()), "consistent": s.consistent,
            "parameters": params, "groups": groups, "diverged": s.diverged,
            "mean_iterations": float(np.mean(s.iterations)),
            "expected_consistent": name in cfg.expected(),
        }
        if flight is not None:
            doc["estimators"][name]["flight"] = flight[name]
    return doc
