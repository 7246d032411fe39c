"""Records: format round trip, identity with the Monte Carlo run, gaps and NaN, bad
records, the residual verdict's false-alarm rate and the 10 Hz ANEES."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from mcstudy.cli.main import main
from mcstudy.estimation.consistency import anees_band
from mcstudy.estimation.estimators import run_iterated
from mcstudy.io.records import (
    Record,
    RecordError,
    read_record,
    sidecar_path,
    write_record,
)
from mcstudy.io.scenario import load_scenario
from mcstudy.sim.truth import truth_inputs
from mcstudy.studies import records as R
from mcstudy.studies.montecarlo import run_montecarlo

ROOT = Path(__file__).resolve().parents[1]
CI = ROOT / "scenarios" / "ci-consistency.toml"

TINY = """schema_version = 1
name = "tiny"
description = "three 60 s turns at 900 deg/h"
[site]
latitude_deg = 50.0
gravity_m_per_s2 = 9.81
[sensors]
step_s = 1.0
accel_noise_mgal_per_rthz = 10.0
[[program]]
axis = "x"
rate_deg_per_h = 900.0
duration_s = 60
[[program]]
axis = "z"
rate_deg_per_h = 900.0
duration_s = 60
[[program]]
axis = "y"
rate_deg_per_h = 900.0
duration_s = 60
"""


@pytest.fixture(scope="module")
def ci():
    return load_scenario(CI)


@pytest.fixture(scope="module")
def mc(ci):
    return run_montecarlo(ci, dataclasses.replace(ci.montecarlo, seeds=2, chunk_size=2))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    p = d / "tiny.toml"
    p.write_text(TINY)
    return p


def _close(a, b, scale, tol=1e-9):
    return np.all(np.abs(a - b) <= tol * np.maximum(np.abs(b), scale))


@pytest.mark.parametrize("increments", [False, True], ids=["samples", "increments"])
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_matches_montecarlo(ci, mc, tmp_path, increments, suffix):
    """A 1 Hz record written and read back gives the Monte Carlo run's estimates and NEES
    within 1e-9 relative (of the value, or of its sigma where the value is near zero)."""
    for seed in (0, 1):
        path = tmp_path / f"s{seed}{suffix}"
        rec = R.simulate_record(ci, seed, increments=increments)
        write_record(path, rec)
        back = read_record(path)
        assert np.array_equal(back.values, rec.values) and np.array_equal(back.times_s,
                                                                            rec.times_s)
        for name in ("linear", "iterated"):
            est = R.estimate_record(ci, back, name)
            s = mc.estimators[name]
            assert _close(est.estimate_si, s.estimate_final[seed], est.sd_si), name
            assert abs(est.nees - s.nees_final[seed]) <= 1e-9 * s.nees_final[seed], name
            if not increments:     # samples reproduce the run's data exactly
                assert np.array_equal(est.estimate_si, s.estimate_final[seed])


def test_fine_records_keep_the_seed(ci):
    """Finer rates keep seed K's parameters; samples and increments of the same seed and
    rate give the same estimates (they are the same data up to round-off)."""
    a = R.simulate_record(ci, 3, rate_hz=5)
    b = R.simulate_record(ci, 3, rate_hz=5, increments=True)
    c = R.simulate_record(ci, 3)
    assert a.meta["truth"]["parameters"] == c.meta["truth"]["parameters"]
    assert len(a.times_s) == 5 * len(c.times_s) and a.times_s[-1] == c.times_s[-1]
    for name in ("linear", "iterated"):
        ea, eb = R.estimate_record(ci, a, name), R.estimate_record(ci, b, name)
        assert _close(ea.estimate_si, eb.estimate_si, ea.sd_si, 1e-7)


def _drop(rec, keep, values=None):
    return dataclasses.replace(rec, times_s=rec.times_s[keep],
                               values=(rec.values if values is None else values)[keep])


def test_gaps_and_nan_are_predicted_through(ci):
    """A step with a missing or NaN row is a gap: its other rows do not matter (exactly),
    and the counts are reported."""
    rec = R.simulate_record(ci, 2, rate_hz=2)
    keep = np.ones(len(rec.times_s), bool)
    keep[1000:1400] = False                       # 200 steps missing
    vals = rec.values.copy()
    vals[3001, 0] = np.nan                        # step 1500 (rows 3000, 3001)
    other = vals.copy()
    other[3000] += 1.0                            # the other row of that step
    a, b = _drop(rec, keep, vals), _drop(rec, keep, other)
    for name in ("linear", "iterated"):
        ea, eb = R.estimate_record(ci, a, name), R.estimate_record(ci, b, name)
        assert np.array_equal(ea.estimate_si, eb.estimate_si)
        d = ea.to_dict()["record_summary"]
        assert d == {"rows": 7200 - 400, "nan_rows": 1, "missing_rows": 400,
                     "gap_steps": 201, "rows_per_step": 2, "steps_used": 3600 - 201}


def test_masked_smoother_is_the_iterated_estimator(ci):
    """Without gaps the masked Gauss-Newton smoother (used for gaps) converges to
    run_iterated's estimate and covariance (to its 1e-4-sigma stopping tolerance)."""
    red = R.reduce_record(ci, R.simulate_record(ci, 1))
    sd, r = ci.prior.sd_si, ci.sensors.noise_var
    inputs = truth_inputs(ci.site, ci.program, ci.sensors.step_s)
    est = run_iterated(inputs, sd, r, red.z[None], np.array([0, len(red.z)]))
    x, cov, _, _, conv = R.masked_gauss_newton(inputs, sd, r, red.z, red.valid,
                                               np.zeros(23))
    s = np.sqrt(np.diag(est.cov[0, -1]))
    assert conv
    assert np.max(np.abs(x - est.x[0, -1]) / s) < 1e-3
    assert np.max(np.abs(np.sqrt(np.diag(cov)) / s - 1)) < 1e-3


def test_gaps_cost_the_same_information_in_both_estimators(ci):
    """Leaving out 15% of the steps widens each sigma of the iterated smoother as it
    widens the linear filter's (whose gap handling, H = 0, is exact), within 1%."""
    rec = R.simulate_record(ci, 4)
    keep = np.ones(len(rec.times_s), bool)
    keep[600:1140] = False
    g = _drop(rec, keep)
    ratio = {}
    for name in ("linear", "iterated"):
        ratio[name] = R.estimate_record(ci, g, name).sd_si / R.estimate_record(
            ci, rec, name).sd_si
    assert np.max(ratio["linear"]) > 1.05
    assert np.allclose(ratio["iterated"], ratio["linear"], rtol=0.01)


def test_verdict_detects_gross_faults(ci):
    """Doubled noise fails the noise level and NIS; a 20 mGal bias step half-way fails
    the whiteness and Allan tests (deterministic for these seeds; a faulty record passing
    by chance has a probability far below 1e-9: the noise ratio's band is +-3%, and the
    step's Ljung-Box Q is ~250 against a threshold of 40)."""
    rec = R.simulate_record(ci, 5)
    noisy = dataclasses.replace(rec, values=rec.values + np.random.default_rng(1)
                                .standard_normal(rec.values.shape) * 1.7e-4)
    t = {x.name: x.passed for x in R.estimate_record(ci, noisy).tests}
    assert not t["noise_level"] and not t["nis_overall"]
    step = rec.values.copy()
    step[1800:, 0] += 20e-5
    e = R.estimate_record(ci, dataclasses.replace(rec, values=step))
    t = {x.name: x.passed for x in e.tests}
    assert not e.consistent and not t["whiteness"] and not t["allan"]
    assert e.line.startswith("record rejected by: ")


def test_false_alarm_rate_fast(ci):
    """40 consistent 1 Hz records: rejections within the binomial bound of the stated
    family-wise rate (this test's own false-alarm rate <= 1e-3)."""
    n = 40
    rejected = sum(not R.estimate_record(ci, R.simulate_record(ci, 100 + s)).consistent
                   for s in range(n))
    assert rejected <= stats.binom.ppf(1 - 1e-3, n, R.FALSE_ALARM)


@pytest.mark.slow
def test_anees_and_false_alarms_10hz_200_records(ci):
    """200 records at 10 Hz: the iterated estimator's ANEES inside its band (level
    0.999), and the verdict rejects at most at its family-wise rate (binomial bound at
    1e-3); the exact NIS-overall test alone within its two-sided binomial interval."""
    n = 200
    nees, rejected, nis_rej = [], 0, 0
    for s in range(n):
        e = R.estimate_record(ci, R.simulate_record(ci, s, rate_hz=10))
        nees.append(e.nees)
        rejected += not e.consistent
        nis_rej += not e.tests[0].passed
    lo, hi = anees_band(n, 23, level=0.999)
    assert lo <= np.mean(nees) <= hi
    assert rejected <= stats.binom.ppf(1 - 1e-3, n, R.FALSE_ALARM)
    a = R.FALSE_ALARM / len(R.TESTS)
    assert stats.binom.ppf(5e-4, n, a) <= nis_rej <= stats.binom.ppf(1 - 5e-4, n, a)


# --- the commands and bad records ------------------------------------------------------

def _run(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def good(tiny, tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    p = d / "run1.csv"
    assert main(["simulate", str(tiny), "--seed", "7", "--out", str(p)]) == 0
    return p


def test_simulate_estimate_json(tiny, good, capsys, tmp_path):
    rc, out, _ = _run(capsys, "estimate", tiny, good, "--json", "--report", tmp_path / "r")
    assert rc == 0
    doc = json.loads(out)
    assert [p["label"] for p in doc["parameters"]][0] == "beta_1"
    assert set(doc["parameters"][0]) >= {"label", "estimate", "sd"}
    assert {t["name"] for t in doc["verdict"]["tests"]} == set(R.TESTS)
    assert all({"statistic", "threshold", "false_alarm_rate", "passed"} <= set(t)
               for t in doc["verdict"]["tests"])
    assert doc["nees"]["value"] > 0
    page = (tmp_path / "r" / "index.html").read_text()
    assert page.count("data:image/png;base64,") == 4 and "http" not in page.replace(
        "http-equiv", "")
    rc, _, err = _run(capsys, "estimate", tiny, good, "--report", tmp_path / "r")
    assert rc == 2 and "exists" in err and len(err.strip().splitlines()) == 1


def test_simulate_refuses_to_overwrite(tiny, good, capsys):
    before = good.read_bytes()
    rc, _, err = _run(capsys, "simulate", tiny, "--seed", "8", "--out", good)
    assert rc == 2 and "refusing to overwrite" in err and good.read_bytes() == before


def test_simulate_bad_rate_writes_nothing(tiny, capsys, tmp_path):
    rc, _, err = _run(capsys, "simulate", tiny, "--seed", "1", "--rate-hz", "3.3",
                      "--out", tmp_path / "x.csv")
    assert rc == 2 and "--rate-hz" in err and not list(tmp_path.iterdir())


def _lines(path):
    return Path(path).read_text().splitlines()


def _bad(src, dst, edit_lines=None, edit_meta=None):
    lines = _lines(src)
    if edit_lines:
        lines = edit_lines(lines)
    Path(dst).write_text("\n".join(lines) + ("\n" if lines else ""))
    meta = json.loads(sidecar_path(src).read_text())
    if edit_meta:
        edit_meta(meta)
    sidecar_path(dst).write_text(json.dumps(meta))


def _swap(lines, i, j):
    lines[i], lines[j] = lines[j], lines[i]
    return lines


BAD = {
    "missing_column": (lambda ls: [",".join(x.split(",")[:2]) for x in ls], None,
                       "missing column 'accel_2_m_per_s2'"),
    "extra_column": (lambda ls: [ls[0] + ",temp_c"] + [x + ",20" for x in ls[1:]], None,
                     "unexpected column 'temp_c'"),
    "unsorted": (lambda ls: _swap(ls, 10, 11), None,
                 "row 11, column 'time_s': time goes backwards"),
    "duplicate": (lambda ls: ls[:11] + [ls[10]] + ls[11:], None, "duplicate time"),
    "short": (lambda ls: ls[:-1], None, "does not match the program's duration"),
    "off_grid": (lambda ls: ls[:5] + ["4.5," + ls[5].split(",", 1)[1]] + ls[6:], None,
                 "not on the sample grid"),
    "non_numeric": (lambda ls: ls[:8] + [ls[8].split(",")[0] + ",abc,0"] + ls[9:], None,
                    "row 8 (line 9), column 'accel_1_m_per_s2': non-numeric value 'abc'"),
    "empty": (lambda ls: [], None, "empty file"),
    "header_only": (lambda ls: ls[:1], None, "no data rows"),
    "hash": (None, lambda m: m.update(scenario_hash="0" * 64), "scenario_hash"),
    "kind": (None, lambda m: m.update(kind="increments", units={
        "time_s": "s", "dv_1_m_per_s": "m/s", "dv_2_m_per_s": "m/s"}),
        "missing column 'dv_1_m_per_s'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_record_one_line_exit_2_nothing_written(tiny, good, tmp_path, capsys, case):
    edit_lines, edit_meta, words = BAD[case]
    bad = tmp_path / "bad.csv"
    _bad(good, bad, edit_lines, edit_meta)
    rc, out, err = _run(capsys, "estimate", tiny, bad, "--report", tmp_path / "rep")
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(bad) in err or str(sidecar_path(bad)) in err
    assert words in err
    assert out == "" and not (tmp_path / "rep").exists()


def test_hash_mismatch_with_force_is_processed(tiny, good, tmp_path, capsys):
    bad = tmp_path / "other.csv"
    _bad(good, bad, None, lambda m: m.update(scenario_hash="0" * 64))
    rc, out, _ = _run(capsys, "estimate", tiny, bad, "--force", "--estimator", "linear")
    assert rc == 0 and "NEES" in out


def test_missing_sidecar(tiny, good, tmp_path, capsys):
    p = tmp_path / "lonely.csv"
    p.write_bytes(good.read_bytes())
    rc, _, err = _run(capsys, "estimate", tiny, p)
    assert rc == 2 and "lonely.json: sidecar missing" in err


def test_parquet_non_numeric_column(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    rec = Record(np.array([1.0, 2.0]), np.zeros((2, 2)), "samples",
                 {"scenario": "x", "scenario_hash": "h", "sample_interval_s": 1.0,
                  "start_time_s": 0.0})
    p = tmp_path / "a.parquet"
    write_record(p, rec)
    pq.write_table(pa.table({"time_s": [1.0, 2.0], "accel_1_m_per_s2": ["a", "b"],
                             "accel_2_m_per_s2": [0.0, 0.0]}), p)
    with pytest.raises(RecordError, match="column 'accel_1_m_per_s2': non-numeric"):
        read_record(p)


def test_truth_processes_reach_the_record_as_in_montecarlo(tmp_path):
    """With [truth] processes a 1 Hz record is still seed K's Monte Carlo data (the
    kernel adds the process errors after the commanded force is subtracted, so writing
    the accelerometer output and reading it back rounds once: 1e-9 relative, not bits)."""
    p = tmp_path / "mis.toml"
    p.write_text(CI.read_text() + "\n[truth]\naccel_bias_instability_mgal = 5.0\n"
                 "gyro_drift_instability_deg_per_h = 0.003\n")
    sc = load_scenario(p)
    mc = run_montecarlo(sc, dataclasses.replace(sc.montecarlo, seeds=1, chunk_size=1))
    rec = R.simulate_record(sc, 0)
    assert rec.meta["truth"]["truth_section"]["accel_bias_instability_mgal"] == 5.0
    for name in ("linear", "iterated"):
        est = R.estimate_record(sc, rec, name)
        s = mc.estimators[name]
        assert _close(est.estimate_si, s.estimate_final[0], est.sd_si), name
        assert abs(est.nees - s.nees_final[0]) <= 1e-9 * s.nees_final[0], name


def test_detection_power_counts(tiny):
    """A bias instability of 300 mGal is rejected in every record; the table reports the
    level-zero false-alarm row and Clopper-Pearson intervals."""
    from mcstudy.studies.detection import detection_power
    sc = load_scenario(tiny)
    key = "accel_bias_instability_mgal"
    res = detection_power(sc, sources=[key], levels={key: [300.0]}, records=3)
    rows = res.to_frame()
    assert list(rows.source) == ["none", key]
    assert rows.rejected.iloc[1] == 3 and rows.rate_ci_low.iloc[1] > 0.29
    assert rows.records.tolist() == [3, 3]
