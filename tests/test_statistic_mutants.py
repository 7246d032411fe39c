"""Tests written to kill mutmut's survivors in the modules that compute a verdict, an
interval or a statistic (docs/theory/verdicts.md, "Mutation testing"): each figure a
function reports is recomputed from its definition through an independent route
(scipy's distributions, statsmodels' Ljung-Box, allantools, loops instead of bincount),
on fixed synthetic inputs, so each check is exact (deterministic, no false alarm)."""

from types import SimpleNamespace

import allantools
import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.diagnostic import acorr_ljungbox

from mcstudy.studies.flight import EndToEnd, end_to_end_dict, prediction_power, reliability_rates
from mcstudy.studies.records import Residuals
from mcstudy.studies.residuals import (
    FALSE_ALARM,
    TESTS,
    ljung_box,
    residual_verdict,
    verdict_line,
)
from mcstudy.studies.tolerance import _upper_root


def _residuals(n, rng, gap=None, scale=(1.0, 1.0), step=1.0):
    e = rng.standard_normal((n, 2)) * np.asarray(scale)
    t = np.arange(1.0, n + 1.0) * step
    if gap is not None:                       # steps without a valid measurement
        keep = (t <= gap[0]) | (t > gap[1])
        e, t = e[keep], t[keep]
    nis = np.sum(e * e, axis=1)
    u2 = e * e * np.array([1.02, 0.97])
    return Residuals(e, nis, t, u2, float(nis.sum() + 1.5), 2 * len(t) + 23, "iterated")


def _scenario(duration_s, step_s=1.0, psd=2e-5):
    return SimpleNamespace(sensors=SimpleNamespace(step_s=step_s,
                                                   accel_noise_m_per_s2_per_rthz=psd),
                           program=SimpleNamespace(duration_s=duration_s))


def _expected(res, sc, window_s, alpha):
    """Every figure of the verdict from its definition."""
    a = alpha / 5
    n = len(res.nis)
    out = {}
    lo, hi = stats.chi2.ppf(a / 2, res.dof), stats.chi2.isf(a / 2, res.dof)
    out["nis_overall"] = (res.overall, [lo, hi], lo <= res.overall <= hi)
    starts = list(np.arange(0.0, sc.program.duration_s + 1e-9, window_s))
    ends = starts[1:] + ([sc.program.duration_s] if starts[-1] < sc.program.duration_s - 1e-9
                         else [])
    starts = starts[:len(ends)]
    sums, counts = [], []
    for w, (t0, t1) in enumerate(zip(starts, ends)):
        inw = (res.times_s > t0) & (res.times_s <= t1)
        if w == 0:
            inw |= res.times_s <= t0
        if w == len(ends) - 1:
            inw |= res.times_s > t1
        sums.append(float(res.nis[inw].sum()))
        counts.append(int(inw.sum()))
    used = [c > 0 for c in counts]
    aw = a / sum(used)
    bands = [[stats.chi2.ppf(aw / 2, 2 * c), stats.chi2.isf(aw / 2, 2 * c)] if c else None
             for c in counts]
    inside = [(not u) or (b[0] <= s <= b[1]) for s, b, u in zip(sums, bands, used)]
    z = [abs(((s / (2 * c)) ** (1 / 3) - (1 - 2 / (18 * c))) / np.sqrt(2 / (18 * c)))
         if c else 0.0 for s, c in zip(sums, counts)]
    out["nis_windows"] = (max(z), [stats.norm.isf(aw / 2)], all(inside), sums, counts, bands,
                          starts, sum(not i for i in inside), sum(used))
    lags = min(20, max(1, n // 5))
    lb = [acorr_ljungbox(res.e[:, c], lags=[lags]) for c in range(2)]
    qs = [float(x["lb_stat"].iloc[0]) for x in lb]
    ps = [float(x["lb_pvalue"].iloc[0]) for x in lb]
    out["whiteness"] = (max(qs), [stats.chi2.isf(a / 2, lags)], min(ps) >= a / 2, qs, ps, lags)
    band = [np.sqrt(stats.chi2.ppf(a / 4, n) / n), np.sqrt(stats.chi2.isf(a / 4, n) / n)]
    ratio = [np.sqrt(np.mean(res.u2[:, c])) for c in range(2)]
    far = ratio[int(np.argmax(np.abs(np.log(ratio))))]
    out["noise_level"] = (far, band, all(band[0] <= x <= band[1] for x in ratio), ratio)
    h = sc.sensors.step_s
    adev, taus = [], None
    for c in range(2):
        t, d, _, _ = allantools.oadev(res.e[:, c], rate=1 / h, data_type="freq", taus="octave")
        taus, adev = t[t / h <= n / 10], adev + [d[t / h <= n / 10]]
    at = a / (2 * len(taus))
    lim = []
    for tau in taus:
        m = int(round(tau / h))
        edf = allantools.edf_greenhall(alpha=0, d=2, m=m, N=n, overlapping=True, modified=False)
        lim.append(np.sqrt(stats.chi2.isf(at, edf) / edf) / np.sqrt(m))
    worst = max(float(adev[c][q] * np.sqrt(round(tau / h))) for c in range(2)
                for q, tau in enumerate(taus))
    ok = all(adev[c][q] <= lim[q] for c in range(2) for q in range(len(taus)))
    out["allan"] = (worst, [max(li * np.sqrt(round(t / h)) for li, t in zip(lim, taus))], ok,
                    lim, taus, adev)
    return out, a


CASES = {"white": 1, "gap": 2, "noisy": 3, "short-window": 4, "empty-tail": 5,
         "half-steps": 6, "one-window": 7, "quiet": 8, "octave-end": 9, "short": 10}


@pytest.mark.parametrize("case", list(CASES))
def test_residual_verdict_figures_are_their_definitions(case):
    """Each of the five tests: its statistic, acceptance region, stated rate and decision
    equal the definitions (scipy's chi-square and normal quantiles, statsmodels'
    Ljung-Box, allantools' Allan deviation and Greenhall's dof), the NIS windows counted
    by a loop; a record with a gap (an empty window), one whose last windows are empty,
    a noisy one (rejected), a duration that is not a whole number of windows, one whose
    last window holds one step of 0.5 s, one window for the whole record, residuals half
    the model's size (every Allan ratio below 1), a record whose tenth is an octave (256
    steps of 2560: the longest tau kept) and one of 60 steps (12 lags)."""
    rng = np.random.default_rng(CASES[case])
    n, window, alpha, step = 3000, 600.0, FALSE_ALARM, 1.0
    duration = float(n)
    if case == "gap":
        res = _residuals(n, rng, gap=(1150, 1850))
    elif case == "empty-tail":
        res = _residuals(n, rng, gap=(1700, n))
    elif case == "half-steps":
        n, step = 3601, 0.5
        duration = n * step                          # 1800.5 s: a last window of one step
        res = _residuals(n, rng, step=step)
    elif case == "quiet":
        res = _residuals(n, rng, scale=(0.5, 0.5))
    elif case in ("octave-end", "short"):
        n = duration = {"octave-end": 2560, "short": 60}[case]
        res = _residuals(n, rng)
    elif case == "noisy":
        res = _residuals(n, rng, scale=(1.3, 1.0))
        alpha = 0.2
    else:
        res = _residuals(n, rng)
    if case == "short-window":
        window = 700.0
    if case == "one-window":
        window = 5000.0
    sc = _scenario(duration, step_s=step)
    tests = residual_verdict(res, sc, window_s=window, alpha=alpha)
    exp, a = _expected(res, sc, window, alpha)
    assert [t.name for t in tests] == list(TESTS)
    by = {t.name: t for t in tests}
    for name, t in by.items():
        e = exp[name]
        assert t.false_alarm_rate == pytest.approx(a, rel=1e-15)
        np.testing.assert_allclose(t.statistic, e[0], rtol=1e-9)
        np.testing.assert_allclose(t.threshold, e[1], rtol=1e-9)
        assert t.passed is bool(e[2]), name
        if name in ("whiteness", "allan") and case != "noisy":
            # a rejection of these two also needs an exact p-value or bound below the
            # rate; these white records are far from one, so both rules accept
            assert t.passed and e[2], name
        assert t.to_dict() == {"name": name, "description": t.description,
                               "statistic": t.statistic, "threshold": t.threshold,
                               "false_alarm_rate": t.false_alarm_rate, "passed": t.passed,
                               **t.detail}
        assert isinstance(t.description, str) and len(t.description) > 10
    w = by["nis_windows"].detail
    np.testing.assert_allclose(w["window_nis"], exp["nis_windows"][3], rtol=1e-12)
    assert w["window_steps"] == exp["nis_windows"][4]
    for got, band in zip(w["window_band"], exp["nis_windows"][5]):
        if band is not None:
            np.testing.assert_allclose(got, band, rtol=1e-9)
    np.testing.assert_allclose(w["window_start_s"], exp["nis_windows"][6])
    assert w["rejected_windows"] == exp["nis_windows"][7]
    assert w["windows"] == exp["nis_windows"][8]
    wt = by["whiteness"].detail
    np.testing.assert_allclose(wt["q"], exp["whiteness"][3], rtol=1e-9)
    np.testing.assert_allclose(wt["p_values"], exp["whiteness"][4], rtol=1e-7)
    assert wt["lags"] == exp["whiteness"][5]
    nl = by["noise_level"].detail
    psd = sc.sensors.accel_noise_m_per_s2_per_rthz / 1e-5
    assert nl["scenario_mgal_per_rthz"] == pytest.approx(psd, rel=1e-15)
    np.testing.assert_allclose(nl["estimate_mgal_per_rthz"],
                               [psd * x for x in exp["noise_level"][3]], rtol=1e-12)
    band = exp["noise_level"][1]
    np.testing.assert_allclose(nl["interval_mgal_per_rthz"],
                               [[psd * x / band[1], psd * x / band[0]]
                                for x in exp["noise_level"][3]], rtol=1e-9)
    al = by["allan"].detail
    np.testing.assert_allclose(al["limit"], exp["allan"][3], rtol=1e-9)
    np.testing.assert_allclose(al["tau_s"], exp["allan"][4], rtol=1e-12)
    np.testing.assert_allclose(al["adev"], exp["allan"][5], rtol=1e-12)
    np.testing.assert_allclose(al["white"], 1 / np.sqrt(np.asarray(exp["allan"][4]) / step),
                               rtol=1e-12)
    assert by["nis_overall"].detail["mean_nis"] == pytest.approx(res.overall / len(res.nis))
    bad = [t.name for t in tests if not t.passed]
    assert verdict_line(tests) == ("record consistent with the model" if not bad else
                                   "record rejected by: " + ", ".join(bad))
    if case == "noisy":
        assert not by["noise_level"].passed
    assert by["nis_overall"].description == f"sum of NIS ~ chi2({res.dof})"
    assert by["whiteness"].description.startswith(f"Ljung-Box Q at {wt['lags']} lags")
    if case == "gap":
        assert w["windows"] == len(w["window_steps"]) - 1
    if case == "empty-tail":
        assert w["window_steps"][-2:] == [0, 0] and w["windows"] == 3
    if case == "half-steps":
        assert w["window_steps"][-1] == 1 and w["window_start_s"][-1] == 1800.0
    if case == "one-window":
        assert w["windows"] == 1
    if case == "quiet":
        assert by["allan"].statistic < 0.8
    if case == "octave-end":
        assert al["tau_s"][-1] == 256.0
    if case == "short":
        assert wt["lags"] == 12


def test_residual_verdict_texts_are_the_documented_ones():
    """The descriptions of the five tests in the ``residuals`` documents, word for word
    (a figure in a text is the record's: the dof, the window, the lags)."""
    res = _residuals(3000, np.random.default_rng(1))
    by = {t.name: t for t in residual_verdict(res, _scenario(3000.0), window_s=700.0)}
    assert by["nis_overall"].description == f"sum of NIS ~ chi2({res.dof})"
    assert by["nis_windows"].description == "NIS per 700 s window ~ chi2(2 steps)"
    assert by["nis_windows"].detail["statistic_is"] == (
        "largest |z-score| of a window (Wilson-Hilferty; the decision uses the exact "
        "chi-square band)")
    assert by["whiteness"].description == (
        "Ljung-Box Q at 20 lags, each accelerometer: rejected when both its chi2(20) "
        "p-value and its exact randomization p-value are below the rate")
    assert by["noise_level"].description == (
        "root-PSD of each accelerometer from the residuals over the scenario's (1 under "
        "the model)")
    assert by["noise_level"].detail["statistic_is"] == "ratio of the accelerometer farthest from 1"
    assert by["allan"].description == (
        "Allan deviation of the whitened residuals below the white-noise line tau^-1/2 "
        "(times its chi-square limit) at every octave tau; an excess is rejected when the "
        "exact circulant bound on its probability is below the rate too")
    assert by["allan"].detail["statistic_is"] == "largest adev / white line"


def test_each_verdict_decides_at_its_own_bounds():
    """A statistic on either side of each band's ends flips the decision: the overall
    NIS at its two quantiles (inclusive), the noise ratio just inside and outside."""
    rng = np.random.default_rng(9)
    res = _residuals(2400, rng)
    sc = _scenario(2400.0)
    a = FALSE_ALARM / 5
    lo, hi = stats.chi2.ppf([a / 2, 1 - a / 2], res.dof)
    for value, ok in [(lo, True), (hi, True), (np.nextafter(lo, 0), False),
                      (np.nextafter(hi, np.inf), False)]:
        r = Residuals(res.e, res.nis, res.times_s, res.u2, float(value), res.dof, res.kind)
        assert residual_verdict(r, sc)[0].passed is ok
    n = len(res.nis)
    top = np.sqrt(stats.chi2.ppf(1 - a / 4, n) / n)
    for f, ok in [(0.999, True), (1.001, False)]:
        u2 = np.ones_like(res.u2)
        u2[:, 1] = (f * top) ** 2
        r = Residuals(res.e, res.nis, res.times_s, u2, res.overall, res.dof, res.kind)
        assert residual_verdict(r, sc)[3].passed is ok


def test_ljung_box_is_statsmodels():
    x = np.random.default_rng(2).standard_normal(500)
    x[1:] += 0.3 * x[:-1]
    for lags in (1, 7, 20):
        q, p = ljung_box(x, lags)
        ref = acorr_ljungbox(x, lags=[lags])
        assert q == float(ref["lb_stat"].iloc[0])          # bit for bit, as documented
        assert p == float(ref["lb_pvalue"].iloc[0])


# (the randomization, circulant and Chernoff tests of the residual verdict)

def test_ljung_box_rows_is_ljung_box():
    """Exact: the row-wise statistic of the randomization is :func:`ljung_box`'s."""
    from mcstudy.studies.residuals import ljung_box, ljung_box_rows
    x = np.random.default_rng(3).standard_normal((4, 300))
    x[:, 1:] += 0.2 * x[:, :-1]
    for lags in (1, 20):
        np.testing.assert_allclose(ljung_box_rows(x, lags),
                                   [ljung_box(r, lags)[0] for r in x], rtol=1e-12)


def test_randomization_pvalue_counts_its_draws():
    """Exact: a strongly correlated series exceeds every permutation (p = 1 / (B + 1),
    all 999 draws at level 0.005); a white one stops after the batch in which 5
    permutations reach its Q, the answer above the level, (1 + count) / (1 + draws) as
    counted with statsmodels; the same seed gives the same answer."""
    from mcstudy.studies.residuals import randomization_pvalue
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.standard_normal(200))
    assert randomization_pvalue(x, 20, 0.005) == (1 / 1000, 999, True)
    w = rng.standard_normal(200)
    p, draws, complete = randomization_pvalue(w, 20, 0.005)
    assert not complete and p > 0.005 and draws < 999
    assert randomization_pvalue(w, 20, 0.005) == (p, draws, complete)
    # the count by statsmodels' Ljung-Box of each permuted series, in batches of 200: the
    # draws stop after the batch in which the fifth permutation reaches the record's Q
    from mcstudy.studies.residuals import RANDOMIZATION_SEED, _permutations
    q0 = float(acorr_ljungbox(w, lags=[20])["lb_stat"].iloc[0])
    perms = _permutations(200, 999, RANDOMIZATION_SEED)
    count = 0
    for i, r in enumerate(perms):
        count += float(acorr_ljungbox(w[r], lags=[20])["lb_stat"].iloc[0]) >= q0
        if count == 5:
            break
    stop = 200 * (i // 200 + 1)                  # the end of the fifth one's batch
    count += sum(float(acorr_ljungbox(w[r], lags=[20])["lb_stat"].iloc[0]) >= q0
                 for r in perms[i + 1: stop])
    assert (p, draws) == ((1 + count) / (1 + stop), stop)


def test_allan_variance_is_bounded_by_its_circulant_form():
    """Exact, on a 40-sample series at m = 4: the Allan sum Q over the 33 windows is at
    most the circular sum (the same windows and 7 more); the circular sum's matrix has
    the eigenvalues |DFT(kernel)|^2 the bound uses; the bound lies above the exact tail
    of Q (Imhof on the eigenvalues of Q's own matrix) and is itself the circulant's tail."""
    import allantools

    from mcstudy.estimation.consistency import weighted_chi2_sf
    from mcstudy.studies.residuals import circulant_allan_sf
    n, m = 40, 4
    kernel = np.r_[-np.ones(m), np.ones(m), np.zeros(n - 2 * m)]
    kc = np.stack([np.roll(kernel, j) for j in range(n)])          # circular windows
    k = kc[: n + 1 - 2 * m]                                         # the valid ones
    x = np.random.default_rng(5).standard_normal(n)
    adev = allantools.oadev(x, rate=1.0, data_type="freq", taus=[float(m)])[1][0]
    q = float(np.sum((k @ x) ** 2))
    assert adev ** 2 == pytest.approx(q / (2 * m * m * len(k)), rel=1e-12)
    assert q <= float(np.sum((kc @ x) ** 2))
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(kc.T @ kc)),
                               np.sort(np.abs(np.fft.fft(kernel)) ** 2), atol=1e-9)
    exact = np.linalg.eigvalsh(k @ k.T)
    for ratio in (1.0, 1.5, 2.5):
        a = ratio / np.sqrt(m)
        qa = 2 * m * m * len(k) * a ** 2
        bound = circulant_allan_sf(a, m, n)
        assert weighted_chi2_sf(qa, exact, 1) <= bound
        assert bound >= weighted_chi2_sf(qa, np.abs(np.fft.fft(kernel)) ** 2, 1) - 1e-12
        pairs = np.abs(np.fft.rfft(kernel))[1:] ** 2          # f_k = f_{n-k}: chi2(2) each
        assert bound == pytest.approx(weighted_chi2_sf(qa, pairs, 2), rel=1e-12)


def test_chernoff_bound_lies_above_the_tail_and_settles_the_same_verdicts():
    """Exact: Chernoff's bound is at least the chi-square tail where that is closed form
    (equal weights: chi2 of the summed dof) and at least Imhof's value of the circulant
    Allan tail; where it settles a verdict (at most the rate) Imhof's value does too, so
    the cheap bound changes no verdict of the Allan test."""
    from mcstudy.studies.residuals import chernoff_chi2_sf, circulant_allan_sf
    for dof, k in ((1, 1), (1, 23), (2, 10), (2, 100)):
        for x in (0.5 * dof * k, 2.0 * dof * k, 4.0 * dof * k + 20):
            exact = stats.chi2.sf(x, dof * k)
            assert chernoff_chi2_sf(x, np.full(k, 3.0), dof) >= stats.chi2.sf(x / 3.0, dof * k)
            assert chernoff_chi2_sf(x, np.ones(k), dof) >= exact
    assert chernoff_chi2_sf(1.0, np.ones(5), 2) == 1.0          # below the mean: no bound
    rate = 0.05 / 5 / 8
    for n, m in ((180, 4), (3600, 16), (3600, 256)):
        for ratio in (1.05, 1.2, 1.4, 1.8):
            adev = ratio / np.sqrt(m)
            imhof = circulant_allan_sf(adev, m, n)
            cheap = circulant_allan_sf(adev, m, n, settle_below=rate)
            assert cheap >= imhof - 1e-12, (n, m, ratio)
            assert (cheap <= rate) == (imhof <= rate) or cheap == imhof, (n, m, ratio)


def test_chernoff_bound_is_the_closed_form_minimum_for_equal_weights():
    """Exact: for ``k`` unit weights the bound's minimum over ``t`` is closed form,
    ``exp(-(x - k d) / 2) (x / (k d))^(k d / 2)`` for ``x`` above the mean ``k d``; the
    minimizer finds it to round-off (its default tolerance would leave 1e-11)."""
    from mcstudy.studies.residuals import chernoff_chi2_sf
    for k, dof, x in ((1, 1, 5.0), (23, 1, 60.0), (10, 2, 80.0), (100, 2, 300.0)):
        kd = k * dof
        want = np.exp(-(x - kd) / 2) * (x / kd) ** (kd / 2)
        assert chernoff_chi2_sf(x, np.ones(k), dof) == pytest.approx(want, rel=1e-13, abs=0)


def test_whiteness_rejects_at_a_randomization_p_value_equal_to_the_rate(monkeypatch):
    """A channel whose chi-square p-value rejects is rejected when its randomization
    p-value is at most the rate (equal included) and accepted just above it."""
    from mcstudy.studies import residuals
    rng = np.random.default_rng(6)
    res = _residuals(3000, rng)
    e = res.e.copy()
    e[1:, 0] += 0.5 * e[:-1, 0]                       # channel 0 correlated: chi2 rejects
    res = Residuals(e, res.nis, res.times_s, res.u2, res.overall, res.dof, res.kind)
    sc = _scenario(3000.0)
    for bump, white in [(0, False), (1, True)]:
        monkeypatch.setattr(residuals, "randomization_pvalue", lambda x, lags, level, b=bump: (
            float(np.nextafter(level, 1.0)) if b else level, 999, True))
        t = residual_verdict(res, sc)[2]
        assert t.detail["p_values"][0] < FALSE_ALARM / 10 and t.passed is white
        assert t.detail["randomization_draws"] == [999, 0]


def test_whiteness_randomizes_only_below_the_rate_smallest_p_value_first(monkeypatch):
    """Exact, with Ljung-Box p-values set: a channel is randomized only where its
    chi-square p-value is strictly below the test's rate, the smallest first, and none
    after a rejection."""
    from mcstudy.studies import residuals
    res, sc = _residuals(600, np.random.default_rng(2)), _scenario(600.0)
    rate = FALSE_ALARM / 5 / 2
    for ps, randomized, draws, white in [
            ((0.8 * rate, 1.2 * rate), [0.9, None], [999, 0], True),
            ((rate, 0.9), [None, None], [0, 0], True),
            ((0.5 * rate, 0.2 * rate), [None, 0.0], [0, 999], False),
            ((0.2 * rate, 0.5 * rate), [0.9, 0.9], [999, 999], True)]:
        calls = iter(ps)
        monkeypatch.setattr(residuals, "ljung_box", lambda x, lags, c=calls: (1.0, next(c)))
        answers = iter([0.0] if white is False else [0.9, 0.9])
        monkeypatch.setattr(residuals, "randomization_pvalue",
                            lambda x, lags, level, a=answers: (next(a), 999, True))
        t = residual_verdict(res, sc)[2]
        assert t.name == "whiteness"
        assert t.detail["p_values"] == list(ps)
        assert t.detail["randomization_p_values"] == randomized
        assert t.detail["randomization_draws"] == draws and t.passed is white


def test_allan_excess_bounded_largest_first_until_one_is_confirmed(monkeypatch):
    """Where several taus exceed Greenhall's limit, the exact bound is computed for the
    largest excess (adev over its limit) first and the search stops at the first bound
    at most the rate; the document has every field."""
    from mcstudy.studies import residuals
    rng = np.random.default_rng(4)
    res = _residuals(4000, rng)
    e = res.e.copy()
    e[:, 0] += 0.04 * np.cumsum(rng.standard_normal(4000))
    e[:, 1] += 0.02 * np.cumsum(rng.standard_normal(4000))
    res = Residuals(e, res.nis, res.times_s, res.u2, res.overall, res.dof, res.kind)
    for confirm in (True, False):
        calls = []

        def spy(adev, m, n, settle_below=None, c=calls, ok=confirm):
            c.append((adev, m))
            return 0.0 if ok else 1.0
        monkeypatch.setattr(residuals, "circulant_allan_sf", spy)
        t = residual_verdict(res, _scenario(4000.0))[4]
        d = t.detail
        assert t.name == "allan" and set(d) == {"statistic_is", "tau_s", "adev", "limit",
                                                 "white", "bound_p_values", "rate_per_tau"}
        assert d["rate_per_tau"] == FALSE_ALARM / 5 / (2 * len(d["tau_s"]))
        excess = sorted(((d["adev"][c][q] / d["limit"][q], q, c)
                         for q in range(len(d["tau_s"])) for c in range(2)
                         if d["adev"][c][q] > d["limit"][q]), reverse=True)
        assert len(excess) >= 3 and len({q for _, q, _ in excess}) >= 2
        expect = excess[:1] if confirm else excess
        assert calls == [(d["adev"][c][q], round(d["tau_s"][q])) for _, q, c in expect]
        got = {(q, c) for q in range(len(d["tau_s"])) for c in range(2)
               if d["bound_p_values"][q][c] is not None}
        assert got == {(q, c) for _, q, c in expect} and t.passed is not confirm


def test_permutations_are_the_same_kept_or_drawn_in_batches(monkeypatch):
    """Exact: a table too large to keep is drawn batch by batch from the same stream, so
    the randomization p-value does not depend on the memory limit."""
    from mcstudy.studies import residuals
    kept = np.vstack(list(residuals._permutation_batches(300, 999, 7, 200)))
    monkeypatch.setattr(residuals, "KEEP_PERMUTATIONS", 10)
    drawn = np.vstack(list(residuals._permutation_batches(300, 999, 7, 200)))
    assert kept.shape == (999, 300) and np.array_equal(kept, drawn)
    assert np.array_equal(np.sort(drawn, axis=1), np.broadcast_to(np.arange(300), (999, 300)))
    x = np.cumsum(np.random.default_rng(8).standard_normal(300))
    assert residuals.randomization_pvalue(x, 20, 0.005) == (1 / 1000, 999, True)


def _e2e(n=60, seed=3):
    rng = np.random.default_rng(seed)
    cov = np.array([[4.0e6, 1.0e6], [1.0e6, 1.0e6]])
    err = rng.multivariate_normal([0.0, 0.0], cov, size=n)
    return EndToEnd(np.linalg.norm(err, axis=1), float(np.sqrt(np.trace(cov))), cov, 1800.0)


def test_end_to_end_figures_are_their_definitions():
    """RMS, Satterthwaite dof, the RMS interval, reliability and its Clopper-Pearson
    interval, the prediction's power, the percentiles and the ECDF of the JSON."""
    e = _e2e()
    n = len(e.errors_m)
    lam = np.linalg.eigvalsh(e.predicted_cov_m2)
    nu = n * lam.sum() ** 2 / np.sum(lam ** 2)
    rms = np.sqrt(np.mean(e.errors_m ** 2))
    assert e.rms_m == pytest.approx(rms, rel=1e-14)
    assert e.dof == pytest.approx(nu, rel=1e-12)
    for level in (None, 0.95, 0.9):               # None: the default, 95 %
        q = (1 - (level or 0.95)) / 2
        lo, hi = e.rms_interval_m() if level is None else e.rms_interval_m(level)
        assert lo == pytest.approx(rms * np.sqrt(nu / stats.chi2.isf(q, nu)), rel=1e-9)
        assert hi == pytest.approx(rms * np.sqrt(nu / stats.chi2.ppf(q, nu)), rel=1e-9)
    k = int(np.sum(e.errors_m < e.threshold_m))
    assert 0 < k < n
    assert e.reliability == pytest.approx(k / n, rel=1e-15)
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    np.testing.assert_allclose(e.reliability_interval(), [ci.low, ci.high], rtol=1e-9)
    ci90 = stats.binomtest(k, n).proportion_ci(0.9, method="exact")
    np.testing.assert_allclose(e.reliability_interval(0.9), [ci90.low, ci90.high], rtol=1e-9)
    lo95, hi95 = stats.chi2.ppf(0.025, nu), stats.chi2.ppf(0.975, nu)
    pw = prediction_power(e)
    assert set(pw) == {"rms_ratio_1.1", "rms_ratio_0.909"}
    for key, r in (("rms_ratio_1.1", 1.1), ("rms_ratio_0.909", 1 / 1.1)):
        ref = stats.chi2.sf(hi95 / r ** 2, nu) + stats.chi2.cdf(lo95 / r ** 2, nu)
        assert pw[key] == pytest.approx(ref, rel=1e-9)
    assert prediction_power(e, 1.3)["rms_ratio_1.3"] == pytest.approx(
        stats.chi2.sf(hi95 / 1.69, nu) + stats.chi2.cdf(lo95 / 1.69, nu), rel=1e-9)
    d = end_to_end_dict(e)
    km = 1000.0
    assert d["rms_position_km"] == pytest.approx(rms / km, rel=1e-14)
    np.testing.assert_allclose(d["rms_position_ci_km"], np.array(e.rms_interval_m()) / km,
                               rtol=1e-14)
    assert d["predicted_km"] == pytest.approx(e.predicted_m / km, rel=1e-14)
    lo, hi = e.rms_interval_m()
    assert d["prediction_inside_ci"] is bool(lo <= e.predicted_m <= hi)
    for p, v in d["percentiles_km"].items():
        assert v == pytest.approx(np.percentile(e.errors_m, int(p)) / km, rel=1e-14)
    assert list(d["percentiles_km"]) == ["1", "5", "25", "50", "75", "95", "99"]
    rel = d["reliability"]
    assert rel["threshold_km"] == pytest.approx(1.8) and rel["fraction"] == e.reliability
    np.testing.assert_allclose(rel["ci"], [ci.low, ci.high], rtol=1e-9)
    assert rel["false_alarm"] == 0.05
    assert rel["power"] == reliability_rates(n, e.reliability)["power"]
    assert d["prediction_false_alarm"] == 0.05 and d["prediction_power"] == pw
    np.testing.assert_allclose(d["ecdf"]["error_km"], np.sort(e.errors_m) / km, rtol=1e-14)
    np.testing.assert_allclose(d["ecdf"]["probability"], np.arange(1, n + 1) / n, rtol=1e-14)


@pytest.mark.parametrize("attitude", ["calibration", "prior", "level-azimuth-prior"])
def test_end_to_end_flies_each_seed_with_its_residual_errors(attitude, site):
    """Each seed's horizontal error at the end is ``|P T (truth - estimate)|`` (``P`` the
    position rows at the end, ``T`` the take-off map of the calibrated attitude, built
    with the prior's misalignment sigmas and ``L_end^T``); the prediction is the
    covariance flight's final RMS, its covariance ``P p0 P^T``; the threshold in m."""
    from mcstudy.config.scenario import FlightConfig
    from mcstudy.model.flight import initial_covariance, position_rows
    from mcstudy.studies.flight import end_to_end
    rng = np.random.default_rng(7)
    g, n = 3, 5
    model = SimpleNamespace(times_s=60.0 * np.arange(g), lat=np.full(g, 0.8),
                            phi0=rng.standard_normal((g, 27, 27)), c_pn=np.eye(3))
    a = rng.standard_normal((23, 23))
    cov = a @ a.T
    l_end = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    prior_sd = 1.0 + rng.random(23)
    result = SimpleNamespace(
        config=FlightConfig(calibrated_attitude=attitude, reliability_threshold_km=1.5),
        posterior_cov=cov, model=model,
        calibrated=SimpleNamespace(rms_position_m=np.array([1.0, 2.0, 3.5])))
    true, est = rng.standard_normal((n, 23)), rng.standard_normal((n, 23))
    e = end_to_end(result, list(true), list(est), list(prior_sd), l_end, site)
    p0, t = initial_covariance(attitude, cov, site, np.eye(3), beta_sd=prior_sd[:3],
                               beta_to_nav=l_end.T)
    pos = position_rows(model)[-1]
    want = [np.hypot(*(pos @ t @ (true[i] - est[i]))) for i in range(n)]
    np.testing.assert_allclose(e.errors_m, want, rtol=1e-12)
    assert type(e.predicted_m) is float and e.predicted_m == 3.5
    np.testing.assert_allclose(e.predicted_cov_m2, pos @ p0 @ pos.T, rtol=1e-12)
    assert e.threshold_m == 1500.0


def test_end_to_end_ends_are_inclusive_and_the_threshold_is_strict():
    """``prediction_inside_ci`` holds with the prediction at either end of the RMS
    interval and not one ulp outside; a seed whose error equals the threshold is not
    reliable (the fraction counts errors strictly below it, in both the fraction and its
    interval)."""
    from dataclasses import replace
    e = _e2e()
    lo, hi = e.rms_interval_m()
    for pred, inside in [(lo, True), (hi, True), (np.nextafter(lo, 0.0), False),
                         (np.nextafter(hi, np.inf), False)]:
        assert end_to_end_dict(replace(e, predicted_m=pred))["prediction_inside_ci"] is inside
    at = replace(e, threshold_m=float(np.sort(e.errors_m)[20]))     # 20 strictly below
    assert at.reliability == 20 / 60
    ci = stats.binomtest(20, 60).proportion_ci(0.95, method="exact")
    np.testing.assert_allclose(at.reliability_interval(), [ci.low, ci.high], rtol=1e-9)


def test_reliability_power_is_the_binomial_power():
    """The reliability interval's power: the smaller of the probabilities that the
    Clopper-Pearson interval excludes the fraction 0.1 below and 0.1 above the true one,
    summed over the binomial outcomes with scipy."""
    n, f = 40, 0.7
    got = reliability_rates(n, f)
    assert got["false_alarm"] == 0.05
    power = {}
    for k in range(n + 1):
        ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        for q in (f - 0.1, f + 0.1):
            power[q] = power.get(q, 0.0) + stats.binom.pmf(k, n, f) * (
                not ci.low <= q <= ci.high)
    power = min(power.values())
    assert got["power"]["shift_0.1"] == pytest.approx(power, rel=1e-6)


def test_upper_root_is_the_largest_level_within_the_limit():
    """The bracket doubles from ``start`` and brentq finds the root to 1e-10; a function
    still below 0 when the bracket passes the limit gives None; a root at the first
    bracket end is found."""
    # (a root of 3.7e-14: the tolerance is relative to the bracket, not brentq's default
    # absolute 2e-12)
    for root, start in [(3.7, 1.0), (3.7, 0.01), (1e-6, 1.0), (123.0, 0.5), (1.0, 1.0),
                        (1e-6, 1e-7), (3.7e-14, 1e-14)]:
        got = _upper_root(lambda x: x - root, start)
        assert got == pytest.approx(root, rel=1e-9, abs=0)
    # the bracket doubles, and the limit bounds its upper end: a root at 50 is inside the
    # last bracket (32, 64] of the limit 64; at 70 the bracket (64, 128] passes 100
    assert _upper_root(lambda x: x - 50.0, 1.0, limit_factor=64.0) == pytest.approx(50.0)
    assert _upper_root(lambda x: x - 70.0, 1.0, limit_factor=100.0) is None
    assert _upper_root(lambda x: x - 1e9, 1.0) is None
    assert _upper_root(lambda x: x - 60.0, 1.0, limit_factor=100.0) == pytest.approx(60.0)
    assert _upper_root(lambda x: x - 130.0, 1.0, limit_factor=100.0) is None


@pytest.mark.parametrize("scale, start_factor", [(1e-3, 3.0), (100.0, 1.0 / 3.0), (1e-8, 1.0)])
def test_predicted_anees_interval_does_not_depend_on_its_start(monkeypatch, scale,
                                                                start_factor):
    """The interval's ends are the quantiles of ``sum_i lam_i chi2_i(seeds) / seeds``
    whatever the Satterthwaite start: with the start 3 times too large (the lower
    bracket end is halved until it holds the root) or 3 times too small (the upper end
    is doubled), 23 equal eigenvalues ``scale`` give the exact
    scaled chi-square quantiles of 23 x 20 degrees of freedom. The scales keep the
    quantiles below 0.5 and above 2, away from any fixed bracket end; at 1e-8 the
    root's tolerance must be relative to the quantile's size."""
    from mcstudy.studies import tolerance
    real = tolerance.satterthwaite
    monkeypatch.setattr(tolerance, "satterthwaite",
                        lambda s, s2, n: (real(s, s2, n)[0] * start_factor, real(s, s2, n)[1]))
    lo, hi = tolerance.predicted_anees_interval(scale * np.eye(23), 20)
    np.testing.assert_allclose([lo, hi], scale * stats.chi2.ppf([5e-4, 1 - 5e-4], 460) / 20,
                               rtol=1e-11)


def test_trace_nees_is_the_trace_of_the_product():
    """The expected NEES ``trace(P_filter^-1 P_true)`` as a float."""
    from mcstudy.studies.tolerance import _trace_nees
    a, b = np.array([[2.0, 1.0], [0.5, 3.0]]), np.array([[1.0, 4.0], [2.0, 7.0]])
    got = _trace_nees(a, b)
    assert type(got) is float and got == 2.0 + 2.0 + 2.0 + 21.0


# --- the Monte Carlo reduction ----------------------------------------------------------

def _small():
    from conftest import small_scenario_text

    import tomllib

    from mcstudy.io.scenario import parse_scenario
    return parse_scenario(tomllib.loads(small_scenario_text(
        "small", "[montecarlo]\nseeds = 5\nmaster_seed = 5\ngrid_every_s = 120\n")))


def test_the_fold_is_the_mean_over_seeds_of_the_chunk():
    """The run's summary of 5 seeds folded in chunks of 2 equals the means over the
    seeds of one chunk of all 5 (errors, sds, NEES, group NEES on the whole grid), its
    per-seed arrays are the chunk's, and the JSON parameters are those figures in file
    units."""
    from dataclasses import replace

    from mcstudy.estimation.consistency import rms_ratio_interval
    from mcstudy.model.errormodel import LAYOUT
    from mcstudy.studies.montecarlo import run_chunk, run_montecarlo, summary_dict
    sc = _small()
    cfg = replace(sc.montecarlo, chunk_size=2)
    res = run_montecarlo(sc, cfg)
    chunk = run_chunk(sc, cfg, np.arange(5))
    sd0 = res.estimators["linear"].mean_sd[0] / 1.0       # prior sigmas, SI (t_0: sd = 1)
    np.testing.assert_allclose(res.true_final, chunk.true_final, rtol=1e-15)
    doc = summary_dict(res)
    for name, s in res.estimators.items():
        d = chunk.per_estimator[name]
        err, sd = d["err"], d["sd"]
        np.testing.assert_allclose(s.mean_error, err.mean(0) * sd0, rtol=1e-9, atol=1e-300)
        np.testing.assert_allclose(s.rms_error, np.sqrt((err ** 2).mean(0)) * sd0, rtol=1e-9)
        np.testing.assert_allclose(s.mean_sd, sd.mean(0) * sd0, rtol=1e-9)
        np.testing.assert_allclose(s.rms_over_sd, np.sqrt(((err / sd) ** 2).mean(0)), rtol=1e-9)
        np.testing.assert_allclose(s.anees, d["nees"].mean(0), rtol=1e-12)
        np.testing.assert_allclose(s.group_anees, d["group_nees"].mean(0), rtol=1e-12)
        np.testing.assert_array_equal(s.nees_final, d["nees"][:, -1])
        np.testing.assert_array_equal(s.group_nees_final, d["group_nees"][:, -1])
        np.testing.assert_array_equal(s.nees_grid, d["nees"].astype(np.float32))
        np.testing.assert_array_equal(s.estimate_final, d["estimate_final"])
        np.testing.assert_array_equal(s.iterations, d["iterations"])
        np.testing.assert_array_equal(s.converged, d["converged"])
        np.testing.assert_array_equal(s.finite, d["finite"])
        assert s.n_seeds == 5 and s.anees_final == float(s.anees[-1])
        e = doc["estimators"][name]
        lo, hi = rms_ratio_interval(s.rms_over_sd[-1], 5)
        for i, p in enumerate(e["parameters"]):
            u = LAYOUT.to_si[i]
            assert p["label"] == LAYOUT.labels[i] and p["unit"] == LAYOUT.units[i]
            assert p["mean_error"] == pytest.approx(s.mean_error[-1, i] / u, rel=1e-14)
            assert p["rms_error"] == pytest.approx(s.rms_error[-1, i] / u, rel=1e-14)
            assert p["mean_sd"] == pytest.approx(s.mean_sd[-1, i] / u, rel=1e-14)
            assert p["rms_over_sd"] == s.rms_over_sd[-1, i]
            assert p["rms_over_sd_ci"] == [lo[i], hi[i]]
        assert e["anees"] == s.anees_final and e["anees_band"] == list(s.band())
        assert e["mean_iterations"] == pytest.approx(np.mean(s.iterations))
        assert e["diverged"] == s.diverged and e["divergence"] == s.divergence
        assert e["expected_consistent"] == (name in cfg.expected())
    assert doc["seeds"] == 5 and doc["final_time_s"] == float(res.times_s[-1])
    from mcstudy import __version__
    from mcstudy.estimation.gate import gate
    from mcstudy.studies.montecarlo import GROUP_DOFS, gate_summary
    assert (res.scenario, res.scenario_hash, res.version) == (sc.name, sc.hash, __version__)
    assert res.scheme == sc.calibration.scheme == "open-loop"
    assert isinstance(res.wall_time_s, float) and 0.0 < res.wall_time_s < 3600.0
    assert [s.name for s in res.estimators.values()] == list(res.estimators)
    for name, s in res.estimators.items():
        for alpha in (None, 0.05):
            kw = {} if alpha is None else {"alpha": alpha}
            want = gate(s.anees, s.group_anees, 5, LAYOUT.n, GROUP_DOFS, LAYOUT.groups,
                        diverged=s.diverged, alpha=alpha or 0.01).to_dict()
            assert gate_summary(s, **kw).to_dict() == want
        assert doc["estimators"][name]["gate"] == gate_summary(s).to_dict()
    assert np.all(res.estimators["linear"].mean_sd[0] == sd0)


def test_the_result_carries_its_scenario_and_the_means_over_the_seeds():
    """``_result`` of seeds folded one at a time: the scenario's name, hash and
    calibration scheme (here closed-loop, not the default), the configuration, the grid
    times, the true finals and the wall time as given, and the means over the seeds."""
    from mcstudy import __version__
    from mcstudy.studies.montecarlo import GROUP_SLICES, _Accumulator, _result
    rng = np.random.default_rng(5)
    k, g, n = 4, 3, 23
    r = {"err": rng.standard_normal((k, g, n)), "sd": 1.0 + rng.random((k, g, n)),
         "nees": 30.0 * rng.random((k, g)), "group_nees": rng.random((k, g, len(GROUP_SLICES))),
         "estimate_final": rng.standard_normal((k, n)), "iterations": np.arange(k) + 2,
         "converged": np.array([True, False, True, True]),
         "finite": np.array([True, True, False, True])}
    acc = _Accumulator((g, n))
    for i in range(k):
        acc.add(r, i)
    sd = 1.0 + rng.random(n)
    st = SimpleNamespace(model=SimpleNamespace(prior_sd=sd, disc=SimpleNamespace(
        times_s=2.0 * np.arange(10.0))), steps=np.array([0, 4, 9]))
    sc = SimpleNamespace(name="s", hash="h1", calibration=SimpleNamespace(scheme="closed-loop"))
    res = _result(sc, "the config", st, {"linear": acc}, [[1.0, 2.0]], 12.5)
    assert (res.scenario, res.scenario_hash, res.version, res.config, res.scheme,
            res.wall_time_s) == ("s", "h1", __version__, "the config", "closed-loop", 12.5)
    np.testing.assert_array_equal(res.times_s, [0.0, 8.0, 18.0])
    assert isinstance(res.true_final, np.ndarray)
    np.testing.assert_array_equal(res.true_final, [[1.0, 2.0]])
    s = res.estimators["linear"]
    assert s.name == "linear" and s.n_seeds == k
    np.testing.assert_allclose(s.mean_error, r["err"].mean(0) * sd, rtol=1e-14)
    np.testing.assert_allclose(s.rms_error, np.sqrt((r["err"] ** 2).mean(0)) * sd, rtol=1e-14)
    np.testing.assert_allclose(s.mean_sd, r["sd"].mean(0) * sd, rtol=1e-14)
    np.testing.assert_allclose(s.rms_over_sd, np.sqrt(((r["err"] / r["sd"]) ** 2).mean(0)),
                               rtol=1e-14)
    np.testing.assert_allclose(s.anees, r["nees"].mean(0), rtol=1e-14)
    np.testing.assert_allclose(s.group_anees, r["group_nees"].mean(0), rtol=1e-14)
    for key, want in (("nees_final", r["nees"][:, -1]),
                      ("group_nees_final", r["group_nees"][:, -1]),
                      ("nees_grid", r["nees"].astype(np.float32)),
                      ("estimate_final", r["estimate_final"]), ("iterations", r["iterations"]),
                      ("converged", r["converged"]), ("finite", r["finite"])):
        got = getattr(s, key)
        assert got.dtype == want.dtype, key
        np.testing.assert_array_equal(got, want)


def test_the_gate_document_states_its_method_and_uses_the_gate_margin(monkeypatch):
    """The ``gate`` object's ``method`` text, word for word, and the equivalence margin
    is the gate module's :data:`EQUIVALENCE_MARGIN` (replaced here to see it used)."""
    from mcstudy.estimation import gate as gate_module
    from mcstudy.model.errormodel import LAYOUT
    from mcstudy.studies.montecarlo import GROUP_DOFS
    args = (np.full(4, 23.0), np.tile(np.asarray(GROUP_DOFS, dtype=float), (4, 1)), 50,
            LAYOUT.n, GROUP_DOFS, LAYOUT.groups)
    d = gate_module.gate(*args).to_dict()
    assert d["method"] == ("weighted Bonferroni: overall alpha/2, each group alpha/2/7; "
                           "time-averaged NEES, chi2(N dof)/N band")
    assert d["equivalence"]["margin"] == [0.9025, 1.1025]
    monkeypatch.setattr(gate_module, "EQUIVALENCE_MARGIN", (0.5, 2.0))
    assert gate_module.gate(*args).to_dict()["equivalence"]["margin"] == [0.5, 2.0]


def test_divergence_counts_each_cause():
    """Diverged seeds: non-finite, not converged, or a final NEES beyond the chi-square
    quantile of probability 1 - 1e-12 (23 dof); NaN counts as beyond; each listed once."""
    from mcstudy.studies.montecarlo import EstimatorSummary
    limit = stats.chi2.ppf(1.0 - 1e-12, 23)
    nees = np.array([10.0, limit, np.nextafter(limit, np.inf), np.nan, 5.0, 7.0, 1e9])
    finite = np.array([True, True, True, True, False, True, True])
    conv = np.array([True, True, True, True, True, False, True])
    z = np.zeros((1, 23))
    s = EstimatorSummary("x", z, z, z, z, np.zeros(1), np.zeros((1, 7)), nees,
                         np.zeros((7, 7)), np.zeros((7, 1)), np.zeros((7, 23)),
                         np.ones(7, dtype=int), conv, finite)
    assert s.nees_limit == pytest.approx(limit, rel=1e-9)
    d = s.divergence
    assert d == {"non_finite": 1, "not_converged": 1, "nees_beyond_limit": 3,
                 "nees_limit": s.nees_limit, "seeds": [2, 3, 4, 5, 6]}
    assert s.diverged == 5
    from mcstudy.studies.montecarlo import gate_summary
    assert gate_summary(s).to_dict()["diverged"] == 5


# --- NEES of many seeds -------------------------------------------------------------------

def test_fast_nees_takes_the_compiled_kernel_for_contiguous_groups(monkeypatch):
    """``nees_and_groups`` calls the kernel twice (the whole state, then the groups) for
    shared and per-seed covariances; groups that do not tile the state, or a covariance
    of another seed count, go to numpy without calling it."""
    from mcstudy.estimation import fastnees
    from mcstudy.estimation.consistency import group_nees, nees
    from mcstudy.studies.montecarlo import GROUP_SLICES
    kernel, calls = fastnees._nees_kernel, []

    def spy(err, cov, bounds, out, ok):
        calls.append((bounds.tolist(), cov.shape[0]))
        return kernel(err, cov, bounds, out, ok)
    monkeypatch.setattr(fastnees, "_nees_kernel", spy)
    rng = np.random.default_rng(8)
    S, G, n = 4, 3, 23
    bounds = [s.start for s in GROUP_SLICES] + [GROUP_SLICES[-1].stop]
    for lead in (1, S):
        a = rng.standard_normal((lead, G, n, n))
        cov = a @ np.swapaxes(a, -1, -2) + np.eye(n)
        err = rng.standard_normal((S, G, n))
        calls.clear()
        full, groups = fastnees.nees_and_groups(err, cov, GROUP_SLICES)
        assert calls == [([0, n], lead), (bounds, lead)]
        np.testing.assert_allclose(full, nees(err, cov), rtol=1e-12)
        np.testing.assert_allclose(groups, group_nees(err, cov, GROUP_SLICES), rtol=1e-12)
        assert full.shape == (S, G) and groups.shape == (S, G, len(GROUP_SLICES))
    for gapped in ((slice(0, 3), slice(5, 23)), (slice(0, 3), slice(3, 12), slice(14, 23)),
                   (slice(3, 12), slice(12, 23)), (slice(0, 3), slice(3, 22))):
        calls.clear()
        full, groups = fastnees.nees_and_groups(err, cov, gapped)
        assert calls == []
        np.testing.assert_array_equal(full, nees(err, cov))
        np.testing.assert_array_equal(groups, group_nees(err, cov, gapped))
    calls.clear()
    fastnees.nees_and_groups(err, cov, (slice(0, n),))        # one group: the whole state
    assert calls == [([0, n], S), ([0, n], S)]
    calls.clear()
    with pytest.raises(ValueError):
        fastnees.nees_and_groups(err, cov[:2], GROUP_SLICES)     # numpy's broadcast error
    with pytest.raises(ValueError):
        fastnees.nees_and_groups(err, cov, ())                   # no group: numpy's stack
    assert calls == []


def test_fast_nees_kernels_are_the_numpy_factor_and_solve():
    """The Cholesky factor of a block is numpy's, the whitened norm is that of scipy's
    triangular solve, both to round-off; a matrix with a pivot that is zero, negative or
    not a number has no factor."""
    from scipy.linalg import solve_triangular

    from mcstudy.estimation import fastnees
    rng = np.random.default_rng(5)
    n = 9
    a = rng.standard_normal((n, n))
    cov = a @ a.T + 0.5 * np.eye(n)
    for lo, m in ((0, n), (2, 4), (8, 1)):
        L = np.full((n, n), np.nan)
        assert fastnees._cholesky_into(cov, lo, m, L) is True
        ref = np.linalg.cholesky(cov[lo:lo + m, lo:lo + m])
        np.testing.assert_allclose(np.tril(L[:m, :m]), ref, rtol=1e-13, atol=1e-14)
        e = rng.standard_normal(n)
        y = np.empty(n)
        got = fastnees._whitened_norm2(np.tril(ref), e, lo, m, y)
        want = solve_triangular(ref, e[lo:lo + m], lower=True)
        np.testing.assert_allclose(y[:m], want, rtol=1e-13)
        np.testing.assert_allclose(got, want @ want, rtol=1e-13)
    L = np.empty((3, 3))
    for bad in (np.diag([1.0, 0.0, 1.0]), np.diag([1.0, 1.0, -1.0]),
                np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
                np.diag([1.0, np.nan, 1.0])):
        assert fastnees._cholesky_into(bad, 0, 3, L) is False


def test_fast_nees_leaves_a_matrix_without_a_factor_to_numpy():
    """Where one grid time's covariance (shared) or one seed's (per seed) is indefinite,
    or one group block of it is, those entries are numpy's ``nees`` to the bit and the
    others are the kernel's."""
    from mcstudy.estimation import fastnees
    from mcstudy.estimation.consistency import group_nees, nees
    from mcstudy.studies.montecarlo import GROUP_SLICES
    rng = np.random.default_rng(21)
    S, G, n = 3, 4, 23
    for lead in (1, S):
        a = rng.standard_normal((lead, G, n, n))
        cov = a @ np.swapaxes(a, -1, -2) + np.eye(n)
        err = rng.standard_normal((S, G, n))
        c = 0 if lead == 1 else 1                     # a seed with others after it
        cov[c, 2, 4, 4] = -50.0                       # the block 3:12 and the whole state
        full, groups = fastnees.nees_and_groups(err, cov, GROUP_SLICES)
        ref_full, ref_groups = nees(err, cov), group_nees(err, cov, GROUP_SLICES)
        bad = np.zeros((S, G), dtype=bool)
        bad[(slice(None) if lead == 1 else c), 2] = True
        np.testing.assert_array_equal(full[bad], ref_full[bad])
        np.testing.assert_array_equal(groups[bad, 1], ref_groups[bad, 1])
        np.testing.assert_allclose(full, ref_full, rtol=1e-10)
        np.testing.assert_allclose(groups, ref_groups, rtol=1e-10)
        assert not np.array_equal(full[~bad], ref_full[~bad])     # the kernel's own bits
