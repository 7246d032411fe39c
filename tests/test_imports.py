"""Imports on demand (issue 17): the commands that draw nothing load neither matplotlib,
seaborn nor the report, and ``import mcstudy`` loads no engine."""

import json
import subprocess
import sys

import pytest
from conftest import ROOT

CI = ROOT / "scenarios" / "ci-consistency.toml"
HEAVY = ("matplotlib", "seaborn", "mcstudy.report")

#: run ``mcstudy ARGV`` in a fresh interpreter, then print the heavy modules it imported
PROBE = """
import json, sys
from mcstudy.cli.main import main
try:
    code = main(json.loads(sys.argv[1]))
except SystemExit as e:
    code = e.code
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("matplotlib", "seaborn")
               or m == "mcstudy.report" or m.startswith("mcstudy.report."))
print(json.dumps({"code": code, "heavy": heavy}))
"""


def _probe(argv, tmp_path):
    proc = subprocess.run([sys.executable, "-c", PROBE, json.dumps([str(a) for a in argv])],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("argv", [
    ["--help"],
    ["analyze", CI, "--json"],
    ["check", CI, "--seeds", "2", "--chunk-size", "1", "--jobs", "2", "--quiet"],
], ids=["help", "analyze", "check"])
def test_commands_that_draw_nothing_import_no_plotting(argv, tmp_path):
    got = _probe(argv, tmp_path)
    assert got["code"] in (0, 1), got                  # check: 1 = some verdict failed
    assert got["heavy"] == [], got["heavy"]


def test_run_json_imports_no_plotting(tmp_path):
    got = _probe(["run", CI, "--seeds", "2", "--jobs", "2", "--quiet", "--json", "--out",
                  tmp_path / "mc"], tmp_path)
    assert got["code"] == 0
    assert got["heavy"] == [], got["heavy"]


#: what ``run``, ``check`` and ``analyze`` never load (issue 17: most of their start-up
#: was these imports); numba, scipy.special and the engine they do use
NOT_FOR_RUN = ("scipy.stats", "pandas", "matplotlib", "seaborn", "statsmodels", "allantools",
               "mcstudy.report", "mcstudy.plotting", "mcstudy.estimation.augmented",
               "scipy.optimize", "scipy.integrate", "joblib")

#: run each ``mcstudy ARGV`` of a list in process, one after the other, in one fresh
#: interpreter; print each one's exit status and the NOT_FOR_RUN modules it loaded
PROBE_LEAN = """
import json, sys
from mcstudy.cli.main import main
names = json.loads(sys.argv[2])
got = []
for argv in json.loads(sys.argv[1]):
    before = set(sys.modules)
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    new = set(sys.modules) - before
    got.append({"argv": argv[0], "code": code, "loaded": sorted(
        {n for m in new for n in names if m == n or m.startswith(n + ".")})})
print(json.dumps(got))
"""

RUN_JSON = ["run", "SCENARIO", "--seeds", "2", "--jobs", "2", "--quiet", "--json", "--out",
            "mc"]


@pytest.mark.parametrize("scenario, commands", [
    ("tiny", [RUN_JSON,
              ["run", "SCENARIO", "--seeds", "2", "--estimator", "linear", "--estimator",
               "iterated", "--quiet", "--out", "mc2"],
              ["check", "SCENARIO", "--seeds", "2", "--chunk-size", "1", "--jobs", "2",
               "--quiet"],
              ["analyze", "SCENARIO", "--json"]]),
    ("paper", [RUN_JSON]),
], ids=["tiny-run-check-analyze", "paper-run-json"])
def test_run_check_analyze_load_no_statistics_frames_or_plotting(scenario, commands, tmp_path):
    """In process, on a tiny scenario (run with --json, run with both estimators, check,
    analyze, one after the other in one interpreter, each one's imports told apart) and
    on the paper's (whose flight section adds the end-to-end figures): none of
    scipy.stats, pandas, matplotlib, seaborn, statsmodels, allantools, the report, the
    augmented filter, scipy.optimize, scipy.integrate or joblib is imported."""
    if scenario == "tiny":
        src = CI.read_text().replace("duration_s = 1800", "duration_s = 60").replace(
            "duration_s = 900", "duration_s = 30")
        path = tmp_path / "tiny.toml"
        path.write_text(src)
    else:
        path = ROOT / "scenarios" / "paper.toml"
    argvs = [[str(path) if a == "SCENARIO" else str(tmp_path / a) if a.startswith("mc") else a
              for a in argv] for argv in commands]
    proc = subprocess.run([sys.executable, "-c", PROBE_LEAN, json.dumps(argvs),
                           json.dumps(NOT_FOR_RUN)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(got) == len(commands)
    for g in got:
        assert g["code"] in (0, 1), g              # check: 1 = some verdict failed
        assert g["loaded"] == [], g


def test_cli_defers_numpy_modules_no_command_uses(tmp_path):
    """The command line makes numpy.f2py and numpy.testing lazy before scipy loads
    (scipy's array-API layer touches every numpy attribute): after ``run`` they are still
    unloaded, and the first use of an attribute loads the real module."""
    probe = """
import sys
from mcstudy.cli.main import main
main(sys.argv[1:])
lazy = {n: type(sys.modules[n]).__name__ for n in ("numpy.f2py", "numpy.testing")}
import numpy
from numpy.testing import assert_array_equal
assert_array_equal(numpy.arange(3), [0, 1, 2])
print(lazy, 'scipy.linalg' in sys.modules, callable(numpy.f2py.run_main),
      type(sys.modules["numpy.testing"]).__name__)
"""
    src = CI.read_text().replace("duration_s = 1800", "duration_s = 60").replace(
        "duration_s = 900", "duration_s = 30")
    path = tmp_path / "tiny.toml"
    path.write_text(src)
    proc = subprocess.run([sys.executable, "-c", probe, "run", str(path), "--seeds", "2",
                           "--quiet", "--json", "--out", str(tmp_path / "mc")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert last == ("{'numpy.f2py': '_LazyModule', 'numpy.testing': '_LazyModule'} True True "
                    "module"), last
