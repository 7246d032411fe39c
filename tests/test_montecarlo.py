"""Monte Carlo engine: determinism across workers and chunks, replay, and consistency."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT, mcstudy_in_process, small_scenario_text

from stats_check import assert_rate, assert_rate_at_most

from mcstudy.estimation.consistency import anees_band, inflation_interval, joint_verdict
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT
from mcstudy.studies.montecarlo import (
    GROUP_DOFS,
    chunks,
    gate_summary,
    run_chunk,
    run_montecarlo,
    summary_dict,
)

SMALL = small_scenario_text("small", """\
[montecarlo]
seeds = 11
master_seed = 5
grid_every_s = 120
""")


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
    """Control case (consistent by construction, linear-Gaussian: every rate below is
    exact). The overall ANEES and the 7 group ANEES, jointly by Holm at a family-wise
    false-alarm rate of 1e-3, and the CI gate over the whole time grid at 1e-3: a
    correct change that reshuffles the random streams turns this red with probability
    at most 2e-3."""
    r = run_montecarlo(ci, replace(ci.montecarlo, truth="linear", estimators=("linear",)),
                       jobs=2)
    s = r.estimators["linear"]
    j = joint_verdict(s.anees_final, s.group_anees[-1], s.n_seeds, 23, GROUP_DOFS, alpha=1e-3)
    assert j["consistent"], j["p_values"]
    g = gate_summary(s, alpha=1e-3)
    assert g.passed, g.to_dict()


def test_iterated_is_consistent_and_linear_is_not_against_the_nonlinear_truth(ci):
    """The relinearizing estimator passes the gate at a family-wise 1e-3 (its NEES is
    chi-square to first order in the small residual nonlinearity); the paper's linear
    filter fails by four orders of magnitude: its ANEES is 3.5e5 with the full
    covariance (the correlated errors it misses; the diagonal alone would give 287)."""
    r = run_montecarlo(ci, ci.montecarlo, jobs=2)
    it, lin = r.estimators["iterated"], r.estimators["linear"]
    g = gate_summary(it, alpha=1e-3)
    assert g.passed, g.to_dict()
    assert it.diverged == 0
    assert lin.anees_final > 1e4 * 23
    assert not gate_summary(lin).passed
    doc = summary_dict(r)
    assert doc["estimators"]["iterated"]["expected_consistent"]
    assert not doc["estimators"]["linear"]["expected_consistent"]
    assert doc["estimators"]["iterated"]["gate"]["passed"] == gate_summary(it).passed


def test_golden_values_of_three_seeds(ci):
    """Pinned results of seeds 0-2 of the CI scenario (master seed 20091), so that a
    change of the seed recipe, the draw order, the truth or an estimator cannot move the
    published numbers silently (within the equality contract, tests/equality.py).
    Exact for the drawn parameters (pure generator output); 1e-9 relative for the
    nonlinear truth (an integration of the drawn errors: ~1e3 ulps); 1e-7 for the
    estimates and NEES (the estimators amplify round-off by the information's condition
    number, ~1e6 here)."""
    from equality import Tolerance, assert_close

    from mcstudy.sim.rng import draw_seed
    truth_tol = Tolerance(1e-9, 0.0, "the nonlinear truth: an integration, ~1e3 ulps")
    estimate_tol = Tolerance(1e-7, 0.0, "estimators: round-off times ~1e6")
    p, n = draw_seed(np.ones(23), 0.5, 4, 20091, 3)
    np.testing.assert_array_equal(p[:4], [-1.7429076844443754, 0.6926652551448317,
                                          -0.30141398427401456, -0.12782968829489347])
    np.testing.assert_array_equal(n[0], [0.33894752986443766, 0.37805976114320355])
    r = run_montecarlo(ci, replace(ci.montecarlo, seeds=3), jobs=1)
    cols = [0, 3, 20, 22]
    assert_close(r.true_final[1, cols], [
        -5.6831622039263969e-03, -5.3396903061796155e-05, -2.2870232571868576e-05,
        -4.8586994363459477e-05], truth_tol, "true_final")
    it, lin = r.estimators["iterated"], r.estimators["linear"]
    assert_close(it.estimate_final[1, cols], [
        -5.6889843012085106e-03, -5.3105191077608909e-05, -1.0804704731993306e-06,
        -4.0075677509671851e-05], estimate_tol, "iterated estimate")
    assert_close(lin.estimate_final[1, cols], [
        -5.7246887038127827e-03, -4.1131345859446324e-05, -2.8831849257036435e-05,
        -3.8218456823603446e-05], estimate_tol, "linear estimate")
    assert_close(it.nees_final, [33.12669622562662, 27.765646998455274, 25.052850895592442],
                 estimate_tol, "iterated NEES")
    assert_close(it.anees_final, 28.648398039891447, estimate_tol, "iterated ANEES")
    assert_close(lin.anees_final, 85837.00015027382, estimate_tol, "linear ANEES")


def test_run_json_contract(small, tmp_path):
    out = tmp_path / "out"
    proc = mcstudy_in_process("run", small.source, "--seeds", "4", "--json", "--out", out)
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
        _check_groups(e, doc["seeds"])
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


def _check_groups(e, n_seeds):
    """Every field of the groups document, recomputed from its own numbers: dof per
    group, the band of that dof, the verdict, the effect size and its interval."""
    assert list(e["groups"]) == list(LAYOUT.groups)
    for (g, v), d in zip(e["groups"].items(), GROUP_DOFS):
        sl = LAYOUT.group_slices[g]
        assert v["dof"] == d == sl.stop - sl.start
        assert set(v) == {"anees", "anees_band", "consistent", "dof", "false_alarm", "power",
                          "inflation", "inflation_ci", "equivalent", "equivalence"}
        assert v["anees_band"] == pytest.approx(list(anees_band(n_seeds, d)), rel=1e-12)
        lo, hi = v["anees_band"]
        assert v["consistent"] == (lo <= v["anees"] <= hi)
        assert v["inflation"] == pytest.approx(v["anees"] / d, rel=1e-12)
        assert v["inflation_ci"] == pytest.approx(list(inflation_interval(v["anees"], n_seeds,
                                                                          d)), rel=1e-12)
        assert v["false_alarm"] == 0.05 and set(v["power"]) == {"inflation_0.9",
                                                                 "inflation_1.1"}
        assert v["equivalent"] == v["equivalence"]["equivalent"]
    assert e["dof"] == 23 and e["inflation"] == pytest.approx(e["anees"] / 23, rel=1e-12)
    j = e["joint"]
    assert j["method"] == "holm" and j["false_alarm"] == 0.05 and len(j["p_values"]) == 8
    assert j["consistent"] == (not any(j["rejected"]))
    assert e["gate"]["false_alarm"] == 0.01 and [
        v["dof"] for v in e["gate"]["groups"].values()] == list(GROUP_DOFS)


def test_group_nees_is_computed_per_group_with_its_own_dimension(small):
    """Exact: the engine's group NEES is each group's NEES with the group's marginal
    covariance, recomputed here for the linear filter (whose covariance is the same for
    every seed), and its full NEES uses the full matrix; the summary's groups document
    is filled from them."""
    from mcstudy.estimation.consistency import nees
    from mcstudy.studies.montecarlo import _setup
    r = run_chunk(small, small.montecarlo, np.arange(5))
    d = r.per_estimator["linear"]
    cov = _setup(small, small.montecarlo).prepared["linear"].cov[0]   # (G, 23, 23)
    assert d["group_nees"].shape == d["nees"].shape + (7,)
    for g in (1, -1):
        np.testing.assert_allclose(d["nees"][:, g], nees(d["err"][:, g], cov[g]), rtol=1e-9)
        for j, name in enumerate(LAYOUT.groups):
            sl = LAYOUT.group_slices[name]
            np.testing.assert_allclose(d["group_nees"][:, g, j],
                                       nees(d["err"][:, g, sl], cov[g][sl, sl]), rtol=1e-9)
    res = run_montecarlo(small, small.montecarlo)
    doc = summary_dict(res)
    for name, e in doc["estimators"].items():
        _check_groups(e, doc["seeds"])
        np.testing.assert_allclose([v["anees"] for v in e["groups"].values()],
                                   res.estimators[name].group_anees[-1], rtol=1e-12)


def test_check_exit_codes(small, tmp_path):
    """The control case passes at a family-wise false-alarm rate of 1e-3 (exact: linear
    truth and filter); the linear filter against the nonlinear truth fails (its NEES is
    10^4 times too large: power 1 to machine precision)."""
    ok = subprocess.run([sys.executable, "-m", "mcstudy", "check", small.source, "--truth",
                         "linear", "--estimator", "linear", "--seeds", "11",
                         "--false-alarm", "0.001"],
                        capture_output=True, text=True, cwd=ROOT)
    bad_path = tmp_path / "bad.toml"
    bad_path.write_text(SMALL.replace("grid_every_s = 120",
                                      "grid_every_s = 120\nexpect_consistent = [\"linear\"]"))
    bad = mcstudy_in_process("check", bad_path)      # (the console script: `ok` above)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert ok.stdout.startswith("linear: NEES inflation")
    assert "linear: ANEES" in ok.stdout and "check: passed" in ok.stdout
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "INCONSISTENT" in bad.stdout and "check: FAILED: linear" in bad.stdout
    # --expect: any estimator against any truth; without it the control case has nothing
    # to check in a scenario that expects another estimator
    exp_path = tmp_path / "exp.toml"
    exp_path.write_text(SMALL.replace("grid_every_s = 120",
                                      "grid_every_s = 120\nexpect_consistent = [\"iterated\"]"))
    base = ["check", str(exp_path), "--truth", "linear",
            "--seeds", "11", "--false-alarm", "0.001", "--json"]
    none = mcstudy_in_process(*base, "--estimator", "linear")
    assert none.returncode == 1 and json.loads(none.stdout)["check"]["expected"] == []
    got = mcstudy_in_process(*base, "--expect", "linear")
    assert got.returncode == 0, got.stdout + got.stderr
    doc = json.loads(got.stdout)
    assert list(doc["estimators"]) == ["linear"]          # only the expected one ran
    assert doc["check"] == {"passed": True, "expected": ["linear"], "failed": [],
                            "false_alarm": 0.001}
    assert doc["estimators"]["linear"]["gate"]["false_alarm"] == 0.001


def test_band_and_joint_false_alarm_on_the_control_case(ci):
    """The stated rates, re-measured on the real control case (linear truth and filter,
    exact chi-square): 30 batches of 40 seeds. The overall 95 % band is left with
    probability 0.05 and the Holm joint verdict (8 tests) rejects with probability at
    most 0.05; each count is checked against its binomial region (test false-alarm rate
    1e-3 each). The slow suite repeats this at 100 batches."""
    out = joint = 0
    for master in range(1, 31):
        cfg = replace(ci.montecarlo, seeds=40, master_seed=master, truth="linear",
                      estimators=("linear",))
        s = run_montecarlo(ci, cfg, jobs=2).estimators["linear"]
        out += not s.consistent
        joint += not joint_verdict(s.anees_final, s.group_anees[-1], 40, 23,
                                   GROUP_DOFS)["consistent"]
    assert_rate(out, 30, 0.05, what="overall band")
    assert_rate_at_most(joint, 30, 0.05, what="Holm joint verdict")


def test_paper_scenario_iterated_is_consistent_at_the_covariance_sigmas(paper):
    """The headline result, in the default suite: the paper scenario at its default 200
    seeds, the relinearizing estimator passes the gate (overall and groups over the
    whole time grid) at a family-wise false-alarm rate of 1e-3, and its sigmas are the
    covariance analysis' (within 1 %: deterministic, the Laplace covariance does not
    depend on the noise draws beyond second order)."""
    from mcstudy.estimation.covariance import analyze
    r = run_montecarlo(paper, replace(paper.montecarlo, estimators=("iterated",)), jobs=2)
    s = r.estimators["iterated"]
    g = gate_summary(s, alpha=1e-3)
    assert g.passed, g.to_dict()
    ca = analyze(paper.site, paper.sensors, paper.prior, paper.program)
    np.testing.assert_allclose(s.mean_sd[-1], ca.posterior_sd, rtol=0.01)


def test_run_csv_writer_is_pandas_to_csv_in_blocks(tmp_path):
    """``run``'s CSV writer (no pandas) writes pandas' ``to_csv(index=False)`` bytes, also
    for tables longer than its block of rows (its memory stays flat in the rows), NaN as
    an empty field, floats of every exponent (and -0, infinities, the extremes),
    strings, integers and booleans."""
    import pandas as pd

    from mcstudy.studies import tables
    rng = np.random.default_rng(41)
    edge = [0.0, -0.0, np.inf, -np.inf, 5e-324, 1.7976931348623157e308, 1e16, 1e15, 1e-5,
            1e-4, 0.1, 1 / 3, 123456789012345678.0, 9999999999999998.0]
    for n in (0, 1, tables._CSV_ROWS - 1, tables._CSV_ROWS, 3 * tables._CSV_ROWS + 7):
        x = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
        x[1::5] = rng.standard_normal(len(x[1::5])) * 10.0 ** rng.integers(-12, 12,
                                                                          len(x[1::5]))
        x[2:2 + len(edge)] = edge[:max(0, n - 2)]
        x[::5] = np.nan
        table = {"estimator": np.array(["linear"] * n), "seed": np.arange(n), "x": x,
                 "ok": x > 0, "y": rng.random(n).astype(np.float32)}
        tables._write_csv(tmp_path / "a.csv", table)
        pd.DataFrame(table).to_csv(tmp_path / "b.csv", index=False)
        assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes(), n
