"""The covariance analysis of a scenario as documents and tables (scenario-file units).

One place for what ``mcstudy analyze --json`` prints and for the per-parameter table, so
the command line, the Python API (:func:`mcstudy.analyze`) and the report share it.
"""

from dataclasses import dataclass

import numpy as np

from mcstudy import units
from mcstudy.model.errormodel import LAYOUT
from mcstudy.studies.document import Document

CLOSED_LOOP_NOTE = ("closed loop: the covariance shown is the expected one (loop corrections "
                    "of zero mean); each seed's own depends on its corrections through Gamma, "
                    "see compare-schemes")
HEALTH_CHECK_EVERY_S = 60.0   #: the covariance pass checks positive definiteness this often


@dataclass(frozen=True)
class ParameterFigures(Document):
    """One parameter's figures (a ``parameters`` item of the ``analyze --json``
    document), in scenario-file units.

    Attributes
    ----------
    label : str
        The parameter's label (:data:`mcstudy.model.errormodel.LAYOUT`).
    unit : str
        Its scenario-file unit, the unit of the sigmas below.
    prior_sd : float
        Prior sigma, file units.
    posterior_sd : float
        The filter's posterior sigma at the end, file units.
    ratio : float
        Posterior over prior sigma [1].
    true_sd : float or None
        The real error sigma under the scenario's ``[truth]``, file units (with the
        suboptimal-filter analysis; None otherwise, and then absent from the document).
    optimism : float or None
        The real error sigma over the filter's posterior sigma [1] (as ``true_sd``).
    """

    label: str
    unit: str
    prior_sd: float
    posterior_sd: float
    ratio: float
    true_sd: float | None = None
    optimism: float | None = None


@dataclass(frozen=True)
class CovarianceHealth(Document):
    """Numerical health of the covariance pass (the ``health`` of ``analyze --json``).

    Attributes
    ----------
    min_eigenvalue_normalized : float
        Smallest eigenvalue of the covariance met, prior-normalized units [1].
    max_asymmetry_normalized : float
        Worst asymmetry before symmetrizing, prior-normalized units [1].
    checked_every_s : float
        How often the pass checked, s.
    """

    min_eigenvalue_normalized: float
    max_asymmetry_normalized: float
    checked_every_s: float


@dataclass(frozen=True)
class AnalysisMismatch(Document):
    """How the scenario's truth differs from the filter's model (the ``mismatch`` of
    ``analyze --json``).

    Attributes
    ----------
    roles : dict
        Truth process key to the filter's role for it (``estimate``, ``consider`` or
        ``ignore``).
    truth_noise_ratio : float
        The truth's accelerometer noise over the filter's [1].
    truth : dict
        The ``[truth]`` settings, scenario-file keys and values.
    """

    roles: dict
    truth_noise_ratio: float
    truth: dict


@dataclass(frozen=True)
class AnalysisFigures(Document):
    """The covariance analysis' figures, typed: the ``mcstudy analyze --json`` document
    and the report's covariance step (a :class:`~mcstudy.studies.document.Document`).

    Attributes
    ----------
    scenario : str
        The scenario's name.
    duration_s : float
        Program duration, s.
    steps : int
        Filter steps of the program.
    max_tilt_deg : float
        Maximum tilt of the program, deg.
    parameters : tuple of ParameterFigures
        The 23 parameters, in state order.
    scheme : str or None
        The calibration scheme (None in the report's covariance step, and then absent
        from the document; so are the fields below but ``segment_boundaries_s``).
    note : str or None
        :data:`CLOSED_LOOP_NOTE` for a closed loop, None otherwise.
    health : CovarianceHealth or None
        Numerical health of the covariance pass.
    expected_anees : float or None
        The ANEES the scenario's truth leads one to expect [1], with the
        suboptimal-filter analysis.
    mismatch : AnalysisMismatch or None
        When the truth differs from the filter's model.
    segment_boundaries_s : tuple of float or None
        Times of the program's segment boundaries, first and last included, s (only in
        the report's covariance step).
    """

    scenario: str
    duration_s: float
    steps: int
    max_tilt_deg: float
    parameters: tuple[ParameterFigures, ...]
    scheme: str | None = None
    note: str | None = None
    health: CovarianceHealth | None = None
    expected_anees: float | None = None
    mismatch: AnalysisMismatch | None = None
    segment_boundaries_s: tuple | None = None

    @classmethod
    def of(cls, scenario, result, mismatch=None):
        """The figures of the covariance analysis ``result`` of ``scenario`` (a
        :class:`~mcstudy.estimation.covariance.CovarianceResult`) and, when given, of its
        suboptimal-filter analysis ``mismatch`` (a
        :class:`~mcstudy.estimation.suboptimal.MismatchResult`)."""
        to = LAYOUT.to_si
        params = []
        for i, lbl in enumerate(LAYOUT.labels):
            extra = {} if mismatch is None else {
                "true_sd": float(mismatch.true_sd[i] / to[i]),
                "optimism": float(mismatch.optimism[i])}
            params.append(ParameterFigures(
                lbl, LAYOUT.units[i], float(result.prior_sd[i] / to[i]),
                float(result.posterior_sd[i] / to[i]), float(result.ratio[i]), **extra))
        differs = mismatch is not None and (scenario.truth.differs(scenario.sensors)
                                            or bool(mismatch.roles))
        return cls(
            scenario.name, result.duration_s, result.steps,
            float(np.degrees(result.max_tilt_rad)), tuple(params),
            scenario.calibration.scheme,
            CLOSED_LOOP_NOTE if scenario.calibration.closed else None,
            CovarianceHealth(result.min_eigenvalue, result.max_asymmetry,
                             HEALTH_CHECK_EVERY_S),
            None if mismatch is None else mismatch.expected_anees,
            AnalysisMismatch(mismatch.roles, mismatch.truth_noise_ratio,
                             scenario.truth.to_dict()) if differs else None)


def parameter_dicts(result):
    """Per parameter: label, unit, prior and posterior sigma (file units) and their ratio
    (:class:`ParameterFigures` without the mismatch figures, as dicts).

    Parameters
    ----------
    result : mcstudy.estimation.covariance.CovarianceResult

    Returns
    -------
    list of dict
        23 entries in state order.

    Examples
    --------
    >>> parameter_dicts(ca)[0]["label"]                                  # doctest: +SKIP
    'beta_1'
    """
    to = LAYOUT.to_si
    return [ParameterFigures(lbl, LAYOUT.units[i], float(result.prior_sd[i] / to[i]),
                             float(result.posterior_sd[i] / to[i]),
                             float(result.ratio[i])).to_dict()
            for i, lbl in enumerate(LAYOUT.labels)]


def analysis_dict(scenario, result, mismatch=None):
    """The ``mcstudy analyze --json`` object (sigmas in scenario-file units):
    :class:`AnalysisFigures`, as a dict.

    Parameters
    ----------
    scenario : mcstudy.config.scenario.Scenario
    result : mcstudy.estimation.covariance.CovarianceResult
        Its covariance analysis.
    mismatch : mcstudy.estimation.suboptimal.MismatchResult, optional
        Its suboptimal-filter analysis (adds ``true_sd``, ``optimism``,
        ``expected_anees`` and, when the truth differs, ``mismatch``).

    Returns
    -------
    dict
        ``scenario, duration_s, steps, max_tilt_deg, parameters, scheme`` (``note`` for a
        closed loop) and ``health``.

    Examples
    --------
    >>> from mcstudy.estimation.covariance import analyze
    >>> sc = load_scenario("scenarios/paper.toml")                  # doctest: +SKIP
    >>> doc = analysis_dict(sc, analyze(sc.site, sc.sensors, sc.prior, sc.program))
    """
    return AnalysisFigures.of(scenario, result, mismatch).to_dict()


def parameter_frame(result):
    """Per-parameter table of a covariance analysis, in scenario-file units.

    Returns
    -------
    pandas.DataFrame
        23 rows, columns ``label, group, unit, prior_sd, posterior_sd, ratio``.

    Examples
    --------
    >>> parameter_frame(ca).set_index("label").loc["df_1", "prior_sd"]   # doctest: +SKIP
    10.0
    """
    import pandas as pd
    return pd.DataFrame({
        "label": LAYOUT.labels,
        "group": [LAYOUT.group_of(lbl) for lbl in LAYOUT.labels],
        "unit": LAYOUT.units,
        "prior_sd": result.prior_sd / LAYOUT.to_si,
        "posterior_sd": result.posterior_sd / LAYOUT.to_si,
        "ratio": result.ratio,
    })


def ratio_history_frame(result, every_s=60.0):
    """Tidy sigma/prior history on a grid of ``every_s`` seconds (plus the end).

    Returns
    -------
    pandas.DataFrame
        Columns ``time_s, label, ratio, time_h, group``.

    Examples
    --------
    >>> ratio_history_frame(ca, every_s=600.0).query("label == 'nu_1'")  # doctest: +SKIP
    """
    import pandas as pd
    t = result.times_s
    step = max(1, int(round(every_s / (t[1] - t[0]))))
    idx = np.unique(np.r_[np.arange(0, len(t), step), len(t) - 1])
    wide = pd.DataFrame(result.ratio_history[idx], columns=LAYOUT.labels)
    wide["time_s"] = t[idx]
    tidy = wide.melt(id_vars="time_s", var_name="label", value_name="ratio")
    tidy["time_h"] = tidy["time_s"] / units.HOUR
    tidy["group"] = tidy["label"].map(LAYOUT.group_of)
    return tidy
