"""Issue 13: every case of the hostile-user list gets its clean answer, one test each.

Exit 2 with one stderr line and empty stdout for input; exit 1 with the step and the
quantity for a numerical failure; exit 130 for Ctrl-C; nothing written that mcstudy
does not own. Test names carry the issue's section number (``test_1_...``).
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from mcstudy.cli.main import main
from mcstudy.config import limits
from mcstudy.io.outdir import MANIFEST

PAPER = ROOT / "scenarios" / "paper.toml"
CI = ROOT / "scenarios" / "ci-consistency.toml"
PAPER_TEXT = PAPER.read_text()
CI_TEXT = CI.read_text()
PY = sys.executable


def cli(argv, capsys):
    """``main(argv)`` in-process: (exit status, stdout, stderr)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def refused(code, out, err, *words):
    """Exit 2, one line on stderr naming ``words``, nothing on stdout, no traceback."""
    assert code == 2, (code, err)
    assert out == "", out
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    return True


def edited(tmp_path, text, old, new, name="s.toml"):
    assert old in text, old
    f = tmp_path / name
    f.write_text(text.replace(old, new, 1))
    return f


def tree(folder):
    """{relative path: (size, mtime_ns)} of every file under ``folder``."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


def short_ci(tmp_path, seeds=2):
    """The CI scenario (1 h at 180 deg/h) with ``seeds`` seeds and the linear estimator
    (each edit is checked to have been made: the seeds' once matched nothing, when the
    CI scenario went from 60 to 200 seeds, and every caller ran 200)."""
    import re
    text, edits = re.subn(r"(?m)^seeds = \d+$", f"seeds = {seeds}", CI_TEXT)
    assert edits == 1 and 'estimators = ["linear", "iterated"]' in text
    assert 'expect_consistent = ["iterated"]' in text
    text = text.replace(
        'estimators = ["linear", "iterated"]', 'estimators = ["linear"]').replace(
        'expect_consistent = ["iterated"]', 'truth = "linear"')
    f = tmp_path / "ci.toml"
    f.write_text(text)
    return f


# --- 1. --out never deletes what was in the folder ------------------------------------

def test_1_run_out_keeps_the_users_files(tmp_path, capsys):
    sc = short_ci(tmp_path)
    u = tmp_path / "u"
    u.mkdir()
    (u / "my.toml").write_text(sc.read_text())
    (u / "notes.txt").write_text("my notes\n")
    before = tree(u)
    assert refused(*cli(["run", u / "my.toml", "--out", u], capsys), "notes.txt", "--force")
    assert tree(u) == before
    code, out, err = cli(["run", u / "my.toml", "--out", u, "--force"], capsys)
    assert code == 0, err
    assert (u / "notes.txt").read_text() == "my notes\n" and (u / "my.toml").is_file()
    assert (u / "summary.json").is_file() and (u / MANIFEST).is_file()
    listed = json.loads((u / MANIFEST).read_text())["files"]
    assert "notes.txt" not in listed and "my.toml" not in listed and "summary.json" in listed


def test_1_sweep_out_keeps_the_users_files(tmp_path, capsys):
    u = tmp_path / "u"
    u.mkdir()
    (u / "notes.txt").write_text("mine\n")
    argv = ["sweep", CI, "--tilt-deg", "10", "--out", u, "--quiet"]
    assert refused(*cli(argv, capsys), "notes.txt")
    code, out, err = cli(argv + ["--force"], capsys)
    assert code == 0, err
    assert (u / "notes.txt").read_text() == "mine\n" and (u / "sweep.csv").is_file()


def test_1_out_dot_works_in_an_empty_folder_and_is_refused_before_work_elsewhere(
        tmp_path, capsys, monkeypatch):
    sc = short_ci(tmp_path)
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    code, out, err = cli(["run", sc, "--out", "."], capsys)
    assert code == 0, err
    names = sorted(p.name for p in here.iterdir())
    assert "summary.json" in names and MANIFEST in names
    assert not [n for n in names if n.startswith(".mcstudy-tmp")]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "thesis.tex").write_text("x")
    monkeypatch.chdir(busy)
    t0 = time.perf_counter()
    assert refused(*cli(["run", sc, "--out", "."], capsys), "thesis.tex")
    assert time.perf_counter() - t0 < 5.0          # before any computation
    assert sorted(p.name for p in busy.iterdir()) == ["thesis.tex"]


# --- 2. results of another scenario are not replaced silently ------------------------

def test_2_other_scenario_into_the_same_out_is_refused(tmp_path, capsys):
    sc = short_ci(tmp_path)
    out = tmp_path / "out"
    assert cli(["run", sc, "--out", out], capsys)[0] == 0
    before = tree(out)
    first = json.loads((out / "summary.json").read_text())["scenario_hash"]
    other = edited(tmp_path, sc.read_text(), "latitude_deg = 50.0", "latitude_deg = 40.0",
                   "other.toml")
    assert refused(*cli(["run", other, "--out", out], capsys), "another scenario")
    assert tree(out) == before
    assert cli(["run", other, "--out", out, "--force"], capsys)[0] == 0
    doc = json.loads((out / "summary.json").read_text())
    assert doc["scenario_hash"] != first
    assert json.loads((out / MANIFEST).read_text())["scenario_hash"] == doc["scenario_hash"]


def test_2_design_never_overwrites_a_file_it_did_not_write(tmp_path, capsys):
    mine = tmp_path / "mine.toml"
    mine.write_text("# my own scenario\n")
    argv = ["design", PAPER, "--budget", "1", "--polish", "0", "--seeds", "0",
            "--out-scenario", mine]
    assert refused(*cli(argv, capsys), "did not write")
    assert mine.read_text() == "# my own scenario\n"


# --- 3. budgets: processes, memory, steps --------------------------------------------

def test_3_jobs_capped_at_chunks_and_cores():
    assert limits.capped_jobs(1000, seeds=2, chunk_size=20) == 1
    assert limits.capped_jobs(1000, seeds=10**6, chunk_size=20) == limits.cores()
    assert limits.capped_jobs(3, seeds=60, chunk_size=20) == min(3, limits.cores())


def test_3_jobs_1000_runs_with_capped_workers(tmp_path, capsys):
    sc = short_ci(tmp_path)
    code, out, err = cli(["run", sc, "--jobs", "1000", "--out", tmp_path / "o"], capsys)
    assert code == 0, err


def test_3_seeds_1e12_refused_before_work(tmp_path, capsys):
    t0 = time.perf_counter()
    assert refused(*cli(["run", PAPER, "--seeds", "1000000000000", "--out", tmp_path / "o"],
                        capsys), "[montecarlo] seeds", "MCSTUDY_MAX_SEED_STEPS")
    assert time.perf_counter() - t0 < 5.0
    assert not (tmp_path / "o").exists()


def test_3_step_of_a_microsecond_refused_by_the_step_budget(tmp_path, capsys):
    f = edited(tmp_path, PAPER_TEXT, "step_s = 1.0", "step_s = 1e-6")
    # (1e-6 s is below the stated range; with the range's floor the budget still refuses)
    assert refused(*cli(["analyze", f], capsys), "[sensors] step_s", "0.001")
    f = edited(tmp_path, PAPER_TEXT, "step_s = 1.0", "step_s = 0.001", "s2.toml")
    assert refused(*cli(["analyze", f], capsys), "[sensors] step_s", "MCSTUDY_MAX_STEPS")


def test_3_duration_1e9_hours_refused(tmp_path, capsys):
    f = edited(tmp_path, PAPER_TEXT, "duration_h = 0.75", "duration_h = 1e9")
    assert refused(*cli(["analyze", f], capsys), "[program #1] duration_h", "240 h")


def test_3_memory_budget_names_the_key(tmp_path, monkeypatch):
    from mcstudy.io.scenario import load_scenario
    monkeypatch.setenv("MCSTUDY_MAX_MEMORY_GB", "0.001")
    sc = load_scenario(PAPER)
    with pytest.raises(limits.ScenarioError, match=r"\[sensors\] step_s: .* GiB"):
        limits.check_budget(sc)
    with pytest.raises(limits.ScenarioError, match=r"\[montecarlo\] (chunk_size|seeds)"):
        monkeypatch.setenv("MCSTUDY_MAX_MEMORY_GB", "0.2")
        limits.check_budget(sc, seeds=100000, chunk_size=1000, jobs=1)


def _descendants(pid):
    import psutil
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.parametrize("command", [
    ["run", "--seeds", "40", "--chunk-size", "5", "--jobs", "2"],
    ["sweep", "--tilt-deg", "5,10,15,20,25,30", "--jobs", "2", "--quiet"],
])
def test_3_sigkill_of_the_parent_leaves_no_process(tmp_path, command):
    import psutil
    sc = short_ci(tmp_path, seeds=40) if command[0] == "run" else CI
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([PY, "-m", "mcstudy", command[0], str(sc), *command[1:],
                          "--out", str(tmp_path / "o")], cwd=tmp_path, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    kids = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and p.poll() is None:
        kids = _descendants(p.pid)
        if len([k for k in kids if "loky" in " ".join(k.cmdline())]) >= 2 or (
                time.monotonic() > deadline - 45 and kids):
            break
        time.sleep(0.2)
    kids = _descendants(p.pid) or kids
    p.kill()
    p.wait()
    gone, alive = psutil.wait_procs(kids, timeout=10)
    alive = [k for k in alive if not _ended(k)]
    assert not alive, [k.cmdline() for k in alive]


def _ended(proc):
    """Whether ``proc`` has exited: gone, or a zombie, whose exit status only waits for
    its parent to collect it. An orphaned worker's parent is then the nearest subreaper
    above the test (the benchmark's timer, which collects them after the suite: a zombie
    there failed this test under ``mcstudy.bench --suite``) or an init that may be slow
    to reap."""
    import psutil
    try:
        return proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


# --- 4. no hang on input the validator accepted ---------------------------------------

def test_4_flight_at_the_pole_refused_not_hanging(tmp_path, capsys):
    f = edited(tmp_path, PAPER_TEXT, "latitude_deg = 50.0 ", "latitude_deg = 90.0 ")
    for argv in (["flight", f], ["flight", f, "--validate", "0"]):
        assert refused(*cli(argv, capsys), "[site] latitude_deg", "80 deg")
    text = PAPER_TEXT[:PAPER_TEXT.index("[flight]")]       # no [flight]: the defaults
    g = edited(tmp_path, text, "latitude_deg = 50.0 ", "latitude_deg = 89.0 ", "g.toml")
    assert refused(*cli(["flight", g], capsys), "[site] latitude_deg")
    assert cli(["analyze", g], capsys)[0] == 0              # calibration at 89 deg is fine


def test_4_nonlinear_flight_check_is_bounded(monkeypatch):
    from mcstudy.config.scenario import FlightConfig, Site
    from mcstudy.sim import navigation
    monkeypatch.setattr(navigation, "MAX_EVALUATIONS_PER_S", 0.0)
    monkeypatch.setattr(navigation, "MIN_EVALUATIONS", 50)
    site = Site(np.radians(50.0), 9.81)
    with pytest.raises(FloatingPointError, match="collapsed"):
        navigation.simulate_navigation(FlightConfig(), site, np.eye(3), np.zeros(20),
                                       np.zeros(3), np.linspace(0, 3600.0, 11))


def test_4_design_negative_duration_refused_not_looping(capsys):
    assert refused(*cli(["design", PAPER, "--duration-h", "-1"], capsys), "--duration-h")


def test_4_design_search_is_bounded_when_nothing_is_feasible(tmp_path, capsys):
    # 10 minutes cannot tilt 80 deg and come back at 60 deg/h
    t0 = time.perf_counter()
    assert refused(*cli(["design", PAPER, "--duration-h", "0.1", "--max-tilt-deg", "80",
                         "--budget", "5", "--seeds", "0", "--out-scenario",
                         tmp_path / "b.toml"], capsys), "no program")
    assert time.perf_counter() - t0 < 60
    assert not (tmp_path / "b.toml").exists()


def test_4_fifo_refused_before_open(tmp_path, capsys):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    result = {}
    t = threading.Thread(target=lambda: result.update(r=cli(["analyze", fifo], capsys)))
    t.start()
    t.join(10)
    if t.is_alive():                       # unblock the reader before failing
        with open(fifo, "w"):
            pass
        t.join()
        pytest.fail("reading a FIFO blocked")
    assert refused(*result["r"], "FIFO")


# --- 5. no traceback on bad input -----------------------------------------------------

@pytest.mark.parametrize("body,words", [
    ("x = " + "[" * 100000 + "]" * 100000 + "\n", "nested too deeply"),
    ("x = " + "{a=" * 2000 + "1" + "}" * 2000 + "\n", "nested too deeply"),
])
def test_5_deep_nesting_refused(tmp_path, capsys, body, words):
    f = tmp_path / "deep.toml"
    f.write_text(body)
    assert refused(*cli(["analyze", f], capsys), words)


@pytest.mark.parametrize("old,new,words", [
    ("accel_noise_mgal_per_rthz = 10.0", "accel_noise_mgal_per_rthz = 1e-200",
     "[sensors] accel_noise_mgal_per_rthz"),
    ("gyro_matrix = 1e-4", "gyro_matrix = 1e300", "[prior] gyro_matrix"),
    ('name = "paper"', 'name = "a\\u0000b"', "name: must not contain control"),
    ('name = "paper"', 'name = "' + "a" * 300 + '"', "name: at most 100 characters"),
], ids=["noise-1e-200", "prior-1e300", "name-nul", "name-300"])
def test_5_extreme_values_refused(tmp_path, capsys, old, new, words):
    assert refused(*cli(["analyze", edited(tmp_path, PAPER_TEXT, old, new)], capsys), words)


def test_5_sweep_tilt_nan_refused(capsys):
    assert refused(*cli(["sweep", PAPER, "--tilt-deg", "nan"], capsys), "--tilt-deg")


def test_5_flight_validate_negative_refused(capsys):
    assert refused(*cli(["flight", PAPER, "--validate", "-1"], capsys), "--validate")


@pytest.mark.parametrize("content", ["[]", "{}", '{"estimators": {"x": 1}}', "nul\0"])
def test_5_observability_montecarlo_summary_not_a_summary(tmp_path, capsys, content):
    d = tmp_path / "mc"
    d.mkdir()
    (d / "summary.json").write_text(content)
    if content.startswith("{\"estimators"):
        from mcstudy.io.scenario import load_scenario
        doc = {"estimators": {"x": 1}, "scenario_hash": load_scenario(PAPER).hash}
        (d / "summary.json").write_text(json.dumps(doc))
    assert refused(*cli(["observability", PAPER, "--montecarlo", d], capsys), "summary")


def test_5_dask_scheduler_that_does_not_answer_times_out(tmp_path, capsys, monkeypatch):
    from mcstudy.cli import errors
    # the refusal comes after check_scheduler's timeout: 1 s here instead of its 10 s
    # (the suite's time; what is shown is that it comes, with its one line)
    monkeypatch.setattr(errors.check_scheduler, "__defaults__", (1.0,))
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(5)                         # accepts, never speaks
    port = srv.getsockname()[1]
    try:
        t0 = time.perf_counter()
        code, out, err = cli(["run", short_ci(tmp_path), "--backend", "dask", "--scheduler",
                              f"tcp://127.0.0.1:{port}", "--out", tmp_path / "o"], capsys)
        assert time.perf_counter() - t0 < 30
    finally:
        srv.close()
    assert refused(code, out, err, "--scheduler", "no Dask scheduler")
    assert not (tmp_path / "o").exists()


def test_5_truncated_chunk_file_is_recomputed(tmp_path, capsys):
    sc = short_ci(tmp_path, seeds=4)
    out = tmp_path / "o"
    code, _, err = cli(["run", sc, "--chunk-size", "2", "--out", out, "--json"], capsys)
    assert code == 0, err
    whole = json.loads((out / "summary.json").read_text())
    # an interrupted run's checkpoint with one chunk truncated mid-write
    from dataclasses import replace

    from mcstudy.io.scenario import load_scenario
    from mcstudy.studies import montecarlo as mc
    s = load_scenario(sc)
    cfg = replace(s.montecarlo, chunk_size=2)
    partial = tmp_path / "o2.partial"
    mc.run_montecarlo(s, cfg, checkpoint=partial)
    files = sorted(partial.glob("chunk-*.npz"))
    data = files[0].read_bytes()
    files[0].write_bytes(data[:len(data) // 2])
    code, _, err = cli(["run", sc, "--chunk-size", "2", "--out", tmp_path / "o2"], capsys)
    assert code == 0, err
    assert "damaged" in err and "Traceback" not in err
    again = json.loads((tmp_path / "o2" / "summary.json").read_text())
    assert again["estimators"] == whole["estimators"]
    assert again["scenario_hash"] == whole["scenario_hash"]


@pytest.mark.parametrize("delay", [0.3, 0.6, 0.9])
def test_5_ctrl_c_in_the_first_second_exits_130(tmp_path, delay):
    """Ctrl-C at 0.3, 0.6 and 0.9 s into a run. The run has 5000 seeds, several seconds
    of work, so that it is still running when the signal comes (its 200 seeds had
    finished within 0.9 s since issue 17, and the case then tested nothing)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([PY, "-m", "mcstudy", "run", str(short_ci(tmp_path, seeds=5000)),
                          "--out",
                          str(tmp_path / "o")], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    if "init_import_site" in err:         # still in Python's own start-up, before mcstudy
        pytest.skip("the signal came while the interpreter imported its site module")
    assert "Traceback" not in err, err
    if p.returncode == -signal.SIGINT:
        # killed by SIGINT (the shell shows 130): before Python's handler existed (no
        # output), or Python re-raised the signal at exit after our one line
        assert err == "" or (len(err.strip().splitlines()) == 1 and "interrupted" in err), err
        return
    assert p.returncode == 130, (p.returncode, err)
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err, err


def test_5_design_seeds_negative_refused_before_writing(tmp_path, capsys):
    out = tmp_path / "best.toml"
    assert refused(*cli(["design", PAPER, "--seeds", "-1", "--out-scenario", out], capsys),
                   "--seeds")
    assert not out.exists()


def test_5_design_without_a_scenarios_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(["design", PAPER, "--budget", "2", "--polish", "0", "--seeds", "0",
                          "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert (tmp_path / doc["scenario_file"]).is_file()


def test_5_dev_zero_refused(capsys):
    assert refused(*cli(["analyze", "/dev/zero"], capsys), "character device")


# --- 6. nothing accepted silently -----------------------------------------------------

def test_6_observability_missing_montecarlo_folder_refused(tmp_path, capsys):
    assert refused(*cli(["observability", PAPER, "--montecarlo", tmp_path / "missing"],
                        capsys), "no such folder")


@pytest.mark.parametrize("value", ["0", "nan", "-3", "inf", "91"])
def test_6_design_max_tilt_out_of_range_refused(capsys, value):
    assert refused(*cli(["design", PAPER, "--max-tilt-deg", value], capsys), "--max-tilt-deg")


@pytest.mark.parametrize("command", ["run", "sweep", "report"])
def test_6_empty_out_refused(capsys, command):
    extra = ["--tilt-deg", "10"] if command == "sweep" else []
    assert refused(*cli([command, CI, *extra, "--out", ""], capsys), "empty path")


def test_6_schema_version_float_refused(tmp_path, capsys):
    f = edited(tmp_path, PAPER_TEXT, "schema_version = 1", "schema_version = 1.0")
    assert refused(*cli(["analyze", f], capsys), "schema_version", "whole number")


def test_6_gravity_1e_300_refused(tmp_path, capsys):
    f = edited(tmp_path, PAPER_TEXT, "gravity_m_per_s2 = 9.81", "gravity_m_per_s2 = 1e-300")
    assert refused(*cli(["analyze", f], capsys), "[site] gravity_m_per_s2", "1..100")


# --- 7. in-range inputs that failed numerically: out of range, or made to work --------

@pytest.mark.parametrize("old,new,words", [
    ("accel_noise_mgal_per_rthz = 10.0", "accel_noise_mgal_per_rthz = 1e-6",
     "[sensors] accel_noise_mgal_per_rthz"),
    ("rate_deg_per_h = 60.0", "rate_deg_per_h = 1e12", "[program #1] rate_deg_per_h"),
    ("earth_rate_rad_per_s = 7.292115e-5", "earth_rate_rad_per_s = 1e10",
     "[site] earth_rate_rad_per_s"),
], ids=["noise-1e-6", "rate-1e12", "earth-rate-1e10"])
def test_7_outside_the_stated_range_refused(tmp_path, capsys, old, new, words):
    assert refused(*cli(["run", edited(tmp_path, PAPER_TEXT, old, new), "--out",
                         tmp_path / "o"], capsys), words, "input-ranges.md")


def test_7_held_azimuth_at_the_pole_refused(tmp_path, capsys):
    text = (ROOT / "scenarios" / "paper-closed-loop.toml").read_text()
    text = text[:text.index("[flight]")] + text[text.index("[calibration]"):]
    f = edited(tmp_path, text, 'azimuth = "free"', 'azimuth = "held"')
    f.write_text(f.read_text().replace("latitude_deg = 50.0 ", "latitude_deg = 90.0 "))
    assert refused(*cli(["run", f, "--seeds", "2", "--out", tmp_path / "o"], capsys),
                   "[calibration] azimuth", "80 deg")
    assert not (tmp_path / "o.partial").exists()


def test_7_36_hour_program_covariance_at_a_tenth_of_the_noise_works(tmp_path, capsys):
    """The pass `observability` failed at (its noise sensitivity, 0.1 x noise): the
    negative eigenvalue was round-off, now judged against n eps |P| sqrt(k)."""
    text = PAPER_TEXT.replace("accel_noise_mgal_per_rthz = 10.0",
                              "accel_noise_mgal_per_rthz = 1.0")
    for old, new in (("rate_deg_per_h = 60.0\nduration_h = 0.75",
                      "rate_deg_per_h = 5.0\nduration_h = 9.0"),
                     ("rate_deg_per_h = 60.0\nduration_h = 1.5",
                      "rate_deg_per_h = 5.0\nduration_h = 18.0"),
                     ("rate_deg_per_h = 60.0\nduration_h = 0.75",
                      "rate_deg_per_h = 5.0\nduration_h = 9.0")):
        assert old in text
        text = text.replace(old, new, 1)
    f = tmp_path / "long.toml"
    f.write_text(text)
    code, out, err = cli(["analyze", f, "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["steps"] == 36 * 3600
    assert all(0 < p["ratio"] <= 1.0 + 1e-9 for p in doc["parameters"])


def test_7_real_loss_of_positive_definiteness_still_detected():
    from mcstudy.estimation.kalman import NumericalHealthError, _check
    p = np.eye(23)
    p[0, 0] = -1e-6
    with pytest.raises(NumericalHealthError, match="step 7"):
        _check(p, 7)
    p[0, 0] = -1e-16                       # round-off of a unit-norm covariance
    assert _check(p, 7) == pytest.approx(-1e-16)


def test_7_numerical_failure_is_exit_1_with_step_and_quantity(tmp_path, capsys, monkeypatch):
    from mcstudy.estimation import kalman

    def broken(p, k):
        raise kalman.NumericalHealthError(
            f"covariance lost positive definiteness at step {k}: min eigenvalue -1.000e-03")
    monkeypatch.setattr(kalman, "_check", broken)
    code, out, err = cli(["analyze", PAPER], capsys)
    assert code == 1 and out == "" and len(err.strip().splitlines()) == 1
    assert "numerical failure" in err and "step" in err and "eigenvalue" in err


def test_7_unexpected_error_is_one_line_and_debug_shows_the_traceback(capsys, monkeypatch):
    from mcstudy.studies import api

    def boom(scenario):
        raise TypeError("boom")
    monkeypatch.setattr(api, "analyze", boom)
    code, out, err = cli(["analyze", PAPER], capsys)
    assert code == 1 and "internal error: TypeError: boom" in err and "Traceback" not in err
    with pytest.raises(TypeError):
        main(["analyze", str(PAPER), "--debug"])


# --- 8. messages that say what is wrong -----------------------------------------------

def test_8_symlink_loop_named(tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.symlink_to(b)
    b.symlink_to(a)
    assert refused(*cli(["analyze", a], capsys), "symbolic link loop")


def test_8_empty_path_named(capsys):
    assert refused(*cli(["analyze", ""], capsys), "empty path")


def test_8_bom_named(tmp_path, capsys):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + PAPER_TEXT.encode())
    assert refused(*cli(["analyze", f], capsys), "byte-order mark")


def test_8_negative_tilt_message(capsys):
    code, out, err = cli(["sweep", PAPER, "--tilt-deg", "-5"], capsys)
    assert refused(code, out, err, "--tilt-deg", "above 0")
    assert "f(a) and f(b)" not in err
    from mcstudy.io.scenario import load_scenario
    from mcstudy.studies.sweep import with_max_tilt
    with pytest.raises(ValueError, match="0..90 deg"):
        with_max_tilt(load_scenario(PAPER).program, np.radians(-5.0))


def test_8_set_errors_name_the_set(capsys):
    code, out, err = cli(["sweep", PAPER, "--set", "sensors.accel_noise_mgal_per_rthz=0.5"],
                         capsys)
    assert refused(code, out, err, "with --set sensors.accel_noise_mgal_per_rthz=0.5")


def test_8_resume_with_another_chunk_size(tmp_path, capsys):
    from dataclasses import replace

    from mcstudy.io.scenario import load_scenario
    from mcstudy.studies import montecarlo as mc
    sc = short_ci(tmp_path, seeds=4)
    code, _, err = cli(["run", sc, "--chunk-size", "4", "--out", tmp_path / "a"], capsys)
    assert code == 0, err
    s = load_scenario(sc)
    partial = tmp_path / "b.partial"
    mc.run_montecarlo(s, replace(s.montecarlo, chunk_size=2), checkpoint=partial)
    for f in sorted(partial.glob("chunk-*.npz"))[1:]:
        f.unlink()                          # as if interrupted after the first chunk
    code, _, err = cli(["run", sc, "--chunk-size", "4", "--out", tmp_path / "b"], capsys)
    assert code == 0, err
    assert "chunk size of 2" in err
    a = json.loads((tmp_path / "a" / "summary.json").read_text())
    b = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert a["estimators"] == b["estimators"]


# --- and: no command deletes or overwrites a file it did not write ---------------------

def test_report_force_never_overwrites_the_users_file(tmp_path, capsys):
    f = tmp_path / "r"
    f.mkdir()
    (f / "index.html").write_text("my page")
    t0 = time.perf_counter()
    assert refused(*cli(["report", CI, "--out", f, "--force"], capsys),
                   "would overwrite index.html")
    assert time.perf_counter() - t0 < 10.0            # before any computation
    assert (f / "index.html").read_text() == "my page"


def test_run_never_takes_a_users_folder_as_its_checkpoint(tmp_path, capsys):
    mine = tmp_path / "o.partial"
    mine.mkdir()
    (mine / "data.txt").write_text("mine")
    assert refused(*cli(["run", short_ci(tmp_path), "--out", tmp_path / "o", "--fresh"],
                        capsys), "did not write")
    assert (mine / "data.txt").read_text() == "mine"
