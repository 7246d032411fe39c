"""The residual verdict on a record: does what the estimator could not explain look like
the white noise the model promises?

Five tests on whitened residuals ``e`` (N(0, I) per step under the model), each at
``alpha / 5`` so the family-wise false-alarm rate is at most ``alpha`` (Bonferroni; the
tests are positively dependent, so the real rate is lower, and it is measured by
:func:`mcstudy.studies.detection.detection_power` at level zero):

- ``nis_overall``: the sum of the NIS against chi-square with 2 N degrees of freedom
  (two-sided; for the smoother the prior term ``|x0|^2`` is included, which makes the
  minimized cost chi-square with the number of measurements for a linear model);
- ``nis_windows``: the NIS of each window (default 600 s) against its chi-square band,
  Bonferroni over the windows;
- ``whiteness``: Ljung-Box Q at 20 lags (statsmodels ``acorr_ljungbox``) of each
  accelerometer's whitened residual, Bonferroni over the two;
- ``noise_level``: each accelerometer's root-PSD from the residuals over the
  scenario's, with its chi-square interval (two-sided, Bonferroni over the two);
- ``allan``: the overlapping Allan deviation (allantools ``oadev``) of each whitened
  residual at octave averaging times up to a tenth of the record, one-sided against the
  white-noise line ``tau^-1/2`` with Greenhall's equivalent degrees of freedom
  (``edf_greenhall``, white FM), Bonferroni over taus and accelerometers. Bias
  instability, random walks and drifts lift the long-tau end above the line.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

#: family-wise false-alarm rate of the residual verdict (Bonferroni over its tests)
FALSE_ALARM = 0.05
TESTS = ("nis_overall", "nis_windows", "whiteness", "noise_level", "allan")
WINDOW_S = 600.0
LJUNG_BOX_LAGS = 20


@dataclass(frozen=True)
class TestResult:
    """One test of the verdict: its statistic, acceptance region, false-alarm rate."""

    name: str
    description: str
    statistic: float
    threshold: list
    false_alarm_rate: float
    passed: bool
    detail: dict = field(default_factory=dict)

    def to_dict(self):
        return {"name": self.name, "description": self.description,
                "statistic": self.statistic, "threshold": self.threshold,
                "false_alarm_rate": self.false_alarm_rate, "passed": self.passed,
                **self.detail}


def ljung_box(x, lags):
    """Ljung-Box ``(Q, p-value)`` at ``lags`` lags: statsmodels ``acorr_ljungbox``'s
    formula on ``acovf(x, nlag=lags, fft=False)`` (the first ``lags + 1``
    autocovariances, direct), bit-identical to ``acorr_ljungbox(x, lags=[lags])``, whose
    ``acf`` correlates the whole series with itself (O(n^2): 0.35 s for a 3-h 1 Hz record
    against 0.5 ms here)."""
    from statsmodels.tsa.stattools import acovf
    n = x.shape[0]
    avf = acovf(x, nlag=lags, fft=False)
    sacf = avf[: lags + 1] / avf[0]
    q = n * (n + 2) * np.cumsum(sacf[1: lags + 1] ** 2 / (n - np.arange(1, lags + 1)))[-1]
    return float(q), float(stats.chi2.sf(q, lags))


def _two_sided(value, dof, a):
    lo, hi = stats.chi2.ppf([a / 2, 1 - a / 2], dof)
    return float(lo), float(hi), bool(lo <= value <= hi)


def residual_verdict(res, scenario, window_s=WINDOW_S, alpha=FALSE_ALARM):
    """The five residual tests, each at ``alpha / 5`` (family-wise rate <= ``alpha``)."""
    import allantools

    a = alpha / len(TESTS)
    h = scenario.sensors.step_s
    n = len(res.nis)
    tests = []
    lo, hi, ok = _two_sided(res.overall, res.dof, a)
    tests.append(TestResult("nis_overall", f"sum of NIS ~ chi2({res.dof})", res.overall,
                            [lo, hi], a, ok, {"mean_nis": res.overall / max(n, 1)}))
    # windows
    edges = np.arange(0.0, scenario.program.duration_s + 1e-9, window_s)
    if edges[-1] < scenario.program.duration_s - 1e-9:
        edges = np.r_[edges, scenario.program.duration_s]
    idx = np.clip(np.searchsorted(edges, res.times_s, side="left") - 1, 0, len(edges) - 2)
    sums = np.bincount(idx, weights=res.nis, minlength=len(edges) - 1)
    counts = np.bincount(idx, minlength=len(edges) - 1)
    used = counts > 0
    aw = a / max(int(used.sum()), 1)
    wlo = stats.chi2.ppf(aw / 2, 2 * counts)
    whi = stats.chi2.ppf(1 - aw / 2, 2 * counts)
    inside = (sums >= wlo) & (sums <= whi) | ~used
    k = 2.0 * np.maximum(counts, 1)        # Wilson-Hilferty z-score (finite, for display)
    wh = ((sums / k) ** (1 / 3) - (1 - 2 / (9 * k))) / np.sqrt(2 / (9 * k))
    worst = np.where(used, np.abs(wh), 0.0)
    tests.append(TestResult(
        "nis_windows", f"NIS per {window_s:g} s window ~ chi2(2 steps)",
        float(np.max(worst)), [float(stats.norm.ppf(1 - aw / 2))], a, bool(np.all(inside)),
        {"statistic_is": "largest |z-score| of a window (Wilson-Hilferty; the decision uses "
         "the exact chi-square band)", "windows": int(used.sum()),
         "rejected_windows": int(np.sum(~inside)),
         "window_start_s": edges[:-1].tolist(), "window_nis": sums.tolist(),
         "window_band": np.stack([wlo, whi], 1).tolist(), "window_steps": counts.tolist()}))
    # Ljung-Box on each whitened channel
    lags = min(LJUNG_BOX_LAGS, max(1, n // 5))
    ps, qs = [], []
    for c in range(2):
        q, p = ljung_box(res.e[:, c], lags)
        qs.append(q)
        ps.append(p)
    thr = float(stats.chi2.ppf(1 - a / 2, lags))
    tests.append(TestResult("whiteness", f"Ljung-Box Q at {lags} lags ~ chi2({lags}), "
                            "each accelerometer", max(qs), [thr], a,
                            bool(min(ps) >= a / 2), {"q": qs, "p_values": ps, "lags": lags}))
    # noise level per accelerometer: ratio of the residuals' root-PSD to the scenario's
    psd = scenario.sensors.accel_noise_m_per_s2_per_rthz / 1e-5
    qlo, qhi = stats.chi2.ppf([a / 4, 1 - a / 4], n)
    band = [float(np.sqrt(qlo / n)), float(np.sqrt(qhi / n))]
    ratio = [float(np.sqrt(res.u2[:, c].mean())) for c in range(2)]
    worst_c = int(np.argmax([abs(np.log(x)) for x in ratio]))
    tests.append(TestResult(
        "noise_level", "root-PSD of each accelerometer from the residuals over the "
        "scenario's (1 under the model)", ratio[worst_c], band, a,
        bool(all(band[0] <= x <= band[1] for x in ratio)),
        {"statistic_is": "ratio of the accelerometer farthest from 1",
         "scenario_mgal_per_rthz": psd,
         "estimate_mgal_per_rthz": [psd * x for x in ratio],
         "interval_mgal_per_rthz": [[psd * x / band[1], psd * x / band[0]] for x in ratio]}))
    # Allan deviation against the white-noise slope, one-sided (excess at long tau)
    rows, okt, worst = [], True, 0.0
    taus = None
    for c in range(2):
        t, adev, _, _ = allantools.oadev(res.e[:, c], rate=1.0 / h, data_type="freq",
                                         taus="octave")
        keep = t / h <= n / 10
        t, adev = t[keep], adev[keep]
        taus = t
        rows.append(adev.tolist())
    n_tau = 2 * len(taus)
    at = a / max(n_tau, 1)
    limits = []
    for q, tau in enumerate(taus):
        mm = int(round(tau / h))
        edf = float(allantools.edf_greenhall(alpha=0, d=2, m=mm, N=n, overlapping=True,
                                             modified=False))
        white = 1.0 / np.sqrt(mm)
        lim = white * np.sqrt(stats.chi2.ppf(1 - at, edf) / edf)
        limits.append(float(lim))
        for c in range(2):
            ratio = rows[c][q] / white
            worst = max(worst, ratio)
            okt = okt and rows[c][q] <= lim
    tests.append(TestResult(
        "allan", "Allan deviation of the whitened residuals below the white-noise line "
        "tau^-1/2 (times its chi-square limit) at every octave tau", float(worst),
        [float(max(lim * np.sqrt(int(round(t / h))) for lim, t in zip(limits, taus)))],
        a, bool(okt), {"statistic_is": "largest adev / white line",
                       "tau_s": [float(t) for t in taus], "adev": rows, "limit": limits,
                       "white": [float(1 / np.sqrt(t / h)) for t in taus]}))
    return tests


def verdict_line(tests):
    bad = [t.name for t in tests if not t.passed]
    return ("record consistent with the model" if not bad else
            "record rejected by: " + ", ".join(bad))
