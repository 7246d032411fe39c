"""Monte Carlo engine: determinism across workers and chunks, replay, and consistency."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT

from mcstudy.estimation.consistency import anees_band
from mcstudy.io.scenario import load_scenario
from mcstudy.studies.montecarlo import chunks, run_chunk, run_montecarlo, summary_dict

SMALL = """
schema_version = 1
name = "small"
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
seeds = 11
master_seed = 5
grid_every_s = 120
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    p = tmp_path_factory.mktemp("mc") / "small.toml"
    p.write_text(SMALL)
    return load_scenario(p)


@pytest.fixture(scope="module")
def ci():
    return load_scenario(ROOT / "scenarios" / "ci-consistency.toml")


def _arrays(result):
    out = {}
    for name, s in result.estimators.items():
        for field in ("mean_error", "rms_error", "mean_sd", "rms_over_sd", "anees",
                      "group_anees", "nees_final", "nees_grid", "estimate_final", "iterations"):
            out[f"{name}.{field}"] = getattr(s, field)
    out["true_final"] = result.true_final
    return out


def test_chunks_cover_all_seeds():
    parts = chunks(10, 4)
    assert [list(p) for p in parts] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]


def test_results_do_not_depend_on_workers_or_chunks(small):
    base = run_montecarlo(small, replace(small.montecarlo, chunk_size=3), jobs=1)
    for jobs, chunk in ((2, 3), (1, 7), (2, 4)):
        other = run_montecarlo(small, replace(small.montecarlo, chunk_size=chunk), jobs=jobs)
        a, b = _arrays(base), _arrays(other)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{key} jobs={jobs} "
                                          f"chunk={chunk}")


def test_a_seed_replays_alone(small):
    cfg = small.montecarlo
    batch = run_chunk(small, cfg, np.arange(11))
    alone = run_chunk(small, cfg, np.array([7]))
    np.testing.assert_array_equal(batch.true_final[7], alone.true_final[0])
    for name in cfg.estimators:
        for key in ("err", "sd", "nees", "group_nees", "estimate_final"):
            np.testing.assert_array_equal(batch.per_estimator[name][key][7],
                                          alone.per_estimator[name][key][0])


def test_linear_filter_is_consistent_against_the_linear_truth(ci):
    """Control case. Fixed seeds: deterministic. Under consistency the chance of leaving
    the 95 % band is 5 %; the margin asserted below is reported by the test itself."""
    r = run_montecarlo(ci, replace(ci.montecarlo, truth="linear", estimators=("linear",)),
                       jobs=2)
    s = r.estimators["linear"]
    lo, hi = anees_band(s.n_seeds, 23)
    assert lo <= s.anees_final <= hi, (s.anees_final, lo, hi)
    # and per group, each in its own band
    sizes = (3, 9, 3, 3, 2, 2, 1)
    for j, d in enumerate(sizes):
        glo, ghi = anees_band(s.n_seeds, d)
        assert glo <= s.group_anees[-1, j] <= ghi, (j, s.group_anees[-1, j], glo, ghi)


def test_iterated_is_consistent_and_linear_is_not_against_the_nonlinear_truth(ci):
    r = run_montecarlo(ci, ci.montecarlo, jobs=2)
    it, lin = r.estimators["iterated"], r.estimators["linear"]
    assert it.consistent, (it.anees_final, it.band())
    assert it.diverged == 0
    # the paper's linear filter misses second-order terms of tens of mGal
    assert lin.anees_final > 10 * lin.band()[1]
    doc = summary_dict(r)
    assert doc["estimators"]["iterated"]["expected_consistent"]
    assert not doc["estimators"]["linear"]["expected_consistent"]


def test_run_json_contract(small, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mcstudy", "run", small.source, "--seeds",
                           "4", "--json", "--out", str(out)], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc) >= {"scenario", "seeds", "master_seed", "truth", "estimators",
                        "scenario_hash", "version", "wall_time_s"}
    assert (doc["scenario"], doc["seeds"], doc["master_seed"], doc["truth"]) == \
        ("small", 4, 5, "nonlinear")
    for name in ("linear", "iterated"):
        e = doc["estimators"][name]
        assert set(e) >= {"anees", "anees_band", "consistent", "parameters"}
        assert [p["label"] for p in e["parameters"]][:2] == ["beta_1", "beta_2"]
        assert len(e["parameters"]) == 23
        p = e["parameters"][20]
        assert p["label"] == "df_1" and p["unit"] == "mGal"
        assert set(p) >= {"mean_error", "rms_error", "mean_sd", "rms_over_sd", "rms_over_sd_ci"}
        assert p["rms_over_sd_ci"][0] < p["rms_over_sd"] < p["rms_over_sd_ci"][1]
    for f in ("summary.json", "parameters.csv", "timegrid.csv", "nees.csv", "seeds.csv",
              "nees_by_seed.csv"):
        assert (out / f).is_file()
    import pandas as pd
    by_seed = pd.read_csv(out / "nees_by_seed.csv")
    assert len(by_seed) == 8 and by_seed.columns[-1] == "t_720s"
    seeds = pd.read_csv(out / "seeds.csv")
    np.testing.assert_allclose(by_seed["t_720s"], seeds["nees_final"], rtol=1e-6)
    assert json.loads((out / "summary.json").read_text())["scenario_hash"] == small.hash


def test_check_exit_codes(small, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "mcstudy", "check", small.source, "--truth",
                         "linear", "--estimator", "linear", "--seeds", "11"],
                        capture_output=True, text=True, cwd=ROOT)
    bad_path = tmp_path / "bad.toml"
    bad_path.write_text(SMALL.replace("grid_every_s = 120",
                                      "grid_every_s = 120\nexpect_consistent = [\"linear\"]"))
    bad = subprocess.run([sys.executable, "-m", "mcstudy", "check", str(bad_path)],
                         capture_output=True, text=True, cwd=ROOT)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "linear: ANEES" in ok.stdout and "check: passed" in ok.stdout
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "INCONSISTENT" in bad.stdout and "check: FAILED: linear" in bad.stdout


@pytest.mark.parametrize("truth, estimator", [("nonlinear", "iterated"), ("linear", "linear")])
def test_consistency_verdict_is_not_one_lucky_seed(ci, truth, estimator):
    """Ten master seeds: a consistent estimator lands in the 95 % band with probability
    0.95 each, so in at least 8 of 10 with probability 0.988 (binomial)."""
    inside = 0
    for master in range(1, 11):
        cfg = replace(ci.montecarlo, master_seed=master, truth=truth, estimators=(estimator,))
        inside += run_montecarlo(ci, cfg, jobs=2).estimators[estimator].consistent
    assert inside >= 8, inside


@pytest.mark.slow
def test_paper_scenario_iterated_is_consistent_at_the_covariance_sigmas(paper):
    """The paper scenario at its default 200 seeds: the relinearizing estimator is
    consistent and its sigmas are the covariance analysis' (within 1 %)."""
    from mcstudy.estimation.covariance import analyze
    r = run_montecarlo(paper, replace(paper.montecarlo, estimators=("iterated",)), jobs=2)
    s = r.estimators["iterated"]
    assert s.consistent, (s.anees_final, s.band())
    ca = analyze(paper.site, paper.sensors, paper.prior, paper.program)
    np.testing.assert_allclose(s.mean_sd[-1], ca.posterior_sd, rtol=0.01)
