"""Scenario files: loading, SI conversion, defaults, one-line errors, hash, fuzzing."""

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mcstudy import units
from mcstudy.config.scenario import ScenarioError
from mcstudy.io.scenario import (
    OTHER_SECTIONS,
    PRIOR_KEYS,
    SEGMENT_KEYS,
    SENSOR_KEYS,
    SITE_KEYS,
    TOP_KEYS,
    load_scenario,
    parse_scenario,
)
from mcstudy.model.errormodel import LAYOUT
from mcstudy.physics.earth import normal_gravity

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
PAPER_FULL = PAPER.read_text(encoding="utf-8")
# the paper scenario without its [montecarlo] section, so tests can append sections
PAPER_TEXT = PAPER_FULL[:PAPER_FULL.index("\n[montecarlo]")] + "\n"

# The three [[program]] segments of paper.toml, verbatim, so edits can target one of them.
SEG1 = 'axis = "x"\nrate_deg_per_h = 60.0\nduration_h = 0.75\n'
SEG2 = 'axis = "z"\nrate_deg_per_h = 60.0\nduration_h = 1.5\n'
SEG3 = 'axis = "y"\nrate_deg_per_h = 60.0\nduration_h = 0.75\n'

#: paper.toml's prior in scenario-file units, state order.
PAPER_PRIOR_FILE_UNITS = ([0.01] * 3 + [1e-4] * 9 + [0.1] * 3 + [1e-3] * 3 + [1e-4] * 2
                          + [10.0] * 2 + [1e-4])


def edit(text, old, new):
    """Replace the one occurrence of ``old`` in ``text`` (fails if not exactly one)."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def paper_with(*edits):
    text = PAPER_TEXT
    for old, new in edits:
        text = edit(text, old, new)
    return text


def paper_without_program():
    """paper.toml with every [[program]] table removed."""
    head = PAPER_TEXT[:PAPER_TEXT.index("[[program]]")]
    assert "[[program]]" not in head and "rate_deg_per_h" not in head
    return head


def write(tmp_path, text, name="scenario.toml"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def load_text(tmp_path, text, name="scenario.toml"):
    return load_scenario(write(tmp_path, text, name))


def assert_one_line(msg):
    assert msg, "empty error message"
    assert len(msg.splitlines()) == 1 and not msg.endswith("\n"), f"not one line: {msg!r}"


def load_error(path):
    """The ScenarioError message of loading ``path`` (fails on success or another error)."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert_one_line(msg)
    assert msg.startswith(f"{path}: "), msg
    return msg


# --------------------------------------------------------------------------------------
# Every scenario in the repository loads; the paper's values in SI.


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.toml")),
                         ids=lambda p: p.name)
def test_every_repository_scenario_loads(path):
    s = load_scenario(path)
    assert s.source == str(path)
    assert len(s.prior.sd) == LAYOUT.n and all(v > 0 for v in s.prior.sd)
    assert len(s.program.segments) >= 1
    assert s.program.duration_s > 0
    assert len(s.hash) == 64


def test_repository_has_scenarios():
    assert PAPER in list((ROOT / "scenarios").glob("*.toml"))


def test_paper_values_in_si():
    s = load_scenario(PAPER)
    assert s.name == "paper"
    assert "Korobiychuk" in s.description
    assert s.site.latitude_rad == pytest.approx(math.radians(50.0), rel=1e-15)
    assert s.site.gravity_m_per_s2 == 9.81
    assert s.site.earth_rate_rad_per_s == 7.292115e-5
    assert s.sensors.step_s == 1.0
    assert s.sensors.accel_noise_m_per_s2_per_rthz == pytest.approx(1e-4, rel=1e-12)
    expected_sd = np.array(PAPER_PRIOR_FILE_UNITS) * LAYOUT.to_si
    assert len(s.prior.sd) == 23
    np.testing.assert_allclose(s.prior.sd_si, expected_sd, rtol=1e-15)
    # spot checks of the conversions themselves
    assert s.prior.sd[LAYOUT.index("df_1")] == pytest.approx(1e-4, rel=1e-12)
    assert s.prior.sd[LAYOUT.index("nu_1")] == pytest.approx(
        0.1 * math.pi / 180 / 3600, rel=1e-12)
    w = 60.0 * units.DEG_PER_H
    segs = s.program.segments
    assert len(segs) == 3
    np.testing.assert_allclose([seg.rate_rad_per_s for seg in segs],
                               [[w, 0, 0], [0, 0, w], [0, w, 0]], rtol=1e-15)
    assert [seg.duration_s for seg in segs] == pytest.approx([2700.0, 5400.0, 2700.0])
    assert s.program.duration_s == pytest.approx(10800.0)
    assert set(s.sections) <= {"report"}           # the report's extra sections only


# --------------------------------------------------------------------------------------
# Defaults and alternative spellings.


def test_omitted_gravity_is_normal_gravity(tmp_path):
    s = load_text(tmp_path, paper_with(("gravity_m_per_s2 = 9.81\n", "")))
    expected = float(normal_gravity(math.radians(50.0)))
    assert s.site.gravity_m_per_s2 == pytest.approx(expected, rel=1e-15)
    assert 9.80 < s.site.gravity_m_per_s2 < 9.82 and s.site.gravity_m_per_s2 != 9.81


def test_omitted_gravity_follows_latitude(tmp_path):
    s = load_text(tmp_path, paper_with(("gravity_m_per_s2 = 9.81\n", ""),
                                       ("latitude_deg = 50.0", "latitude_deg = 0.0")))
    assert s.site.gravity_m_per_s2 == pytest.approx(9.7803253359, rel=1e-12)


def test_omitted_earth_rate(tmp_path):
    s = load_text(tmp_path, paper_with(("earth_rate_rad_per_s = 7.292115e-5\n", "")))
    assert s.site.earth_rate_rad_per_s == 7.292115e-5


def test_zero_earth_rate_is_allowed(tmp_path):
    s = load_text(tmp_path, paper_with(("earth_rate_rad_per_s = 7.292115e-5",
                                        "earth_rate_rad_per_s = 0.0")))
    assert s.site.earth_rate_rad_per_s == 0.0


def test_omitted_sensors_and_prior_are_the_paper_values(tmp_path):
    text = PAPER_TEXT
    text = text[:text.index("[sensors]")] + text[text.index("[[program]]"):]
    s = load_text(tmp_path, text)
    paper = load_scenario(PAPER)
    assert s.sensors == paper.sensors
    assert s.prior.sd == pytest.approx(paper.prior.sd, rel=1e-15)


def test_scalar_prior_applies_to_all_axes(tmp_path):
    s = load_text(tmp_path, paper_with(("misalignment_rad = [0.01, 0.01, 0.01]",
                                        "misalignment_rad = 0.02"),
                                       ("gyro_drift_deg_per_h = 0.1",
                                        "gyro_drift_deg_per_h = 0.3")))
    sd = s.prior.sd_si
    np.testing.assert_array_equal(sd[LAYOUT.group_slices["beta"]], [0.02] * 3)
    np.testing.assert_allclose(sd[LAYOUT.group_slices["nu"]], [0.3 * units.DEG_PER_H] * 3,
                               rtol=1e-15)


def test_prior_vector_per_axis(tmp_path):
    s = load_text(tmp_path, paper_with(("accel_bias_mgal = 10.0",
                                        "accel_bias_mgal = [5.0, 20.0]")))
    assert s.prior.sd[LAYOUT.index("df_1")] == pytest.approx(5.0 * units.MGAL)
    assert s.prior.sd[LAYOUT.index("df_2")] == pytest.approx(20.0 * units.MGAL)


def test_gyro_matrix_as_3x3_list_is_row_major(tmp_path):
    rows = [[1e-4 * (3 * i + j + 1) for j in range(3)] for i in range(3)]
    text = paper_with(("gyro_matrix = 1e-4", f"gyro_matrix = {rows!r}"))
    s = load_text(tmp_path, text)
    for i in range(3):
        for j in range(3):
            assert s.prior.sd[LAYOUT.index(f"gamma_{i + 1}{j + 1}")] == rows[i][j]


def test_duration_s_instead_of_duration_h(tmp_path):
    s = load_text(tmp_path, paper_with((SEG2, SEG2.replace("duration_h = 1.5",
                                                           "duration_s = 4321.0"))))
    assert s.program.segments[1].duration_s == 4321.0
    assert s.program.duration_s == pytest.approx(2700 + 4321 + 2700)


def test_rate_vector(tmp_path):
    seg = 'rate_vector_deg_per_h = [10.0, -20.0, 30.5]\nduration_h = 1.5\n'
    s = load_text(tmp_path, paper_with((SEG2, seg)))
    np.testing.assert_allclose(s.program.segments[1].rate_rad_per_s,
                               np.array([10.0, -20.0, 30.5]) * units.DEG_PER_H, rtol=1e-15)


def test_negative_rate_about_an_axis(tmp_path):
    s = load_text(tmp_path, paper_with((SEG2, SEG2.replace("60.0", "-60.0"))))
    assert s.program.segments[1].rate_rad_per_s == pytest.approx(
        (0.0, 0.0, -60.0 * units.DEG_PER_H))


@pytest.mark.parametrize("seg", [
    'axis = "x"\nrate_deg_per_h = 0.0\nduration_s = 600.0\n',
    'axis = "y"\nrate_deg_per_h = 0\nduration_s = 600\n',
    'rate_vector_deg_per_h = [0.0, 0.0, 0.0]\nduration_s = 600.0\n',
], ids=["axis-float", "axis-int", "vector"])
def test_hold_segment(tmp_path, seg):
    s = load_text(tmp_path, paper_with((SEG2, seg)))
    assert s.program.segments[1].rate_rad_per_s == (0.0, 0.0, 0.0)
    assert s.program.segments[1].duration_s == 600.0


@pytest.mark.parametrize("lat", [90.0, -90.0, 0.0, -33.5])
def test_latitude_limits_are_inclusive(tmp_path, lat):
    s = load_text(tmp_path, paper_with(("latitude_deg = 50.0", f"latitude_deg = {lat!r}")))
    assert s.site.latitude_rad == pytest.approx(math.radians(lat), abs=1e-15)


def test_integers_are_accepted_for_numbers(tmp_path):
    s = load_text(tmp_path, paper_with(("latitude_deg = 50.0", "latitude_deg = 50"),
                                       ("step_s = 1.0", "step_s = 1")))
    assert isinstance(s.sensors.step_s, float) and s.sensors.step_s == 1.0
    assert s.site.latitude_rad == pytest.approx(math.radians(50.0))


def test_name_defaults_to_file_stem(tmp_path):
    s = load_text(tmp_path, paper_with(('name = "paper"\n', "")), name="my-study.toml")
    assert s.name == "my-study"


def test_other_sections_are_kept(tmp_path):
    s = load_text(tmp_path, PAPER_TEXT + "\n[sweep]\nnote = \"for later\"\n")
    assert s.sections == {"sweep": {"note": "for later"}}


@pytest.mark.parametrize("line, key, words", [
    ("speed_m_per_s = -1.0", "speed_m_per_s", "> 0"),
    ("duration_h = 0", "duration_h", "> 0"),
    ("uncalibrated_attitude = \"calibration\"", "uncalibrated_attitude", "expected one of"),
    ("platform_azimuth = \"south\"", "platform_azimuth", "expected one of"),
    ("heading_mean_rad = nan", "heading_mean_rad", "finite"),
    ("step_s = 7.0", "step_s", "whole number"),
    ("speed = 200.0", "speed", "did you mean 'speed_m_per_s'"),
])
def test_bad_flight_keys(tmp_path, line, key, words):
    with pytest.raises(ScenarioError) as e:
        load_text(tmp_path, PAPER_TEXT + "\n[flight]\n" + line + "\n")
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and f"[flight] {key}:" in msg and words in msg, msg


@pytest.mark.parametrize("line, key, words", [
    ("scheme = \"closed\"", "scheme", "expected one of"),
    ("leveling_period_s = 0", "leveling_period_s", "> 0"),
    ("azimuth = \"fixed\"", "azimuth", "expected one of"),
    ("gain_scale = -1", "gain_scale", ">= 0"),
    ("period = 600", "period", "unknown key"),
])
def test_bad_calibration_keys(tmp_path, line, key, words):
    with pytest.raises(ScenarioError) as e:
        load_text(tmp_path, PAPER_TEXT + "\n[calibration]\n" + line + "\n")
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and f"[calibration] {key}:" in msg and words in msg, msg


def test_calibration_section(tmp_path):
    s = load_text(tmp_path, PAPER_TEXT + "\n[calibration]\nscheme = \"closed-loop\"\n"
                  "leveling_period_s = 300\nazimuth = \"held\"\n")
    c = s.calibration
    assert (c.scheme, c.leveling_period_s, c.azimuth, c.damping) == ("closed-loop", 300.0,
                                                                     "held", 1.0)
    k1, k2, cz = c.gains(s.site)
    assert k2 == pytest.approx((2 * np.pi / 300) ** 2) and k1 == pytest.approx(4 * np.pi / 300)
    assert cz > 0
    assert load_text(tmp_path, PAPER_TEXT).calibration.scheme == "open-loop"
    assert np.all(load_text(tmp_path, PAPER_TEXT).calibration.gains(s.site) == 0)


def test_flight_section(tmp_path, paper):
    assert paper.flight.speed_m_per_s == 200.0 and paper.flight.duration_s == 3600.0
    assert load_text(tmp_path, PAPER_TEXT).flight is None
    f = load_text(tmp_path, PAPER_TEXT + "\n[flight]\ncalibrated_attitude = \"gyrocompass\"\n"
                  ).flight
    assert f.calibrated_attitude == "gyrocompass" and f.reliability_threshold_km == 2.0


def test_montecarlo_section(tmp_path, paper):
    assert paper.montecarlo.seeds == 200 and paper.montecarlo.master_seed == 20091
    assert paper.montecarlo.estimators == ("linear", "iterated")
    assert paper.montecarlo.expected() == ("iterated",)
    text = PAPER_TEXT + ("\n[montecarlo]\nseeds = 7\ntruth = \"linear\"\nchunk_size = 3"
                         "\ngrid_every_s = 120\nexpect_consistent = []\n")
    s = load_text(tmp_path, text)
    mc = s.montecarlo
    assert (mc.seeds, mc.truth, mc.chunk_size, mc.grid_every_s) == (7, "linear", 3, 120.0)
    assert mc.expected() == ()
    assert s.hash != paper.hash                   # Monte Carlo settings are in the hash
    no_mc = load_text(tmp_path, PAPER_TEXT)
    assert no_mc.montecarlo.expected() == ("iterated",) and no_mc.montecarlo.seeds == 200


@pytest.mark.parametrize("line, key, words", [
    ("seeds = 0", "seeds", ">= 1"),
    ("seeds = 2.5", "seeds", "whole number"),
    ("seeds = true", "seeds", "whole number"),
    ("master_seed = -1", "master_seed", ">= 0"),
    ("estimators = [\"linear\", \"iterate\"]", "estimators", "did you mean 'iterated'"),
    ("estimators = []", "estimators", "non-empty"),
    ("estimators = [\"linear\", \"linear\"]", "estimators", "repeat"),
    ("truth = \"nonlinar\"", "truth", "expected one of"),
    ("grid_every_s = 1.5", "grid_every_s", "whole number"),
    ("chunk_size = -3", "chunk_size", ">= 1"),
    ("seed = 3", "seed", "did you mean 'seeds'"),
])
def test_bad_montecarlo_keys(tmp_path, line, key, words):
    text = PAPER_TEXT + "\n[montecarlo]\n" + line + "\n"
    with pytest.raises(ScenarioError) as e:
        load_text(tmp_path, text)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and f"[montecarlo] {key}:" in msg and words in msg, msg


# --------------------------------------------------------------------------------------
# Bad input: one line, file path first, naming section and key.

def _missing_program_with_empty_list():
    head = paper_without_program()
    # a top-level key must come before the first table
    return edit(head, "schema_version = 1\n", "schema_version = 1\nprogram = []\n")


# id -> (document text, section as printed, key, words the message must contain)
BAD = {
    "unknown-section": (paper_with(("[site]", "[sitee]")),
                        "(top level)", "sitee", ["did you mean 'site'"]),
    "unknown-key": (paper_with(("latitude_deg = 50.0", "latitude_dg = 50.0")),
                    "[site]", "latitude_dg", ["unknown key", "did you mean 'latitude_deg'"]),
    "unknown-prior-key": (paper_with(("accel_scale = 1e-4", "accel_scales = 1e-4")),
                          "[prior]", "accel_scales", ["did you mean 'accel_scale'"]),
    "unknown-segment-key": (paper_with((SEG2, SEG2 + "rat_deg_per_h = 1.0\n")),
                            "[program #2]", "rat_deg_per_h", ["unknown key"]),
    "string-for-number": (paper_with(("latitude_deg = 50.0", 'latitude_deg = "50.0"')),
                          "[site]", "latitude_deg", ["expected a number", "str"]),
    "string-in-prior-list": (paper_with(("[0.01, 0.01, 0.01]", '[0.01, "big", 0.01]')),
                             "[prior]", "misalignment_rad", ["expected a number"]),
    "boolean-for-number": (paper_with(("step_s = 1.0", "step_s = true")),
                           "[sensors]", "step_s", ["expected a number", "bool"]),
    "boolean-for-rate": (paper_with((SEG2, SEG2.replace("60.0", "false"))),
                         "[program #2]", "rate_deg_per_h", ["expected a number"]),
    "nan": (paper_with(("accel_noise_mgal_per_rthz = 10.0", "accel_noise_mgal_per_rthz = nan")),
            "[sensors]", "accel_noise_mgal_per_rthz", ["finite"]),
    "nan-latitude": (paper_with(("latitude_deg = 50.0", "latitude_deg = nan")),
                     "[site]", "latitude_deg", ["finite"]),
    "nan-in-list": (paper_with(("[0.01, 0.01, 0.01]", "[0.01, nan, 0.01]")),
                    "[prior]", "misalignment_rad", ["finite"]),
    "nan-rate": (paper_with((SEG3, SEG3.replace("60.0", "nan"))),
                 "[program #3]", "rate_deg_per_h", ["finite"]),
    "inf": (paper_with(("gravity_m_per_s2 = 9.81", "gravity_m_per_s2 = inf")),
            "[site]", "gravity_m_per_s2", ["finite"]),
    "minus-inf-latitude": (paper_with(("latitude_deg = 50.0", "latitude_deg = -inf")),
                           "[site]", "latitude_deg", ["finite"]),
    "inf-duration": (paper_with((SEG2, SEG2.replace("1.5", "inf"))),
                     "[program #2]", "duration_h", ["finite"]),
    "negative-sigma": (paper_with(("accel_bias_mgal = 10.0", "accel_bias_mgal = -10.0")),
                       "[prior]", "accel_bias_mgal", ["> 0"]),
    "negative-sigma-in-list": (paper_with(("[0.01, 0.01, 0.01]", "[0.01, 0.01, -0.01]")),
                               "[prior]", "misalignment_rad", ["> 0"]),
    "zero-sigma": (paper_with(("accel_scale = 1e-4", "accel_scale = 0.0")),
                   "[prior]", "accel_scale", ["> 0"]),
    "zero-noise": (paper_with(("accel_noise_mgal_per_rthz = 10.0",
                               "accel_noise_mgal_per_rthz = 0")),
                   "[sensors]", "accel_noise_mgal_per_rthz", ["> 0"]),
    "zero-step": (paper_with(("step_s = 1.0", "step_s = 0.0")),
                  "[sensors]", "step_s", ["> 0"]),
    "negative-gravity": (paper_with(("gravity_m_per_s2 = 9.81", "gravity_m_per_s2 = -9.81")),
                         "[site]", "gravity_m_per_s2", ["> 0"]),
    "negative-earth-rate": (paper_with(("earth_rate_rad_per_s = 7.292115e-5",
                                        "earth_rate_rad_per_s = -7.292115e-5")),
                            "[site]", "earth_rate_rad_per_s", [">= 0"]),
    "zero-duration": (paper_with((SEG2, SEG2.replace("1.5", "0.0"))),
                      "[program #2]", "duration_h", ["> 0"]),
    "negative-duration": (paper_with((SEG3, SEG3.replace("duration_h = 0.75",
                                                         "duration_s = -2700.0"))),
                          "[program #3]", "duration_s", ["> 0"]),
    "empty-program": (_missing_program_with_empty_list(),
                      "[program]", "(segments)", ["empty program"]),
    "missing-program": (paper_without_program(),
                        "[program]", "(segments)", ["empty program"]),
    "program-not-array": (paper_without_program() + "[program]\naxis = \"x\"\n",
                          "(top level)", "program", ["[[program]]"]),
    "unknown-axis": (paper_with(('axis = "z"', 'axis = "w"')),
                     "[program #2]", "axis", ["'w'"]),
    "axis-not-string": (paper_with(('axis = "z"', 'axis = 3')),
                        "[program #2]", "axis", ["3"]),
    "missing-axis": (paper_with((SEG2, 'rate_deg_per_h = 60.0\nduration_h = 1.5\n')),
                     "[program #2]", "axis", ["missing"]),
    "missing-rate": (paper_with((SEG2, 'axis = "z"\nduration_h = 1.5\n')),
                     "[program #2]", "rate_deg_per_h", ["missing"]),
    "rate-vector-too-short": (paper_with((SEG2, 'rate_vector_deg_per_h = [0.0, 60.0]\n'
                                          'duration_h = 1.5\n')),
                              "[program #2]", "rate_vector_deg_per_h", ["3 numbers", "got 2"]),
    "rate-vector-too-long": (paper_with((SEG2, 'rate_vector_deg_per_h = [0.0, 60.0, 1, 2]\n'
                                         'duration_h = 1.5\n')),
                             "[program #2]", "rate_vector_deg_per_h", ["3 numbers", "got 4"]),
    "rate-vector-scalar": (paper_with((SEG2, 'rate_vector_deg_per_h = 60.0\n'
                                       'duration_h = 1.5\n')),
                           "[program #2]", "rate_vector_deg_per_h", ["list"]),
    "axis-and-rate-vector": (paper_with((SEG2, 'rate_vector_deg_per_h = [0.0, 0.0, 60.0]\n'
                                         + SEG2)),
                             "[program #2]", "axis", ["rate_vector_deg_per_h", "not both"]),
    "rate-and-rate-vector": (paper_with((SEG2, 'rate_vector_deg_per_h = [0.0, 0.0, 60.0]\n'
                                         'rate_deg_per_h = 60.0\nduration_h = 1.5\n')),
                             "[program #2]", "rate_deg_per_h", ["not both"]),
    "both-durations": (paper_with((SEG2, SEG2 + "duration_s = 5400.0\n")),
                       "[program #2]", "duration_h", ["exactly one", "duration_s"]),
    "neither-duration": (paper_with((SEG2, SEG2.replace("duration_h = 1.5\n", ""))),
                         "[program #2]", "duration_h", ["exactly one", "duration_s"]),
    "latitude-above-90": (paper_with(("latitude_deg = 50.0", "latitude_deg = 90.5")),
                          "[site]", "latitude_deg", ["-90..90", "90.5"]),
    "latitude-below-minus-90": (paper_with(("latitude_deg = 50.0", "latitude_deg = -91")),
                                "[site]", "latitude_deg", ["-90..90"]),
    "missing-latitude": (paper_with(("latitude_deg = 50.0", "")),
                         "[site]", "latitude_deg", ["missing"]),
    "step-larger-than-segment": (paper_with(("step_s = 1.0", "step_s = 3600.0")),
                                 "[program #1]", "duration_h", ["shorter than the step"]),
    "segment-not-whole-steps": (paper_with(("step_s = 1.0", "step_s = 7.0")),
                                "[program #1]", "duration_h", ["whole number"]),
    "segment-not-whole-steps-s": (paper_with((SEG2, SEG2.replace("duration_h = 1.5",
                                                                 "duration_s = 5400.5"))),
                                  "[program #2]", "duration_s", ["whole number"]),
    "gyro-matrix-wrong-size": (paper_with(("gyro_matrix = 1e-4",
                                           "gyro_matrix = [[1e-4, 1e-4], [1e-4, 1e-4]]")),
                               "[prior]", "gyro_matrix", ["9 numbers", "got 4"]),
    "site-not-a-table": (paper_with(("[site]\n", "site = 3\n[montecarlo]\n")),
                         "(top level)", "site", ["table"]),
    "schema-version-2": (paper_with(("schema_version = 1", "schema_version = 2")),
                         "(top level)", "schema_version", ["2"]),
    "schema-version-string": (paper_with(("schema_version = 1", 'schema_version = "1"')),
                              "(top level)", "schema_version", ["'1'"]),
    "schema-version-bool": (paper_with(("schema_version = 1", "schema_version = true")),
                            "(top level)", "schema_version", ["True"]),
    "bad-name": (paper_with(('name = "paper"', 'name = "../x/paper"')),
                 "(top level)", "name", ["file-name-safe"]),
    "other-section-not-a-table": (paper_with(("schema_version = 1\n",
                                              "schema_version = 1\nmontecarlo = 5\n")),
                                  "(top level)", "montecarlo", ["table"]),
    # A quoted TOML key may hold a newline; the message must still be one line.
    "unknown-key-with-newline": (paper_with(("latitude_deg = 50.0",
                                             'latitude_deg = 50.0\n"lat\\nitude" = 1.0')),
                                 "[site]", "lat\\nitude", ["unknown key"]),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_is_one_line_naming_section_and_key(tmp_path, case):
    text, section, key, words = BAD[case]
    path = write(tmp_path, text)
    msg = load_error(path)
    assert msg.startswith(f"{path}: {section} {key}"), msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"
    assert "Traceback" not in msg


def test_description_wrong_type(tmp_path):
    path = write(tmp_path, paper_with(('description = "Korobiychuk (2009): three-segment '
                                       'open-loop program at 60 deg/h"', "description = 3")))
    msg = load_error(path)
    assert msg.startswith(f"{path}: (top level) description: "), msg


def test_non_utf8_bytes(tmp_path):
    data = PAPER_TEXT.encode("utf-8").replace(b"our choice", b"our ch\xf6ice", 1)
    path = write(tmp_path, data)
    msg = load_error(path)
    assert "UTF-8" in msg


def test_invalid_toml_syntax(tmp_path):
    path = write(tmp_path, paper_with(("latitude_deg = 50.0", "latitude_deg 50.0")))
    msg = load_error(path)
    assert "invalid TOML" in msg
    line = PAPER_TEXT.splitlines().index(
        next(ln for ln in PAPER_TEXT.splitlines() if ln.startswith("latitude_deg"))) + 1
    assert f"line {line}" in msg


def test_unterminated_string_is_invalid_toml(tmp_path):
    path = write(tmp_path, paper_with(('name = "paper"', 'name = "paper')))
    assert "invalid TOML" in load_error(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    msg = load_error(path)
    assert "no such file" in msg


def test_directory_instead_of_file(tmp_path):
    path = tmp_path / "dir.toml"
    path.mkdir()
    msg = load_error(path)
    assert "directory" in msg


def test_accepts_str_path():
    assert load_scenario(str(PAPER)).source == str(PAPER)


# --------------------------------------------------------------------------------------
# Scenario.hash


def test_hash_is_stable(tmp_path):
    a = load_scenario(PAPER)
    b = load_scenario(PAPER)
    c = load_text(tmp_path, PAPER_FULL)  # another path, same content
    assert a.hash == b.hash == c.hash
    assert len(a.hash) == 64 and int(a.hash, 16) >= 0


REFORMATTED = '''
schema_version=1
name="something-else"
description="another description entirely"
site = { earth_rate_rad_per_s = 7.292115e-5, gravity_m_per_s2 = 9.81, latitude_deg = 50 }
[prior]
accel_nonorthogonality_rad = 0.0001
accel_bias_mgal = [10, 10]
accel_scale = [1e-4, 1e-4]
debalance_deg_per_h_per_g = 0.001
gyro_drift_deg_per_h = [0.1, 0.1, 0.1]
gyro_matrix = [[1e-4, 1e-4, 1e-4], [1e-4, 1e-4, 1e-4], [1e-4, 1e-4, 1e-4]]
misalignment_rad = 0.01
[sensors]
accel_noise_mgal_per_rthz = 10
step_s = 1
[[program]]
duration_s = 2700
rate_deg_per_h = 60
axis = 'x'
[[program]]
rate_vector_deg_per_h = [0, 0, 60]
duration_h = 1.5
[[program]]
axis = "y"
rate_deg_per_h = 6.0e1
duration_s = 2.7e3
'''


def test_hash_ignores_comments_formatting_and_name(tmp_path):
    paper = load_text(tmp_path, PAPER_TEXT, "base.toml")   # the paper without its extras
    no_comments = "\n".join(ln.split("#")[0].rstrip() for ln in PAPER_TEXT.splitlines())
    assert "#" not in no_comments
    assert load_text(tmp_path, no_comments, "a.toml").hash == paper.hash
    renamed = paper_with(('name = "paper"', 'name = "other"'),
                         ('description = "Korobiychuk', 'description = "Not Korobiychuk'))
    other = load_text(tmp_path, renamed, "b.toml")
    assert other.name == "other"
    assert other.hash == paper.hash
    reformatted = load_text(tmp_path, REFORMATTED, "c.toml")
    assert reformatted.name == "something-else"
    assert reformatted.hash == paper.hash


HASH_CHANGES = {  # id -> one edit (old, new), or a list of edits
    "latitude": ("latitude_deg = 50.0", "latitude_deg = 50.000001"),
    "gravity": ("gravity_m_per_s2 = 9.81", "gravity_m_per_s2 = 9.8"),
    "earth-rate": ("earth_rate_rad_per_s = 7.292115e-5", "earth_rate_rad_per_s = 0.0"),
    "step": ("step_s = 1.0", "step_s = 0.5"),
    "noise": ("accel_noise_mgal_per_rthz = 10.0", "accel_noise_mgal_per_rthz = 10.5"),
    "one-prior-axis": ("[0.01, 0.01, 0.01]", "[0.01, 0.01, 0.011]"),
    "prior-bias": ("accel_bias_mgal = 10.0", "accel_bias_mgal = 20.0"),
    "rate": (SEG2, SEG2.replace("60.0", "61.0")),
    "axis": (SEG2, SEG2.replace('"z"', '"x"')),
    "duration": (SEG2, SEG2.replace("1.5", "1.25")),
    "segment-order": [(SEG1, "@@"), (SEG2, SEG1), ("@@", SEG2)],
    "extra-section": ("[site]", "[sweep]\nnote = \"x\"\n\n[site]"),
    "calibration": ("[site]", "[calibration]\nscheme = \"closed-loop\"\n\n[site]"),
    "flight": ("[site]", "[flight]\nspeed_m_per_s = 10.0\n\n[site]"),
    "montecarlo": ("[site]", "[montecarlo]\nseeds = 10\n\n[site]"),
}


@pytest.mark.parametrize("case", list(HASH_CHANGES), ids=list(HASH_CHANGES))
def test_hash_changes_with_physical_content(tmp_path, case):
    edits = HASH_CHANGES[case]
    changed = load_text(tmp_path, paper_with(*(edits if isinstance(edits, list) else [edits])))
    assert changed.hash != load_scenario(PAPER).hash


def test_hash_of_dropped_segment_differs(tmp_path):
    text = PAPER_TEXT[:PAPER_TEXT.rindex("[[program]]")]
    assert load_text(tmp_path, text).hash != load_scenario(PAPER).hash


# --------------------------------------------------------------------------------------
# Property tests: random valid documents load; random invalid mutations fail cleanly.

STEPS = st.sampled_from([0.1, 0.25, 0.5, 1.0, 2.0, 5.0])
SIGMA = st.floats(min_value=1e-9, max_value=1e3, allow_nan=False, allow_infinity=False)


def _in_range(section, key):
    """Floats inside the stated valid range of a key (mcstudy.config.limits.RANGES)."""
    from mcstudy.config.limits import RANGES
    lo, hi, _ = RANGES[(section, key)]
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)
RATE = st.floats(min_value=-2000.0, max_value=2000.0, allow_nan=False, allow_infinity=False)


def _group_size(prior_key):
    sl = LAYOUT.group_slices[PRIOR_KEYS[prior_key][0]]
    return sl.stop - sl.start


@st.composite
def valid_documents(draw):
    """A valid parsed document and the SI values it must give."""
    step = draw(STEPS)
    lat = draw(st.floats(min_value=-90.0, max_value=90.0, allow_nan=False))
    doc = {"schema_version": 1, "name": "rand", "site": {"latitude_deg": lat}}
    if draw(st.booleans()):
        doc["site"]["gravity_m_per_s2"] = draw(st.floats(9.7, 9.9))
    if draw(st.booleans()):
        doc["site"]["earth_rate_rad_per_s"] = draw(st.floats(0.0, 1e-4))
    doc["sensors"] = {"step_s": step,
                      "accel_noise_mgal_per_rthz": draw(_in_range("sensors",
                                                                  "accel_noise_mgal_per_rthz"))}
    prior, sd = {}, []
    for key, (group, default) in PRIOR_KEYS.items():
        size = _group_size(key)
        form = draw(st.sampled_from(["omit", "scalar", "list"] + (["matrix"] if size == 9
                                                                   else [])))
        if form == "omit":
            values = [default] * size
        elif form == "scalar":
            v = draw(_in_range("prior", key))
            prior[key], values = v, [v] * size
        else:
            values = draw(st.lists(_in_range("prior", key), min_size=size, max_size=size))
            prior[key] = ([values[0:3], values[3:6], values[6:9]] if form == "matrix"
                          else list(values))
        sd += values
    if prior or draw(st.booleans()):
        doc["prior"] = prior
    segments, expected = [], []
    for _ in range(draw(st.integers(1, 4))):
        n = draw(st.integers(1, 20000))
        if draw(st.booleans()):
            axis = draw(st.sampled_from("xyz"))
            r = draw(RATE)
            seg = {"axis": axis, "rate_deg_per_h": r}
            rate = [r if a == axis else 0.0 for a in "xyz"]
        else:
            rate = draw(st.lists(RATE, min_size=3, max_size=3))
            seg = {"rate_vector_deg_per_h": list(rate)}
        if draw(st.booleans()):
            seg["duration_s"] = n * step
        else:
            seg["duration_h"] = n * step / units.HOUR
        segments.append(seg)
        expected.append((rate, n * step))
    doc["program"] = segments
    return doc, {"lat": lat, "step": step, "sd": sd, "segments": expected}


@settings(derandomize=True, max_examples=300, deadline=None)
@given(valid_documents())
def test_random_valid_documents_load(case):
    doc, exp = case
    original = copy.deepcopy(doc)
    s = parse_scenario(doc, "random.toml")
    assert doc == original  # the document is not modified
    assert s.site.latitude_rad == pytest.approx(math.radians(exp["lat"]), abs=1e-15)
    assert s.sensors.step_s == exp["step"]
    np.testing.assert_allclose(s.prior.sd_si, np.array(exp["sd"]) * LAYOUT.to_si, rtol=1e-15)
    assert len(s.program.segments) == len(exp["segments"])
    for seg, (rate, duration) in zip(s.program.segments, exp["segments"]):
        np.testing.assert_allclose(seg.rate_rad_per_s, np.array(rate) * units.DEG_PER_H,
                                   rtol=1e-15, atol=0)
        assert seg.duration_s == pytest.approx(duration, rel=1e-12)
        steps = seg.duration_s / s.sensors.step_s
        assert abs(steps - round(steps)) < 1e-6 and round(steps) >= 1
    assert np.isfinite(s.site.gravity_m_per_s2) and s.site.gravity_m_per_s2 > 0
    assert len(s.hash) == 64


def _numeric_leaves(doc):
    """(container, index, section as printed, key, constraint) for every number in doc."""
    out = []
    site = doc["site"]
    out.append((site, "latitude_deg", "[site]", "latitude_deg", "latitude"))
    if "gravity_m_per_s2" in site:
        out.append((site, "gravity_m_per_s2", "[site]", "gravity_m_per_s2", "positive"))
    if "earth_rate_rad_per_s" in site:
        out.append((site, "earth_rate_rad_per_s", "[site]", "earth_rate_rad_per_s",
                    "nonnegative"))
    for key in doc["sensors"]:
        out.append((doc["sensors"], key, "[sensors]", key, "positive"))
    for key, value in doc.get("prior", {}).items():
        out.append((doc["prior"], key, "[prior]", key, "positive"))
        if isinstance(value, list):
            for i, v in enumerate(value):
                if isinstance(v, list):
                    out += [(v, j, "[prior]", key, "positive") for j in range(len(v))]
                else:
                    out.append((value, i, "[prior]", key, "positive"))
    for n, seg in enumerate(doc["program"]):
        sec = f"[program #{n + 1}]"
        for key in ("duration_s", "duration_h"):
            if key in seg:
                out.append((seg, key, sec, key, "positive"))
        if "rate_deg_per_h" in seg:
            out.append((seg, "rate_deg_per_h", sec, "rate_deg_per_h", "any"))
        else:
            out.append((seg, "rate_vector_deg_per_h", sec, "rate_vector_deg_per_h", "any"))
            out += [(seg["rate_vector_deg_per_h"], i, sec, "rate_vector_deg_per_h", "any")
                    for i in range(3)]
    return out


@st.composite
def invalid_documents(draw):
    """A valid document with one invalid mutation, and (section, key) it must name."""
    doc, _ = draw(valid_documents())
    kind = draw(st.sampled_from(["string", "negative", "nan", "unknown-key"]))
    if kind == "unknown-key":
        tables = [(doc, "(top level)", TOP_KEYS + OTHER_SECTIONS),
                  (doc["site"], "[site]", SITE_KEYS),
                  (doc["sensors"], "[sensors]", SENSOR_KEYS)]
        if "prior" in doc:
            tables.append((doc["prior"], "[prior]", tuple(PRIOR_KEYS)))
        tables += [(seg, f"[program #{n + 1}]", SEGMENT_KEYS)
                   for n, seg in enumerate(doc["program"])]
        table, section, allowed = draw(st.sampled_from(tables))
        key = draw(st.text(min_size=1, max_size=20).filter(lambda k: k not in allowed))
        table[key] = draw(st.one_of(st.floats(allow_nan=False), st.text(max_size=5),
                                    st.integers()))
        return doc, kind, section, key
    leaves = _numeric_leaves(doc)
    if kind == "negative":
        leaves = [leaf for leaf in leaves if leaf[4] != "any"]
    container, index, section, key, constraint = draw(st.sampled_from(leaves))
    if kind == "string":
        container[index] = draw(st.text(max_size=10))
    elif kind == "nan":
        container[index] = draw(st.sampled_from([math.nan, -math.nan]))
    elif constraint == "latitude":
        container[index] = draw(st.floats(min_value=-1e300, max_value=-90.001))
    else:
        container[index] = draw(st.floats(min_value=-1e12, max_value=-1e-12))
    return doc, kind, section, key


@settings(derandomize=True, max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(invalid_documents())
def test_random_invalid_mutations_raise_one_line_scenario_error(case):
    doc, kind, section, key = case
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc, "random.toml")
    msg = str(info.value)
    assert_one_line(msg)
    assert msg.startswith(f"random.toml: {section} "), (kind, msg)
    if key.isprintable():  # otherwise the key is shown escaped
        assert msg.startswith(f"random.toml: {section} {key}: "), (kind, msg)


# --------------------------------------------------------------------------------------
# one typed configuration: [report], [sweep], [design]; the canonical form and the hash

#: The hash of shipped scenarios, as recorded in saved outputs, checkpoints and caches
#: (a change here makes every saved run of them another scenario's).
SHIPPED_HASHES = {
    "paper.toml": "0a3cd1e562e12e95dd91224903b865ba800e953858a1bcc7e858a37cb7b20931",
    "ci-consistency.toml": "dca1ca9e4048d99700bbb6270cf70c9b0bae751378647a3e1c22c71a5469d501",
    "paper-closed-loop.toml":
        "0ecd5990b1e3e4b525da239e2f8b8e06a7cd6e6db857f9410ff63a813cbe8850",
}


@pytest.mark.parametrize("name", list(SHIPPED_HASHES))
def test_hash_of_a_shipped_scenario_is_the_recorded_one(name, monkeypatch):
    from mcstudy.io.scenario import PERTURB_ENV
    monkeypatch.delenv(PERTURB_ENV, raising=False)    # the hash of the file's own inputs
    assert load_scenario(ROOT / "scenarios" / name).hash == SHIPPED_HASHES[name]


def test_report_section_is_typed_once_at_load(tmp_path):
    from mcstudy.config.sections import ReportConfig
    s = load_text(tmp_path, PAPER_TEXT + "[report]\nsweep_tilt_deg = [10, 45]\n"
                  "sweep_segments = [1, 2]\nrobustness_seeds = 0\n")
    assert s.report == ReportConfig(sweep_tilt_deg=(10.0, 45.0), sweep_segments=(1, 2),
                                    robustness_seeds=0)
    assert isinstance(s.report.sweep_tilt_deg[0], float)
    assert s.sections == {"report": {"sweep_tilt_deg": [10.0, 45.0], "sweep_segments": [1, 2],
                                     "robustness_seeds": 0}}
    with pytest.raises(AttributeError):
        s.report.robustness_seeds = 3                     # frozen
    assert load_text(tmp_path, PAPER_TEXT).report == ReportConfig()


@pytest.mark.parametrize("line, key", [
    ("robustness_seeds = -1", "robustness_seeds"),
    ('robustness_detail = "all"', "robustness_detail"),
    ("detection_records = 0", "detection_records"),
    ("flight_validate_draws = 1.5", "flight_validate_draws"),
    ("sweep_tilt_deg = [200.0]", "sweep_tilt_deg"),
    ("sweep_segments = [0]", "sweep_segments"),
    ("sweep_tiltdeg = [10.0]", "sweep_tiltdeg"),
])
def test_a_bad_report_value_is_refused_at_load(tmp_path, line, key):
    path = write(tmp_path, PAPER_TEXT + "[report]\n" + line + "\n")
    with pytest.raises(ScenarioError) as e:
        load_scenario(path)
    assert_one_line(str(e.value))
    assert str(e.value).startswith(f"{path}: [report] {key}: ")


def test_sections_edited_in_python_are_validated_and_frozen(paper):
    from dataclasses import replace

    from mcstudy.config.sections import Sections, Table
    s = replace(paper, sections={"report": {"robustness_seeds": 5},
                                 "sweep": {"a": [1, {"b": 2.5}]}})
    assert isinstance(s.sections, Sections) and isinstance(s.sections.sweep, Table)
    assert s.report.robustness_seeds == 5 and s.sections.sweep["a"][1]["b"] == 2.5
    assert s.sections == {"report": {"robustness_seeds": 5}, "sweep": {"a": [1, {"b": 2.5}]}}
    typed = replace(paper, sections=replace(paper.sections, report=replace(
        paper.report, robustness_seeds=5, robustness_detail="full", detection_records=None),
        sweep=Table.of({"a": [1, {"b": 2.5}]})))
    assert typed.sections == s.sections and typed.hash == s.hash != paper.hash
    with pytest.raises(ScenarioError, match=r"^<scenario>: \[report\] robustness_seeds: "):
        replace(paper, source="", sections={"report": {"robustness_seeds": -5}})
    with pytest.raises(ScenarioError, match=r"\[report\] robustness_detail: "):
        replace(paper, sections=replace(paper.sections, report=replace(
            paper.report, robustness_detail="some")))


def test_equal_settings_built_in_python_have_the_loaded_hash(paper):
    """The canonical form takes each field in its declared type, so a whole number for
    a float, a list for a tuple or a NumPy scalar does not make another scenario."""
    from dataclasses import replace
    same = replace(
        paper, site=replace(paper.site, gravity_m_per_s2=np.float64(9.81)),
        montecarlo=replace(paper.montecarlo, estimators=["linear", "iterated"],
                           grid_every_s=60, seeds=np.int64(200)),
        flight=replace(paper.flight, duration_h=1, speed_m_per_s=200),
        calibration=replace(paper.calibration, damping=1))
    assert same.hash == paper.hash
    assert replace(paper, flight=replace(paper.flight, duration_h=2)).hash != paper.hash


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "scenarios").glob("*.toml")))
def test_the_document_of_a_scenario_loads_back_to_it(name, monkeypatch):
    from mcstudy.io.document import scenario_document
    from mcstudy.io.scenario import PERTURB_ENV
    monkeypatch.delenv(PERTURB_ENV, raising=False)    # it would move the values twice
    sc = load_scenario(ROOT / "scenarios" / name)
    back = parse_scenario(scenario_document(sc), sc.source)
    assert back == sc and back.hash == sc.hash
