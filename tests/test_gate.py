"""The CI gate (mcstudy check): its stated false-alarm rate and power, by simulation,
and the model-mismatch cases it must catch."""

from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from scipy import stats
from stats_check import (
    assert_interval_contains,
    assert_interval_not_below,
    assert_rate_at_least,
    assert_rate_at_most,
    clopper_pearson,
)

from mcstudy.estimation.consistency import band_power
from mcstudy.estimation.gate import ALPHA, gate, seeds_for_power
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT

SIZES = (3, 9, 3, 3, 2, 2, 1)
SLICES = tuple(LAYOUT.group_slices[g] for g in LAYOUT.groups)


def _studies(rng, trials, seeds, times, rho):
    """Time-correlated NEES of a consistent estimator: each seed's normalized error is an
    AR(1) process over the grid (correlation ``rho`` between neighbours), N(0, I) at every
    time, so its NEES is chi-square of 23 dof at every time and correlated in time.
    Returns the overall and group ANEES on the grid, shapes (trials, G), (trials, G, 7)."""
    z = np.empty((trials, seeds, times, 23))
    z[:, :, 0] = rng.standard_normal((trials, seeds, 23))
    for g in range(1, times):
        z[:, :, g] = rho * z[:, :, g - 1] + np.sqrt(1 - rho**2) * rng.standard_normal(
            (trials, seeds, 23))
    z2 = z**2
    groups = np.stack([z2[..., s].sum(axis=-1) for s in SLICES], axis=-1)
    return z2.sum(axis=-1).mean(axis=1), groups.mean(axis=1)


@pytest.mark.parametrize("rho", [1.0, 0.6, 0.0])
def test_gate_false_alarm_is_at_most_its_rate_for_correlated_times(rho):
    """Over 1000 simulated studies (20 seeds, 6 grid times) the gate of a consistent
    estimator fails at most 1 % of the time, whether the times are perfectly correlated
    (the smoother: the rate is then the Bonferroni sum's, just under 1 %), partly, or not
    at all (conservative). Test false-alarm rate 1e-3 each (exact binomial region)."""
    rng = np.random.default_rng(int(10 * rho) + 1)
    a, ga = _studies(rng, 1000, 20, 6, rho)
    fails = sum(not gate(x, y, 20, 23, SIZES, LAYOUT.groups).passed for x, y in zip(a, ga))
    print(f"gate false alarm, rho {rho}: {fails}/1000, 99.9% interval "
          f"{clopper_pearson(fails, 1000)}, stated {ALPHA}")
    assert_rate_at_most(fails, 1000, ALPHA, what=f"gate false alarm, rho {rho}")


def overall_power(n_seeds, dof, c, alpha=ALPHA):
    """The gate's power against a NEES inflation ``c`` as its overall test has it, from
    scipy.stats alone: the test at ``alpha / 2`` accepts a time-averaged ANEES inside
    ``[chi2.ppf(alpha / 4, N n), chi2.ppf(1 - alpha / 4, N n)] / N``, and for the smoother
    (perfectly correlated times) that ANEES is ``c chi2(N n) / N``."""
    k = n_seeds * dof
    lo, hi = stats.chi2.ppf([alpha / 4, 1 - alpha / 4], k)
    return float(stats.chi2.cdf(lo / c, k) + stats.chi2.sf(hi / c, k))


def test_gate_power_is_what_it_states_for_the_smoother():
    """Perfectly correlated times (the smoother) at the CI scenario's 200 seeds, NEES
    inflated by 10 % and deflated by 10 %. Exact: the stated power and the overall band
    equal their closed forms from scipy.stats (:func:`overall_power`). Simulated, 500
    studies each from the chi-square of 200 x 23 dof: the overall test's rejection count
    has a 99.9 % Clopper-Pearson interval that contains the closed form (false-alarm rate
    1e-3), and the whole gate (the groups add a little) fails at least as often as
    stated, its interval not below the closed form (5e-4); 3e-3 for the test."""
    rng = np.random.default_rng(12)
    k = 200 * 23
    band = stats.chi2.ppf([ALPHA / 4, 1 - ALPHA / 4], k) / 200
    for c in (1.1, 0.9):
        exact = overall_power(200, 23, c)
        fails = overall = 0
        for _ in range(500):
            e2 = rng.standard_normal((200, 23)) ** 2 * c
            groups = np.stack([e2[:, s].sum(axis=1) for s in SLICES], axis=-1).mean(axis=0)
            g = gate(np.full(3, e2.sum(axis=1).mean()), np.tile(groups, (3, 1)), 200, 23,
                     SIZES, LAYOUT.groups)
            fails += not g.passed
            overall += not g.overall["inside"]
        assert g.power[f"inflation_{c:g}"] == pytest.approx(exact, rel=1e-9, abs=1e-15)
        assert g.overall["band"] == pytest.approx(list(band), rel=1e-12)
        assert exact >= 0.9
        print(f"gate power at {c}: overall test {overall}/500, whole gate {fails}/500, "
              f"99.9% intervals {clopper_pearson(overall, 500)}, "
              f"{clopper_pearson(fails, 500)}, stated {exact:.4f}")
        assert_interval_contains(overall, 500, exact, what=f"overall test's power at {c}")
        assert_interval_not_below(fails, 500, exact, what=f"gate's power at {c}")


def test_gate_statements_and_fields():
    """Exact: the stated power is band_power at alpha/2; 200 seeds give >= 90 % against
    both alternatives (159 is the least that does); every group has its own dof."""
    a = np.full(4, 23.0)
    ga = np.tile(np.array(SIZES, dtype=float), (4, 1))
    g = gate(a, ga, 200, 23, SIZES, LAYOUT.groups)
    assert g.passed and g.diverged == 0 and g.inflation == pytest.approx(1.0)
    assert g.power["inflation_1.1"] == pytest.approx(band_power(200, 23, 1.1, 1 - ALPHA / 2))
    assert min(g.power.values()) >= 0.9
    assert seeds_for_power(23) == 159
    d = g.to_dict()
    assert d["false_alarm"] == ALPHA and set(d["power"]) == {"inflation_0.9", "inflation_1.1"}
    assert [v["dof"] for v in d["groups"].values()] == list(SIZES)
    assert list(d["groups"]) == list(LAYOUT.groups)
    for v in d["groups"].values():
        assert v["alpha"] == pytest.approx(ALPHA / 14) and v["inside"]
        assert v["inflation_ci"][0] < 1.0 < v["inflation_ci"][1]
    assert d["overall"]["alpha"] == ALPHA / 2 and d["overall"]["dof"] == 23
    assert not gate(a, ga, 200, 23, SIZES, LAYOUT.groups, diverged=1).passed
    # one group alone out of its band fails the gate; so does a deflated overall
    bad = ga.copy()
    bad[:, 6] = 2.0                                   # alpha: 1 dof, NEES twice its dof
    assert not gate(a, bad, 200, 23, SIZES, LAYOUT.groups).passed
    assert not gate(0.85 * a, ga, 200, 23, SIZES, LAYOUT.groups).passed
    # an inconsistency at early times only is seen through the time average
    early = a.copy()
    early[:2] = 1.3 * 23
    assert not gate(early, ga, 200, 23, SIZES, LAYOUT.groups).passed


def _ci_variant(tmp_path, truth_noise=None):
    text = (ROOT / "scenarios" / "ci-consistency.toml").read_text()
    if truth_noise is not None:
        text += f"\n[truth]\naccel_noise_mgal_per_rthz = {truth_noise}\n"
    p = Path(tmp_path) / f"ci-{truth_noise}.toml"
    p.write_text(text)
    return p


def weighted_chi2_cdf(x, weights, dof):
    """P(sum_j w_j chi2(dof) <= x), independent chi-squares, by Imhof's inversion formula
    (scipy's quad on the characteristic function; w_j > 0)."""
    w = np.asarray(weights, dtype=float)

    def integrand(u):
        theta = 0.5 * dof * np.sum(np.arctan(w * u)) - 0.5 * x * u
        return np.sin(theta) * np.exp(-0.25 * dof * np.sum(np.log1p((w * u) ** 2))) / u
    from scipy.integrate import quad
    val, _ = quad(integrand, 0.0, np.inf, limit=1000, epsabs=1e-13)
    return 0.5 - val / np.pi


def test_weighted_chi2_cdf_matches_the_chi_square():
    """Exact: equal weights give the scaled chi-square (scipy), also far in the tails."""
    for x in (4400.0, 4600.0, 4900.0, 5100.0):
        assert weighted_chi2_cdf(x, np.full(23, 1.0), 200) == pytest.approx(
            stats.chi2.cdf(x, 4600), abs=1e-10)
    assert weighted_chi2_cdf(3.0 * 4400.0, np.full(23, 3.0), 200) == pytest.approx(
        stats.chi2.cdf(4400.0, 4600), abs=1e-10)


def posterior_eigenvalues(scenario):
    """Eigenvalues of the linear model's posterior covariance of the initial state in
    prior-normalized coordinates, ``(I + sum_k (H_k Phi_k0)^T R^-1 H_k Phi_k0)^-1``,
    summed here from the discretized model (no process noise)."""
    from mcstudy.estimation.covariance import normalized_model
    m = normalized_model(scenario.site, scenario.sensors, scenario.prior, scenario.program)
    cur, info = np.eye(LAYOUT.n), np.eye(LAYOUT.n)
    for k in range(m.phi_dyn.shape[0]):
        cur = cur.copy()
        cur[:3] = m.phi_dyn[k] @ cur
        hk = m.h[k] @ cur
        info += hk.T @ (hk / m.r[:, None])
    return np.linalg.eigvalsh(np.linalg.inv(info))


@pytest.mark.parametrize("truth_noise", [11.0, 9.0])
def test_check_fails_when_the_truth_noise_is_10_percent_off(tmp_path, truth_noise):
    """The CI scenario with the real accelerometer noise 10 % above (below) the filter's.

    Derived here from the linear model, independently of the gate: with the filter's
    normalized posterior P (eigenvalues mu_j, prior I) the estimate's noise share of its
    error covariance is P - P^2, so a noise variance k^2 times the filter's makes the true
    error covariance P + (k^2 - 1)(P - P^2) and each seed's NEES a weighted chi-square with
    weights nu_j = 1 + (k^2 - 1)(1 - mu_j) (mean inflation 1.140 at k = 1.1, 0.873 at 0.9;
    the time-averaged NEES of the smoother is its final one). The sum over the 200 seeds
    is then sum_j nu_j chi2(200) (:func:`weighted_chi2_cdf`; first order for the iterated
    estimator on the nonlinear truth). Checked: the power of the gate's overall band
    against that distribution, computed here, is above 1 - 5e-4 and the check exits 1;
    the observed time-averaged ANEES has a two-sided p-value of at least 5e-4 under it;
    the stated power at 0.9 and 1.1 is its closed form. False-alarm rate below 1e-3."""
    import json

    from mcstudy.cli.main import main
    from mcstudy.cli.run import gate_lines
    path = _ci_variant(tmp_path, truth_noise)
    k2 = (truth_noise / 10.0) ** 2
    nu = 1.0 + (k2 - 1.0) * (1.0 - posterior_eigenvalues(load_scenario(path)))
    assert np.mean(nu) == pytest.approx(1.140 if truth_noise > 10 else 0.873, abs=1e-3)
    lo, hi = stats.chi2.ppf([ALPHA / 4, 1 - ALPHA / 4], 200 * 23)   # band of 200 x ANEES
    miss = weighted_chi2_cdf(hi, nu, 200) - weighted_chi2_cdf(lo, nu, 200)
    assert 0.0 <= miss < 5e-4

    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["check", str(path), "--jobs", "2", "--quiet", "--json"])
    doc = json.loads(buf.getvalue())
    g = doc["estimators"]["iterated"]["gate"]
    assert code == 1 and doc["check"]["failed"] == ["iterated"] and not g["passed"]
    assert gate_lines("iterated", g)[0].startswith("iterated: NEES inflation")
    assert g["overall"]["band"] == pytest.approx([lo / 200, hi / 200], rel=1e-12)
    assert not g["overall"]["inside"]
    f = weighted_chi2_cdf(200 * g["overall"]["statistic"], nu, 200)
    print(f"noise {truth_noise}: predicted inflation {np.mean(nu):.4f}, observed "
          f"{g['inflation']:.4f}, p-value {2 * min(f, 1 - f):.3f}, miss probability {miss:.2e}")
    assert 2 * min(f, 1 - f) >= 5e-4, (g["inflation"], np.mean(nu))
    for c in (0.9, 1.1):
        assert g["power"][f"inflation_{c:g}"] == pytest.approx(overall_power(200, 23, c),
                                                               rel=1e-9)


def test_check_passes_the_unchanged_ci_scenario(tmp_path, capsys):
    """Unchanged (the [truth] noise equal to the filter's): exit 0. Run at a family-wise
    false-alarm rate of 1e-3 (``--false-alarm 0.001``), the suite's per-test rate; `make
    test` runs the same check at the default 1 %."""
    from mcstudy.cli.main import main
    code = main(["check", str(_ci_variant(tmp_path, 10.0)), "--jobs", "2", "--quiet",
                 "--false-alarm", "0.001"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.splitlines()[0].startswith("iterated: NEES inflation")
    assert "check: passed: iterated consistent" in out
    assert load_scenario(_ci_variant(tmp_path)).montecarlo.seeds == 200


@pytest.mark.slow
def test_joint_and_gate_rates_at_scale_on_the_control_case():
    """The issue's measurements at scale, on the real control case (linear truth and
    filter of the CI scenario; exact chi-square, so scaling every NEES by c is the
    alternative 'true error covariance c times the filter's'): the Holm joint verdict
    over 100 batches of 60 seeds rejects at most 5 %; the gate over 50 batches of the CI
    scenario's 200 seeds fails at most 1 % of the consistent batches and at least its
    power (the closed form :func:`overall_power`, which the gate states) of the batches
    inflated by 10 % and deflated by 10 %. Each count
    against its binomial region (test false-alarm rate 1e-3 each)."""
    from dataclasses import replace

    from mcstudy.estimation.consistency import joint_verdict
    from mcstudy.studies.montecarlo import GROUP_DOFS, run_montecarlo
    ci = load_scenario(ROOT / "scenarios" / "ci-consistency.toml")
    joint = 0
    for b in range(100):
        cfg = replace(ci.montecarlo, seeds=60, master_seed=1 + b, truth="linear",
                      estimators=("linear",))
        s = run_montecarlo(ci, cfg, jobs=2).estimators["linear"]
        joint += not joint_verdict(s.anees_final, s.group_anees[-1], 60, 23,
                                   GROUP_DOFS)["consistent"]
    assert_rate_at_most(joint, 100, 0.05, what="Holm joint verdict")
    fails = {1.0: 0, 1.1: 0, 0.9: 0}
    for b in range(50):
        cfg = replace(ci.montecarlo, master_seed=5001 + b, truth="linear",
                      estimators=("linear",))
        s = run_montecarlo(ci, cfg, jobs=2).estimators["linear"]
        for c in fails:
            g = gate(c * s.anees, c * s.group_anees, s.n_seeds, 23, GROUP_DOFS, LAYOUT.groups,
                     diverged=int(np.sum(~(c * s.nees_final <= s.nees_limit))))
            fails[c] += not g.passed
    assert_rate_at_most(fails[1.0], 50, ALPHA, what="gate false alarm")
    for c in (1.1, 0.9):
        assert_rate_at_least(fails[c], 50, overall_power(s.n_seeds, 23, c), what=f"power {c}")


def test_gate_document_is_complete_and_exact():
    """Exact: every field of the gate's document, recomputed from the definitions (bands
    at alpha/2 overall and alpha/14 per group, inclusive edges, the statistics as the
    time averages, intervals, power, equivalence)."""
    from mcstudy.estimation.consistency import anees_band, equivalence, inflation_interval
    rng = np.random.default_rng(0)
    a = 23.0 + rng.standard_normal(5) * 0.3
    ga = np.array(SIZES, dtype=float) * (1.0 + 0.02 * rng.standard_normal((5, 7)))
    g = gate(list(a), ga.tolist(), 150, 23, SIZES, LAYOUT.groups, alpha=0.02)
    d = g.to_dict()
    assert set(d) == {"passed", "false_alarm", "power", "method", "n_seeds", "dof",
                      "inflation", "inflation_ci", "overall", "groups", "diverged",
                      "equivalence"}
    assert d["passed"] is True and d["false_alarm"] == 0.02 and d["n_seeds"] == 150
    assert d["dof"] == 23 and d["diverged"] == 0 and "Bonferroni" in d["method"]
    t = float(np.mean(a))
    assert d["inflation"] == pytest.approx(t / 23, rel=1e-14)
    assert d["inflation_ci"] == pytest.approx(list(inflation_interval(t, 150, 23)), rel=1e-14)
    assert d["equivalence"] == equivalence(t, 150, 23)
    assert d["power"] == {f"inflation_{c:g}": pytest.approx(band_power(150, 23, c, 0.99),
                                                            rel=1e-12) for c in (0.9, 1.1)}
    band = list(anees_band(150, 23, 0.99))
    assert d["overall"] == {"statistic": pytest.approx(t, rel=1e-14), "band": band,
                            "inside": True, "alpha": 0.01, "dof": 23}
    for j, (name, v) in enumerate(d["groups"].items()):
        tg = float(np.mean(ga[:, j]))
        assert v == {"dof": SIZES[j], "statistic": pytest.approx(tg, rel=1e-14),
                     "band": list(anees_band(150, SIZES[j], 1 - 0.01 / 7)), "inside": True,
                     "alpha": pytest.approx(0.01 / 7, rel=1e-14),
                     "inflation": pytest.approx(tg / SIZES[j], rel=1e-14),
                     "inflation_ci": pytest.approx(list(inflation_interval(tg, 150, SIZES[j])),
                                                   rel=1e-14)}
    # the band edges are inside (inclusive), a hair beyond is outside
    lo, hi = band
    for edge, inside in ((lo, True), (hi, True), (np.nextafter(lo, 0), False),
                         (np.nextafter(hi, 99), False)):
        r = gate(np.full(2, edge), ga[:2], 150, 23, SIZES, LAYOUT.groups, alpha=0.02)
        assert r.overall["inside"] is inside and r.passed is inside
    glo, ghi = anees_band(150, 1, 1 - 0.01 / 7)
    for edge, inside in ((glo, True), (ghi, True), (np.nextafter(ghi, 99), False)):
        gg = ga[:2].copy()
        gg[:, 6] = edge
        r = gate(np.full(2, 23.0), gg, 150, 23, SIZES, LAYOUT.groups, alpha=0.02)
        assert r.groups["alpha"]["inside"] is inside and r.passed is inside
