"""The CI gate (mcstudy check): its stated false-alarm rate and power, by simulation,
and the model-mismatch cases it must catch."""

from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from stats_check import assert_rate_at_least, assert_rate_at_most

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
    assert_rate_at_most(fails, 1000, ALPHA, what=f"gate false alarm, rho {rho}")


def test_gate_power_is_what_it_states_for_the_smoother():
    """Perfectly correlated times (the smoother) at the CI scenario's 200 seeds: the gate
    fails a NEES inflated by 10 % and one deflated by 10 % at least as often as its stated
    power (which is the overall test's; the groups add a little). 500 studies each;
    test false-alarm rate 1e-3 each. Simulated from the chi-square of 200 x 23 dof."""
    rng = np.random.default_rng(12)
    for c in (1.1, 0.9):
        fails = 0
        for _ in range(500):
            e2 = rng.standard_normal((200, 23)) ** 2 * c
            groups = np.stack([e2[:, s].sum(axis=1) for s in SLICES], axis=-1).mean(axis=0)
            g = gate(np.full(3, e2.sum(axis=1).mean()), np.tile(groups, (3, 1)), 200, 23,
                     SIZES, LAYOUT.groups)
            fails += not g.passed
        stated = g.power[f"inflation_{c:g}"]
        assert stated >= 0.9
        assert_rate_at_least(fails, 500, stated, what=f"power at {c}")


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


@pytest.mark.parametrize("truth_noise", [11.0, 9.0])
def test_check_fails_when_the_truth_noise_is_10_percent_off(tmp_path, capsys, truth_noise):
    """The CI scenario with the real accelerometer noise 10 % above (below) the filter's:
    the expected NEES inflation is 1 + 0.21 f (1 - 0.19 f) with f = 0.67 the noise share
    of the posterior information, i.e. 1.14 (0.873); the gate's power there is 0.9997
    (0.9999), so this test fails by chance with probability below 3e-4."""
    from mcstudy.cli.main import main
    code = main(["check", str(_ci_variant(tmp_path, truth_noise)), "--jobs", "2", "--quiet"])
    out = capsys.readouterr().out
    assert code == 1, out
    assert "check: FAILED: iterated" in out and "NEES inflation" in out.splitlines()[0]
    c = 1 + 0.21 * 0.67 if truth_noise > 10 else 1 - 0.19 * 0.67
    assert band_power(200, 23, c, 1 - ALPHA / 2) > 1 - 3e-4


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
    stated power of the batches inflated by 10 % and deflated by 10 %. Each count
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
        assert_rate_at_least(fails[c], 50, g.power[f"inflation_{c:g}"], what=f"power {c}")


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
