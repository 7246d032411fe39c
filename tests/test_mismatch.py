"""Model mismatch: the [truth] and [filter] sections, the processes, the suboptimal-filter
covariance analysis, and tolerance (issue 15)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mcstudy.io.scenario import parse_scenario
from mcstudy.studies.montecarlo import run_chunk

SMALL = """
schema_version = 1
name = "small-mismatch"
[site]
latitude_deg = 50.0
[[program]]
axis = "x"
rate_deg_per_h = 900.0
duration_s = 180
[[program]]
axis = "z"
rate_deg_per_h = 900.0
duration_s = 360
[[program]]
axis = "y"
rate_deg_per_h = 900.0
duration_s = 180
[montecarlo]
seeds = 8
master_seed = 5
grid_every_s = 120
chunk_size = 4
"""


def scenario(extra="", text=SMALL):
    import tomllib
    return parse_scenario(tomllib.loads(text + extra), "small.toml")


def _run_cli(tmp_path, text, *args):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return subprocess.run([sys.executable, "-m", "mcstudy", *args, str(p)],
                          capture_output=True, text=True, cwd=tmp_path)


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
def test_bad_truth_and_filter_values_exit_2(tmp_path, section, line, key, what):
    r = _run_cli(tmp_path, SMALL + f"\n[{section}]\n{line}\n", "analyze")
    assert r.returncode == 2
    err = r.stderr.strip()
    assert "\n" not in err and "Traceback" not in err
    assert f"[{section}] {key}:" in err and what in err and "s.toml" in err
    assert r.stdout == ""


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
    filter's own ``posterior_sd`` fails the same test for some parameter."""
    from dataclasses import replace

    from scipy import stats

    from mcstudy.estimation.suboptimal import analyze_mismatch
    from mcstudy.studies.montecarlo import run_montecarlo
    sc = scenario(f"\n[truth]\n{key} = {LEVELS[key]}\n")
    res = analyze_mismatch(sc)
    n = 300
    cfg = replace(sc.montecarlo, seeds=n, truth="linear", estimators=("linear",),
                  chunk_size=100)
    mc = run_montecarlo(sc, cfg).estimators["linear"]
    t = n * mc.rms_error[-1] ** 2
    alpha = 1e-3 / 23
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], n)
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
