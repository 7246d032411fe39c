"""Open loop against closed loop: information, linearization residual, consistency.

In the linear model the closed loop's correction ``u_k`` is a known input (computed from
measurements already taken), so the covariance recursion of the Kalman filter, which
does not involve the inputs, is the open-loop one except for one thing: the correction
reaches the platform through the gyros, ``(E + Gamma) u``, so ``u`` joins the torque
command that multiplies Gamma and the model of each seed depends on its own
corrections. With ``E[u] = 0`` the expected covariance is the open-loop one: the schemes
are informationally equivalent to first order, and the difference measured here is
what ``Gamma u`` adds. What the loop does change is the trajectory: it holds the tilts
near the program, which shrinks the terms the linear filter neglects.
"""

import dataclasses
from dataclasses import dataclass, field, replace

import numpy as np

from mcstudy import units
from mcstudy.estimation.covariance import analyze, normalized_model
from mcstudy.model.errormodel import LAYOUT, N_DYN
from mcstudy.sim.rng import draw_batch
from mcstudy.sim.truth import simulate_nonlinear, truth_inputs
from mcstudy.studies.document import Document
from mcstudy.studies.montecarlo import run_montecarlo, summary_dict

SMALL_TILT_RAD = 1e-4  #: prior sigma of the initial tilts in the "small initial tilts" case


def with_scheme(scenario, scheme):
    """The scenario under ``scheme``, keeping its loop parameters."""
    return replace(scenario, calibration=replace(scenario.calibration, scheme=scheme))


def with_small_tilts(scenario, tilt_rad=SMALL_TILT_RAD):
    """The scenario with the initial tilts' prior sigma set to ``tilt_rad`` (azimuth kept)."""
    sd = list(scenario.prior.sd)
    sd[0] = sd[1] = tilt_rad
    return replace(scenario, prior=replace(scenario.prior, sd=tuple(sd)))


def linearization_residual(scenario, seeds=20, master_seed=1):
    """RMS over seeds and time of the noise-free truth minus the linear model's
    prediction of the measurements, m/s^2 (closed loop: the linear model driven by the
    truth's own corrections, as the filter is)."""
    m = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    n = m.phi_dyn.shape[0]
    params, _ = draw_batch(m.prior_sd, 0.0, n, master_seed, range(seeds))
    ti = truth_inputs(scenario.site, scenario.program, scenario.sensors.step_s)
    gains = scenario.calibration.gains(scenario.site)
    rec = simulate_nonlinear(ti, params, np.zeros((seeds, n, 2)), loop_gains=gains)
    disc = m.disc
    x = params.copy()
    z = np.empty((seeds, n, 2))
    gam = params[:, 3:12].reshape(seeds, 3, 3)
    for k in range(n):
        beta = x @ disc.phi_dyn[k].T
        if rec.u is not None:
            rate = rec.u[:, k] + np.einsum("sij,sj->si", gam, rec.u[:, k])
            beta += rate @ disc.b_u[k].T
        x[:, :N_DYN] = beta
        z[:, k] = x @ disc.h[k].T
    return float(np.sqrt(np.mean((rec.z - z) ** 2)))


def _anees(doc):
    from mcstudy.studies.montecarlo import verdict_fields
    return {n: {"anees": e["anees"], "anees_band": e["anees_band"],
                "consistent": e["consistent"], "diverged": e["diverged"], **verdict_fields(e)}
            for n, e in doc["estimators"].items()}


def _reusable(result, scenario, config):
    """Whether ``result`` is the run of ``config`` on ``scenario`` (the chunk size aside:
    results do not depend on it)."""
    return (result is not None and result.scenario_hash == scenario.hash
            and result.scheme == scenario.calibration.scheme
            and replace(result.config, chunk_size=config.chunk_size) == config)


def _chunk_size(seeds, jobs, default):
    """Chunks of equal size, one per worker (none idle at the end), within the default."""
    if jobs <= 1:
        return default
    return max(1, min(default * 4, -(-seeds // int(jobs))))


def compare_schemes(scenario, seeds=100, jobs=1, residual_seeds=20, open_loop=None):
    """Run both schemes on the same program, noise and seeds.

    ``open_loop``, a :class:`mcstudy.studies.montecarlo.MonteCarloResult` of the same
    scenario, settings and seeds (e.g. the first seeds of the report's Monte Carlo step,
    ``run_montecarlo(keep_prefix=seeds)``), is used instead of rerunning the open loop on
    the paper's priors; anything else is ignored. Results do not depend on it, nor on
    ``jobs``.

    Returns
    -------
    dict
        Per scheme: the 23 ratios (the ``linear`` filter's mean sigma over prior at the
        end, which for the open loop is the covariance analysis), the ``iterated``
        estimator's ratios, the linearization residual RMS (mGal), and the ANEES of each
        estimator on the paper's priors and on small initial tilts.
    """
    out = {"scenario": scenario.name, "seeds": seeds, "schemes": {},
           "loop": {"leveling_period_s": scenario.calibration.leveling_period_s,
                    "damping": scenario.calibration.damping,
                    "azimuth": scenario.calibration.azimuth,
                    "azimuth_time_constant_s": scenario.calibration.azimuth_time_constant_s,
                    "gains_k1_k2_c": replace(scenario.calibration, scheme="closed-loop").gains(
                        scenario.site).tolist()},
           "small_tilt_rad": SMALL_TILT_RAD}
    prior = scenario.prior.sd_si
    for scheme in ("open-loop", "closed-loop"):
        sc = with_scheme(scenario, scheme)
        cfg = replace(sc.montecarlo, seeds=seeds, estimators=("linear", "iterated"),
                      truth="nonlinear")
        shared = open_loop if scheme == "open-loop" and _reusable(open_loop, sc, cfg) else None
        cfg = replace(cfg, chunk_size=_chunk_size(seeds, jobs, cfg.chunk_size))
        r = shared or run_montecarlo(sc, cfg, jobs=jobs)
        doc = summary_dict(r)
        small = with_small_tilts(sc)
        doc_small = summary_dict(run_montecarlo(small, cfg, jobs=jobs))
        lin = r.estimators["linear"].mean_sd[-1] / prior
        it = r.estimators["iterated"].mean_sd[-1] / prior
        out["schemes"][scheme] = {
            "ratios": {lbl: float(v) for lbl, v in zip(LAYOUT.labels, lin)},
            "ratios_iterated": {lbl: float(v) for lbl, v in zip(LAYOUT.labels, it)},
            "residual_rms_mgal": linearization_residual(sc, residual_seeds) / units.MGAL,
            "anees": _anees(doc),
            "small_tilts": {"residual_rms_mgal":
                            linearization_residual(small, residual_seeds) / units.MGAL,
                            "anees": _anees(doc_small)},
        }
    o, c = out["schemes"]["open-loop"]["ratios"], out["schemes"]["closed-loop"]["ratios"]
    rel = np.array([c[k] / o[k] - 1.0 for k in o])
    out["information"] = {"max_relative_difference": float(np.max(np.abs(rel))),
                          "worst_parameter": LAYOUT.labels[int(np.argmax(np.abs(rel)))],
                          "covariance_analysis_ratios": {
                              lbl: float(v) for lbl, v in zip(LAYOUT.labels, analyze(
                                  scenario.site, scenario.sensors, scenario.prior,
                                  scenario.program).ratio)}}
    return out



@dataclass(frozen=True)
class SchemeAnees(Document):
    """One estimator's consistency on one scheme and prior case (an ``anees`` item of
    the ``compare-schemes --json`` document).

    Attributes
    ----------
    anees : float
        Average NEES over seeds and the time grid [1].
    anees_band : tuple of float
        Its consistency band (low, high) [1].
    consistent : bool
        The ANEES is inside the band.
    diverged : int
        Seeds on which the estimator diverged.
    false_alarm : float
        The band's false-alarm rate [1].
    power : dict
        ``inflation_<f>`` to the band's power against a NEES inflated by ``f`` [1].
    inflation : float
        The NEES inflation factor [1].
    inflation_ci : tuple of float
        Its 95 % interval [1].
    equivalent : bool
        The equivalence verdict on the inflation.
    """

    anees: float
    anees_band: tuple
    consistent: bool
    diverged: int
    false_alarm: float
    power: dict
    inflation: float
    inflation_ci: tuple
    equivalent: bool


@dataclass(frozen=True)
class SmallTilts(Document):
    """One scheme's figures on small initial tilts (:data:`SMALL_TILT_RAD`).

    Attributes
    ----------
    residual_rms_mgal : float
        Linearization residual RMS, mGal.
    anees : dict of SchemeAnees
        Estimator name to its consistency.
    """

    residual_rms_mgal: float
    anees: dict[str, SchemeAnees]


@dataclass(frozen=True)
class SchemeFigures(Document):
    """One scheme's figures (a ``schemes`` item of the ``compare-schemes --json``
    document).

    Attributes
    ----------
    ratios : dict
        Parameter label to the ``linear`` filter's mean sigma over prior at the end [1].
    ratios_iterated : dict
        The same of the ``iterated`` estimator [1].
    residual_rms_mgal : float
        Linearization residual RMS on the paper's priors, mGal.
    anees : dict of SchemeAnees
        Estimator name to its consistency on the paper's priors.
    small_tilts : SmallTilts
        The residual and consistency on small initial tilts.
    """

    ratios: dict
    ratios_iterated: dict
    residual_rms_mgal: float
    anees: dict[str, SchemeAnees]
    small_tilts: SmallTilts


@dataclass(frozen=True)
class SchemePair(Document):
    """The figures of both schemes (``schemes`` of the ``compare-schemes --json``
    document, keyed ``open-loop`` and ``closed-loop``).

    Attributes
    ----------
    open_loop : SchemeFigures
    closed_loop : SchemeFigures
    """

    open_loop: SchemeFigures = field(metadata={"key": "open-loop"})
    closed_loop: SchemeFigures = field(metadata={"key": "closed-loop"})

    def items(self):
        """``(scheme name, SchemeFigures)`` of both schemes, open loop first."""
        return [(f.metadata["key"], getattr(self, f.name)) for f in dataclasses.fields(self)]


@dataclass(frozen=True)
class SchemeLoop(Document):
    """The closed loop's settings (``loop`` of the ``compare-schemes --json`` document).

    Attributes
    ----------
    leveling_period_s : float
        Period of the leveling loop, s.
    damping : float
        Its damping [1].
    azimuth : str
        ``free`` or ``held``.
    azimuth_time_constant_s : float
        Time constant of the azimuth loop, s.
    gains_k1_k2_c : tuple of float
        The loop gains k1 (1/s), k2 (1/s^2) and c (1/s).
    """

    leveling_period_s: float
    damping: float
    azimuth: str
    azimuth_time_constant_s: float
    gains_k1_k2_c: tuple


@dataclass(frozen=True)
class SchemesInformation(Document):
    """How far the closed loop's sigmas are from the open loop's (``information``).

    Attributes
    ----------
    max_relative_difference : float
        Largest ``|closed / open - 1|`` of the linear filter's ratios [1].
    worst_parameter : str
        The parameter where it is.
    covariance_analysis_ratios : dict
        Parameter label to the covariance analysis' posterior/prior sigma [1].
    """

    max_relative_difference: float
    worst_parameter: str
    covariance_analysis_ratios: dict


@dataclass(frozen=True)
class SchemesFigures(Document):
    """The comparison of the two schemes, typed: the ``mcstudy compare-schemes --json``
    document and the report's closed-loop step (a
    :class:`~mcstudy.studies.document.Document`).

    Attributes
    ----------
    scenario : str
        The scenario's name.
    seeds : int
        Monte Carlo seeds of each run.
    schemes : SchemePair
        Each scheme's figures.
    loop : SchemeLoop
        The closed loop's settings.
    small_tilt_rad : float
        Prior sigma of the initial tilts in the small-tilts case, rad.
    information : SchemesInformation
    """

    scenario: str
    seeds: int
    schemes: SchemePair
    loop: SchemeLoop
    small_tilt_rad: float
    information: SchemesInformation

    @classmethod
    def of(cls, comparison):
        """The figures of a :func:`compare_schemes` comparison."""
        return cls.from_dict(comparison)
