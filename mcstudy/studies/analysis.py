"""The covariance analysis of a scenario as documents and tables (scenario-file units).

One place for what ``mcstudy analyze --json`` prints and for the per-parameter table, so
the command line, the Python API (:func:`mcstudy.analyze`) and the report share it.
"""

import numpy as np

from mcstudy import units
from mcstudy.model.errormodel import LAYOUT

CLOSED_LOOP_NOTE = ("closed loop: the covariance shown is the expected one (loop corrections "
                    "of zero mean); each seed's own depends on its corrections through Gamma, "
                    "see compare-schemes")
HEALTH_CHECK_EVERY_S = 60.0   #: the covariance pass checks positive definiteness this often


def parameter_dicts(result):
    """Per parameter: label, unit, prior and posterior sigma (file units) and their ratio.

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
    return [{"label": lbl, "unit": LAYOUT.units[i],
             "prior_sd": float(result.prior_sd[i] / LAYOUT.to_si[i]),
             "posterior_sd": float(result.posterior_sd[i] / LAYOUT.to_si[i]),
             "ratio": float(result.ratio[i])} for i, lbl in enumerate(LAYOUT.labels)]


def analysis_dict(scenario, result):
    """The ``mcstudy analyze --json`` object (sigmas in scenario-file units).

    Parameters
    ----------
    scenario : mcstudy.config.scenario.Scenario
    result : mcstudy.estimation.covariance.CovarianceResult
        Its covariance analysis.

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
    return {"scenario": scenario.name, "duration_s": result.duration_s,
            "steps": result.steps, "max_tilt_deg": float(np.degrees(result.max_tilt_rad)),
            "parameters": parameter_dicts(result), "scheme": scenario.calibration.scheme,
            **({"note": CLOSED_LOOP_NOTE} if scenario.calibration.closed else {}),
            "health": {"min_eigenvalue_normalized": result.min_eigenvalue,
                       "max_asymmetry_normalized": result.max_asymmetry,
                       "checked_every_s": HEALTH_CHECK_EVERY_S}}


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
