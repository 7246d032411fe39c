"""Observability: which parameters, and which combinations, a program pins down.

Three views, side by side per parameter:

1. Covariance: posterior/prior sigma of the paper's filter at the end, its history, and
   the time it first falls below 0.5 and 0.1 of the prior.
2. Information: the eigen-decomposition of the prior-normalized information matrix of
   the whole record about the initial state, ``Y = sum_k Phi_k0^T H_k^T R^-1 H_k Phi_k0``
   (states divided by their prior sigma). With the identity prior, the posterior/prior
   sigma along eigenvector ``v`` is ``1 / sqrt(1 + lambda)``. Directions whose eigenvalue
   is at round-off, ``lambda <= n eps lambda_max`` (numpy's ``matrix_rank`` rule: the
   information matrix is a sum of outer products whose entries carry relative round-off
   of order ``eps``), are *exact null* directions; others with a ratio of at least 0.5
   are *weak*.
3. Monte Carlo: RMS error over prior sigma of the consistent estimator, when a Monte
   Carlo result is given.

Verdicts (the rule is the same for every view's ratio): ``estimated`` below 0.5 (the
variance shrinks by more than 75 %), ``partly`` from 0.5 to 0.9, ``not estimated`` from
0.9 (the variance shrinks by less than 19 %). The information view's verdict for a
parameter asks where most of its unit vector lies: ``not estimated`` when at least half
of its squared coefficients fall in directions of ratio 0.9 or more, ``partly`` when at
least half fall in directions of ratio 0.5 or more, else ``estimated``.
"""

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg

from mcstudy.estimation.consistency import rms_ratio_interval
from mcstudy.estimation.covariance import analyze, normalized_model
from mcstudy.estimation.kalman import (
    covariance_pass,
    error_transition,
    information_matrix,
)
from mcstudy.model.errormodel import LAYOUT, continuous_matrix, measurement_matrix
from mcstudy.studies.document import Document

THRESHOLDS = (0.5, 0.9)          #: ratio limits of "estimated" and "partly"
VERDICTS = ("estimated", "partly", "not estimated")
PARTICIPATION = 0.5              #: share of a parameter's squared coefficients (see below)
WEAK = THRESHOLDS[0]             #: directions with ratio >= this are reported as weak


def verdict_of(ratio):
    """Verdict of a posterior/prior (or RMS-error/prior) ratio."""
    return VERDICTS[int(np.searchsorted(THRESHOLDS, ratio, side="right"))]


def _class_interval(v):
    lo = ([0.0] + list(THRESHOLDS))[VERDICTS.index(v)]
    hi = (list(THRESHOLDS) + [np.inf])[VERDICTS.index(v)]
    return lo, hi


def first_below(times_s, ratio_history, level):
    """Time, s, at which each ratio first falls below ``level`` (NaN if never)."""
    below = ratio_history < level
    hit = below.any(axis=0)
    first = np.argmax(below, axis=0)
    return np.where(hit, times_s[first], np.nan)


def named_terms(vector, labels=LAYOUT.labels, k=6, min_coef=0.05):
    """Largest coefficients of a direction as ``(label, coef)``, sign fixed so that the
    largest coefficient is positive."""
    v = np.asarray(vector, dtype=float)
    v = v * np.sign(v[np.argmax(np.abs(v))])
    order = np.argsort(-np.abs(v))[:k]
    return [(labels[i], float(v[i])) for i in order if abs(v[i]) >= min_coef]


def format_terms(terms):
    """``0.6 df_1 - 0.5 gamma_13 + ...``"""
    out = ""
    for i, (label, c) in enumerate(terms):
        sign = "-" if c < 0 else ("+" if i else "")
        out += (f" {sign} " if i else sign) + f"{abs(c):.2g} {label}"
    return out.strip()


@dataclass(frozen=True)
class Direction:
    """A direction of the information matrix (unit vector in normalized states)."""

    eigenvalue: float
    ratio: float
    exact_null: bool
    vector: np.ndarray

    @property
    def terms(self):
        return named_terms(self.vector)


def information_directions(info):
    """Eigen-decomposition of a prior-normalized information matrix, weakest first."""
    lam, vec = np.linalg.eigh(0.5 * (info + info.T))
    tol = info.shape[0] * np.finfo(float).eps * max(lam.max(), 0.0)
    lam_c = np.clip(lam, 0.0, None)
    return [Direction(float(lam[i]), float(1.0 / np.sqrt(1.0 + lam_c[i])),
                      bool(lam[i] <= tol), vec[:, i]) for i in range(len(lam))]


def sparse_basis(basis):
    """An interpretable basis of the span of ``basis`` (n x d): each vector is 1 at its
    own pivot parameter and 0 at the others (reduced echelon form), then unit length."""
    if basis.shape[1] == 0:
        return basis
    _, _, piv = scipy.linalg.qr(basis.T, pivoting=True)
    piv = piv[:basis.shape[1]]
    b = basis @ np.linalg.inv(basis[piv, :])
    b[np.abs(b) < 1e-12] = 0.0
    return b / np.linalg.norm(b, axis=0)


@dataclass(frozen=True)
class StationaryBaseline:
    """The platform held still: a time-invariant system."""

    rank: int
    n_states: int
    singular_values: np.ndarray
    unobservable: np.ndarray     # (23, 23 - rank), sparse basis of the unobservable subspace


def observability_matrix(a, h):
    """The observability matrix ``[H; H A; ...; H A^(n-1)]`` of the time-invariant pair
    ``(A, H)``, shape (n p, n) for ``A`` (n, n) and ``H`` (p, n) (a 1-D ``H`` is one
    row): python-control's :func:`control.obsv`.

    python-control is imported here, when the matrix is first asked for: its import
    loads matplotlib's pyplot, scipy.signal and scipy.stats, which nothing else of the
    ``observability`` command needs before its figures.
    """
    import control

    a = np.asarray(a, dtype=float)
    h = np.atleast_2d(np.asarray(h, dtype=float))
    return control.obsv(a, h)


def stationary_baseline(site, prior):
    """Observability matrix rank and unobservable subspace of the stationary platform.

    The model is written in prior-normalized states and in time units of ``1 / u`` (the
    Earth rate, or 1 s when it is zero), so that ``A`` has entries of order one and the
    powers in the observability matrix ``[H; H A; ...; H A^22]`` do not underflow; both
    scalings leave the rank and the subspace unchanged. The rank uses numpy's
    ``matrix_rank`` tolerance.
    """
    sd = prior.sd_si
    u = site.earth_rate_rad_per_s or 1.0
    w_y, f_y = site.omega_x, site.f_x
    a = continuous_matrix(w_y, f_y) * sd[None, :] / sd[:, None] / u
    h = measurement_matrix(f_y) * sd
    obs = observability_matrix(a, h)
    sv = np.linalg.svd(obs, compute_uv=False)
    rank = int(np.linalg.matrix_rank(obs))
    null = scipy.linalg.null_space(obs, rcond=max(obs.shape) * np.finfo(float).eps)
    return StationaryBaseline(rank, LAYOUT.n, sv, sparse_basis(null))


def error_budget(model, gains, p_final_n):
    """Share of each posterior variance from each group's prior and from the noise.

    Returns
    -------
    ndarray, shape (23, n_groups + 1)
        Fractions (rows sum to 1): columns in ``LAYOUT.groups`` order, then noise.
    """
    a = error_transition(model.phi_dyn, model.h, gains)
    total = np.diagonal(p_final_n)
    parts = [np.sum(a[:, LAYOUT.group_slices[g]] ** 2, axis=1) for g in LAYOUT.groups]
    prior_part = np.sum(parts, axis=0)
    parts.append(total - prior_part)
    return np.stack(parts, axis=1) / total[:, None]


def strongest_pairs(corr, k=10):
    """The ``k`` parameter pairs with the largest absolute posterior correlation."""
    i, j = np.triu_indices(corr.shape[0], 1)
    order = np.argsort(-np.abs(corr[i, j]))[:k]
    return [(LAYOUT.labels[i[o]], LAYOUT.labels[j[o]], float(corr[i[o], j[o]])) for o in order]


@dataclass(frozen=True)
class ObservabilityResult:
    """All views of one scenario (normalized ratios; times in s)."""

    ratio: np.ndarray
    ratio_history: np.ndarray
    times_s: np.ndarray
    below_half_s: np.ndarray
    below_tenth_s: np.ndarray
    directions: list
    info_verdicts: tuple
    cov_verdicts: tuple
    mc_ratio: np.ndarray           # (23,) or None
    mc_interval: tuple             # (lo, hi) arrays or None
    mc_verdicts: tuple             # or None
    views_agree: tuple
    correlation: np.ndarray
    pairs: list
    budget: np.ndarray
    noise_verdicts: dict           # factor -> tuple of verdicts
    stationary: StationaryBaseline
    segment_boundaries_s: np.ndarray


def _info_verdicts(directions):
    """Per parameter: where does most of its unit vector lie? The squared coefficients
    of a parameter over all directions sum to one; the verdict is ``not estimated`` when
    at least half of that mass lies in directions of ratio >= 0.9 (or exact nulls),
    ``partly`` when at least half lies in directions of ratio >= 0.5, else
    ``estimated``."""
    v2 = np.array([d.vector ** 2 for d in directions])            # (directions, 23)
    ratio = np.array([1.0 if d.exact_null else d.ratio for d in directions])
    not_est = v2[ratio >= THRESHOLDS[1]].sum(axis=0)
    weak = v2[ratio >= THRESHOLDS[0]].sum(axis=0)
    return tuple("not estimated" if a >= PARTICIPATION else "partly" if b >= PARTICIPATION
                 else "estimated" for a, b in zip(not_est, weak))


def analyze_observability(scenario, mc_rms_over_prior=None, mc_seeds=None,
                          noise_factors=(0.1, 10.0)):
    """Run the three views, correlations, error budget, noise sensitivity and the
    stationary baseline for a scenario.

    Parameters
    ----------
    scenario : mcstudy.scenario.Scenario
    mc_rms_over_prior : ndarray, shape (23,), optional
        Monte Carlo RMS error over prior sigma at the end (consistent estimator).
    mc_seeds : int, optional
        Seeds behind ``mc_rms_over_prior`` (for its confidence interval).
    noise_factors : sequence of float
        Multipliers of the accelerometer noise for the sensitivity of the verdicts.
    """
    site, sensors, prior, program = (scenario.site, scenario.sensors, scenario.prior,
                                     scenario.program)
    model = normalized_model(site, sensors, prior, program)
    cp = covariance_pass(model.phi_dyn, model.h, model.r, np.eye(LAYOUT.n))
    ratio_hist = np.sqrt(cp.variances)
    ratio = ratio_hist[-1]
    times = model.disc.times_s
    directions = information_directions(information_matrix(model.phi_dyn, model.h, model.r))
    cov_v = tuple(verdict_of(r) for r in ratio)
    info_v = _info_verdicts(directions)
    mc_v, mc_ci = None, None
    if mc_rms_over_prior is not None:
        mc_rms_over_prior = np.asarray(mc_rms_over_prior, dtype=float)
        mc_v = tuple(verdict_of(r) for r in mc_rms_over_prior)
        mc_ci = rms_ratio_interval(mc_rms_over_prior, mc_seeds)
    agree = []
    for i in range(LAYOUT.n):
        ok = info_v[i] == cov_v[i]
        if mc_ci is not None:      # Monte Carlo agrees when its interval meets the class
            lo, hi = _class_interval(cov_v[i])
            ok = ok and (mc_ci[0][i] < hi and mc_ci[1][i] >= lo)
        agree.append(bool(ok))
    p = cp.p_final
    d = np.sqrt(np.diagonal(p))
    corr = p / np.outer(d, d)
    noise_v = {}
    for f in noise_factors:
        s2 = replace(sensors, accel_noise_m_per_s2_per_rthz=sensors.accel_noise_m_per_s2_per_rthz * f)
        r2 = analyze(site, s2, prior, program).ratio
        noise_v[f] = tuple(verdict_of(r) for r in r2)
    return ObservabilityResult(
        ratio=ratio, ratio_history=ratio_hist, times_s=times,
        below_half_s=first_below(times, ratio_hist, 0.5),
        below_tenth_s=first_below(times, ratio_hist, 0.1), directions=directions,
        info_verdicts=info_v, cov_verdicts=cov_v, mc_ratio=mc_rms_over_prior,
        mc_interval=mc_ci, mc_verdicts=mc_v, views_agree=tuple(agree), correlation=corr,
        pairs=strongest_pairs(corr), budget=error_budget(model, cp.gains, p),
        noise_verdicts=noise_v, stationary=stationary_baseline(site, prior),
        segment_boundaries_s=program.boundaries_s)


def null_space_basis(directions):
    """Interpretable basis (see :func:`sparse_basis`) of the exact null directions."""
    null = [d.vector for d in directions if d.exact_null]
    if not null:
        return np.zeros((LAYOUT.n, 0))
    return sparse_basis(np.array(null).T)


@dataclass(frozen=True)
class DirectionTerm(Document):
    """One parameter's coefficient in a direction (prior-normalized states) [1]."""

    label: str
    coef: float


@dataclass(frozen=True)
class InformationDirection(Document):
    """A weak or exact null direction of the information matrix (a document's
    ``weak_directions`` item).

    Attributes
    ----------
    ratio : float
        Posterior/prior sigma along the direction [1] (1 for an exact null).
    eigenvalue : float or None
        Its eigenvalue of the prior-normalized information matrix [1]; None (and absent
        from the document) for the interpretable basis of the exact null directions.
    exact_null : bool
    terms : tuple of DirectionTerm
        The largest coefficients, largest first.
    combination : str
        The terms as text (``0.6 df_1 - 0.5 gamma_13``).
    """

    ratio: float
    eigenvalue: float | None = field(default=None, kw_only=True)
    exact_null: bool
    terms: tuple[DirectionTerm, ...]
    combination: str


@dataclass(frozen=True)
class StationaryFigures(Document):
    """The stationary platform's observability (:class:`StationaryBaseline`): matrix
    rank, states, and the sparse basis of its unobservable subspace, each vector as its
    terms (``"0.71 df_1"``)."""

    rank: int
    n_states: int
    unobservable: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class ParameterViews(Document):
    """The three views of one parameter (a document's ``parameters`` item).

    Attributes
    ----------
    label : str
    ratio : float
        Posterior/prior sigma at the end [1].
    mc_ratio : float or None
        Monte Carlo RMS error over prior sigma [1] (None without a Monte Carlo view, and
        so are the other Monte Carlo fields).
    verdict : str
        Of the covariance view.
    views_agree : bool
    verdict_information, verdict_montecarlo : str
    mc_ratio_ci : tuple of float or None
        95 % interval of ``mc_ratio`` (low, high) [1].
    below_half_prior_s, below_tenth_prior_s : float or None
        When the filter sigma first falls below a half and a tenth of the prior, s (None:
        never).
    budget : dict
        Group (then ``noise``) to its share of the posterior variance [1].
    """

    label: str
    ratio: float
    mc_ratio: float | None
    verdict: str
    views_agree: bool
    verdict_information: str
    verdict_montecarlo: str | None
    mc_ratio_ci: tuple | None
    below_half_prior_s: float | None
    below_tenth_prior_s: float | None
    budget: dict


@dataclass(frozen=True)
class VerdictRules(Document):
    """The verdict rules of the module (:data:`THRESHOLDS`, :data:`VERDICTS`,
    :data:`PARTICIPATION`, :data:`WEAK`), and the exact null rule as text."""

    thresholds: tuple
    verdicts: tuple
    participation: float
    weak_direction_ratio: float
    exact_null: str


@dataclass(frozen=True)
class NoiseVerdicts(Document):
    """The covariance verdicts at another accelerometer noise, in :data:`LAYOUT` order,
    and the labels whose verdict changes."""

    verdicts: tuple
    changed: tuple


@dataclass(frozen=True)
class CorrelatedPair(Document):
    """A pair of parameters and their posterior correlation coefficient [1]."""

    a: str
    b: str
    correlation: float


@dataclass(frozen=True)
class StructuralParameter(Document):
    """One parameter with Earth rate off: posterior/prior sigma [1] and its verdict."""

    label: str
    ratio: float
    verdict: str


@dataclass(frozen=True)
class EarthRateOff(Document):
    """The structural case, Earth rotation switched off (a document's
    ``earth_rate_off``)."""

    parameters: tuple[StructuralParameter, ...]
    exact_null_directions: tuple[InformationDirection, ...]
    weak_directions: tuple[InformationDirection, ...]
    stationary: StationaryFigures


def _null_directions(directions):
    return tuple(InformationDirection(
        1.0, exact_null=True,
        terms=tuple(DirectionTerm(lbl, c) for lbl, c in named_terms(v, k=23, min_coef=1e-6)),
        combination=format_terms(named_terms(v, k=23, min_coef=1e-3)))
        for v in null_space_basis(directions).T)


def _weak_directions(directions):
    return tuple(InformationDirection(
        d.ratio, eigenvalue=d.eigenvalue, exact_null=False,
        terms=tuple(DirectionTerm(lbl, c) for lbl, c in d.terms),
        combination=format_terms(d.terms))
        for d in directions if not d.exact_null and d.ratio >= WEAK)


def _stationary(st):
    return StationaryFigures(st.rank, st.n_states, tuple(
        tuple(f"{c:.3g} {lbl}" for lbl, c in named_terms(v, k=23, min_coef=1e-6))
        for v in st.unobservable.T))


def _views(scenario, res, structural):
    """The fields of :class:`ObservabilityViews` of ``res`` (and ``structural``)."""
    params = []
    for i, label in enumerate(LAYOUT.labels):
        params.append(ParameterViews(
            label, float(res.ratio[i]),
            None if res.mc_ratio is None else float(res.mc_ratio[i]),
            res.cov_verdicts[i], res.views_agree[i], res.info_verdicts[i],
            None if res.mc_verdicts is None else res.mc_verdicts[i],
            None if res.mc_interval is None else
            (float(res.mc_interval[0][i]), float(res.mc_interval[1][i])),
            _nan_none(res.below_half_s[i]), _nan_none(res.below_tenth_s[i]),
            {g: float(res.budget[i, j]) for j, g in enumerate(list(LAYOUT.groups) + ["noise"])}))
    off = None
    if structural is not None:
        off = EarthRateOff(
            tuple(StructuralParameter(lbl, float(structural.ratio[i]),
                                      structural.cov_verdicts[i])
                  for i, lbl in enumerate(LAYOUT.labels)),
            _null_directions(structural.directions), _weak_directions(structural.directions),
            _stationary(structural.stationary))
    return {
        "scenario": scenario.name, "parameters": tuple(params),
        "weak_directions": _null_directions(res.directions) + _weak_directions(res.directions),
        "stationary": _stationary(res.stationary),
        "rules": VerdictRules(THRESHOLDS, VERDICTS, PARTICIPATION, WEAK,
                              "eigenvalue <= n * eps * largest eigenvalue"),
        "noise_sensitivity": {f"{f:g}x": NoiseVerdicts(
            tuple(v), tuple(LAYOUT.labels[i] for i in range(LAYOUT.n)
                            if v[i] != res.cov_verdicts[i]))
            for f, v in res.noise_verdicts.items()},
        "strongest_correlations": tuple(CorrelatedPair(a, b, c) for a, b, c in res.pairs),
        "correlation": tuple(tuple(row) for row in res.correlation.tolist()),
        "earth_rate_off": off}


@dataclass(frozen=True)
class ObservabilityViews(Document):
    """The views of an :class:`ObservabilityResult` as a document
    (:func:`observability_dict`): the fields of :class:`ObservabilityFigures` without the
    Monte Carlo view's name and seeds.

    Attributes
    ----------
    scenario : str
    parameters : tuple of ParameterViews
        In :data:`LAYOUT` order.
    weak_directions : tuple of InformationDirection
        The basis of the exact null directions, then the weak directions.
    stationary : StationaryFigures
    rules : VerdictRules
    noise_sensitivity : dict
        ``"0.1x"``-style noise factor to its :class:`NoiseVerdicts`.
    strongest_correlations : tuple of CorrelatedPair
        Largest absolute posterior correlations first.
    correlation : tuple of tuple of float
        Posterior correlation matrix at the end, state order [1].
    earth_rate_off : EarthRateOff or None
        The structural case, when analysed (else absent from the document).
    """

    scenario: str
    parameters: tuple[ParameterViews, ...]
    weak_directions: tuple[InformationDirection, ...]
    stationary: StationaryFigures
    rules: VerdictRules
    noise_sensitivity: dict[str, NoiseVerdicts]
    strongest_correlations: tuple[CorrelatedPair, ...]
    correlation: tuple[tuple[float, ...], ...]
    earth_rate_off: EarthRateOff | None = field(default=None, kw_only=True)

    @classmethod
    def of(cls, scenario, res, structural=None):
        """The views of ``res`` (an :class:`ObservabilityResult` of ``scenario``) and of
        the structural case ``structural`` (or None)."""
        return cls(**_views(scenario, res, structural))


@dataclass(frozen=True)
class ObservabilityFigures(ObservabilityViews):
    """The observability study's figures, typed: the ``mcstudy observability --json``
    document (:meth:`~mcstudy.studies.document.Document.to_dict`), what the report's
    observability step holds and reads by attribute, and what
    :meth:`~mcstudy.studies.document.Document.from_dict` rebuilds from that document
    (the report's cache). The fields of :class:`ObservabilityViews`, then:

    Attributes
    ----------
    scheme : str or None
        The scenario's calibration scheme (None in the report's step, and then absent
        from the document).
    mc_estimator : str or None
        The estimator of the Monte Carlo view (None without one).
    mc_seeds : int or None
        Its seed count.
    """

    scheme: str | None = field(default=None, kw_only=True)
    mc_estimator: str | None
    mc_seeds: int | None

    @classmethod
    def of(cls, scenario, res, structural=None, mc_estimator=None, mc_seeds=None,
           scheme=None):
        """The figures of ``res`` and ``structural`` (as :meth:`ObservabilityViews.of`),
        of the Monte Carlo view of ``mc_estimator`` with ``mc_seeds`` seeds, and of the
        calibration ``scheme``."""
        return cls(**_views(scenario, res, structural), scheme=scheme,
                   mc_estimator=mc_estimator, mc_seeds=mc_seeds)


def observability_dict(scenario, res, structural=None):
    """The views of ``res`` (and of the structural case) as a dict:
    :class:`ObservabilityViews`, the ``mcstudy observability --json`` object without
    ``scheme``, ``mc_estimator`` and ``mc_seeds``."""
    return ObservabilityViews.of(scenario, res, structural).to_dict()


def montecarlo_ratios(scenario, summary):
    """The Monte Carlo view from a ``mcstudy run --json`` object: RMS error over prior
    sigma of the estimator expected to be consistent, its seed count and name (or three
    Nones when no estimator is expected to be consistent)."""
    est = summary["estimators"]
    name = next((n for n, e in est.items() if e.get("expected_consistent")), None)
    if name is None:
        return None, None, None
    prior = scenario.prior.sd_si / LAYOUT.to_si
    rms = np.array([p["rms_error"] for p in est[name]["parameters"]]) / prior
    return rms, summary["seeds"], name


def _nan_none(x):
    return None if not np.isfinite(x) else float(x)


def earth_rate_off(scenario):
    """The scenario with Earth rotation switched off (the structural case)."""
    return replace(scenario, site=replace(scenario.site, earth_rate_rad_per_s=0.0))
