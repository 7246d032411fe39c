"""Validation at the edges and the one error path: every case of the hostile user's list
(wrong types and values of API arguments and flags, configurations that cannot run,
damaged records and sidecars, untrue messages, raw warnings, Ctrl-C) gets its one clean
answer: input errors exit 2 with one line naming what is wrong, before any work."""

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from conftest import ROOT, fast_scenario_text, mcstudy_in_process

import mcstudy
from mcstudy.cli.errors import guarded
from mcstudy.config.scenario import ScenarioError
from mcstudy.studies import api

PY = sys.executable
#: three 200 s segments at 900 deg/h, 8 seeds, a quarter-hour flight, a 2 x 2 sweep
TINY = fast_scenario_text("tiny", "three fast segments", [("x", 900, 200), ("z", 900, 200),
                                                          ("y", 900, 200)], """\
[montecarlo]
seeds = 8

[flight]
duration_h = 0.25

[report]
sweep_tilt_deg = [10.0, 45.0]
sweep_segments = [1, 3]
flight_validate_draws = 1
""")


def refused(result, *words):
    """Exit 2, one line on stderr naming ``words``, nothing on stdout, no traceback."""
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert result.stdout == "", result.stdout
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "Traceback" not in result.stderr and "np.float64" not in result.stderr
    for w in words:
        assert w in result.stderr, (w, result.stderr)
    return True


@pytest.fixture
def tiny(tmp_path):
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    return f


def with_text(tmp_path, text, name="s.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


# --- Python API: every argument checked where it enters ---------------------------------

@pytest.mark.parametrize("call,words", [
    (lambda sc: api.run_montecarlo(sc, jobs=0), "jobs"),
    (lambda sc: api.run_montecarlo(sc, jobs=-1), "jobs"),
    (lambda sc: api.run_montecarlo(sc, jobs=1.5), "jobs"),
    (lambda sc: api.run_montecarlo(sc, jobs=True), "jobs"),
    (lambda sc: api.run_montecarlo(sc, backend="bogus"), "backend"),
    (lambda sc: api.run_montecarlo(sc, scheduler="tcp://localhost:1"), "scheduler"),
    (lambda sc: api.run_montecarlo(sc, seeds=2.5), "seeds"),
    (lambda sc: api.run_montecarlo(sc, estimators="i"), "'i'"),
    (lambda sc: api.run_montecarlo(sc, progress="yes"), "progress"),
    (lambda sc: api.design(sc, budget=0), "budget"),
    (lambda sc: api.design(sc, max_tilt_deg=-3), "max_tilt_deg"),
    (lambda sc: api.compare_schemes(sc, seeds=0), "seeds"),
    (lambda sc: api.flight(sc, validate=1000), "validate"),
    (lambda sc: api.observability(sc, jobs=0), "jobs"),
    (lambda sc: api.sweep(sc, tilt_deg="10"), "tilt_deg"),
    (lambda sc: api.sweep(sc, set={"sensors.step_s": "1"}), "set"),
])
def test_api_argument_refused_before_work(tiny, call, words):
    sc = mcstudy.load_scenario(tiny)
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError, match=re.escape(words)):
        call(sc)
    assert time.perf_counter() - t0 < 1.0            # before any work


def test_api_estimators_as_one_string_is_one_name(tiny):
    sc = mcstudy.load_scenario(tiny)
    assert api.montecarlo_config(sc, estimators="iterated").estimators == ("iterated",)
    assert api.montecarlo_config(sc, estimators=["linear", "linear"]).estimators == (
        "linear",)


@pytest.mark.parametrize("path", [123, 0, True, 1.5, None])
def test_load_scenario_refuses_what_is_not_a_path(path):
    with pytest.raises(ScenarioError, match="expected a path"):
        mcstudy.load_scenario(path)


@pytest.mark.parametrize("change,words", [
    (lambda sc: dataclasses.replace(sc, sensors=dataclasses.replace(
        sc.sensors, accel_noise_m_per_s2_per_rthz=-1e-4)), "accel_noise_m_per_s2_per_rthz"),
    (lambda sc: dataclasses.replace(sc, sensors=dataclasses.replace(
        sc.sensors, step_s=float("nan"))), "step_s"),
    (lambda sc: dataclasses.replace(sc, name="   "), "name"),
    (lambda sc: dataclasses.replace(sc, montecarlo=dataclasses.replace(
        sc.montecarlo, estimators=("bogus",))), "estimators"),
    (lambda sc: dataclasses.replace(sc, montecarlo=dataclasses.replace(
        sc.montecarlo, seeds=0)), "seeds"),
    (lambda sc: dataclasses.replace(sc, truth=sc.truth.with_level(
        "base_sway_arcsec", -1.0)), "base_sway_rad"),
    (lambda sc: dataclasses.replace(sc, prior=dataclasses.replace(
        sc.prior, sd=sc.prior.sd[:-1])), "[prior]"),
    (lambda sc: dataclasses.replace(sc, calibration=dataclasses.replace(
        sc.calibration, scheme="closed-loop"), truth=sc.truth.with_level(
        "accel_bias_instability_mgal", 5.0), filter=dataclasses.replace(
        sc.filter, estimate=("accel_bias_instability_mgal",))), "closed-loop"),
])
def test_scenario_validates_itself_when_replaced(tiny, change, words):
    sc = mcstudy.load_scenario(tiny)
    with pytest.raises(ScenarioError, match=re.escape(words)):
        change(sc)


# --- configurations that cannot run: refused at load, exit 2 ----------------------------

CLOSED_ESTIMATE = TINY + """
[calibration]
scheme = "closed-loop"
[truth]
accel_bias_instability_mgal = 10.0
[filter]
estimate = ["accel_bias_instability_mgal"]
"""
GYRO = TINY + """
[truth]
gyro_drift_instability_deg_per_h = 0.01
[filter]
estimate = ["gyro_drift_instability_deg_per_h"]
"""


@pytest.mark.parametrize("text,args,words", [
    (CLOSED_ESTIMATE, ["run"], ["[filter] estimate", "closed-loop"]),
    (CLOSED_ESTIMATE, ["analyze"], ["[filter] estimate", "closed-loop"]),
    (GYRO.replace("seeds = 8", 'seeds = 8\nestimators = ["iterated"]'), ["analyze"],
     ["[filter] estimate", "iterated"]),
    (GYRO, ["run", "--estimator", "iterated"], ["[filter] estimate", "iterated"]),
    (GYRO, ["check"], ["[filter] estimate", "iterated"]),
])
def test_configuration_that_cannot_run_refused_before_work(tmp_path, text, args, words):
    f = with_text(tmp_path, text)
    out = tmp_path / "out"
    extra = ["--out", out] if args[0] == "run" else []
    assert refused(mcstudy_in_process(args[0], f, *args[1:], *extra), *words)
    assert not out.exists() and not (tmp_path / "out.partial").exists()


def test_gyro_source_is_refused_for_the_iterated_estimator_only(tmp_path):
    sc = mcstudy.load_scenario(with_text(tmp_path, GYRO))
    assert api.montecarlo_config(sc, estimators="linear").estimators == ("linear",)
    with pytest.raises(ScenarioError, match="iterated"):
        api.montecarlo_config(sc, estimators=["linear", "iterated"])


# --- scenario files: silently accepted before, refused now ------------------------------

@pytest.mark.parametrize("old,new,words", [
    ('name = "tiny"', 'name = "   "', ["(top level) name", "white space"]),
    ('name = "tiny"', 'name = " tiny"', ["(top level) name", "white space"]),
    ("[sensors]", "[prior]\ngyro_matrix = [[1e-4, 1e-4], [1e-4, 1e-4, 1e-4, 1e-4], "
     "[1e-4, 1e-4, 1e-4]]\n[sensors]", ["[prior] gyro_matrix", "rows of 2, 4, 3"]),
    ("[sensors]", "[prior]\ngyro_matrix = [1e-4, [1e-4, 1e-4], 1e-4, 1e-4, 1e-4, 1e-4, "
     "1e-4, 1e-4]\n[sensors]", ["[prior] gyro_matrix", "rows of"]),
    ('axis = "x"\nrate_deg_per_h = 900.0', "rate_vector_deg_per_h = [[900.0], [0.0, 0.0]]",
     ["[program #1] rate_vector_deg_per_h", "rows of"]),
    ("[montecarlo]", "[truth]\ngyro_drift_instability_deg_per_h = 1e300\n[montecarlo]",
     ["[truth] gyro_drift_instability_deg_per_h", "valid range"]),
    ("[montecarlo]", "[truth]\naccel_bias_instability_mgal = 1e300\n[montecarlo]",
     ["[truth] accel_bias_instability_mgal", "valid range"]),
    ("[montecarlo]", "[truth]\naccel_noise_mgal_per_rthz = 1e300\n[montecarlo]",
     ["[truth] accel_noise_mgal_per_rthz", "valid range"]),
    ("[montecarlo]", "[truth]\nbase_sway_period_s = 1e300\n[montecarlo]",
     ["[truth] base_sway_period_s", "valid range"]),
])
def test_scenario_file_refused_at_load(tmp_path, old, new, words):
    assert old in TINY
    f = with_text(tmp_path, TINY.replace(old, new, 1))
    assert refused(mcstudy_in_process("analyze", f), *words)


def test_report_flight_validate_draws_1000_refused_before_work(tmp_path):
    f = with_text(tmp_path, TINY.replace("flight_validate_draws = 1",
                                         "flight_validate_draws = 1000"))
    assert refused(mcstudy_in_process("report", f, "--out", tmp_path / "rep"),
                   "[report] flight_validate_draws", "0..100")
    assert not (tmp_path / "rep").exists()


# --- command-line options ---------------------------------------------------------------

@pytest.mark.parametrize("args,words", [
    (["simulate", "{sc}", "--seed", "0", "--master-seed", "-1", "--out", "{tmp}/r.csv"],
     ["--master-seed"]),
    (["run", "{sc}", "--scheduler", "tcp://localhost:1", "--out", "{tmp}/o"],
     ["--scheduler", "--backend dask"]),
    (["check", "{sc}", "--scheduler", "tcp://localhost:1"], ["--scheduler"]),
    (["detection", "{sc}", "--sources", ""], ["--sources", "at least one"]),
    (["detection", "{sc}", "--sources", " , "], ["--sources"]),
    (["sweep", "{sc}", "--set", "sensors.step_s=1", "--set", "sensors.step_s=2", "--out",
      "{tmp}/sw"], ["--set sensors.step_s", "twice"]),
])
def test_option_refused(tiny, tmp_path, args, words):
    argv = [a.format(sc=tiny, tmp=tmp_path) for a in args]
    assert refused(mcstudy_in_process(*argv), *words)
    assert not (tmp_path / "o").exists() and not (tmp_path / "sw").exists()
    assert not (tmp_path / "r.csv").exists()


# --- records and sidecars ---------------------------------------------------------------

@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """A simulated record of TINY (600 rows at 1 Hz) and its scenario file."""
    d = tmp_path_factory.mktemp("rec")
    sc = d / "tiny.toml"
    sc.write_text(TINY)
    r = mcstudy_in_process("simulate", sc, "--seed", "0", "--out", d / "r.csv")
    assert r.returncode == 0, r.stderr
    return sc, d / "r.csv"


def _copy(record, folder, name, lines=None, meta=None):
    """A copy of the record as ``folder/name.csv`` (its lines edited by ``lines``, its
    sidecar by ``meta``) with its sidecar."""
    src = record[1]
    text = src.read_text()
    f = folder / f"{name}.csv"
    f.write_text(lines(text) if lines else text)
    m = json.loads(src.with_suffix(".json").read_text())
    m["data_file"] = f.name
    if meta:
        meta(m)
    f.with_suffix(".json").write_text(json.dumps(m))
    return f


def _keep_rows(rows):
    def edit(text):
        lines = text.splitlines(True)
        return lines[0] + "".join(lines[r] for r in rows)
    return edit


def _scaled(factor):
    def edit(text):
        head, *rows = text.splitlines()
        return "\n".join([head] + [",".join([t] + [repr(float(v) * factor) for v in vs])
                                   for t, *vs in (r.split(",") for r in rows)]) + "\n"
    return edit


def _set_truth(key, value):
    return lambda m: m["truth"]["final_state"].__setitem__(key, value)


@pytest.mark.parametrize("lines,meta,words", [
    (_keep_rows([600]), None, ["1 complete filter steps", "at least 10"]),
    (_keep_rows([1, 600]), None, ["2 complete filter steps", "at least 10"]),
    (None, _set_truth("beta_1", "x"), ["truth.final_state", "beta_1", '"x"']),
    (None, _set_truth("beta_1", True), ["beta_1"]),
    (None, lambda m: m.__setitem__("format_version", 2), ["format_version", "got 2"]),
    (None, lambda m: m.__setitem__("format_version", "1"), ["format_version"]),
    (None, lambda m: m.__setitem__("data_file", "other.csv"), ["data_file", "other.csv"]),
    (None, lambda m: m.__setitem__("data_file", "../x/other.csv"), ["data_file"]),
    (None, lambda m: m.__setitem__("data_file", 3), ["data_file"]),
    (_scaled(1e5), None, ["accel_1_m_per_s2", "another unit"]),       # mGal, not m/s^2
    (_scaled(1e200), None, ["accel_1_m_per_s2", "another unit"]),
    (lambda t: t.replace("\n600.0,", "\n600.5,"), None, ["600.5 s is not on the sample grid"]),
    (lambda t: t.replace("\n3.0,", "\n2.0,"), None, ["duplicate time: 2.0 s after 2.0 s"]),
])
def test_bad_record_refused(record, tmp_path, lines, meta, words):
    (tmp_path / "other.csv").write_text("")          # another record beside it
    f = _copy(record, tmp_path, "bad", lines, meta)
    assert refused(mcstudy_in_process("estimate", record[0], f), f.stem, *words)


def test_record_of_two_rows_of_a_two_step_program_refused(tmp_path):
    sc = with_text(tmp_path, fast_scenario_text("two", "two steps", [("x", 900, 2)]))
    r = mcstudy_in_process("simulate", sc, "--seed", "0", "--out", tmp_path / "r.csv")
    assert r.returncode == 0, r.stderr
    assert refused(mcstudy_in_process("estimate", sc, tmp_path / "r.csv"), "at least 10")


@pytest.mark.parametrize("kind,words", [("dir", "is a directory"),
                                        ("fifo", "is a FIFO")])
def test_record_that_is_not_a_file_named_for_what_it_is(record, tmp_path, kind, words):
    f = tmp_path / "x.csv"
    if kind == "dir":
        f.mkdir()
    else:
        if not hasattr(os, "mkfifo"):
            pytest.skip("no FIFOs here")
        os.mkfifo(f)
    (tmp_path / "x.json").write_text(record[1].with_suffix(".json").read_text())
    assert refused(mcstudy_in_process("estimate", record[0], f), words)


def test_record_with_comment_lines_reads_as_without(record, tmp_path):
    plain = mcstudy_in_process("estimate", record[0], record[1], "--json")
    f = _copy(record, tmp_path, "c", lambda t: "# logger v2, 3 columns, a, b\n# x, y\n" + t)
    commented = mcstudy_in_process("estimate", record[0], f, "--json")
    assert plain.returncode == commented.returncode == 0, commented.stderr
    a, b = json.loads(plain.stdout), json.loads(commented.stdout)
    assert a["parameters"] == b["parameters"] and a["verdict"] == b["verdict"]


def test_record_renamed_with_its_sidecar_still_reads(record, tmp_path):
    f = _copy(record, tmp_path, "renamed", meta=lambda m: m.__setitem__("data_file",
                                                                       "old-name.csv"))
    r = mcstudy_in_process("estimate", record[0], f, "--json")
    assert r.returncode == 0, r.stderr


# --- messages that are true -------------------------------------------------------------

def test_ctrl_c_with_no_chunk_saved_says_so(tiny, tmp_path, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(api, "run_montecarlo", interrupted)
    r = mcstudy_in_process("run", tiny, "--out", tmp_path / "o")
    assert r.returncode == 130
    assert r.stderr.strip() == "mcstudy: interrupted; no chunk had finished", r.stderr
    assert not (tmp_path / "o.partial").exists()


@pytest.mark.parametrize("why,words,not_words", [
    ("OverflowError: (34, 'Numerical result out of range')", "repeat on a rerun",
     "rerun to retry"),
    ("MemoryError: ", "", "saved in"),
])
def test_failed_chunks_message_is_true(tiny, tmp_path, monkeypatch, why, words, not_words):
    import numpy as np

    from mcstudy.studies.montecarlo import MonteCarloIncomplete

    def failing(*a, **k):
        raise MonteCarloIncomplete([(np.arange(8), why)], saved=0)
    monkeypatch.setattr(api, "run_montecarlo", failing)
    r = mcstudy_in_process("run", tiny, "--out", tmp_path / "o")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert words in r.stderr and not_words not in r.stderr, r.stderr


def test_interrupt_does_not_claim_nothing_was_written(capsys):
    def command(args):
        raise KeyboardInterrupt
    assert guarded(command, None) == 130
    assert capsys.readouterr().err.strip() == "mcstudy: interrupted"


def test_library_warnings_are_one_plain_line_once(capsys):
    import numpy as np

    def command(args):
        for _ in range(3):
            warnings.warn("a warning of a library", UserWarning, stacklevel=1)
            warnings.warn("old API", DeprecationWarning, stacklevel=1)
            np.float64(1.0) / np.float64(0.0)
        return 0
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        assert guarded(command, None) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mcstudy: warning: a warning of a library",
                   "mcstudy: warning: divide by zero encountered in scalar divide"], err


# --- Ctrl-C: one line from the main process, no worker traceback, exit 130 --------------

def _blocked_signals(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigBlk:"):
            return int(line.split()[1], 16)
    return 0


def _children(pid):
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_ctrl_c_to_a_command_with_worker_processes_is_one_line(tmp_path):
    """The workers hold SIGINT blocked from their start (so a Ctrl-C to the whole
    process group, as a terminal sends it, cannot make them print tracebacks even while
    they import); the main process says one line and exits 130. The design search runs
    its candidates on joblib's worker processes (heavy tier: the command's start, then
    the workers')."""
    f = with_text(tmp_path, TINY)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MCSTUDY_COMPILE_FIRST": "0"}
    p = subprocess.Popen([PY, "-m", "mcstudy", "design", str(f), "--jobs", "2",
                          "--budget", "200", "--polish", "0", "--seeds", "0"],
                         cwd=tmp_path, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)
    workers, deadline = [], time.monotonic() + 60
    while not workers and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
        workers = [c for c in _children(p.pid)
                   if "loky" in Path(f"/proc/{c}/cmdline").read_text(errors="replace")]
    try:
        assert workers, "no worker process started"
        for w in workers:
            assert _blocked_signals(w) & (1 << (signal.SIGINT - 1)), w
    finally:
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=60)
    assert "Traceback" not in err, err
    assert p.returncode == 130, (p.returncode, err)
    assert err.strip().splitlines() == ["mcstudy: interrupted"], err


def test_repeated_ctrl_c_on_run_is_one_line(tmp_path):
    text, n = re.subn(r"(?m)^seeds = \d+$", "seeds = 5000",
                      (ROOT / "scenarios" / "ci-consistency.toml").read_text())
    assert n == 1
    f = with_text(tmp_path, text)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MCSTUDY_COMPILE_FIRST": "0"}
    p = subprocess.Popen([PY, "-m", "mcstudy", "run", str(f), "--out", str(tmp_path / "o")],
                         cwd=tmp_path, env=env, text=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, start_new_session=True)
    time.sleep(1.5)
    for _ in range(4):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
        time.sleep(0.05)
    out, err = p.communicate(timeout=60)
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert p.returncode == 130, (p.returncode, err)
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err, err


def test_ctrl_c_while_the_console_sets_up_is_one_line():
    """A Ctrl-C that reaches the console script before :func:`mcstudy.cli.main.main`
    has installed its own handling (here: while the cold-cache check runs) is the same
    one line and exit 130, not a KeyboardInterrupt traceback."""
    code = ("import os, signal, sys, time\n"
            "import importlib\n"
            "m = importlib.import_module('mcstudy.cli.main')\n"
            "def first():\n"
            "    os.kill(os.getpid(), signal.SIGINT)\n"
            "    time.sleep(0.5)\n"
            "    return False\n"
            "m._compile_first = first\n"
            "sys.argv = ['mcstudy', '--version']\n"
            "sys.exit(m.console())\n")
    p = subprocess.run([PY, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert p.stderr.strip() == "mcstudy: interrupted", p.stderr
