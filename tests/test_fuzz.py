"""Fuzz suite (issue 13): hypothesis generates scenario documents (valid and invalid:
extreme floats, deep nesting, long and control-character strings, wrong types, unknown
keys, damaged bytes) and command-line argument lists. For every case:

- exit 0, or exit 2 with exactly one line on stderr and nothing on stdout;
- within a time limit;
- no file outside the output folder touched (the scenario file included).

Commands are called in-process (``main(argv)``) for speed. A short profile runs in
``make test``; ``make test-slow`` runs the long one (``FUZZ_LONG_EXAMPLES``: 10,000 scenario
documents; ``FUZZ_LONG_CLI_EXAMPLES``: 1,000 command lines, since an accepted one runs
real work). The step and seed budgets are lowered through their documented
environment variables so that every accepted case stays quick; a case over them is
refused (exit 2), which is the budget path being fuzzed.
"""

import contextlib
import copy
import io
import math
import os
import tempfile
import time
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mcstudy.cli.main import main

SHORT_EXAMPLES = int(os.environ.get("FUZZ_SHORT_EXAMPLES", "25"))
SHORT_CLI_EXAMPLES = int(os.environ.get("FUZZ_SHORT_CLI_EXAMPLES", "6"))
LONG_EXAMPLES = int(os.environ.get("FUZZ_LONG_EXAMPLES", "10000"))
#: Accepted command lines run real work (seconds each), so the long CLI profile is shorter.
LONG_CLI_EXAMPLES = int(os.environ.get("FUZZ_LONG_CLI_EXAMPLES", "1000"))
TIME_LIMIT_S = 60.0
BUDGET_ENV = {"MCSTUDY_MAX_STEPS": "3000", "MCSTUDY_MAX_SEED_STEPS": "20000"}

#: A small valid scenario: the paper's priors and sensors, a 4-minute program.
BASE = {
    "schema_version": 1, "name": "fuzz", "description": "fuzz base",
    "site": {"latitude_deg": 50.0, "gravity_m_per_s2": 9.81,
             "earth_rate_rad_per_s": 7.292115e-5},
    "sensors": {"step_s": 1.0, "accel_noise_mgal_per_rthz": 10.0},
    "prior": {"misalignment_rad": [0.01, 0.01, 0.01], "gyro_matrix": 1e-4,
              "gyro_drift_deg_per_h": 0.1, "debalance_deg_per_h_per_g": 1e-3,
              "accel_scale": 1e-4, "accel_bias_mgal": 10.0,
              "accel_nonorthogonality_rad": 1e-4},
    "program": [{"axis": "x", "rate_deg_per_h": 2700.0, "duration_s": 60},
                {"axis": "z", "rate_deg_per_h": 2700.0, "duration_s": 120},
                {"axis": "y", "rate_deg_per_h": 2700.0, "duration_s": 60}],
    "montecarlo": {"seeds": 2, "master_seed": 1, "estimators": ["linear"],
                   "truth": "linear", "chunk_size": 2},
    "flight": {"duration_h": 0.1, "step_s": 6.0},
}

EXTREME_FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e-200, 1e-6, 1e300, 1.7976931348623157e308,
                     -1e300, math.nan, math.inf, -math.inf, 90.0, 90.0000001, -90.0]),
)
HUGE_INTS = st.one_of(st.integers(), st.sampled_from([0, -1, 2**63, 2**64 + 1, 10**40]))
NASTY_TEXT = st.one_of(
    st.text(max_size=30),
    st.text(alphabet=st.characters(codec="utf-8"), min_size=150, max_size=400),
    st.sampled_from(["", ".", "..", "/", "a/b", "a\0b", "\n", "\u202e", "con", "x" * 300,
                     "\ud7ff", "é" * 120]),
)
NESTED = st.recursive(st.one_of(st.integers(-5, 5), st.floats(-1, 1), st.text(max_size=3)),
                      lambda kids: st.one_of(st.lists(kids, max_size=3),
                                             st.dictionaries(st.text(max_size=3), kids,
                                                             max_size=3)),
                      max_leaves=20)
VALUES = st.one_of(EXTREME_FLOATS, HUGE_INTS, NASTY_TEXT, st.booleans(), NESTED,
                   st.lists(EXTREME_FLOATS, max_size=12))


def _places(doc):
    """(container, key) of every leaf and table entry of a document."""
    out = []
    for k, v in doc.items():
        out.append((doc, k))
        if isinstance(v, dict):
            out += [(v, kk) for kk in v]
        elif isinstance(v, list):
            for i, item in enumerate(v):
                out.append((v, i))
                if isinstance(item, dict):
                    out += [(item, kk) for kk in item]
    return out


@st.composite
def documents(draw):
    """A scenario document as bytes: valid (the base with in-range edits) or invalid."""
    doc = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["set", "set", "delete", "add", "in-range"]))
        places = _places(doc)
        if not places:
            break
        container, key = draw(st.sampled_from(places))
        if kind == "set":
            container[key] = draw(VALUES)
        elif kind == "delete" and isinstance(container, dict):
            del container[key]
        elif kind == "add" and isinstance(container, dict):
            container[draw(NASTY_TEXT)] = draw(VALUES)
        elif kind == "in-range":
            v = container[key]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                container[key] = type(v)(v * draw(st.sampled_from([0.5, 2, 10, 0.1])))
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError, RecursionError):
        text = tomli_w.dumps(BASE)
    raw = draw(st.sampled_from(["toml", "toml", "toml", "deep-array", "deep-table", "bom",
                                "truncate", "bytes"]))
    if raw == "deep-array":
        n = draw(st.sampled_from([5, 31, 32, 33, 500, 3000, 100000]))
        text += "\n[sweep]\nx = " + "[" * n + "1" + "]" * n + "\n"
    elif raw == "deep-table":
        n = draw(st.sampled_from([5, 31, 32, 33, 500, 2000]))
        text += "\n[report]\nx = " + "{a = " * n + "1" + " }" * n + "\n"
    data = text.encode("utf-8", "surrogatepass")
    if raw == "bom":
        data = b"\xef\xbb\xbf" + data
    elif raw == "truncate":
        data = data[:draw(st.integers(0, len(data)))]
    elif raw == "bytes":
        i = draw(st.integers(0, len(data)))
        data = data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
    return data


COMMANDS = {
    "analyze": [],
    "flight": ["--validate"],
    "observability": ["--montecarlo", "--seeds", "--jobs"],
    "run": ["--seeds", "--jobs", "--chunk-size", "--estimator", "--truth", "--out", "--force",
            "--fresh", "--quiet", "--json"],
    "check": ["--seeds", "--jobs", "--chunk-size", "--quiet"],
    "sweep": ["--tilt-deg", "--segments", "--set", "--seeds", "--jobs", "--out", "--force",
              "--quiet", "--json"],
    "design": ["--max-tilt-deg", "--duration-h", "--max-rate-deg-per-h", "--budget",
               "--polish", "--seeds", "--jobs", "--out-scenario", "--json"],
    "compare-schemes": ["--seeds", "--jobs"],
}
FLAGS_WITHOUT_VALUE = {"--force", "--fresh", "--quiet", "--json"}
BAD_ARG = st.one_of(st.sampled_from(["", "nan", "inf", "-inf", "-1", "0", "1e400", "1.5",
                                     "abc", "--", "-", "1,", ",", "1,nan", "-5", "91",
                                     "1e12", "0x10", " 2", "\0"]),
                    st.text(max_size=20))
#: Small valid values, so that accepted argument lists stay quick.
SMALL = {"--seeds": ["1", "2"], "--jobs": ["1", "2", "1000"], "--chunk-size": ["1", "2"],
         "--validate": ["0"], "--estimator": ["linear"], "--truth": ["linear"],
         "--tilt-deg": ["10", "5,20"], "--segments": ["1", "1,2"],
         "--set": ["sensors.accel_noise_mgal_per_rthz=5,20", "site.latitude_deg=10"],
         "--max-tilt-deg": ["10"], "--duration-h": ["0.1"], "--max-rate-deg-per-h": ["2700"],
         "--budget": ["1"], "--polish": ["0"], "--montecarlo": ["mc", "missing"],
         "--out": ["out", ".", "out/sub", "../escape", ""],
         "--out-scenario": ["out/best.toml", "", "scenario.toml"]}
#: Flags whose cost grows with their value: drawn only from SMALL (or refused values).
COSTLY = {"--seeds", "--budget", "--polish", "--validate", "--tilt-deg", "--segments",
          "--set", "--duration-h"}


@st.composite
def argument_lists(draw):
    """A command line: a command, the scenario (or a damaged path), and flags."""
    command = draw(st.sampled_from(sorted(COMMANDS)))
    argv = [command, draw(st.sampled_from(["scenario.toml"] * 6 + ["", "missing.toml", ".",
                                                                    "/dev/null"]))]
    flags = COMMANDS[command] + ["--bogus"]
    for flag in draw(st.lists(st.sampled_from(flags), max_size=4, unique=True)):
        argv.append(flag)
        if flag in FLAGS_WITHOUT_VALUE or flag == "--bogus":
            continue
        small = st.sampled_from(SMALL.get(flag, ["1"]))
        argv.append(draw(st.one_of(small, BAD_ARG) if flag not in COSTLY else
                         st.one_of(small, small, st.sampled_from(["nan", "-1", "", "abc",
                                                                  "inf", "0x1", "1e400"]))))
    if command == "sweep" and not any(a in argv for a in ("--tilt-deg", "--segments", "--set")):
        argv += ["--tilt-deg", "10"]
    if command == "design":
        for flag, value in (("--budget", "1"), ("--polish", "0"), ("--seeds", "0"),
                            ("--duration-h", "0.1"), ("--max-rate-deg-per-h", "2700")):
            if flag not in argv:
                argv += [flag, value]
    if command == "flight" and "--validate" not in argv:
        argv += ["--validate", "0"]
    if command == "check" and "--seeds" not in argv:
        argv += ["--seeds", "2"]
    return argv


def _snapshot(root, skip):
    """{path: (size, mtime_ns)} of every file under root except below ``skip``."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        if any(d == s or s in d.parents for s in skip):
            continue
        for f in filenames:
            p = d / f
            if p in skip:
                continue
            try:
                st_ = p.lstat()
            except OSError:
                continue
            out[str(p)] = (st_.st_size, st_.st_mtime_ns)
        dirnames[:] = [n for n in dirnames if (d / n) not in skip]
    return out


def _call(argv):
    stdout, stderr = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    return code, stdout.getvalue(), stderr.getvalue(), time.perf_counter() - t0


def check_case(argv, scenario_bytes=None, outputs=()):
    """Run one case in a fresh folder and assert the contract."""
    with tempfile.TemporaryDirectory(prefix="mcstudy-fuzz-") as tmp:
        root = Path(tmp)
        work = root / "work"
        work.mkdir()
        (work / "scenario.toml").write_bytes(scenario_bytes if scenario_bytes is not None
                                             else tomli_w.dumps(BASE).encode())
        (work / "notes.txt").write_text("the user's own file\n")
        old = os.getcwd()
        os.chdir(work)
        try:
            # the folders a command may write: its --out, --out-scenario's folder, the
            # default reports/ and scenarios/ folders (and the run's checkpoint sibling)
            owned = set()
            for i, a in enumerate(argv[:-1]):
                if a in ("--out", "--out-scenario") and argv[i + 1].strip() and (
                        "\0" not in argv[i + 1]):
                    p = (work / argv[i + 1]).resolve()
                    owned |= {p, p.parent / f"{p.name}.partial"} if a == "--out" else {p}
            owned |= {work / "reports", work / "scenarios"}
            before = _snapshot(root, owned)
            code, out, err, elapsed = _call(argv)
            after = _snapshot(root, owned)
        finally:
            os.chdir(old)
    where = f"argv={argv!r} scenario={scenario_bytes[:200] if scenario_bytes else None!r}"
    assert elapsed < TIME_LIMIT_S, f"took {elapsed:.1f} s: {where}"
    assert code in (0, 2), f"exit {code}: {err[-2000:]} {where}"
    assert "Traceback" not in err, f"{err[-3000:]} {where}"
    if code == 2:
        assert out == "", f"stdout on exit 2: {out[:500]} {where}"
        assert len(err.strip().splitlines()) == 1, f"stderr: {err!r} {where}"
    changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
    assert not changed, f"touched outside the output folder: {sorted(changed)} {where}"


@pytest.fixture(autouse=True)
def _budgets(monkeypatch):
    for k, v in BUDGET_ENV.items():
        monkeypatch.setenv(k, v)


def _scenario_case(data):
    check_case(["analyze", "scenario.toml"], data)


def _cli_case(argv):
    check_case(argv)


def _two_profiles(func, strategy, short_n=SHORT_EXAMPLES, long_n=LONG_EXAMPLES):
    """A short test (``make test``) and a long one marked slow (``make test-slow``)."""
    common = dict(deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                         HealthCheck.filter_too_much,
                                         HealthCheck.function_scoped_fixture])
    short = settings(max_examples=short_n, **common)(given(strategy)(func))
    long = pytest.mark.slow(settings(max_examples=long_n, **common)(
        given(strategy)(func)))
    return short, long


test_fuzz_scenario_documents, test_fuzz_scenario_documents_long = _two_profiles(
    _scenario_case, documents())
test_fuzz_argument_lists, test_fuzz_argument_lists_long = _two_profiles(
    _cli_case, argument_lists(), SHORT_CLI_EXAMPLES, LONG_CLI_EXAMPLES)


def test_fuzz_base_scenario_is_valid_and_quick():
    """The base of the generated documents is accepted (so valid cases are exercised)."""
    assert tomllib.loads(tomli_w.dumps(BASE))["name"] == "fuzz"
    check_case(["analyze", "scenario.toml"])
    check_case(["run", "scenario.toml", "--out", "out"])
