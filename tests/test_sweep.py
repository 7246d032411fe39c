"""Sweeps: tilt and segment constructions, --set, the on-disk cache, the JSON contract."""

import json

import numpy as np
import pytest
from conftest import ROOT, mcstudy_in_process

import mcstudy.studies.sweep as sweep_mod
from mcstudy.config.scenario import ScenarioError
from mcstudy.model.errormodel import LAYOUT
from mcstudy.model.program import max_tilt_rad
from mcstudy.studies.sweep import (
    first_segments,
    run_sweep,
    sweep_frame,
    sweep_grid,
    tilting,
    with_max_tilt,
)

PAPER = ROOT / "scenarios" / "paper.toml"


@pytest.mark.parametrize("tilt_deg", [5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 80.0])
def test_tilt_construction_reaches_the_requested_tilt(paper, tilt_deg):
    prog = with_max_tilt(paper.program, np.radians(tilt_deg))
    assert abs(np.degrees(max_tilt_rad(prog)) - tilt_deg) < 0.1
    # durations kept, the azimuth segment's rate kept
    assert [s.duration_s for s in prog.segments] == [s.duration_s for s in paper.program.segments]
    for a, b in zip(prog.segments, paper.program.segments):
        if not tilting(b):
            assert a.rate_rad_per_s == b.rate_rad_per_s


def test_segment_count_keeps_the_duration(paper):
    for k in (1, 2, 3):
        prog = first_segments(paper.program, k)
        assert prog.duration_s == paper.program.duration_s
        assert prog.segments[:k] == paper.program.segments[:k]
        if k < 3:
            assert prog.segments[-1].rate_rad_per_s == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        first_segments(paper.program, 4)


def test_grid_of_two_axes_and_set():
    axes, points = sweep_grid(PAPER, tilts=[10.0, 45.0], segments=[1, 3],
                              sets=[("sensors.accel_noise_mgal_per_rthz", [1.0, 10.0])])
    assert list(axes) == ["sensors.accel_noise_mgal_per_rthz", "tilt_deg", "segments"]
    assert len(points) == 8
    p = points[0]
    assert p.values == {"sensors.accel_noise_mgal_per_rthz": 1.0, "tilt_deg": 10.0,
                        "segments": 1}
    assert p.scenario.sensors.accel_noise_m_per_s2_per_rthz == pytest.approx(1e-5)
    assert len({pt.scenario.hash for pt in points}) == 8
    _, seg = sweep_grid(PAPER, sets=[("program.2.rate_deg_per_h", [30.0])])
    assert np.linalg.norm(seg[0].scenario.program.segments[1].rate_rad_per_s) == \
        pytest.approx(np.radians(30.0) / 3600)
    with pytest.raises(ScenarioError, match="unknown key"):
        sweep_grid(PAPER, sets=[("sensors.noise", [1.0])])
    with pytest.raises(ScenarioError, match="must be > 0"):
        sweep_grid(PAPER, sets=[("prior.gyro_matrix", [-1.0])])
    with pytest.raises(ScenarioError, match="segment"):
        sweep_grid(PAPER, sets=[("program.9.rate_deg_per_h", [1.0])])


def test_cached_points_are_reused(tmp_path, monkeypatch):
    axes, points = sweep_grid(PAPER, tilts=[20.0, 45.0])
    first = run_sweep(axes, points, cache_dir=tmp_path)
    assert first.computed == 2
    calls = []
    real = sweep_mod.evaluate_point
    monkeypatch.setattr(sweep_mod, "evaluate_point",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    again = run_sweep(axes, points, cache_dir=tmp_path)
    assert again.computed == 0 and calls == []
    assert again.points == first.points
    # an extended sweep computes only the new point
    axes2, points2 = sweep_grid(PAPER, tilts=[20.0, 30.0, 45.0])
    ext = run_sweep(axes2, points2, cache_dir=tmp_path)
    assert ext.computed == 1 and len(calls) == 1


def test_smaller_noise_improves_every_ratio():
    axes, points = sweep_grid(PAPER, sets=[("sensors.accel_noise_mgal_per_rthz", [1.0, 10.0])])
    res = run_sweep(axes, points)
    lo, hi = res.points
    assert all(lo["ratios"][k] <= hi["ratios"][k] + 1e-12 for k in lo["ratios"])
    df = sweep_frame(res)
    assert len(df) == 2 * 23 and set(df["label"]) == set(lo["ratios"])


def test_sweep_json_contract(tmp_path):
    out = tmp_path / "out"
    proc = mcstudy_in_process("sweep", PAPER, "--tilt-deg", "5,45", "--segments", "2,3",
                              "--json", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["scenario"] == "paper"
    assert doc["axes"] == {"tilt_deg": [5.0, 45.0], "segments": [2, 3]}
    assert len(doc["points"]) == 4
    p = doc["points"][0]
    assert p["tilt_deg"] == 5.0 and p["segments"] == 2
    assert abs(p["max_tilt_deg"] - 5.0) < 0.1 and p["duration_s"] == 10800.0
    assert len(p["ratios"]) == 23 and set(p["flight_km"]) == {"uncalibrated", "calibrated"}
    assert p["slewed_to_level"] is True                  # two segments end tilted
    assert doc["points"][1]["slewed_to_level"] is False
    for f in ("sweep.csv", "summary.json", "ratios_heatmap.png", "flight.png",
              "flight_heatmap.png", "ratios_lines.png"):
        assert (out / f).is_file(), f


def test_a_cached_point_that_does_not_prove_itself_is_recomputed(tmp_path, monkeypatch):
    """A point's cache file copied over another's, or edited, or of the older form
    without a proof: recomputed, one note each naming the file, the same results."""
    import json
    import shutil
    axes, points = sweep_grid(PAPER, tilts=[20.0, 45.0])
    first = run_sweep(axes, points, cache_dir=tmp_path)
    a, b = (tmp_path / f"{sweep_mod.cache_key(p.scenario, None)}.json" for p in points)
    def edit():
        doc = json.loads(a.read_text())
        doc["doc"]["max_tilt_deg"] += 1.0                # the proof kept as it was
        a.write_text(json.dumps(doc))
    for damage, why in ((lambda: shutil.copyfile(b, a), "another scenario"),
                        (edit, "checksum"),
                        (lambda: a.write_text(json.dumps(json.loads(a.read_text())["doc"])),
                         "no proof")):
        damage()
        notes = []
        again = run_sweep(axes, points, cache_dir=tmp_path, note=notes.append)
        assert again.computed == 1 and again.points == first.points
        assert len(notes) == 1 and a.name in notes[0] and why in notes[0], notes


def test_a_scenario_edited_in_memory_sweeps_and_runs_with_its_edits(tmp_path, monkeypatch):
    """A shipped scenario loaded through the API and edited with ``dataclasses.replace``
    sweeps (and runs) from its values in memory: its file is not read again, every point
    carries the edits, and a ``set`` value is the one a file with that key would give."""
    from dataclasses import replace

    import mcstudy
    import mcstudy.io.scenario as io_scenario
    from mcstudy import units
    from mcstudy.studies.sweep import evaluate_point

    paper = mcstudy.load_scenario(PAPER)
    as_file = tmp_path / "bias.toml"                 # the value a file with the key gives
    as_file.write_text(PAPER.read_text().replace("accel_bias_mgal = 10.0",
                                                 "accel_bias_mgal = 5.0"))
    file_bias = mcstudy.load_scenario(as_file).prior.sd[20:22]
    edited = replace(paper, sensors=replace(
        paper.sensors, accel_noise_m_per_s2_per_rthz=2.0 * units.MGAL_PER_RTHZ),
        flight=replace(paper.flight, duration_h=0.1),
        montecarlo=replace(paper.montecarlo, seeds=3, estimators=("linear",)))

    def no_reading(path):
        raise AssertionError(f"{path} read again")
    monkeypatch.setattr(io_scenario, "read_toml", no_reading)
    sw = mcstudy.sweep(edited, segments=[1, 3], set={"prior.accel_bias_mgal": [5.0]},
                       cache_dir=tmp_path)
    assert sw.result.computed == 2
    df = slice(20, 22)                            # the accelerometer biases' prior sd
    assert [(p["segments"], p["prior.accel_bias_mgal"]) for p in sw.result.points] == [
        (1, 5.0), (3, 5.0)]
    _, points = sweep_grid(edited, segments=[1, 3], sets=[("prior.accel_bias_mgal", [5.0])])
    for pt, k in zip(points, (1, 3)):
        sc = pt.scenario
        assert (sc.sensors, sc.flight, sc.montecarlo, sc.site) == (
            edited.sensors, edited.flight, edited.montecarlo, edited.site)   # bit for bit
        assert sc.prior.sd[df] == file_bias != paper.prior.sd[df]
        assert sc.prior.sd[:20] == edited.prior.sd[:20]
        assert sc.program == first_segments(edited.program, k)
    want = evaluate_point(points[1].scenario)
    assert {k: sw.result.points[1][k] for k in want} == want
    assert want != evaluate_point(replace(paper, prior=points[1].scenario.prior))
    mc = mcstudy.run_montecarlo(edited, flight=True)
    assert mc.to_dict()["scenario_hash"] == edited.hash != paper.hash
    assert mc.to_dict()["seeds"] == 3


def test_a_set_value_is_the_one_a_file_with_it_gives(tmp_path):
    """``with_values`` sets file keys on a scenario in memory: the values it changes are
    those of a file with the key (gravity left out of the file follows the latitude),
    the others stay the scenario's own."""
    from mcstudy.io.document import with_values
    from mcstudy.io.scenario import load_scenario
    text = PAPER.read_text().replace("gravity_m_per_s2 = 9.81\n", "")
    (tmp_path / "a.toml").write_text(text)
    base = load_scenario(tmp_path / "a.toml")
    (tmp_path / "b.toml").write_text(text.replace("latitude_deg = 50.0", "latitude_deg = 10.0")
                                     .replace("duration_h = 1.5", "duration_s = 3600.0"))
    want = load_scenario(tmp_path / "b.toml")
    got = with_values(base, {"site.latitude_deg": 10.0, "program.2.duration_s": 3600.0})
    assert got.site == want.site and got.program == want.program
    assert got.prior == base.prior and got.hash == want.hash
    with pytest.raises(ScenarioError, match=r"^x\.toml: \[site\] latitude_deg: "):
        with_values(base, {"site.latitude_deg": 91.0}, "x.toml")


def _golden_sweep_text():
    return (ROOT / "tests" / "golden" / "data" / "sweep.json").read_text()


def test_sweep_figures_round_trip_through_their_document():
    """The typed sweep result and its document are one: to_dict() of from_dict() is the
    golden document to the byte once written, from_dict() of a JSON-parsed to_dict() is
    the result (with a point's mismatch and Monte Carlo figures and a --set axis), and
    sweep_dict and sweep_frame read the same figures from a SweepResult."""
    from mcstudy.studies.sweep import SweepFigures, SweepResult, sweep_dict
    text = _golden_sweep_text()
    figures = SweepFigures.from_dict(json.loads(text))
    assert json.dumps(figures.to_dict(), indent=1) + "\n" == text
    p = figures.points[0]
    assert list(figures.axes) == list(p.values) and p.flight_km.calibrated > 0
    assert p.mismatch is None and p.montecarlo is None
    point = {"sensors.accel_noise_mgal_per_rthz": 1.0, "max_tilt_deg": 45.0,
             "duration_s": 600.0, "ratios": {lbl: 0.5 for lbl in LAYOUT.labels},
             "flight_km": {"uncalibrated": 2.0, "calibrated": 0.25},
             "slewed_to_level": False, "end_tilt_deg": 0.0,
             "mismatch": {"expected_anees": 1.5, "optimism": {"df_1": 1.2}},
             "montecarlo": {"iterated": {"anees": 1.1, "consistent": True}}}
    res = SweepResult({"sensors.accel_noise_mgal_per_rthz": [1.0]}, [point], 1)
    fresh = SweepFigures.of("made", res)
    doc = fresh.to_dict()
    assert json.dumps(doc) == json.dumps(sweep_dict("made", res)) == json.dumps(
        {"scenario": "made", "axes": res.axes, "points": [point], "computed": 1})
    back = SweepFigures.from_dict(json.loads(json.dumps(doc)))
    assert back == fresh and back.to_dict() == doc
    assert back.points[0].mismatch.optimism == {"df_1": 1.2}
    assert back.points[0].values == {"sensors.accel_noise_mgal_per_rthz": 1.0}
    assert sweep_frame(res).equals(sweep_frame(fresh))
