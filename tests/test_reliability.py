"""Reliability: bad input at the command line, interruptions, failed chunks, resuming
against a changed scenario, divergence counts, and the Dask backend."""

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT, mcstudy_in_process

import mcstudy.studies.montecarlo as mc
from mcstudy.cli.main import main
from mcstudy.io.scenario import load_scenario
from mcstudy.studies.montecarlo import (
    CheckpointMismatch,
    MonteCarloIncomplete,
    run_montecarlo,
    summary_dict,
)

CI = ROOT / "scenarios" / "ci-consistency.toml"
PAPER_TEXT = (ROOT / "scenarios" / "paper.toml").read_text()

# --- bad input: one case per kind, through the command line ---------------------------


def _paper(edit):
    old, new = edit
    assert old in PAPER_TEXT
    return PAPER_TEXT.replace(old, new, 1)


SEG1 = 'axis = "x"\nrate_deg_per_h = 60.0\nduration_h = 0.75'
BAD_FILES = {
    "unknown-section": (_paper(("[site]", "[sitte]")), "did you mean 'site'"),
    "unknown-key": (_paper(("latitude_deg", "latitud_deg")), "did you mean 'latitude_deg'"),
    "wrong-type": (_paper(("step_s = 1.0", 'step_s = "1"')), "expected a number"),
    "nan": (_paper(("gyro_matrix = 1e-4", "gyro_matrix = nan")), "finite"),
    "inf": (_paper(("accel_scale = 1e-4", "accel_scale = inf")), "finite"),
    "negative-sigma": (_paper(("accel_bias_mgal = 10.0", "accel_bias_mgal = -10.0")), "> 0"),
    "zero-sigma": (_paper(("gyro_drift_deg_per_h = 0.1", "gyro_drift_deg_per_h = 0.0")), "> 0"),
    "zero-duration": (_paper((SEG1, SEG1.replace("0.75", "0.0"))), "> 0"),
    "negative-duration": (_paper((SEG1, SEG1.replace("0.75", "-0.75"))), "> 0"),
    "empty-program": ("schema_version = 1\nprogram = []\n[site]\nlatitude_deg = 50.0\n",
                      "empty program"),
    "unknown-axis": (_paper(('axis = "x"', 'axis = "w"')), 'expected "x", "y" or "z"'),
    "rate-vector-length": (_paper(('axis = "x"\nrate_deg_per_h = 60.0',
                                   "rate_vector_deg_per_h = [60.0, 0.0]")), "3 numbers"),
    "latitude": (_paper(("latitude_deg = 50.0", "latitude_deg = 91.0")), "-90..90"),
    "step-larger-than-segment": (_paper(("step_s = 1.0", "step_s = 3600.0")), "shorter than"),
    "invalid-toml": (PAPER_TEXT + "\n[site\n", "invalid TOML"),
}


def _run_main(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:               # argparse errors
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_scenario_files(kind, tmp_path, capsys):
    text, words = BAD_FILES[kind]
    f = tmp_path / "bad.toml"
    f.write_text(text)
    out = tmp_path / "out"
    code, stdout, stderr = _run_main(["run", str(f), "--seeds", "2", "--out", str(out)], capsys)
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1, stderr
    assert str(f) in stderr and words in stderr, stderr
    assert "Traceback" not in stderr and stdout == ""
    assert not out.exists() and not (tmp_path / "out.partial").exists()


def test_non_utf8_missing_directory_unwritable_and_bad_numbers(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes("name = 'caf\xe9'\n".encode("latin-1"))
    cases = [
        (["analyze", str(bad)], "not UTF-8"),
        (["analyze", str(tmp_path / "nope.toml")], "no such file"),
        (["analyze", str(tmp_path)], "is a directory"),
        (["run", str(CI), "--seeds", "2", "--out", "/proc/mcstudy-out"], "not writable"),
        (["run", str(CI), "--seeds", "0"], "positive whole number"),
        (["run", str(CI), "--seeds", "-3"], "positive whole number"),
        (["run", str(CI), "--jobs", "1.5"], "positive whole number"),
        (["check", str(CI), "--jobs", "zero"], "positive whole number"),
    ]
    for argv, words in cases:
        code, stdout, stderr = _run_main(argv, capsys)
        assert code == 2, argv
        assert len(stderr.strip().splitlines()) == 1 and words in stderr, (argv, stderr)
        assert "Traceback" not in stderr


# --- interruptions and faults ---------------------------------------------------------

def _small(tmp_path, seeds=24, chunk=4):
    sc = load_scenario(CI)
    return sc, replace(sc.montecarlo, seeds=seeds, chunk_size=chunk)


def _same(a, b):
    da, db = summary_dict(a), summary_dict(b)
    da.pop("wall_time_s"), db.pop("wall_time_s")
    assert da == db
    for name in a.estimators:
        np.testing.assert_array_equal(a.estimators[name].nees_grid, b.estimators[name].nees_grid)
        np.testing.assert_array_equal(a.estimators[name].rms_error, b.estimators[name].rms_error)


def test_failed_chunk_keeps_the_others_and_a_rerun_retries_only_it(tmp_path, monkeypatch):
    sc, cfg = _small(tmp_path)
    clean = run_montecarlo(sc, cfg)
    real = mc.run_chunk
    calls = []

    def flaky(scenario, config, indices):
        calls.append(int(indices[0]))
        if 9 in indices:
            raise RuntimeError("injected fault")
        return real(scenario, config, indices)

    monkeypatch.setattr(mc, "run_chunk", flaky)
    ck = tmp_path / "ck"
    with pytest.raises(MonteCarloIncomplete) as e:
        run_montecarlo(sc, cfg, checkpoint=ck)
    assert e.value.failures == [([8, 9, 10, 11], "RuntimeError: injected fault")]
    assert e.value.saved == 5 and len(list(ck.glob("chunk-*.npz"))) == 5
    calls.clear()
    monkeypatch.setattr(mc, "run_chunk", real)
    monkeypatch.setattr(mc, "run_chunk", lambda *a: calls.append(int(a[2][0])) or real(*a))
    resumed = run_montecarlo(sc, cfg, checkpoint=ck)
    assert calls == [8]                                   # only the failed chunk again
    _same(clean, resumed)


def test_grouped_chunks_are_the_single_chunks(tmp_path, monkeypatch):
    """With the iterated estimator the local backend runs two chunks per call
    (montecarlo.GROUP_CHUNKS): the same bits as one chunk per call, on one and on two
    workers, and a failure inside a group fails only its own chunk."""
    sc, cfg = _small(tmp_path, seeds=26, chunk=3)       # 9 chunks: groups of 2 and a 1
    assert "iterated" in cfg.estimators
    assert [len(g) for g in mc._chunk_groups(mc.chunks(26, 3), cfg, "local", 2)] == [
        2, 2, 2, 2, 1]
    assert [len(g) for g in mc._chunk_groups(mc.chunks(26, 3), cfg, "dask", 2)] == [1] * 9
    lin = replace(cfg, estimators=("linear",))
    assert {len(g) for g in mc._chunk_groups(mc.chunks(26, 3), lin, "local", 2)} == {1}
    calls = []
    real = mc.run_chunk
    monkeypatch.setattr(mc, "run_chunk", lambda *a: calls.append(len(a[2])) or real(*a))
    grouped = {jobs: run_montecarlo(sc, cfg, jobs=jobs) for jobs in (1, 2)}
    assert sorted(calls) == sorted([6, 6, 6, 6, 2] * 2)
    monkeypatch.setattr(mc, "GROUP_CHUNKS", 1)
    single = run_montecarlo(sc, cfg, jobs=2)
    for g in grouped.values():
        _same(g, single)

    def flaky(scenario, config, indices):
        if 7 in indices:
            raise RuntimeError("injected fault")
        return real(scenario, config, indices)

    monkeypatch.setattr(mc, "GROUP_CHUNKS", 2)
    monkeypatch.setattr(mc, "run_chunk", flaky)
    with pytest.raises(MonteCarloIncomplete) as e:
        run_montecarlo(sc, cfg, jobs=2)
    assert e.value.failures == [([6, 7, 8], "RuntimeError: injected fault")]
    assert e.value.saved == 8


def test_resume_refuses_a_changed_scenario(tmp_path):
    sc, cfg = _small(tmp_path, seeds=8)
    ck = tmp_path / "ck"
    run_montecarlo(sc, cfg, checkpoint=ck)
    other = replace(sc, sensors=replace(sc.sensors, accel_noise_m_per_s2_per_rthz=2e-4))
    with pytest.raises(CheckpointMismatch, match="scenario hash"):
        run_montecarlo(other, cfg, checkpoint=ck)
    with pytest.raises(CheckpointMismatch, match="settings differ"):
        run_montecarlo(sc, replace(cfg, master_seed=1), checkpoint=ck)


def _wait_for_chunks(folder, n, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if len(list(folder.glob("chunk-*.npz"))) >= n:
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


KILLED_ARGS = [sys.executable, "-m", "mcstudy", "run", str(CI), "--seeds", "40",
               "--chunk-size", "2", "--quiet", "--json"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The uninterrupted run the killed ones are compared with (one for both signals; in
    this process: the killed and resumed runs are the console script's)."""
    tmp = tmp_path_factory.mktemp("uninterrupted")
    return mcstudy_in_process(*KILLED_ARGS[3:], "--out", tmp / "ref", cwd=tmp)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_run_resumes_to_identical_results(tmp_path, sig, uninterrupted):
    """A real `mcstudy run` killed partway, then started again with the same arguments,
    recomputes only the missing chunks and ends bit-identical to an uninterrupted run."""
    args = KILLED_ARGS
    ref = uninterrupted
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "run"
    partial = tmp_path / "run.partial"
    proc = subprocess.Popen(args + ["--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    assert _wait_for_chunks(partial, 3, proc), "the run finished before it could be killed"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "rerun the same command to resume" in err, err
    else:
        assert proc.returncode == -signal.SIGKILL
    saved = len(list(partial.glob("chunk-*.npz")))
    assert 3 <= saved < 20 and not out.exists()
    again = subprocess.run(args + ["--out", str(out)], capture_output=True, text=True,
                           cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    a, b = json.loads(ref.stdout), json.loads(again.stdout)
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    assert not partial.exists()                           # cleaned up after success


def test_cli_reports_failed_seeds(tmp_path, capsys, monkeypatch):
    real = mc.run_chunk

    def flaky(scenario, config, indices):
        if 3 in indices:
            raise ValueError("bad luck")
        return real(scenario, config, indices)

    monkeypatch.setattr(mc, "run_chunk", flaky)
    code, _, err = _run_main(["run", str(CI), "--seeds", "6", "--chunk-size", "2", "--out",
                              str(tmp_path / "o"), "--quiet"], capsys)
    assert code == 1
    assert "seeds 2-3 failed: ValueError: bad luck" in err and "rerun to retry" in err
    assert "Traceback" not in err and not (tmp_path / "o").exists()
    # the scenario changed since: the resume refuses with one line, exit 2
    changed = tmp_path / "changed.toml"
    changed.write_text(CI.read_text().replace("accel_noise_mgal_per_rthz = 10.0",
                                              "accel_noise_mgal_per_rthz = 12.0"))
    monkeypatch.setattr(mc, "run_chunk", real)
    code, _, err = _run_main(["run", str(changed), "--seeds", "6", "--chunk-size", "2",
                              "--out", str(tmp_path / "o"), "--quiet"], capsys)
    assert code == 2 and "holds a partial run of another scenario" in err
    assert len(err.strip().splitlines()) == 1


# --- numerical health -----------------------------------------------------------------

def test_divergence_is_counted():
    sc = load_scenario(CI)
    r = run_montecarlo(sc, replace(sc.montecarlo, seeds=12), jobs=2)
    doc = summary_dict(r)
    lin, it = doc["estimators"]["linear"], doc["estimators"]["iterated"]
    # the linear filter's errors are thousands of its sigmas: every seed past the limit
    assert lin["diverged"] == 12 and lin["divergence"]["nees_beyond_limit"] == 12
    from scipy import stats
    assert lin["divergence"]["nees_limit"] == pytest.approx(stats.chi2.ppf(1 - 1e-12, 23))
    assert it["diverged"] == 0 and it["divergence"]["seeds"] == []


# --- scale-out ------------------------------------------------------------------------

def test_dask_cluster_gives_the_local_result():
    distributed = pytest.importorskip("distributed")
    sc = load_scenario(CI)
    cfg = replace(sc.montecarlo, seeds=8, chunk_size=2)
    local = run_montecarlo(sc, cfg, jobs=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        remote = run_montecarlo(sc, cfg, backend="dask", scheduler=cluster.scheduler_address)
    assert set(remote.estimators) == set(local.estimators) == {"linear", "iterated"}
    _same(local, remote)                  # bit-identical statistics and per-seed NEES
