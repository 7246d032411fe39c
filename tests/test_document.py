"""The typed results' document layer (:mod:`mcstudy.studies.document`): to_dict() and
from_dict() follow the fields (order, nesting, optional keys, keys that are not
identifiers, generic cases), and the round trip through JSON is exact."""

import json
from dataclasses import dataclass, field

import pytest

from mcstudy.studies.document import Cases, Document


@dataclass(frozen=True)
class Inner(Document):
    east: tuple
    north: tuple


@dataclass(frozen=True)
class Outer(Document):
    name: str
    total_km: Cases[float]
    axes_km: Cases[Inner]
    groups_km: dict
    open_loop: float = field(default=1.0, metadata={"key": "open-loop"})
    check: Inner | None = None


def test_fields_are_the_document_in_order_and_back():
    o = Outer("x", Cases(2.5, 0.1), Cases(Inner((1.0, 2.0), (3.0,)), Inner((), (0.5,))),
              {"nu": 0.25, "gamma": 1e-300})
    doc = o.to_dict()
    assert json.dumps(doc) == json.dumps({
        "name": "x", "total_km": {"uncalibrated": 2.5, "calibrated": 0.1},
        "axes_km": {"uncalibrated": {"east": [1.0, 2.0], "north": [3.0]},
                    "calibrated": {"east": [], "north": [0.5]}},
        "groups_km": {"nu": 0.25, "gamma": 1e-300}, "open-loop": 1.0})
    back = Outer.from_dict(json.loads(json.dumps(doc)))
    assert back == o and type(back.axes_km.calibrated) is Inner
    checked = Outer("y", o.total_km, o.axes_km, {}, 2.0, Inner((0.1,), (0.2,)))
    assert Outer.from_dict(json.loads(json.dumps(checked.to_dict()))) == checked
    assert checked.to_dict()["check"] == {"east": [0.1], "north": [0.2]}


def test_cases_name_their_figures():
    c = Cases(3.0, 4.0)
    assert [c.case(n) for n in Cases.NAMES] == [3.0, 4.0]
    with pytest.raises(KeyError):
        c.case("open-loop")


@dataclass(frozen=True)
class Row(Document):
    label: str
    extra: float | None = field(default=None, kw_only=True)
    value: float | None


@dataclass(frozen=True)
class Table(Document):
    rows: tuple[Row, ...]
    grid: tuple[tuple[float, ...], ...]
    by_name: dict[str, Inner]


def test_typed_tuples_and_dicts_hold_documents_and_nulls_stay_when_required():
    """``tuple[X, ...]`` and ``dict[str, X]`` load each item as ``X``; a field without a
    default is written as null, a keyword-only optional one keeps its place in the
    document's order."""
    t = Table((Row("a", value=None), Row("b", extra=2.0, value=1.5)), ((1.0, 2.0), (3.0,)),
              {"x": Inner((1.0,), ())})
    doc = t.to_dict()
    assert json.dumps(doc) == json.dumps({
        "rows": [{"label": "a", "value": None}, {"label": "b", "extra": 2.0, "value": 1.5}],
        "grid": [[1.0, 2.0], [3.0]], "by_name": {"x": {"east": [1.0], "north": []}}})
    back = Table.from_dict(json.loads(json.dumps(doc)))
    assert back == t and type(back.rows[1]) is Row and type(back.grid[0]) is tuple
    assert type(back.by_name["x"]) is Inner


#: the golden report's data file of each step that has a typed result
GOLDEN_FILES = {"covariance": "analyze.json"}


def test_every_typed_step_reloads_from_the_cache_as_its_typed_result(tmp_path):
    """The report's step cache writes each typed step's document (to_dict) and gives the
    typed result back (from_dict) on reload, with the same document, for every step of
    ``STEP_RESULTS`` (the golden report's documents); a step without a typed result
    reloads its plain document."""
    from conftest import ROOT

    from mcstudy.studies.cache import StepCache
    from mcstudy.studies.pipeline import STEP_RESULTS, StepData, run_step
    cache = StepCache(tmp_path, "key")
    for step, cls in STEP_RESULTS.items():
        path = ROOT / "tests" / "golden" / "data" / GOLDEN_FILES.get(step, f"{step}.json")
        figures = cls.from_dict(json.loads(path.read_text()))
        computed = run_step(step, lambda f=figures: StepData(f), cache)
        loaded = run_step(step, lambda: pytest.fail("computed again"), cache)
        assert computed.meta["source"] == "computed" and loaded.meta["source"] == "cache"
        assert isinstance(loaded.result, cls) and loaded.result == figures, step
        assert loaded.doc == computed.doc == figures.to_dict()
    assert set(STEP_RESULTS) == {"covariance", "flight", "observability", "sweep",
                                 "closedloop"}
    assert "robustness" not in STEP_RESULTS
    other = run_step("robustness", lambda: StepData({"a": 1}), cache)
    assert run_step("robustness", lambda: None, cache).result == other.result == {"a": 1}
