"""The residual verdict on a record: does what the estimator could not explain look like
the white noise the model promises?

Five tests on whitened residuals ``e`` (N(0, I) per step under the model), each at
``alpha / 5`` so the family-wise false-alarm rate is at most ``alpha`` (Bonferroni, for
any dependence between the tests). Each test's own rate is exact for independent N(0, 1)
residuals (the linear filter's whitened innovations, and the smoother's whitened
residuals of :func:`mcstudy.studies.records.whitened_smoother_residuals`, of a linear
model; first order for the nonlinear one), at any record length: the chi-square tests
are exact, and where a test's reference distribution is an approximation (Ljung-Box's
chi-square, Greenhall's degrees of freedom) a rejection also needs an exact p-value, the
randomization p-value or an exact bound, below the rate, so the rejection region lies
inside an exact one. Measured in ``tests/test_verdict_rates.py``
(docs/theory/verdicts.md):

- ``nis_overall``: the sum of the NIS against chi-square with 2 N degrees of freedom
  (two-sided; for the smoother the prior term ``|x0|^2`` is included, which makes the
  minimized cost chi-square with the number of measurements for a linear model);
- ``nis_windows``: the NIS of each window (default 600 s) against its chi-square band,
  Bonferroni over the windows;
- ``whiteness``: Ljung-Box Q at 20 lags (statsmodels ``acorr_ljungbox``) of each
  accelerometer's whitened residual, Bonferroni over the two; a channel is rejected when
  its chi-square p-value and its randomization p-value (:func:`randomization_pvalue`,
  exact for exchangeable residuals; the chi-square alone is liberal in short records) are
  both below the rate;
- ``noise_level``: each accelerometer's root-PSD from the residuals over the
  scenario's, with its chi-square interval (two-sided, Bonferroni over the two);
- ``allan``: the overlapping Allan deviation (allantools ``oadev``) of each whitened
  residual at octave averaging times up to a tenth of the record, one-sided against the
  white-noise line ``tau^-1/2`` with Greenhall's equivalent degrees of freedom
  (``edf_greenhall``, white FM), Bonferroni over taus and accelerometers; an excess is
  rejected when the exact bound :func:`circulant_allan_sf` on its probability is below
  the rate too. Bias instability, random walks and drifts lift the long-tau end above
  the line.
"""

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

#: family-wise false-alarm rate of the residual verdict (Bonferroni over its tests)
FALSE_ALARM = 0.05
TESTS = ("nis_overall", "nis_windows", "whiteness", "noise_level", "allan")
WINDOW_S = 600.0
LJUNG_BOX_LAGS = 20
#: seed of the whiteness test's permutations
RANDOMIZATION_SEED = 20091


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


def ljung_box_rows(x, lags):
    """Ljung-Box Q of each row of ``x`` (shape (b, n)): the statistic of
    :func:`ljung_box` (demeaned autocovariances over the lag-0 one), by direct sums."""
    x = x - x.mean(axis=1, keepdims=True)
    n = x.shape[1]
    c0 = np.einsum("ij,ij->i", x, x)
    ac = np.empty((x.shape[0], lags))
    for k in range(1, lags + 1):
        ac[:, k - 1] = np.einsum("ij,ij->i", x[:, k:], x[:, :-k])
    return n * (n + 2) * np.sum((ac / c0[:, None]) ** 2 / (n - np.arange(1, lags + 1)),
                                axis=1)


#: largest permutation table kept between records (entries; 4 bytes each)
KEEP_PERMUTATIONS = 2 ** 24


@functools.lru_cache(maxsize=2)
def _permutations(n, draws, seed):
    """``draws`` random permutations of ``range(n)`` (rows), from ``seed``; read-only."""
    rng = np.random.default_rng(seed)
    idx = rng.permuted(np.broadcast_to(np.arange(n, dtype=np.int32), (draws, n)), axis=1)
    idx.setflags(write=False)
    return idx


def _permutation_batches(n, draws, seed, batch):
    """The rows of :func:`_permutations` in batches of ``batch``: from the kept table when
    it is small enough, else drawn batch by batch from the same stream (the same rows)."""
    if draws * n <= KEEP_PERMUTATIONS:
        table = _permutations(n, draws, seed)
        for i in range(0, draws, batch):
            yield table[i: i + batch]
        return
    rng = np.random.default_rng(seed)
    for i in range(0, draws, batch):
        b = min(batch, draws - i)
        yield rng.permuted(np.broadcast_to(np.arange(n, dtype=np.int32), (b, n)), axis=1)


def randomization_pvalue(x, lags, level, seed=RANDOMIZATION_SEED, batch=200):
    """Ljung-Box p-value of the series ``x`` by randomization: ``(1 + c) / (B + 1)`` with
    ``c`` the number of ``B`` random permutations of ``x`` whose Q is at least ``x``'s.

    For exchangeable ``x`` (independent, identically distributed: white residuals) this
    p-value is exact, ``P(p <= u) <= u`` for every ``u``, over the draw of the
    permutations (Lehmann and Romano, Testing Statistical Hypotheses, Theorem 15.2.3),
    whatever the series' length; the chi-square of Ljung-Box is only asymptotic. ``B + 1``
    is the least multiple of 5 / ``level`` draws, so that ``p <= level`` leaves room for 4
    exceedances. The draws stop once ``c`` exceeds that room (the answer ``p > level``
    is then certain). The permutations depend on the series' length and ``seed`` only
    (drawn once per length and kept), so a record's verdict is reproducible.

    Returns ``(p, draws, complete)``: the p-value over the draws made (the exact one when
    ``complete``, else an estimate above ``level``).
    """
    x = np.asarray(x, dtype=float)
    total = int(np.ceil(5.0 / level - 1e-9))           # B + 1
    room = int(np.floor(level * total + 1e-9)) - 1     # reject iff c <= room
    q0 = ljung_box_rows(x[None], lags)[0]
    count, draws = 0, 0
    for rows in _permutation_batches(x.size, total - 1, int(seed), batch):
        count += int(np.sum(ljung_box_rows(x[rows], lags) >= q0))
        draws += len(rows)
        if count > room:
            return (1 + count) / (1 + draws), draws, False
    return (1 + count) / (1 + draws), draws, True


def circulant_allan_sf(adev, m, n, settle_below=None):
    """An exact upper bound on the probability that white noise of unit variance gives
    an overlapping Allan deviation at least ``adev`` at averaging ``m`` samples over ``n``.

    The Allan variance is ``Q / (2 m^2 M)`` with ``Q = sum_j D_j^2`` over the ``M = n + 1 -
    2 m`` windows, ``D_j`` the sum of the window's second half minus its first. Those
    windows are among the ``n`` windows of the series read circularly, so ``Q`` is at
    most their sum ``Q_c``, a quadratic form with a circulant matrix: ``Q_c`` is exactly
    ``sum_k f_k chi2_k(1)`` with ``f_k = |DFT of the window's kernel|^2`` at the ``n``
    Fourier frequencies, whose tail (at most that of ``sum_{0 < k <= n/2} f_k chi2_k(2)``)
    :func:`mcstudy.estimation.consistency.weighted_chi2_sf` gives. Hence ``P(Q >= q) <= P(Q_c >= q)`` with no approximation (Greenhall's
    equivalent degrees of freedom are an approximation). It also holds for residuals
    whose covariance is at most the identity (the smoother's, in the linear model), by
    Anderson's theorem.

    With ``settle_below``, Chernoff's bound on the same tail (:func:`chernoff_chi2_sf`, an
    exact upper bound too, above the Imhof value and a thousand times cheaper) is returned
    when it is at most ``settle_below``, since a verdict at that rate is then settled;
    otherwise, and without ``settle_below``, the tail by Imhof's inversion.
    """
    from mcstudy.estimation.consistency import weighted_chi2_sf
    kernel = np.zeros(n)
    kernel[:m] = -1.0
    kernel[m:2 * m] = 1.0
    f = np.abs(np.fft.rfft(kernel)) ** 2
    q = 2.0 * m * m * (n + 1 - 2 * m) * float(adev) ** 2
    # f_k = f_{n-k}: the pair of Fourier frequencies k, n - k is one chi2(2); f_0 = 0, and
    # for even n the lone f_{n/2} chi2(1) is bounded by f_{n/2} chi2(2)
    if settle_below is not None:
        bound = chernoff_chi2_sf(q, f[1:], 2)
        if bound <= settle_below:
            return bound
    return float(min(1.0, max(0.0, weighted_chi2_sf(q, f[1:], 2))))


def chernoff_chi2_sf(x, weights, dof):
    """Chernoff's upper bound on ``P(sum_i w_i chi2_i(dof) >= x)`` for independent
    chi-squares and weights ``w_i >= 0``: ``min_t exp(-t x) E[exp(t Q)]`` over ``0 <= t <
    1 / (2 max w)``, with ``E[exp(t w chi2(dof))] = (1 - 2 t w)^(-dof/2)``. An upper bound
    for every ``t`` (Markov's inequality on ``exp(t Q)``), so the minimizer's accuracy only
    makes it looser, never wrong; 1 when ``x`` is at most the mean."""
    from scipy.optimize import minimize_scalar
    w = np.asarray(weights, dtype=float)
    w = w[w > 0]
    scale = w.max()
    w, x = w / scale, float(x) / scale
    half = 0.5 * dof
    if x <= dof * w.sum():
        return 1.0

    def log_bound(s):                    # s = 2 t max(w), in [0, 1)
        return -0.5 * s * x - half * np.sum(np.log1p(-s * w))
    best = minimize_scalar(log_bound, bounds=(0.0, 1.0 - 1e-12), method="bounded",
                           options={"xatol": 1e-12})
    return float(min(1.0, np.exp(min(0.0, log_bound(best.x)))))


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
    exact, draws, is_white = [None, None], [0, 0], True
    for c in np.argsort(ps, kind="stable"):   # randomized where the chi-square rejects,
        if ps[c] < a / 2 and is_white:       # until one channel is rejected
            exact[c], draws[c], _ = randomization_pvalue(res.e[:, c], lags, a / 2)
            is_white = exact[c] > a / 2
    tests.append(TestResult("whiteness", f"Ljung-Box Q at {lags} lags, each accelerometer: "
                            f"rejected when both its chi2({lags}) p-value and its exact "
                            "randomization p-value are below the rate", max(qs), [thr], a,
                            bool(is_white), {"q": qs, "p_values": ps, "lags": lags,
                                          "randomization_p_values": exact,
                                          "randomization_draws": draws}))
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
    limits, bounds, flagged = [], [], []
    for q, tau in enumerate(taus):
        mm = int(round(tau / h))
        edf = float(allantools.edf_greenhall(alpha=0, d=2, m=mm, N=n, overlapping=True,
                                             modified=False))
        white = 1.0 / np.sqrt(mm)
        lim = white * np.sqrt(stats.chi2.ppf(1 - at, edf) / edf)
        limits.append(float(lim))
        bounds.append([None, None])
        for c in range(2):
            worst = max(worst, rows[c][q] / white)
            if rows[c][q] > lim:
                flagged.append((rows[c][q] / lim, q, c, mm))
    # where Greenhall's limit is exceeded the exact bound decides, the largest excess
    # first, until one is confirmed
    for _, q, c, mm in sorted(flagged, reverse=True):
        bounds[q][c] = circulant_allan_sf(rows[c][q], mm, n, settle_below=at)
        if bounds[q][c] <= at:
            okt = False
            break
    tests.append(TestResult(
        "allan", "Allan deviation of the whitened residuals below the white-noise line "
        "tau^-1/2 (times its chi-square limit) at every octave tau; an excess is rejected "
        "when the exact circulant bound on its probability is below the rate too",
        float(worst),
        [float(max(lim * np.sqrt(int(round(t / h))) for lim, t in zip(limits, taus)))],
        a, bool(okt), {"statistic_is": "largest adev / white line",
                       "tau_s": [float(t) for t in taus], "adev": rows, "limit": limits,
                       "white": [float(1 / np.sqrt(t / h)) for t in taus],
                       "bound_p_values": bounds, "rate_per_tau": at}))
    return tests


def verdict_line(tests):
    bad = [t.name for t in tests if not t.passed]
    return ("record consistent with the model" if not bad else
            "record rejected by: " + ", ".join(bad))
