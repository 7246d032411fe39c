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
