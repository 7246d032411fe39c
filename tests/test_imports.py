"""Imports on demand (issue 17): the commands that draw nothing load neither matplotlib,
seaborn nor the report, and ``import mcstudy`` loads no engine.

Every command line here runs in process, one after the other, in ONE fresh interpreter
(:func:`probes`, started once for the module): each one's imports are told apart as the
modules it added to ``sys.modules``. The first one sees the interpreter as it was after
``from mcstudy.cli.main import main`` only; a later one is judged on what it added,
which is all it imported of the names it is checked for, since every command before it
is asserted to have imported none of them (the lean cases, checked for
:data:`NOT_FOR_RUN`, run first; the draw-nothing cases, checked for :data:`HEAVY`, a
subset of it, after them).
"""

import json
import subprocess
import sys

import pytest
from conftest import ROOT

CI = ROOT / "scenarios" / "ci-consistency.toml"
HEAVY = ("matplotlib", "seaborn", "mcstudy.report")

#: what ``run``, ``check`` and ``analyze`` never load (most of their start-up was these
#: imports); numba, scipy.special, the engine and, for the binomial intervals of the
#: paper scenario's flight figures, scipy.optimize's brentq (about 0.1 s) they do use
NOT_FOR_RUN = ("scipy.stats", "pandas", "matplotlib", "seaborn", "statsmodels", "allantools",
               "mcstudy.report", "mcstudy.plotting", "mcstudy.estimation.augmented",
               "scipy.integrate", "joblib")

#: run each ``mcstudy ARGV`` of a list ``[key, argv, names]`` in process, one after the
#: other, in one fresh interpreter; print each one's exit status and the modules of
#: ``names`` (a name or a submodule of it) it loaded, by key
PROBE = """
import json, sys
from mcstudy.cli.main import main
got = {}
for key, argv, names in json.loads(sys.argv[1]):
    before = set(sys.modules)
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    new = set(sys.modules) - before
    got.setdefault(key, []).append({"argv": argv[0], "code": code, "loaded": sorted(
        {m for m in new for n in names if m == n or m.startswith(n + ".")})})
print(json.dumps(got))
"""

#: the commands that draw nothing, on the CI scenario: test id -> argv (``OUT`` is a
#: folder of the probe's own)
DRAW_NOTHING = {
    "help": ["--help"],
    "analyze": ["analyze", CI, "--json"],
    "check": ["check", CI, "--seeds", "2", "--chunk-size", "1", "--jobs", "2", "--quiet"],
    "run-json": ["run", CI, "--seeds", "2", "--jobs", "2", "--quiet", "--json", "--out",
                 "OUT/mc"],
}

RUN_JSON = ["run", "SCENARIO", "--seeds", "2", "--jobs", "2", "--quiet", "--json", "--out",
            "mc"]

#: the lean start-up cases: id -> (scenario, command lines)
LEAN = {
    "tiny-run-check-analyze": ("tiny", [
        RUN_JSON,
        ["run", "SCENARIO", "--seeds", "2", "--estimator", "linear", "--estimator",
         "iterated", "--quiet", "--out", "mc2"],
        ["check", "SCENARIO", "--seeds", "2", "--chunk-size", "1", "--jobs", "2",
         "--quiet"],
        ["analyze", "SCENARIO", "--json"]]),
    "paper-run-json": ("paper", [RUN_JSON]),
}


@pytest.fixture(scope="module")
def probes(tmp_path_factory):
    """``{test id: [{"argv": command, "code": exit status, "loaded": [module, ...]}]}``
    of every command line of this module, run by :data:`PROBE` in one fresh interpreter
    (the lean cases first, then the draw-nothing ones)."""
    assert set(HEAVY) <= set(NOT_FOR_RUN)      # (see the module's docstring)
    tmp = tmp_path_factory.mktemp("imports")
    entries = []
    for key, (scenario, commands) in LEAN.items():
        if scenario == "tiny":
            src = CI.read_text().replace("duration_s = 1800", "duration_s = 60").replace(
                "duration_s = 900", "duration_s = 30")
            path = tmp / "tiny.toml"
            path.write_text(src)
        else:
            path = ROOT / "scenarios" / "paper.toml"
        folder = tmp / key
        folder.mkdir()
        for argv in commands:
            entries.append([key, [str(path) if a == "SCENARIO" else str(folder / a)
                                  if a.startswith("mc") else a for a in argv], NOT_FOR_RUN])
    entries += [[key, [str(a).replace("OUT", str(tmp)) for a in argv], HEAVY]
                for key, argv in DRAW_NOTHING.items()]
    proc = subprocess.run([sys.executable, "-c", PROBE, json.dumps(entries)], cwd=tmp,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("case", ["help", "analyze", "check"])
def test_commands_that_draw_nothing_import_no_plotting(case, probes):
    (got,) = probes[case]
    assert got["code"] in (0, 1), got                  # check: 1 = some verdict failed
    assert got["loaded"] == [], got["loaded"]


def test_run_json_imports_no_plotting(probes):
    (got,) = probes["run-json"]
    assert got["code"] == 0
    assert got["loaded"] == [], got["loaded"]


@pytest.mark.parametrize("case", list(LEAN))
def test_run_check_analyze_load_no_statistics_frames_or_plotting(case, probes):
    """In process, on a tiny scenario (run with --json, run with both estimators, check,
    analyze, one after the other in one interpreter, each one's imports told apart) and
    on the paper's (whose flight section adds the end-to-end figures): none of
    scipy.stats, pandas, matplotlib, seaborn, statsmodels, allantools, the report, the
    augmented filter, scipy.integrate or joblib is imported."""
    got = probes[case]
    assert len(got) == len(LEAN[case][1])
    for g in got:
        assert g["code"] in (0, 1), g              # check: 1 = some verdict failed
        assert g["loaded"] == [], g
