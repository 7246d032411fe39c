"""The Python API: lazy import, results equal to the command line's JSON, tables, plots;
and the one atomic writer."""

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import fast_scenario_text

import mcstudy
from mcstudy.cli.main import main
from mcstudy.model.errormodel import LAYOUT

ROOT = Path(__file__).resolve().parents[1]

#: Two fast segments (1200 s) and a short flight (0.1 h), so every study runs in seconds.
FAST = fast_scenario_text("fast", "two fast segments and a short flight for API tests",
                          [("x", 600, 600), ("z", 600, 600)], """\
[flight]
duration_h = 0.1
step_s = 10.0
""")

TIMING_KEYS = {"wall_time_s"}


def cli_json(*argv):
    """``mcstudy ARGV`` in process; its stdout parsed as one JSON document."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([str(a) for a in argv])
    assert rc == 0, rc
    out = buf.getvalue()
    assert out.endswith("\n") and out.count("\n") == 1
    return json.loads(out)


def untimed(doc):
    return {k: v for k, v in doc.items() if k not in TIMING_KEYS}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A working folder holding the fast scenario (the commands' default outputs go to
    ``reports/`` and ``scenarios/`` below the current folder)."""
    d = tmp_path_factory.mktemp("api")
    (d / "fast.toml").write_text(FAST)
    old = os.getcwd()
    os.chdir(d)
    yield d
    os.chdir(old)


@pytest.fixture(scope="module")
def fast(workdir):
    return mcstudy.load_scenario("fast.toml")


#: command -> (API call, command line arguments after the scenario)
CASES = {
    "analyze": (lambda sc: mcstudy.analyze(sc), ["--json"]),
    "run": (lambda sc: mcstudy.run_montecarlo(sc, seeds=20, jobs=1, estimators=["linear"]),
            ["--seeds", 20, "--estimator", "linear", "--json", "--out", "out/mc"]),
    "observability": (lambda sc: mcstudy.observability(sc, seeds=8),
                      ["--seeds", 8, "--json"]),
    "flight": (lambda sc: mcstudy.flight(sc, validate=1), ["--validate", 1, "--json"]),
    "sweep": (lambda sc: mcstudy.sweep(sc, segments=[1, 2],
                                       set={"sensors.accel_noise_mgal_per_rthz": [10]}),
              ["--segments", "1,2", "--set", "sensors.accel_noise_mgal_per_rthz=10",
               "--json", "--out", "out/sweep"]),
    "design": (lambda sc: mcstudy.design(sc, budget=3, polish=0, seeds=4,
                                         out_scenario="best.toml"),
               ["--budget", 3, "--polish", 0, "--seeds", 4, "--json",
                "--out-scenario", "best.toml"]),
    "compare-schemes": (lambda sc: mcstudy.compare_schemes(sc, seeds=4),
                        ["--seeds", 4, "--json"]),
}


@pytest.fixture(scope="module")
def results(fast):
    """Each command's API result and its ``--json`` document."""
    out = {}
    for cmd, (call, argv) in CASES.items():
        doc = cli_json(cmd, "fast.toml", *argv)
        if cmd == "design":              # the command refuses to overwrite: make room
            written = Path("best.toml").read_text()
            Path("best.toml").unlink()
        out[cmd] = (call(fast), doc)
        if cmd == "design":
            assert Path("best.toml").read_text() == written
    return out


# --------------------------------------------------------------------------------------
# the example


def test_analyze_frame_of_the_paper(paper):
    res = mcstudy.analyze(mcstudy.load_scenario(ROOT / "scenarios" / "paper.toml"))
    df = res.to_frame()
    assert len(df) == 23
    assert {"label", "unit", "prior_sd", "posterior_sd", "ratio"} <= set(df.columns)
    assert list(df["label"]) == list(LAYOUT.labels)
    doc = res.to_dict()
    for row, p in zip(df.itertuples(index=False), doc["parameters"]):
        assert (row.label, row.unit, row.prior_sd, row.posterior_sd, row.ratio) == (
            p["label"], p["unit"], p["prior_sd"], p["posterior_sd"], p["ratio"])
    # file units: the accelerometer bias in mGal, the gyro drift in deg/h
    by = df.set_index("label")
    assert by.loc["df_1", "prior_sd"] == pytest.approx(10.0)
    assert by.loc["nu_1", "prior_sd"] == pytest.approx(0.1)


def test_run_montecarlo_equals_run_json_apart_from_timing(results):
    api, doc = results["run"]
    assert untimed(api.to_dict()) == untimed(doc)
    assert doc["seeds"] == 20 and list(doc["estimators"]) == ["linear"]
    assert set(api.to_dict()) - set(untimed(doc)) == TIMING_KEYS
    # the scenario has a [flight]: both carry the end-to-end flight of every seed
    assert len(doc["estimators"]["linear"]["flight"]["ecdf"]["error_km"]) == 20


@pytest.mark.parametrize("cmd", [c for c in CASES if c != "run"])
def test_result_to_dict_is_the_json_of_its_command(results, cmd):
    api, doc = results[cmd]
    assert api.to_dict() == doc


def test_design_writes_the_scenario_it_reports(results, workdir):
    api, doc = results["design"]
    assert doc["scenario_file"] == "best.toml"
    best = mcstudy.load_scenario(workdir / "best.toml")
    assert best.program == api.best.program
    assert doc["montecarlo"]["seeds"] == 4


def test_design_without_a_file_is_the_same_search(fast, results, workdir):
    before = sorted(p.name for p in workdir.iterdir())
    d = mcstudy.design(fast, budget=3, polish=0, seeds=0)
    assert sorted(p.name for p in workdir.iterdir()) == before     # nothing written
    doc, ref = d.to_dict(), results["design"][0].to_dict()
    assert doc["scenario_file"] is None and "montecarlo" not in doc
    for key in ("baseline", "best", "evaluated", "constraints"):
        assert doc[key] == ref[key]


def test_observability_from_a_run_object_and_from_its_folder(fast, workdir):
    mc = mcstudy.run_montecarlo(fast, seeds=10, estimators=["linear"], truth="linear")
    cli_json("run", "fast.toml", "--seeds", 10, "--estimator", "linear", "--truth", "linear",
             "--json", "--out", "out/mc-linear")
    from_run = mcstudy.observability(fast, montecarlo=mc)
    from_folder = mcstudy.observability(fast, montecarlo=workdir / "out" / "mc-linear")
    assert from_run.to_dict() == from_folder.to_dict() == cli_json(
        "observability", "fast.toml", "--montecarlo", "out/mc-linear", "--json")
    assert (from_run.mc_estimator, from_run.mc_seeds) == ("linear", 10)
    assert from_run.to_frame()["mc_ratio"].notna().all()


def test_observability_refuses_a_saved_run_of_another_scenario(fast, workdir):
    folder = workdir / "other"
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps({"scenario_hash": "0" * 64,
                                                     "estimators": {}, "seeds": 1}))
    obs = mcstudy.observability(fast, montecarlo=folder)
    assert obs.mc_estimator is None and obs.result.mc_ratio is None
    assert len(obs.notes) == 1 and "another version of the scenario" in obs.notes[0]


# --------------------------------------------------------------------------------------
# tables and plots


@pytest.mark.parametrize("cmd", list(CASES))
def test_to_frame_is_tidy(results, cmd):
    df = results[cmd][0].to_frame()
    assert len(df) > 0 and df.columns.is_unique
    if "label" in df.columns:
        assert set(df["label"]) == set(LAYOUT.labels)
        assert len(df) % LAYOUT.n == 0


def test_frames_carry_the_documents_numbers(results):
    mc, doc = results["run"]
    df = mc.to_frame().set_index("label")
    for p in doc["estimators"]["linear"]["parameters"]:
        assert df.loc[p["label"], "rms_error"] == p["rms_error"]
        assert df.loc[p["label"], "rms_over_sd_ci_high"] == p["rms_over_sd_ci"][1]
    fl, fdoc = results["flight"]
    cal = fl.to_frame().query("case == 'calibrated'")
    assert cal["rms_position_km"].tolist() == fdoc["series"]["calibrated_km"]
    sw, sdoc = results["sweep"]
    frame = sw.to_frame()
    assert len(frame) == LAYOUT.n * len(sdoc["points"])


@pytest.mark.parametrize("cmd", list(CASES))
def test_plot_returns_an_axes(results, cmd):
    import matplotlib.pyplot as plt
    from matplotlib.axes import Axes
    res = results[cmd][0]
    ax = res.plot()
    assert isinstance(ax, Axes) and ax.has_data()
    _, given = plt.subplots()
    assert res.plot(ax=given) is given
    plt.close("all")


# --------------------------------------------------------------------------------------
# import


def _python(code, **env):
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False,
                          env={**os.environ, **env}, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_import_loads_no_engine():
    out = _python("import sys, json, mcstudy\n"
                  "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
                  "('matplotlib', 'numba', 'numpy', 'scipy', 'pandas', 'joblib'))))")
    assert json.loads(out) == []


def test_import_and_use_keep_the_matplotlib_backend():
    code = ("import matplotlib\nb = matplotlib.get_backend()\nimport mcstudy\n"
            "r = mcstudy.analyze('scenarios/ci-consistency.toml')\n"
            "assert matplotlib.get_backend() == b, (b, matplotlib.get_backend())\n"
            "print(b)")
    assert _python(code, MPLBACKEND="svg").strip() == "svg"


def test_public_names():
    assert set(mcstudy.__all__) >= {
        "load_scenario", "analyze", "run_montecarlo", "observability", "flight", "sweep",
        "design", "compare_schemes", "study", "build_report", "__version__"}
    for name in mcstudy.__all__:
        if name not in ("study", "build_report"):       # from the pipeline and the report
            assert getattr(mcstudy, name) is not None
    with pytest.raises(AttributeError):
        mcstudy.no_such_name                             # noqa: B018


# --------------------------------------------------------------------------------------
# the atomic writer


def test_write_atomic_and_a_failed_write_leaves_the_file(tmp_path):
    from mcstudy.io.atomic import atomic_path, write_atomic
    f = tmp_path / "a.txt"
    write_atomic(f, "one")
    write_atomic(f, b"two")
    assert f.read_text() == "two"
    with pytest.raises(RuntimeError), atomic_path(f) as tmp:
        tmp.write_text("half")
        raise RuntimeError
    assert f.read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_folder(tmp_path):
    from mcstudy.io.atomic import atomic_directory, write_files_atomic
    out = tmp_path / "out"
    write_files_atomic(out, {"summary.json": "{}", "tables/a.csv": b"x\n1\n"})
    assert (out / "tables" / "a.csv").read_bytes() == b"x\n1\n"
    (out / "keep.txt").write_text("other command's output")
    with pytest.raises(ValueError), atomic_directory(out) as tmp:
        (tmp / "summary.json").write_text("half")
        raise ValueError
    assert (out / "summary.json").read_text() == "{}"
    write_files_atomic(out, {"summary.json": "[]"}, carry_over=True)
    assert (out / "summary.json").read_text() == "[]"
    assert (out / "keep.txt").is_file() and (out / "tables" / "a.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_checkpoint_refuses_another_manifest(tmp_path):
    from mcstudy.io.checkpoint import (
        CheckpointMismatch,
        load_arrays,
        open_checkpoint,
        save_arrays,
    )
    folder = open_checkpoint(tmp_path / "cp", {"scenario_hash": "a" * 64, "version": "1"})
    save_arrays(folder / "chunk.npz", {"x/y": np.arange(3)})
    assert load_arrays(folder / "chunk.npz")["x/y"].tolist() == [0, 1, 2]
    assert open_checkpoint(folder, {"scenario_hash": "a" * 64, "version": "1"}) == folder
    with pytest.raises(CheckpointMismatch, match="scenario hash aaaaaaaaaaaa, now bbbbbbbbbbbb"):
        open_checkpoint(folder, {"scenario_hash": "b" * 64, "version": "1"})
    with pytest.raises(CheckpointMismatch, match="mcstudy 1, now 2"):
        open_checkpoint(folder, {"scenario_hash": "a" * 64, "version": "2"})


@pytest.mark.parametrize("bad, word", [({"seeds": 0}, "seeds"), ({"chunk_size": 2.5}, "chunk_size"),
                                       ({"estimators": ["kalman"]}, "estimator"),
                                       ({"truth": "exact"}, "truth")])
def test_run_montecarlo_refuses_bad_settings_before_running(fast, bad, word):
    with pytest.raises(ValueError, match=word):
        mcstudy.run_montecarlo(fast, **bad)


def test_scenario_text_round_trip_and_its_errors(fast):
    from mcstudy.config.scenario import ScenarioError
    from mcstudy.io.scenario import load_document, parse_text, variant_text
    text = variant_text(load_document("fast.toml"), "copy", "the same program", fast.program)
    assert parse_text(text, "copy.toml").program == fast.program
    with pytest.raises(ScenarioError, match=r"^copy\.toml: invalid TOML: "):
        parse_text("name = ", "copy.toml")


def test_design_of_a_scenario_edited_in_memory(fast, workdir):
    """design() of a scenario whose file no longer describes it searches the scenario
    in memory, and the copy it writes loads back to it with the best program."""
    from dataclasses import replace

    from mcstudy.studies.sweep import evaluate_point
    edited = replace(fast, sensors=replace(fast.sensors, accel_noise_m_per_s2_per_rthz=(
        2.0 * fast.sensors.accel_noise_m_per_s2_per_rthz)))
    d = mcstudy.design(edited, budget=2, polish=0, seeds=0, out_scenario="edited-best.toml")
    assert d.baseline_point == evaluate_point(edited) != evaluate_point(fast)
    best = mcstudy.load_scenario(workdir / "edited-best.toml")
    assert best.sensors == edited.sensors and best.program == d.best.program
