"""The Source registry of the [truth] section (mcstudy.config.mismatch.REGISTRY): every
table about the sources derives from it, the manual's tables agree with it, and a source
added to it reaches validation, the process model and the tolerance search."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import small_scenario_text

from mcstudy import units
from mcstudy.config import mismatch
from mcstudy.config.mismatch import REGISTRY, Source

DOCS = Path(__file__).resolve().parents[1] / "docs"

#: The process keys in stream order: source j draws from spawn_key (seed, 15, j), so this
#: order is part of every result with a process on (a new source goes after them).
STREAM_ORDER = (
    "accel_bias_instability_mgal", "accel_bias_random_walk_mgal_per_rth",
    "accel_bias_trend_mgal_per_h", "accel_scale_nonlinearity_per_g",
    "gyro_drift_instability_deg_per_h", "gyro_rate_random_walk_deg_per_h_per_rth",
    "gyro_angle_random_walk_deg_per_rth", "base_tilt_random_walk_arcsec_per_rth",
    "base_sway_arcsec")

SMALL = small_scenario_text("small-sources", """\
[montecarlo]
seeds = 8
master_seed = 5
grid_every_s = 120
chunk_size = 4
""")


def _small():
    import tomllib

    from mcstudy.io.scenario import parse_scenario
    return parse_scenario(tomllib.loads(SMALL), "small.toml")


def test_every_source_table_is_the_registrys():
    """Keys and order of every derived table are the registry's, and the process keys
    keep the stream order."""
    from mcstudy import bench
    from mcstudy.config import limits
    from mcstudy.studies import tolerance
    keys = tuple(s.key for s in REGISTRY)
    shapes = tuple(h.key for s in REGISTRY for h in s.shapes)
    assert tuple(mismatch.SOURCES) == keys
    assert list(mismatch.SOURCES.values()) == [
        (s.field, s.factor, s.unit, s.n_states, s.kind) for s in REGISTRY]
    assert tuple(mismatch.SHAPES) == shapes
    assert list(mismatch.SHAPES.values()) == [(h.key, h.default) for s in REGISTRY
                                              for h in s.shapes]
    assert mismatch.TRUTH_KEYS == keys + shapes
    assert mismatch.PROCESS_KEYS[:len(STREAM_ORDER)] == STREAM_ORDER
    assert mismatch.PROCESS_KEYS == tuple(s.key for s in REGISTRY if s.kind != "noise")
    truth_ranges = {k: v for k, v in limits.RANGES.items() if k[0] == "truth"}
    assert list(truth_ranges) == [("truth", k) for k in keys + shapes]
    assert list(truth_ranges.values()) == [s.valid_range for s in REGISTRY] + [
        h.valid_range for s in REGISTRY for h in s.shapes]
    assert truth_ranges == mismatch.TRUTH_RANGES
    assert tolerance.START == {s.key: s.start for s in REGISTRY}
    assert bench.ALL_SOURCES == {s.key: s.start for s in REGISTRY if s.kind != "noise"}
    # TruthConfig: each source's field, then its shapes', in registry order
    assert [f.name for f in dataclasses.fields(mismatch.TruthConfig)] == [
        x for s in REGISTRY for x in (s.field, *(h.key for h in s.shapes))]
    assert [mismatch.TruthConfig().level(k) for k in keys] == [None] + [0.0] * (len(keys) - 1)
    assert list(mismatch.TruthConfig().to_dict()) == list(mismatch.TRUTH_KEYS[1:])


def test_every_declaration_is_complete():
    """Each process source names a known process and coupling that fit its states."""
    from mcstudy.sim import processes
    states = {"bias": 2, "trend": 2, "quadratic": 2, "tilt": 2, "sway": 4, "rate": 3}
    kinds = {"bias": "accel", "trend": "accel", "quadratic": "accel", "tilt": "base",
             "sway": "base", "rate": "gyro"}
    for s in REGISTRY:
        assert s.key == mismatch.source(s.key).key and s.name and s.description
        lo, hi, why = s.valid_range
        assert 0.0 <= lo < hi and why
        if s.kind == "noise":
            assert (s.process, s.coupling, s.n_states, s.start) == (None, None, 0, None)
            continue
        assert states[s.coupling] == s.n_states and kinds[s.coupling] == s.kind, s.key
        assert s.start > 0.0 and s.resembles in ("accel_bias", "gyro_drift")
        assert s.change(2.0, 4.0, 1.0) > 0.0
        if s.process == "gauss_markov" or s.coupling == "sway":
            assert s.shapes, s.key
        processes._recursion(s.process, 1.0, 0.1, 10.0)
    with pytest.raises(KeyError):
        mismatch.source("bogus")


def _doc_table(path, header):
    """The rows (lists of cells) of the Markdown table under ``header`` in ``path``."""
    lines = (DOCS / path).read_text().splitlines()
    i = lines.index(header)
    rows = []
    for line in lines[i + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split(" | ")])
    return rows


def test_the_manuals_source_table_is_the_registrys():
    """docs/guide/mismatch.md lists every source once, in registry order: its key, its
    shape keys with their defaults, its description and its states."""
    rows = _doc_table("guide/mismatch.md", "| key | what it is (our reading) | states |")
    want = []
    for s in REGISTRY:
        keys = ", ".join([f"`{s.key}`"] + [f"`{h.key}` (default {h.default:g} s)"
                                           for h in s.shapes])
        want.append([keys, s.description, str(s.n_states) if s.n_states else "-"])
    assert rows == want


def test_the_manuals_range_table_has_every_level_key():
    """docs/guide/input-ranges.md gives each level key the registry's upper limit."""
    rows = _doc_table("guide/input-ranges.md", "| key | valid range | why |")
    for s in REGISTRY:
        hit = [r for r in rows if r[0].startswith("`[truth]")
               and re.search(rf"`(\[truth\] )?{s.key}`", r[0])]
        assert len(hit) == 1, s.key
        numbers = [float(x) for x in re.findall(r"\d[\d.]*(?:e-?\d+)?", hit[0][1])]
        assert s.valid_range[1] == numbers[-1], (s.key, hit[0])


FLICKER = Source("accel_bias_flicker_mgal", "accel_bias_flicker_m_per_s2", units.MGAL, "mGal",
                 2, "accel", "accelerometer bias flicker", "a throwaway test source",
                 "random_walk", "bias", start=0.5, valid_range=(0.0, 10.0, "a test range"),
                 resembles="accel_bias", change=lambda si, T, g: si)


@pytest.fixture
def flicker(monkeypatch):
    """The registry with :data:`FLICKER` added at the end and its tables re-derived: a
    TruthConfig with its field (the declaration's second line, in the same file), and
    the small scenario loaded before (with a truth of that TruthConfig)."""
    sc = _small()
    monkeypatch.setattr(mismatch, "REGISTRY", REGISTRY + (FLICKER,))
    for name, table in mismatch.derived_tables().items():
        monkeypatch.setattr(mismatch, name, table)
    truth = dataclasses.make_dataclass(
        "FlickerTruth", [(FLICKER.field, float, 0.0)], bases=(mismatch.TruthConfig,),
        frozen=True)
    return truth, dataclasses.replace(sc, truth=truth())


def test_a_source_added_to_the_registry_reaches_validation(flicker):
    from mcstudy.config.limits import check_range
    from mcstudy.config.scenario import ScenarioError
    flicker, sc = flicker
    assert mismatch.PROCESS_KEYS[:-1] == tuple(s.key for s in REGISTRY if s.kind != "noise")
    assert mismatch.PROCESS_KEYS[-1] == FLICKER.key                 # the others keep j
    on = dataclasses.replace(sc, truth=flicker().with_level(FLICKER.key, 2.0),
                             filter=mismatch.FilterConfig(estimate=(FLICKER.key,)))
    assert on.truth.active_processes == (FLICKER.key,)
    assert on.truth.accel_bias_flicker_m_per_s2 == 2.0 * units.MGAL
    with pytest.raises(ScenarioError, match=f"{FLICKER.field}.*>= 0"):
        dataclasses.replace(sc, truth=flicker(accel_bias_flicker_m_per_s2=-1.0))
    with pytest.raises(ScenarioError, match="bogus"):
        dataclasses.replace(sc, filter=mismatch.FilterConfig(estimate=("bogus",)))
    failed = []
    check_range(lambda *a: failed.append(a), "truth", FLICKER.key, 11.0)
    check_range(lambda *a: failed.append(a), "truth", FLICKER.key, 9.0)
    assert len(failed) == 1 and "0..10" in failed[0][2] and "a test range" in failed[0][2]


def test_a_source_added_to_the_registry_reaches_the_processes_and_tolerance(
        flicker, monkeypatch):
    from mcstudy.sim.processes import draw_states, process_model
    from mcstudy.studies import robustness, tolerance
    flicker, sc = flicker
    truth = flicker().with_level(FLICKER.key, 2.0)
    m = process_model(truth, sc.site, sc.program, sc.sensors.step_s)
    assert m.sources == (FLICKER.key,) and m.keys == (FLICKER.key,) * 2
    h = sc.sensors.step_s
    assert np.all(m.a == 1.0) and np.all(m.q == (2.0 * units.MGAL) ** 2 * h)
    assert np.all(m.d[:, [0, 1], [0, 1]] == 1.0) and np.all(m.rate_axis == -1)
    # its own stream: j after the registry's process sources
    j = sum(s.kind != "noise" for s in REGISTRY)
    ss = np.random.SeedSequence(5, spawn_key=(3, 15, j))
    w = np.random.Generator(np.random.PCG64(ss)).standard_normal((m.d.shape[0] + 1, 2))
    w[0] = 0.0
    s = draw_states(m, 5, [3])[0]
    np.testing.assert_allclose(s, np.cumsum(w * np.sqrt(m.q[0]), axis=0), rtol=1e-12,
                               atol=1e-20)
    assert robustness.prior_fraction(sc, FLICKER.key, 2.0) == (
        2.0 * units.MGAL / sc.prior.sd_si[robustness.DF][0])
    starts = []

    def upper_root(f, start, limit_factor=None):
        starts.append(start)
    monkeypatch.setattr(tolerance, "_upper_root", upper_root)
    res = tolerance.tolerance(dataclasses.replace(sc, truth=flicker()),
                              sources=[FLICKER.key], confirm_seeds=0, roles=())
    assert [s.key for s in res.sources] == [FLICKER.key] and res.sources[0].unit == "mGal"
    assert starts == [FLICKER.start, FLICKER.start]        # consistency, payoff
