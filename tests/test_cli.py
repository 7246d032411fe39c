"""The console script: stdout, stderr and exit status. Most cases call
:func:`mcstudy.cli.main.main` in this process (the same argument parsing, output and
exit codes, without starting an interpreter); a few run the real console script as a
subprocess."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import fast_scenario_text, mcstudy_in_process

from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT

ROOT = Path(__file__).resolve().parents[1]
PAPER = "scenarios/paper.toml"

#: A fast scenario: two segments of 600 s at 600 deg/h (1200 steps of 1 s).
SMALL = fast_scenario_text("small", "two fast segments for CLI tests",
                           [("x", 600, 600), ("z", 600, 600)])

#: paper.toml's prior in scenario-file units, state order.
PAPER_PRIOR = ([0.01] * 3 + [1e-4] * 9 + [0.1] * 3 + [1e-3] * 3 + [1e-4] * 2 + [10.0] * 2
               + [1e-4])


def mcstudy_process(*args, cwd=ROOT):
    """``python -m mcstudy ARGS`` as a subprocess."""
    return subprocess.run([sys.executable, "-m", "mcstudy", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def mcstudy(*args, cwd=ROOT):
    """``mcstudy ARGS`` in this process, as a CompletedProcess (exit status, stdout,
    stderr): :func:`conftest.mcstudy_in_process`."""
    return mcstudy_in_process(*args, cwd=cwd)


def assert_input_error(proc, *words):
    """Exit status 2, one line on stderr naming ``words``, no traceback, nothing on stdout."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert proc.stderr == lines[0] + "\n"
    assert lines[0].startswith("mcstudy"), lines[0]
    for w in words:
        assert str(w) in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("small") / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture(scope="module")
def paper_json():
    proc = mcstudy_process("analyze", PAPER, "--json")
    assert proc.returncode == 0, proc.stderr
    return proc


# --------------------------------------------------------------------------------------
# analyze --json


def test_analyze_json_is_exactly_one_object(paper_json):
    out = paper_json.stdout
    assert out.endswith("\n") and out.count("\n") == 1
    assert paper_json.stderr == ""
    doc = json.loads(out)
    assert isinstance(doc, dict)
    # the contract: these keys at least (later parts may add keys, never rename them)
    assert set(doc) >= {"scenario", "duration_s", "steps", "max_tilt_deg", "parameters"}
    assert doc["health"]["min_eigenvalue_normalized"] > 0


def test_analyze_json_program_summary(paper_json):
    doc = json.loads(paper_json.stdout)
    assert doc["scenario"] == "paper"
    assert doc["duration_s"] == 10800.0
    assert doc["steps"] == 10800 and isinstance(doc["steps"], int)
    assert doc["max_tilt_deg"] == pytest.approx(45.0, abs=0.01)


def test_analyze_json_parameters(paper_json):
    params = json.loads(paper_json.stdout)["parameters"]
    assert len(params) == 23
    assert [p["label"] for p in params] == list(LAYOUT.labels)
    assert [p["unit"] for p in params] == list(LAYOUT.units)
    for p, prior in zip(params, PAPER_PRIOR):
        assert set(p) == {"label", "unit", "prior_sd", "posterior_sd", "ratio", "true_sd",
                          "optimism"}              # true_sd, optimism: issue 15
        assert p["true_sd"] == p["posterior_sd"] and p["optimism"] == 1.0
        assert p["prior_sd"] == pytest.approx(prior, rel=1e-12), p
        assert p["ratio"] == pytest.approx(p["posterior_sd"] / p["prior_sd"], rel=1e-12), p
        assert 0.0 < p["ratio"] <= 1.0, p
    by_label = {p["label"]: p for p in params}
    assert by_label["df_1"]["prior_sd"] == pytest.approx(10.0)
    assert by_label["df_1"]["unit"] == "mGal"
    assert by_label["nu_1"]["prior_sd"] == pytest.approx(0.1)
    assert by_label["nu_1"]["unit"] == "deg/h"
    assert by_label["beta_1"]["prior_sd"] == pytest.approx(0.01)
    # the calibration does shrink the well-observed states a lot
    assert by_label["beta_1"]["ratio"] < 0.01 and by_label["nu_1"]["ratio"] < 0.1


# --------------------------------------------------------------------------------------
# analyze (table)


@pytest.fixture(scope="module")
def small_table(small):
    proc = mcstudy("analyze", small)
    assert proc.returncode == 0, proc.stderr
    return proc


def test_analyze_table_lists_every_label(small_table):
    proc = small_table
    assert proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert "small" in lines[0] and "two fast segments" in lines[0]
    assert "1200 s" in proc.stdout and "2 segments" in proc.stdout
    header = next(i for i, ln in enumerate(lines) if ln.split()[:1] == ["label"])
    assert lines[header].split() == ["label", "unit", "prior", "posterior", "ratio"]
    rows = lines[header + 1:]
    assert [r.split()[0] for r in rows] == list(LAYOUT.labels)
    for row, unit in zip(rows, LAYOUT.units):
        fields = row.split()
        assert " ".join(fields[1:-3]) == unit
        prior, posterior, ratio = map(float, fields[-3:])
        assert prior > 0 and 0 < posterior <= prior and 0 < ratio <= 1
    with pytest.raises(json.JSONDecodeError):
        json.loads(proc.stdout)


def test_analyze_table_matches_json(small, small_table):
    proc = mcstudy("analyze", small, "--json")
    assert proc.returncode == 0, proc.stderr
    params = json.loads(proc.stdout)["parameters"]
    rows = {ln.split()[0]: ln.split() for ln in small_table.stdout.splitlines() if ln.strip()}
    for p in params:
        fields = rows[p["label"]]
        assert float(fields[-3]) == pytest.approx(p["prior_sd"], rel=1e-3)
        assert float(fields[-2]) == pytest.approx(p["posterior_sd"], rel=1e-3)
        assert float(fields[-1]) == pytest.approx(p["ratio"], abs=1e-4)


# --------------------------------------------------------------------------------------
# Bad input: exit status 2, one line on stderr, nothing on stdout.


def test_analyze_unknown_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("latitude_deg", "latitude_dg"))
    line = assert_input_error(mcstudy("analyze", bad), bad, "latitude_dg")
    assert "[site]" in line and "unknown key" in line


def test_analyze_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    assert_input_error(mcstudy("analyze", missing, "--json"), missing, "no such file")


def test_analyze_relative_path_is_reported_as_given(tmp_path):
    (tmp_path / "bad.toml").write_text(SMALL.replace("step_s = 1.0", "step_s = -1.0"))
    line = assert_input_error(mcstudy_process("analyze", "bad.toml", cwd=tmp_path), "step_s")
    assert "bad.toml: [sensors] step_s" in line


@pytest.mark.parametrize("args, word", [
    (["frobnicate", PAPER], "frobnicate"),
    (["analyze", PAPER, "--bogus"], "--bogus"),
    (["analyze"], "scenario"),
    ([], "command"),
    (["report", PAPER, "--out"], "--out"),
], ids=["unknown-command", "unknown-option", "missing-scenario", "no-command",
        "option-without-value"])
def test_bad_command_line(args, word):
    assert_input_error((mcstudy_process if not args else mcstudy)(*args), "error", word)


# --------------------------------------------------------------------------------------
# report


@pytest.fixture(scope="module")
def small_report(tiny_report):
    """The cold report of the report tests' tiny scenario (:func:`conftest.tiny_report`,
    the console script; the full report is tests/test_report.py's): (process, its
    folder, output folder, scenario file)."""
    proc, scenario, out = tiny_report
    return proc, out.parent, out, scenario


def test_report_writes_its_files(small_report):
    proc, parent, out, _ = small_report
    assert proc.returncode == 0, proc.stderr
    assert str(out) in proc.stdout
    assert {"covariance.csv", "covariance.md", "sigma_over_prior.png", "index.html"} <= {
        p.name for p in out.iterdir()}          # the full report: tests/test_report.py
    # assembled beside the destination and moved into place: no temporary folder left
    assert sorted(p.name for p in parent.iterdir()) == ["out", "tiny.toml"]


def test_report_csv(small_report):
    _, _, out, _ = small_report
    with open(out / "covariance.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["label", "group", "unit", "prior_sd", "posterior_sd", "ratio"]
    assert [r["label"] for r in rows] == list(LAYOUT.labels)
    assert [r["unit"] for r in rows] == list(LAYOUT.units)
    for r, prior in zip(rows, PAPER_PRIOR):  # TINY has the paper's default prior
        assert float(r["prior_sd"]) == pytest.approx(prior, rel=1e-12)
        assert float(r["ratio"]) == pytest.approx(
            float(r["posterior_sd"]) / float(r["prior_sd"]), rel=1e-9)
        assert 0 < float(r["ratio"]) <= 1


def test_report_markdown(small_report):
    _, _, out, scenario = small_report
    md = (out / "covariance.md").read_text()
    assert md.startswith("# Covariance analysis: golden")
    assert load_scenario(scenario).hash in md
    assert "600 s (600 steps)" in md
    for label in LAYOUT.labels:
        assert f"| {label} |" in md


def test_report_figure_is_a_png(small_report):
    _, _, out, _ = small_report
    data = (out / "sigma_over_prior.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_report_bad_scenario_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace('axis = "z"', 'axis = "w"'))
    out = tmp_path / "reports" / "out"
    assert_input_error(mcstudy("report", bad, "--out", out), bad, "axis")
    assert not out.exists() and not out.parent.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["bad.toml"]


@pytest.mark.parametrize("inside", ["sub/deeper", "."], ids=["inside", "the-file-itself"])
def test_report_out_inside_a_regular_file(small, tmp_path, inside):
    blocker = tmp_path / "afile"
    blocker.write_text("keep me\n")
    out = blocker / inside if inside != "." else blocker
    line = assert_input_error(mcstudy("report", small, "--out", out), out)
    assert "file" in line
    assert blocker.read_text() == "keep me\n"
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]


def test_console_script_returns_the_commands_exit_status(monkeypatch, tmp_path):
    """``mcstudy`` and ``python -m mcstudy`` run :func:`mcstudy.cli.main.console`, which
    returns the exit status of :func:`mcstudy.cli.main.main` (2 for an input error) and
    leaves the garbage collector as it was."""
    import gc
    import importlib
    import tomllib

    cli_main = importlib.import_module("mcstudy.cli.main")
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["mcstudy"] == "mcstudy.cli.main:console"
    assert "console()" in (Path(cli_main.__file__).parent.parent / "__main__.py").read_text()
    frozen = gc.get_freeze_count()
    assert cli_main.main(["analyze", str(tmp_path / "missing.toml")]) == 2
    calls = []
    monkeypatch.setattr(cli_main, "main", lambda **kw: calls.append(sorted(kw)) or 7)
    assert cli_main.console() == 7 and calls == [["compile_first"]]
    assert gc.get_freeze_count() == frozen
