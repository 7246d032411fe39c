"""Model mismatch: the [truth] and [filter] sections, the processes, the suboptimal-filter
covariance analysis, and tolerance (issue 15)."""

import json

import numpy as np
import pytest
from conftest import mcstudy_in_process, small_scenario_text

from mcstudy.estimation.kalman import NumericalHealthError
from mcstudy.io.scenario import parse_scenario
from mcstudy.studies.montecarlo import run_chunk

SMALL = small_scenario_text("small-mismatch", """\
[montecarlo]
seeds = 8
master_seed = 5
grid_every_s = 120
chunk_size = 4
""")


def scenario(extra="", text=SMALL):
    import tomllib
    return parse_scenario(tomllib.loads(text + extra), "small.toml")


def _run_cli(tmp_path, text, *args):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return mcstudy_in_process(*args, p, cwd=tmp_path)      # (no interpreter start-up)


@pytest.mark.parametrize("truth", ["nonlinear", "linear"])
def test_truth_noise_level_scales_the_noise_only(truth):
    """[truth] accel_noise_mgal_per_rthz scales the truth's noise (same draws); the
    filter keeps the [sensors] level."""
    from dataclasses import replace
    base = scenario()
    loud = scenario("\n[truth]\naccel_noise_mgal_per_rthz = 25.0\n")
    quiet = scenario("\n[truth]\naccel_noise_mgal_per_rthz = 1e-7\n")
    assert loud.hash != base.hash
    assert loud.sensors == base.sensors
    cfg = replace(base.montecarlo, truth=truth, estimators=("linear",))
    idx = np.arange(3)
    zb, zl, zq = (_z(sc, cfg, idx) for sc in (base, loud, quiet))
    np.testing.assert_allclose(zl - zq, (25 - 1e-7) / (10 - 1e-7) * (zb - zq), rtol=1e-6,
                               atol=1e-14)


def _z(sc, cfg, idx):
    from mcstudy.sim.truth import simulate_linear, simulate_nonlinear
    from mcstudy.studies.montecarlo import _setup, draw_batch
    st = _setup(sc, cfg)
    m = st.model
    params, noise = draw_batch(m.prior_sd, sc.truth.noise_sd_m_per_s2(sc.sensors),
                               m.phi_dyn.shape[0], cfg.master_seed, idx)
    if cfg.truth == "nonlinear":
        return simulate_nonlinear(st.inputs, params, noise).z
    return simulate_linear(m.disc, params, noise).z


def test_noise_equal_to_sensors_is_bit_identical():
    from dataclasses import replace
    base = scenario()
    same = scenario("\n[truth]\naccel_noise_mgal_per_rthz = 10.0\n")
    assert same.hash == base.hash
    cfg = replace(base.montecarlo, estimators=("linear", "iterated"))
    a, b = run_chunk(base, cfg, np.arange(2)), run_chunk(same, cfg, np.arange(2))
    for name in cfg.estimators:
        for k, v in a.per_estimator[name].items():
            assert np.array_equal(v, b.per_estimator[name][k]), (name, k)


@pytest.mark.parametrize("section, line, key, what", [
    ("truth", "accel_bias_instability_mgal = -1.0", "accel_bias_instability_mgal", ">= 0"),
    ("truth", "accel_bias_correlation_time_s = 0", "accel_bias_correlation_time_s", "> 0"),
    ("truth", "gyro_drift_correlation_time_s = 0.0", "gyro_drift_correlation_time_s", "> 0"),
    ("truth", "accel_noise_mgal_per_rthz = 0", "accel_noise_mgal_per_rthz", "> 0"),
    ("truth", "accel_bias_instabilty_mgal = 1", "accel_bias_instabilty_mgal", "unknown key"),
    ("filter", "consider = [\"accel_bias_instabilty_mgal\"]", "consider", "unknown name"),
    ("filter", "estimate = [\"accel_noise_mgal_per_rthz\"]", "estimate", "unknown name"),
    ("filter", "consider = [\"base_sway_arcsec\"]\nestimate = [\"base_sway_arcsec\"]",
     "estimate", "also in consider"),
])
def test_bad_truth_and_filter_values_exit_2(tmp_path, capsys, section, line, key, what):
    from mcstudy.cli.main import main
    p = tmp_path / "s.toml"
    p.write_text(SMALL + f"\n[{section}]\n{line}\n")
    assert main(["analyze", str(p)]) == 2
    out = capsys.readouterr()
    err = out.err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert f"[{section}] {key}:" in err and what in err and "s.toml" in err
    assert out.out == ""


def test_bad_filter_value_exits_2_from_the_shell(tmp_path):
    r = _run_cli(tmp_path, SMALL + "\n[filter]\nconsider = [\"nope\"]\n", "analyze")
    assert r.returncode == 2 and "[filter] consider: unknown name 'nope'" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


#: A level per source that makes the short program's filter visibly optimistic.
LEVELS = {"accel_noise_mgal_per_rthz": 16.0,
          "accel_bias_instability_mgal": 10.0, "accel_bias_random_walk_mgal_per_rth": 20.0,
          "accel_bias_trend_mgal_per_h": 40.0, "accel_scale_nonlinearity_per_g": 2e-5,
          "gyro_drift_instability_deg_per_h": 0.05,
          "gyro_rate_random_walk_deg_per_h_per_rth": 0.05,
          "gyro_angle_random_walk_deg_per_rth": 0.001,
          "base_tilt_random_walk_arcsec_per_rth": 4.0, "base_sway_arcsec": 3.0}
ALL_ZERO = """
[truth]
accel_bias_instability_mgal = 0.0
accel_bias_correlation_time_s = 600.0
accel_bias_random_walk_mgal_per_rth = 0.0
accel_bias_trend_mgal_per_h = 0.0
accel_scale_nonlinearity_per_g = 0.0
gyro_drift_instability_deg_per_h = 0.0
gyro_drift_correlation_time_s = 100.0
gyro_rate_random_walk_deg_per_h_per_rth = 0.0
gyro_angle_random_walk_deg_per_rth = 0.0
base_tilt_random_walk_arcsec_per_rth = 0.0
base_sway_arcsec = 0.0
base_sway_period_s = 30.0
[filter]
consider = []
estimate = []
"""


@pytest.mark.parametrize("key", list(LEVELS))
def test_linear_truth_rms_matches_true_sd(key):
    """Linear truth, linear filter ignoring the source: the Monte Carlo RMS error of each
    parameter at the end matches ``true_sd`` (n rms^2 / true_sd^2 is chi-square with n
    degrees of freedom, exactly, for the linear truth). False-alarm rate: 1e-3 per
    source, Bonferroni over the 23 parameters (two-sided 1e-3/23 each). Power: the
    filter's own ``posterior_sd`` fails the same test for some parameter; for the most
    optimistic parameter (optimism o) the statistic is o^2 chi-square(n), so the miss
    probability is at most ``chi2.cdf(hi / o^2, n)``, exact from the covariance analysis;
    the run's n (300, or more where o is small: 600 for the bias trend, o = 1.27, whose
    bound at 300 seeds is 2%) keeps that bound at most 1e-3."""
    from dataclasses import replace

    from scipy import stats

    from mcstudy.estimation.suboptimal import analyze_mismatch
    from mcstudy.studies.montecarlo import run_montecarlo
    sc = scenario(f"\n[truth]\n{key} = {LEVELS[key]}\n")
    res = analyze_mismatch(sc)
    alpha = 1e-3 / 23

    def band(n):
        return stats.chi2.ppf([alpha / 2, 1 - alpha / 2], n)
    n = next(n for n in (300, 600, 1200)
             if stats.chi2.cdf(band(n)[1] / res.optimism.max() ** 2, n) <= 1e-3)
    cfg = replace(sc.montecarlo, seeds=n, truth="linear", estimators=("linear",),
                  chunk_size=100)
    mc = run_montecarlo(sc, cfg).estimators["linear"]
    t = n * mc.rms_error[-1] ** 2
    lo, hi = band(n)
    stat = t / res.true_sd ** 2
    assert np.all((lo < stat) & (stat < hi)), (stat.min(), stat.max(), lo, hi)
    stat_claim = t / res.posterior_sd ** 2
    assert np.any(stat_claim > hi), (res.optimism.max(), stat_claim.max(), hi)


def test_all_levels_zero_is_bit_identical(tmp_path):
    """[truth] with every level at zero (shapes set) and empty [filter] lists: the same
    scenario hash, the same Monte Carlo results to the bit, the same analyze JSON."""
    from dataclasses import replace

    from mcstudy.estimation.suboptimal import analyze_mismatch
    base, zero = scenario(), scenario(ALL_ZERO)
    assert zero.truth != base.truth and zero.hash == base.hash
    cfg = replace(base.montecarlo, estimators=("linear", "iterated"))
    for truth in ("nonlinear", "linear"):
        c = replace(cfg, truth=truth)
        a, b = run_chunk(base, c, np.arange(3)), run_chunk(zero, c, np.arange(3))
        for name in cfg.estimators:
            for k, v in a.per_estimator[name].items():
                assert np.array_equal(v, b.per_estimator[name][k]), (truth, name, k)
    r = analyze_mismatch(zero)
    assert np.array_equal(r.true_sd, r.posterior_sd)
    outs = [_run_cli(tmp_path, SMALL + extra, "analyze", "--json").stdout
            for extra in ("", ALL_ZERO)]
    assert outs[0] == outs[1] and json.loads(outs[0])["scenario"] == "small-mismatch"


def test_analyze_json_true_sd(tmp_path):
    """analyze --json: without [truth] true_sd == posterior_sd exactly and the expected
    ANEES is 23; with an ignored source the sigmas are optimistic."""
    doc = json.loads(_run_cli(tmp_path, SMALL, "analyze", "--json").stdout)
    assert all(p["true_sd"] == p["posterior_sd"] and p["optimism"] == 1.0
               for p in doc["parameters"])
    assert doc["expected_anees"] == pytest.approx(23.0, rel=1e-9) and "mismatch" not in doc
    text = SMALL + "\n[truth]\naccel_bias_instability_mgal = 10.0\n"
    doc = json.loads(_run_cli(tmp_path, text, "analyze", "--json").stdout)
    assert max(p["optimism"] for p in doc["parameters"]) > 1.05
    assert doc["expected_anees"] > 30 and doc["mismatch"]["roles"] == {
        "accel_bias_instability_mgal": "ignore"}


@pytest.mark.parametrize("key", [k for k in LEVELS if k != "accel_noise_mgal_per_rthz"])
def test_consider_is_never_optimistic(key):
    """A Schmidt-Kalman filter considering the source: its sigmas are the real error sd
    (optimism 1 up to round-off, never above), and larger than the ignoring filter's."""
    from mcstudy.estimation.suboptimal import analyze_mismatch
    for level in (0.3 * LEVELS[key], LEVELS[key], 3 * LEVELS[key]):
        sc = scenario(f"\n[truth]\n{key} = {level}\n[filter]\nconsider = [\"{key}\"]\n")
        res = analyze_mismatch(sc)
        assert np.all(res.optimism <= 1.0 + 1e-6), res.optimism.max()
        assert res.expected_anees == pytest.approx(23.0, rel=1e-6)
        ign = analyze_mismatch(sc, filt=type(sc.filter)())
        assert np.all(res.posterior_sd >= ign.posterior_sd * (1 - 1e-9))


def test_estimating_a_source_is_honest_and_claims_more_than_ignoring_it():
    """A filter estimating the source (augmented states): its sigmas are the real error
    sd (expected ANEES 23), and larger than those of the filter that ignores it, which
    are the plain covariance analysis' (the caller's, reused); the roles are
    reported."""
    from mcstudy.estimation.covariance import analyze
    from mcstudy.estimation.suboptimal import analyze_mismatch
    key = "accel_bias_instability_mgal"
    sc = scenario(f"\n[truth]\n{key} = 10.0\n[filter]\nestimate = [\"{key}\"]\n")
    res = analyze_mismatch(sc)
    assert res.roles == {key: "estimate"}
    assert res.expected_anees == pytest.approx(23.0, rel=1e-6)
    np.testing.assert_allclose(res.true_sd, res.posterior_sd, rtol=1e-6)
    cov = analyze(sc.site, sc.sensors, sc.prior, sc.program)
    plain = cov.posterior_sd
    assert np.all(res.posterior_sd >= plain * (1 - 1e-9))
    assert np.max(res.posterior_sd / plain) > 1.01
    # the filter that ignores it is the plain one: the caller's covariance analysis is
    # reused, not recomputed
    ign = analyze_mismatch(sc, filt=type(sc.filter)(), covariance=cov)
    assert ign.roles == {key: "ignore"} and ign.covariance is cov
    assert ign.expected_anees > 30
    # the augmented filter's own health figures: the smallest eigenvalue of its whole
    # normalized covariance (at most that of the 23 parameters' block, by interlacing);
    # no asymmetry is measured by the generic pass
    c = res.covariance
    block = np.linalg.eigvalsh(c.p_final / np.outer(c.prior_sd, c.prior_sd))[0]
    assert type(c.min_eigenvalue) is float and 0.0 < c.min_eigenvalue <= block * (1 + 1e-9)
    assert type(c.max_asymmetry) is float and c.max_asymmetry == 0.0


def test_ignore_decomposition_is_the_mismatch_analysis_at_every_level():
    """The ignoring filter's real covariance as a quadratic in the levels and the noise
    ratio equals the suboptimal analysis of the scenario at those levels (computed
    without the caller's covariance analysis: its own is the plain one)."""
    from mcstudy.config.mismatch import SOURCES
    from mcstudy.estimation.covariance import analyze
    from mcstudy.estimation.suboptimal import analyze_mismatch, ignore_decomposition
    a, b = "accel_bias_instability_mgal", "gyro_drift_instability_deg_per_h"
    sc = scenario(f"\n[truth]\n{a} = 1.0\n{b} = 1.0\n")
    dec = ignore_decomposition(sc, [a, b])
    plain = analyze(sc.site, sc.sensors, sc.prior, sc.program)
    np.testing.assert_array_equal(dec.covariance.p_final, plain.p_final)
    noise0 = sc.sensors.accel_noise_m_per_s2_per_rthz / SOURCES["accel_noise_mgal_per_rthz"][1]
    s2 = np.outer(plain.prior_sd, plain.prior_sd)
    np.testing.assert_allclose(dec.p_true() / s2, plain.p_final / s2, rtol=0, atol=1e-9)
    for text, levels, ratio in [(f"{a} = 10.0\n", {a: 10.0}, 1.0),
                                (f"{a} = 3.0\n{b} = 0.05\n", {a: 3.0, b: 0.05}, 1.0),
                                (f"{b} = 0.05\naccel_noise_mgal_per_rthz = 16.0\n", {b: 0.05},
                                 16.0 / noise0)]:
        want = analyze_mismatch(scenario(f"\n[truth]\n{text}")).p_true
        got = dec.p_true(levels, noise_ratio=ratio)
        s2 = np.outer(plain.prior_sd, plain.prior_sd)       # (prior-normalized: order 1)
        np.testing.assert_allclose(got / s2, want / s2, rtol=0, atol=1e-8)  # round-off


def test_the_analyze_document_has_the_mismatch_when_only_the_noise_differs():
    """``mismatch`` is added when the truth differs from the filter's model, here by its
    noise alone (no source has a role), with the truth's settings and the noise ratio."""
    from mcstudy.estimation.suboptimal import analyze_mismatch, with_truth
    sc = scenario("\n[truth]\naccel_noise_mgal_per_rthz = 16.0\n")
    mis = analyze_mismatch(sc)
    doc = with_truth({"parameters": [{} for _ in range(23)]}, sc, mis)
    assert doc["mismatch"] == {"roles": {}, "truth_noise_ratio": mis.truth_noise_ratio,
                               "truth": sc.truth.to_dict()}
    assert mis.truth_noise_ratio == pytest.approx(1.6, rel=1e-12)
    assert doc["expected_anees"] == mis.expected_anees > 23.0
    same = analyze_mismatch(scenario())                # the filter's model: ratio 1
    assert type(same.truth_noise_ratio) is float and same.truth_noise_ratio == 1.0
    assert "mismatch" not in with_truth({"parameters": [{} for _ in range(23)]}, scenario(),
                                        same)


def test_estimating_a_gauss_markov_bias_restores_iterated_consistency():
    """Nonlinear truth with a Gauss-Markov accelerometer bias (10 mGal, 600 s): the
    iterated estimator that ignores it is inconsistent, the one that estimates it is
    consistent. Band: two-sided 99.9% for the ANEES of 100 seeds x 23 (false alarm 1e-3
    for the consistent case, to first order: the estimating filter against the
    nonlinear truth). The inconsistent one is a power claim whose miss rate is computed
    and asserted, to first order: the ignoring filter's ANEES of 100 seeds is
    ``sum_i lambda_i chi2(100) / 100`` over the eigenvalues of ``P_filter^-1 P_true``
    (the suboptimal analysis: mean 1405), and its probability below the asserted
    3 x 25.3 is under 1e-12 (measured ANEES 1447; every seed's NEES above 76)."""
    from dataclasses import replace

    from mcstudy.estimation.consistency import anees_band, weighted_chi2_sf
    from mcstudy.estimation.suboptimal import analyze_mismatch
    from mcstudy.studies.montecarlo import run_montecarlo
    truth = "\n[truth]\naccel_bias_instability_mgal = 10.0\naccel_bias_correlation_time_s = 600\n"
    n = 100
    lo, hi = anees_band(n, 23, level=0.999)
    mm = analyze_mismatch(scenario(truth))
    lam = np.linalg.eigvals(np.linalg.solve(mm.covariance.p_final, mm.p_true)).real
    assert 1.0 - weighted_chi2_sf(3 * hi * n, lam, n) < 1e-12       # the miss rate
    out = {}
    for role in ("ignore", "estimate"):
        extra = truth + ("[filter]\nestimate = [\"accel_bias_instability_mgal\"]\n"
                         if role == "estimate" else "")
        sc = scenario(extra)
        cfg = replace(sc.montecarlo, seeds=n, estimators=("iterated",), chunk_size=50)
        out[role] = run_montecarlo(sc, cfg).estimators["iterated"]
    assert out["ignore"].anees_final > 3 * hi, out["ignore"].anees_final
    est = out["estimate"]
    assert lo <= est.anees_final <= hi and est.converged.all(), (est.anees_final, lo, hi)


def test_tolerance_json(tmp_path):
    """mcstudy tolerance --json: the issue's shape; the consistency limit is where the
    expected ANEES reaches the band's upper edge, confirmed by a Monte Carlo run there
    (99.9% interval: false alarm 1e-3, exact under the covariance analysis' linear model,
    test_predicted_anees_interval_is_exact_in_its_two_limits; the iterated estimator
    against the nonlinear truth meets that model to first order; a Satterthwaite interval
    let through 1.05e-3 here, a normal one up to 3.9e-3); considering the source raises
    the payoff limit."""
    r = _run_cli(tmp_path, SMALL + "\n[flight]\nduration_h = 0.25\n", "tolerance", "--sources",
                 "accel_bias_instability_mgal,accel_noise_mgal_per_rthz", "--confirm-seeds",
                 "20", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["scenario"] == "small-mismatch" and len(doc["sources"]) == 2
    s = doc["sources"][0]
    assert set(s) >= {"key", "unit", "consistency_limit", "payoff_limit", "considered",
                      "estimated", "confirmed_by_montecarlo"}
    assert s["key"] == "accel_bias_instability_mgal" and s["unit"] == "mGal"
    lim = s["consistency_limit"]["iterated"]
    assert s["consistency_limit"]["linear"] is None
    assert lim["expected_anees_at_limit"] == pytest.approx(doc["anees_band"][1], rel=1e-8)
    assert s["confirmed_by_montecarlo"]["agrees"]
    assert s["considered"]["payoff_limit"] > s["payoff_limit"]
    assert s["considered"]["consistency_limit"] is None
    noise = doc["sources"][1]
    assert noise["considered"] is None and 0 < noise["lower_consistency_limit"] < 10.0 < \
        noise["consistency_limit"]["iterated"]["level"]
    bad = _run_cli(tmp_path, SMALL, "tolerance", "--sources", "nope")
    assert bad.returncode == 2 and "unknown source 'nope'" in bad.stderr


def test_predicted_anees_interval_is_exact_in_its_two_limits():
    """The confirmation's 99.9% interval (tolerance.predicted_anees_interval) is exact:
    the chi-square one for 23 equal eigenvalues (the ANEES band of a consistent filter,
    scaled) and for one eigenvalue (lambda chi2(seeds) / seeds); for unequal eigenvalues
    of 2 seeds, where ``seeds x ANEES`` is a sum of exponentials of means ``2 lambda``,
    its ends have the closed form's tail probabilities 1 - 5e-4 and 5e-4."""
    from scipy import stats

    from mcstudy.estimation.consistency import anees_band, weighted_chi2_sf
    from mcstudy.studies.tolerance import predicted_anees_interval
    q = [5e-4, 1 - 5e-4]
    for seeds in (20, 100):
        np.testing.assert_allclose(predicted_anees_interval(np.eye(23), seeds),
                                   anees_band(seeds, 23, 0.999), rtol=1e-12)
        np.testing.assert_allclose(predicted_anees_interval(1.7 * np.eye(23), seeds),
                                   1.7 * stats.chi2.ppf(q, 23 * seeds) / seeds, rtol=1e-12)
        one = np.diag([2.5] + [0.0] * 22)
        np.testing.assert_allclose(predicted_anees_interval(one, seeds),
                                   2.5 * stats.chi2.ppf(q, seeds) / seeds, rtol=1e-9)
    lam = np.array([3.0, 1.0, 0.5])

    def sf(x):                                  # P(sum_i lam_i chi2_i(2) > x)
        return sum(np.prod([a / (a - b) for b in lam if b != a]) * np.exp(-x / (2 * a))
                   for a in lam)
    for x in (1.0, 10.0, 40.0):
        assert weighted_chi2_sf(x, lam, 2) == pytest.approx(sf(x), abs=1e-9)
    lo, hi = predicted_anees_interval(np.diag(np.r_[lam, np.zeros(20)]), 2)
    assert sf(2 * lo) == pytest.approx(1 - 5e-4, abs=1e-9)
    assert sf(2 * hi) == pytest.approx(5e-4, abs=1e-9)


def test_robustness_section_renders():
    """The report section's data on the short program (two sources, no Monte Carlo) and
    its HTML: the tables, the least-tolerated sentence."""
    from mcstudy.report.html import HtmlPage
    from mcstudy.report.sections import ReportContext, section_html
    from mcstudy.studies.pipeline import StepData
    from mcstudy.studies.robustness import robustness_study
    sc = scenario("\n[flight]\nduration_h = 0.25\n")
    doc, frames = robustness_study(sc, confirm_seeds=0, sources=[
        "accel_bias_instability_mgal", "accel_noise_mgal_per_rthz"])
    t = frames["tolerance"]
    assert list(t["source"]) == ["accel_bias_instability_mgal", "accel_noise_mgal_per_rthz"]
    assert doc["least_tolerated"]["source"] in set(t["source"])
    assert "tolerates" in doc["sentences"][0]
    roles = frames["roles"]
    assert set(roles["filter"]) == {"ignore", "consider", "estimate"}
    ign = roles[roles["filter"] == "ignore"]
    np.testing.assert_allclose(ign["flight_rms_km"], 2 * doc["mismatch_free_flight_rms_km"],
                               rtol=1e-6)
    html = section_html("robustness", ReportContext(HtmlPage({}), sc,
                                                   {"robustness": StepData(doc, frames)}))
    assert "Robustness to unmodeled instrument errors" in html
    assert "accel_bias_instability_mgal" in html


def test_sweep_sets_a_truth_level(tmp_path):
    """sweep --set truth.KEY=...: the calibrated flight grows with the level and each
    point reports its expected ANEES; level 0 is the mismatch-free point."""
    from mcstudy.studies.sweep import run_sweep, sweep_grid
    p = tmp_path / "s.toml"
    p.write_text(SMALL)
    axes, points = sweep_grid(p, sets=[("truth.accel_bias_instability_mgal", [0, 5])])
    pts = run_sweep(axes, points).points
    assert "mismatch" not in pts[0] and pts[1]["mismatch"]["expected_anees"] > 30
    assert pts[1]["flight_km"]["calibrated"] > pts[0]["flight_km"]["calibrated"]


def test_closed_loop_takes_truth():
    """A closed-loop scenario runs with [truth] processes (both truths); with [filter]
    consider/estimate it is refused when loaded, with a one-line error."""
    from dataclasses import replace

    from mcstudy.config.scenario import ScenarioError
    cl = "\n[calibration]\nscheme = \"closed-loop\"\n"
    sc = scenario(cl + "[truth]\ngyro_drift_instability_deg_per_h = 0.01\n"
                  "accel_bias_instability_mgal = 5.0\n")
    base = scenario(cl)
    for truth in ("nonlinear", "linear"):
        cfg = replace(sc.montecarlo, truth=truth, estimators=("linear",))
        a, b = run_chunk(sc, cfg, np.arange(2)), run_chunk(base, cfg, np.arange(2))
        ea, eb = a.per_estimator["linear"]["err"], b.per_estimator["linear"]["err"]
        assert np.all(np.isfinite(ea)) and not np.allclose(ea, eb)
    with pytest.raises(ScenarioError, match="closed-loop"):      # refused at load
        scenario(cl + "[truth]\naccel_bias_instability_mgal = 5.0\n"
                 "[filter]\nestimate = [\"accel_bias_instability_mgal\"]\n")


def test_report_robustness_seeds_must_be_a_count(tmp_path):
    r = _run_cli(tmp_path, SMALL + "\n[report]\nrobustness_seeds = -3\n", "report",
                 "--out", str(tmp_path / "rep"))
    assert r.returncode == 2 and "[report] robustness_seeds:" in r.stderr
    assert not (tmp_path / "rep").exists()


def test_process_streams_are_their_own():
    """Each source draws from its own stream: switching another source on leaves its
    draws alone; the accumulated errors equal the reference (states, then maps)."""
    from mcstudy.sim.processes import (
        draw_states,
        draw_truth_errors,
        process_model,
        truth_errors,
    )
    sc = scenario()
    one = sc.truth.with_level("accel_bias_instability_mgal", 3.0)
    two = one.with_level("base_sway_arcsec", 2.0).with_level(
        "gyro_angle_random_walk_deg_per_rth", 1e-3)
    m1, m2 = (process_model(t, sc.site, sc.program, 1.0) for t in (one, two))
    s1, s2 = draw_states(m1, 7, [0, 5]), draw_states(m2, 7, [0, 5])
    assert np.array_equal(s1, s2[:, :, m2.indices(("accel_bias_instability_mgal",))])
    for m, s in ((m1, s1), (m2, s2)):
        a, r = draw_truth_errors(m, 7, [0, 5])
        a_ref, r_ref = truth_errors(m, s)
        np.testing.assert_allclose(a, a_ref, rtol=1e-12, atol=1e-20)
        if r is not None:
            np.testing.assert_allclose(r, r_ref, rtol=1e-12, atol=1e-20)
    # the Gauss-Markov bias starts from its stationary distribution, sd 3 mGal: the
    # initial states of 400 seeds (both accelerometers, independent, mean zero) give
    # sum(s^2) / sd^2 ~ chi-square(n); two-sided 99.9% interval, false-alarm rate 1e-3
    from scipy import stats
    big = draw_states(m1, 7, range(400))[:, 0]
    q = float(np.sum(big ** 2)) / 3e-5 ** 2
    lo, hi = stats.chi2.ppf([5e-4, 1 - 5e-4], big.size)
    assert big.size == 800 and lo <= q <= hi, (q, lo, hi)


def _reference_errors(model, master_seed, indices):
    """The process errors by numpy's own generators and the per-source loop (each
    source's stream drawn with ``standard_normal((N + 1, n_states))``, its recursion run
    and its ``D_k s_k`` added into zeroed arrays, source after source)."""
    from mcstudy.sim.processes import process_generator
    n = model.d.shape[0]
    accel = np.zeros((len(indices), n, 2))
    rate = np.zeros((len(indices), n, 3))
    for src in model.sources:
        idx = model.indices((src,))
        d = model.d[:, :, idx]
        a, q, p0 = model.a[idx[0]], model.q[idx[0]], model.p0[idx[0]]
        constant = q == 0.0
        for r, i in enumerate(indices):
            w = process_generator(master_seed, i, src).standard_normal(
                (1 if constant else n + 1, len(idx)))
            x = w[0] * np.sqrt(p0)
            for k in range(n + 1):
                if k > 0 and not constant:
                    x = w[k] * np.sqrt(q) + a * x
                if k >= 1:
                    for c in range(2):
                        acc = 0.0
                        for j in range(len(idx)):
                            acc += d[k - 1, c, j] * x[j]
                        accel[r, k - 1, c] += acc
                if k < n:
                    for j, ax in enumerate(model.rate_axis[idx]):
                        if ax >= 0:
                            rate[r, k, ax] += x[j]
    return accel, rate


def test_compiled_process_streams_are_numpys_to_the_bit():
    """draw_truth_errors draws each stream with its numpy Generator in compiled code: the
    errors equal the per-source numpy reference to the last bit, for every source at
    once, for any chunk of seeds, for seed indices of one to three 32-bit words and
    master seeds of one to three."""
    from mcstudy.config.mismatch import PROCESS_KEYS
    from mcstudy.sim.processes import draw_truth_errors, process_model
    levels = {"accel_bias_instability_mgal": 3.0, "accel_bias_random_walk_mgal_per_rth": 2.0,
              "accel_bias_trend_mgal_per_h": 5.0, "accel_scale_nonlinearity_per_g": 1e-5,
              "gyro_drift_instability_deg_per_h": 1e-2,
              "gyro_rate_random_walk_deg_per_h_per_rth": 1e-2,
              "gyro_angle_random_walk_deg_per_rth": 1e-3,
              "base_tilt_random_walk_arcsec_per_rth": 2.0, "base_sway_arcsec": 3.0}
    sc = scenario()
    truth = sc.truth
    for k, v in levels.items():
        truth = truth.with_level(k, v)
    m = process_model(truth, sc.site, sc.program, 1.0)
    assert m.sources == PROCESS_KEYS[:len(m.sources)] and len(m.sources) == 9
    for master, idx in ((7, [0, 3, 2**33]), (2**40 + 3, [3, 2**32 - 1, 2**64 + 5]),
                        (2**70 + 1, [2**40, 3])):
        a_ref, r_ref = _reference_errors(m, master, idx)
        a, r = draw_truth_errors(m, master, idx)
        assert np.array_equal(a, a_ref) and np.array_equal(r, r_ref)
        a1, r1 = draw_truth_errors(m, master, [3])       # a chunk of one: the same seed
        assert np.array_equal(a1[0], a[idx.index(3)]) and np.array_equal(r1[0], r[idx.index(3)])


def test_compiled_normals_cover_numpys_rare_branches():
    """The compiled loop's normals are numpy's also on the ziggurat's slow branches (the
    wedges and the tail beyond 3.65): a million of one stream, bit for bit (a white
    rate state, s_k = w_k, read back from the rate)."""
    from mcstudy.sim.processes import _RATE, _add_source, process_generator
    n = 1_000_000
    key = "gyro_angle_random_walk_deg_per_rth"
    accel, rate = np.zeros((n, 2)), np.zeros((n, 3))
    _add_source(process_generator(11, 4, key), 0.0, 1.0, 1.0, False, _RATE,
                np.zeros((n, 2, 1)), np.zeros(1, dtype=np.intp), accel, rate)
    ref = process_generator(11, 4, key).standard_normal(n)
    assert np.array_equal(rate[:, 0], ref) and not rate[:, 1:].any() and not accel.any()
    assert np.sum(np.abs(ref) > 3.6541528853610088) > 100     # the tail was drawn


@pytest.mark.slow
@pytest.mark.parametrize("factor", [1.1, 0.9])
def test_check_fails_when_the_truth_noise_differs_by_ten_percent(tmp_path, factor):
    """scenarios/ci-consistency.toml with the truth's noise 10% above or below the
    filter's: `mcstudy check` exits 1 (measured: iterated ANEES 27.43 and 20.94 against
    the band [21.32, 24.75] of 60 seeds; 24.02 with the noise matched). A power claim:
    the test fails only when the gate misses. Measured over 100 independent master seeds
    (`python tests/measure_verdicts.py 100 --physics 11,9`): 100/100 gate failures at
    each level (exact 95% interval of the miss rate 0-3.6%); the gate's overall
    statistic (time-averaged NEES / 23) is 1.143 +- 0.022 at +10% and 0.875 +- 0.017
    at -10% (mean +- sd over the batches) against its limits 1.0595 and 0.9425, i.e.
    3.8 and 3.9 sd away: a miss rate of about 1e-4 (normal approximation), below 1e-3."""
    from conftest import ROOT
    text = (ROOT / "scenarios" / "ci-consistency.toml").read_text()
    text += f"\n[truth]\naccel_noise_mgal_per_rthz = {10.0 * factor}\n"
    r = _run_cli(tmp_path, text, "check", "--jobs", "2")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "check: FAILED: iterated" in r.stdout


# The suboptimal module's models, shortcuts and documents, each field against its
# definition (exact comparisons; round-off only where two routes sum in another order).

def _joseph_reference(sm, r, given):
    """The given-gain covariance pass of a StateModel by numpy over the full matrices:
    ``P <- Phi P Phi' + Q`` (Phi: the dynamic rows, then ``diag`` on the others; Q: ``q``
    on the others), then ``P <- (I - K H) P (I - K H)' + K R K'``; ``(P, variances)``."""
    n_steps, p_dyn, n = sm.rows.shape
    q = np.array(sm.q, dtype=float)
    q[:p_dyn] = 0.0
    P = np.array(sm.p0, dtype=float)
    var = [np.diag(P).copy()]
    for k in range(n_steps):
        phi = np.diag(np.asarray(sm.diag, dtype=float))
        phi[:p_dyn] = sm.rows[k]
        P = phi @ P @ phi.T + np.diag(q)
        K = given[k]
        A = np.eye(n) - K @ sm.h[k]
        P = A @ P @ A.T + K @ np.diag(r) @ K.T
        var.append(np.diag(P).copy())
    return P, np.array(var)


def test_given_gain_pass_is_the_full_matrix_joseph_pass():
    """run_pass with given gains (the structured kernel) is the Joseph pass over the full
    matrices, on a model with a random-walk column (1.0 at every step), a column and a
    measurement column that are zero at every step, a measurement column of ones and a
    state whose gain is zero (an ignored state)."""
    from mcstudy.estimation.suboptimal import StateModel, run_pass
    rng = np.random.default_rng(11)
    n_steps, n = 40, 6
    rows = 0.3 * rng.standard_normal((n_steps, 3, n))
    rows[:, 0, 0] = 1.0                               # beta_0 a random walk
    rows[:, :, 4] = 0.0                               # state 4 drives no dynamic state
    h = rng.standard_normal((n_steps, 2, n))
    h[:, 0, 3] = 1.0
    h[:, 1, 2] = 0.0
    diag = np.array([1.0, 1.0, 1.0, 1.0, 0.9, 0.5])
    q = np.array([0.0, 0.0, 0.0, 0.0, 0.01, 0.02])
    L = rng.standard_normal((n, n))
    p0 = L @ L.T + n * np.eye(n)
    given = 0.2 * rng.standard_normal((n_steps, n, 2))
    given[:, 5] = 0.0
    r = np.array([0.3, 0.5])
    sm = StateModel(rows, diag, q, h, p0, np.zeros(n))
    P, var, gains = run_pass(sm, r, given)
    P_ref, var_ref = _joseph_reference(sm, r, given)
    scale = np.abs(P_ref).max()
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(var, var_ref, rtol=0, atol=1e-12 * scale)
    assert np.array_equal(gains, given)
    for g in (None, given):                           # the kept grid: after step k
        Pg, _, _, grid = run_pass(sm, r, g, grid_steps=[n_steps // 2, n_steps])
        assert grid.shape == (2, n, n) and np.array_equal(grid[-1], Pg)
        half = StateModel(rows[:n_steps // 2], diag, q, h[:n_steps // 2], p0, np.zeros(n))
        Ph = run_pass(half, r, None if g is None else g[:n_steps // 2])[0]
        np.testing.assert_allclose(grid[0], Ph, rtol=0, atol=1e-12 * scale)
    bad = StateModel(rows, diag, q, h, p0 * np.inf, np.zeros(n))
    with pytest.raises(NumericalHealthError, match="^suboptimal covariance pass became "
                                                    "non-finite$"):
        run_pass(bad, r, given)


def test_filter_and_joint_models_stack_their_states_in_the_documented_order():
    """The filter's model: the 23 parameters (the plain model's arrays), the estimated
    states, the considered ones (equally many here), gains on the first two groups only;
    the joint model: the filter's states then the ignored ones, measured through
    ``[H_f, -D_i]`` (minus the columns a filter estimating them would have), no gain."""
    from mcstudy.estimation.covariance import normalized_model
    from mcstudy.estimation.suboptimal import filter_model, joint_model
    from mcstudy.sim.processes import process_model
    e, c, i = ("accel_bias_instability_mgal", "base_tilt_random_walk_arcsec_per_rth",
               "gyro_drift_instability_deg_per_h")
    sc = scenario(f"\n[truth]\n{e} = 10.0\n{c} = 4.0\n{i} = 0.05\n")
    m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
    procs = process_model(sc.truth, sc.site, sc.program, sc.sensors.step_s)
    est, con, ign = (procs.select([k]) for k in (e, c, i))
    assert est.n == con.n == 2 and ign.n == 3
    fm = filter_model(m, est, con)
    assert fm.n == 27
    assert np.array_equal(fm.rows[:, :, :23], m.phi_dyn) and np.array_equal(fm.h[:, :, :23],
                                                                             m.h)
    assert np.array_equal(fm.mask, [1.0] * 25 + [0.0] * 2)
    assert np.array_equal(fm.diag, np.r_[np.ones(23), est.a, con.a])
    assert np.array_equal(fm.p0, np.diag(np.r_[np.ones(23), est.p0 / est.scale ** 2,
                                               con.p0 / con.scale ** 2]))
    alone = filter_model(m, ign, procs.select([]))      # a filter estimating them
    jm = joint_model(m, fm, ign)
    assert jm.n == 30 and np.array_equal(jm.mask, np.zeros(30))
    assert np.array_equal(jm.rows[:, :, :27], fm.rows) and np.array_equal(jm.h[:, :, :27], fm.h)
    assert np.array_equal(jm.rows[:, :, 27:], -alone.rows[:, :, 23:])
    assert np.array_equal(jm.h[:, :, 27:], -alone.h[:, :, 23:])
    assert np.any(jm.h[:, :, 27:] != 0.0) or np.any(jm.rows[:, :, 27:] != 0.0)
    assert np.array_equal(jm.diag, np.r_[fm.diag, ign.a])
    assert np.array_equal(jm.q, np.r_[fm.q, ign.q / ign.scale ** 2])
    want_p0 = np.zeros((30, 30))
    want_p0[:27, :27] = fm.p0
    want_p0[27:, 27:] = alone.p0[23:, 23:]
    assert np.array_equal(jm.p0, want_p0)


def test_the_augmented_filters_covariance_result_is_its_own_pass():
    """A filter estimating one source and considering another: its CovarianceResult is
    its own pass's (sigmas, ratios, gains of the 23 parameters, the smallest eigenvalue
    of its whole normalized covariance) on the plain analysis' times, segments and tilt."""
    from mcstudy.estimation.covariance import analyze, normalized_model
    from mcstudy.estimation.suboptimal import analyze_mismatch, filter_model, run_pass
    from mcstudy.sim.processes import process_model
    e, c = "accel_bias_instability_mgal", "base_tilt_random_walk_arcsec_per_rth"
    sc = scenario(f"\n[truth]\n{e} = 10.0\n{c} = 4.0\n[filter]\nestimate = [\"{e}\"]\n"
                  f"consider = [\"{c}\"]\n")
    res = analyze_mismatch(sc)
    assert res.roles == {e: "estimate", c: "consider"}
    m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
    procs = process_model(sc.truth, sc.site, sc.program, sc.sensors.step_s)
    P, var, gains = run_pass(filter_model(m, procs.select([e]), procs.select([c])), m.r)
    sd = m.prior_sd
    cov = res.covariance
    plain = analyze(sc.site, sc.sensors, sc.prior, sc.program)
    assert np.array_equal(cov.times_s, plain.times_s) and len(cov.times_s) == len(var)
    assert np.array_equal(cov.segment_boundaries_s, plain.segment_boundaries_s)
    assert cov.max_tilt_rad == plain.max_tilt_rad
    assert np.array_equal(cov.prior_sd, sd)
    assert np.array_equal(cov.ratio_history, np.sqrt(var[:, :23]))
    assert np.array_equal(cov.sd_history, np.sqrt(var[:, :23]) * sd)
    assert np.array_equal(cov.gains_normalized, gains[:, :23])
    assert np.array_equal(cov.p_final, P[:23, :23] * np.outer(sd, sd))
    assert cov.min_eigenvalue == float(np.linalg.eigvalsh(P)[0])


def test_the_filters_own_model_is_the_plain_pass_itself():
    """Without [truth] the suboptimal analysis is the plain pass: the same arrays, no
    roles, the expected ANEES exactly 23 (the document's figure)."""
    from mcstudy.estimation.suboptimal import analyze_mismatch
    res = analyze_mismatch(scenario())
    assert res.p_true is res.covariance.p_final
    assert res.true_sd_history is res.covariance.sd_history
    assert type(res.roles) is dict and res.roles == {}
    assert type(res.expected_anees) is float and res.expected_anees == 23.0


def test_a_truth_noise_twice_the_filters_is_the_pass_at_four_times_r():
    """The truth's noise at twice the filter's, nothing ignored: the real covariance is the
    filter's gains' Joseph pass with four times the noise variance (numpy reference; the
    two routes differ by round-off, 7e-10 in normalized coordinates: the gains reach
    1.6e3, against covariances of order 1)."""
    from mcstudy.estimation.covariance import normalized_model
    from mcstudy.estimation.suboptimal import StateModel, analyze_mismatch
    sc = scenario("\n[truth]\naccel_noise_mgal_per_rthz = 20.0\n")
    res = analyze_mismatch(sc)
    assert res.truth_noise_ratio == 2.0 and res.roles == {}
    m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
    sm = StateModel(m.phi_dyn, np.ones(23), np.zeros(23), m.h, np.eye(23), np.zeros(23))
    P, var = _joseph_reference(sm, 4.0 * m.r, res.covariance.gains_normalized)
    sd = m.prior_sd
    np.testing.assert_allclose(res.p_true / np.outer(sd, sd), P, rtol=0, atol=1e-8)
    np.testing.assert_allclose((res.true_sd_history / sd) ** 2, var, rtol=0, atol=1e-8)
    assert res.expected_anees > 30


def test_ignore_decomposition_takes_the_truth_it_is_given():
    """ignore_decomposition with a ``truth`` argument uses its shapes (here a 60 s bias
    correlation time, the scenario's is the default): at a level it is the suboptimal
    analysis under that truth, which differs from the scenario's own."""
    from mcstudy.estimation.suboptimal import analyze_mismatch, ignore_decomposition
    a = "accel_bias_instability_mgal"
    sc = scenario(f"\n[truth]\n{a} = 1.0\n")
    other = scenario(f"\n[truth]\n{a} = 1.0\naccel_bias_correlation_time_s = 60.0\n").truth
    dec = ignore_decomposition(sc, [a], truth=other)
    s2 = np.outer(dec.covariance.prior_sd, dec.covariance.prior_sd)
    want = analyze_mismatch(sc, truth=other.with_level(a, 10.0)).p_true
    np.testing.assert_allclose(dec.p_true({a: 10.0}) / s2, want / s2, rtol=0, atol=1e-8)
    own = analyze_mismatch(sc, truth=sc.truth.with_level(a, 10.0)).p_true
    assert np.abs(own / s2 - want / s2).max() > 1e-3


def test_ignore_decomposition_refuses_the_noise_level():
    """The noise level is no process: it enters through the noise ratio, not p_unit."""
    from mcstudy.estimation.suboptimal import ignore_decomposition
    with pytest.raises(AssertionError):
        ignore_decomposition(scenario(), ["accel_noise_mgal_per_rthz"])


def test_mismatch_dict_has_a_labelled_row_per_parameter():
    """mismatch_dict: exactly its four keys; per parameter its label, the true sd in
    scenario-file units and the optimism."""
    from mcstudy.estimation.suboptimal import analyze_mismatch, mismatch_dict
    from mcstudy.model.errormodel import LAYOUT
    a = "accel_bias_instability_mgal"
    sc = scenario(f"\n[truth]\n{a} = 10.0\n")
    res = analyze_mismatch(sc)
    d = mismatch_dict(sc, res)
    assert set(d) == {"parameters", "expected_anees", "roles", "truth_noise_ratio"}
    assert d["roles"] == {a: "ignore"} and d["truth_noise_ratio"] == res.truth_noise_ratio
    assert d["expected_anees"] == res.expected_anees
    assert [p["label"] for p in d["parameters"]] == list(LAYOUT.labels)
    for i, p in enumerate(d["parameters"]):
        assert set(p) == {"label", "true_sd", "optimism"}
        assert p["true_sd"] == float(res.true_sd[i] / LAYOUT.to_si[i])
        assert p["optimism"] == float(res.optimism[i])
