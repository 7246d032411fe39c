"""The estimator registry (mcstudy.config.estimators, mcstudy.estimation.registry): the
names at the edges derive from it, the engine looks estimators up in it, and a
throwaway estimator added to it reaches validation, a run, the command line and the
documents (the worked example of docs/developer/add-estimator.md)."""

import dataclasses
import json
import re
import sys
import types

import numpy as np
import pytest
from conftest import SHORT_PROGRAM_TOML, mcstudy_in_process

import mcstudy
from mcstudy.config import estimators as declared
from mcstudy.config.scenario import ScenarioError
from mcstudy.estimation import linear_estimator
from mcstudy.estimation.registry import RUNNERS_PACKAGE, Batch, Runner, runner

SMALL = ('schema_version = 1\nname = "registry"\n' + SHORT_PROGRAM_TOML
         + "[montecarlo]\nseeds = 4\nchunk_size = 2\n")
GYRO = '[truth]\ngyro_drift_instability_deg_per_h = 0.01\n[filter]\nconsider = ["{key}"]\n'


def _file(tmp_path, text, name="s.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


# --- the registry and its lookups -------------------------------------------------------

def test_names_derive_from_the_registry():
    from mcstudy import config
    from mcstudy.cli.records import RECORD_ESTIMATORS as RECORD_CHOICES
    from mcstudy.config import budget, scenario
    from mcstudy.studies.records import RECORD_ESTIMATORS
    assert declared.ESTIMATORS == ("linear", "iterated")
    assert scenario.ESTIMATORS == config.ESTIMATORS == declared.ESTIMATORS
    assert declared.BY_NAME == {e.name: e for e in declared.REGISTRY}
    assert scenario.MonteCarloConfig().estimators == declared.ESTIMATORS
    assert RECORD_CHOICES == tuple(RECORD_ESTIMATORS)
    assert set(RECORD_ESTIMATORS) <= set(declared.ESTIMATORS)
    assert not hasattr(budget, "SECONDS_PER_SEED_STEP")      # (the registry's, only)


@pytest.mark.parametrize("name", declared.ESTIMATORS)
def test_every_estimator_has_a_runner_in_the_estimation_layer(name):
    e = declared.estimator(name)
    assert e.runner.startswith(RUNNERS_PACKAGE + ".")
    r = runner(name)
    assert isinstance(r, Runner) and r.__name__ == e.runner
    assert e.model in ("nonlinear", "linear") and e.covariance in ("shared", "per-seed")
    assert set(e.handles) <= set(declared.KIND_WORDS) and e.seconds_per_seed_step > 0


def test_unknown_names_and_foreign_runners_are_refused():
    with pytest.raises(KeyError):
        declared.estimator("bogus")
    with pytest.raises(KeyError):
        runner("bogus")
    foreign = dataclasses.replace(declared.BY_NAME["linear"], runner="os.path")
    by_name = {**declared.BY_NAME, "linear": foreign}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(declared, "BY_NAME", by_name)
        with pytest.raises(ValueError, match="not a module of mcstudy.estimation"):
            runner("linear")


def test_expected_estimators_are_those_exact_for_the_truth():
    from mcstudy.config.scenario import MonteCarloConfig
    both = ("linear", "iterated")
    assert MonteCarloConfig(estimators=both).expected() == ("iterated",)
    assert MonteCarloConfig(estimators=both, truth="linear").expected() == ("linear",)
    assert MonteCarloConfig(estimators=("linear",)).expected() == ()
    assert declared.matching(both, "nonlinear") == ("iterated",)


def test_lanes_group_chunks_for_the_iterated_estimator_only():
    from mcstudy.config.scenario import MonteCarloConfig
    from mcstudy.studies.montecarlo import _chunk_groups
    todo = [np.arange(i, i + 1) for i in range(8)]
    sizes = {est: len(_chunk_groups(todo, MonteCarloConfig(estimators=est), "local", 1)[0])
             for est in (("linear",), ("iterated",), ("linear", "iterated"))}
    assert sizes == {("linear",): 1, ("iterated",): 2, ("linear", "iterated"): 2}


def test_the_budget_counts_each_estimators_cost(tmp_path):
    from mcstudy.config import budget
    sc = mcstudy.load_scenario(_file(tmp_path, SMALL))
    t = {est: budget.montecarlo(sc, 100, estimators=est)[1].seconds
         for est in (("linear",), ("iterated",), ("linear", "iterated"))}
    steps = t[("linear",)] / 1.5e-6
    assert t[("iterated",)] == pytest.approx(steps * 11e-6, rel=1e-12)
    assert t[("linear", "iterated")] == pytest.approx(steps * 12.5e-6, rel=1e-12)


# --- unknown names refused at the edges, with the words of before -----------------------

def test_unknown_names_refused_at_the_edges_with_the_same_words(tmp_path):
    from mcstudy.studies import api
    from mcstudy.studies.records import estimate_record
    bad = _file(tmp_path, SMALL.replace("seeds = 4", 'seeds = 4\nestimators = ["bogus"]'))
    with pytest.raises(ScenarioError) as e:
        mcstudy.load_scenario(bad)
    assert str(e.value) == (f"{bad}: [montecarlo] estimators: unknown name 'bogus'; "
                            "choose from ['linear', 'iterated']")
    sc = mcstudy.load_scenario(_file(tmp_path, SMALL))
    for kw, words in (
            ({"estimators": "bogus"},
             "estimators: expected one of 'linear', 'iterated', got 'bogus'"),
            ({"estimators": []},
             "estimators: expected at least one name from 'linear', 'iterated'"),
            ({"expect_consistent": ["x"]},
             "expect_consistent: expected one of 'linear', 'iterated', got 'x'")):
        with pytest.raises(ScenarioError) as e:
            api.montecarlo_config(sc, **kw)
        assert str(e.value) == words
    with pytest.raises(ValueError, match=r"^unknown estimator 'bogus'$"):
        estimate_record(sc, None, "bogus")
    good = _file(tmp_path, SMALL, "good.toml")
    out = mcstudy_in_process("run", good, "--estimator", "bogus", "--json")
    assert out.returncode == 2
    assert ("argument --estimator: invalid choice: 'bogus' (choose from 'linear', "
            "'iterated')") in out.stderr
    out = mcstudy_in_process("estimate", good, tmp_path / "r.csv", "--estimator", "bogus")
    assert out.returncode == 2
    assert ("argument --estimator: invalid choice: 'bogus' (choose from 'iterated', "
            "'linear')") in out.stderr


def test_gyro_source_refused_for_the_iterated_estimator_with_the_same_words(tmp_path):
    from mcstudy.studies import api
    key = "gyro_drift_instability_deg_per_h"
    f = _file(tmp_path, SMALL + GYRO.format(key=key))
    sc = mcstudy.load_scenario(f)
    assert api.montecarlo_config(sc, estimators="linear").estimators == ("linear",)
    with pytest.raises(ScenarioError) as e:
        api.montecarlo_config(sc, estimators=["linear", "iterated"])
    assert str(e.value) == (
        f"{f}: [filter] consider: '{key}': the iterated estimator considers or estimates "
        "accelerometer-like and base sources only, not gyro ones; run the linear estimator "
        "([montecarlo] estimators = [\"linear\"])")


# --- a throwaway estimator: its module and one registration line ----------------------

TWIN = declared.Estimator("twin", "the linear filter again", "linear", (), False, "shared",
                          2e-6, False, "mcstudy.estimation.twin_estimator")


def _twin_module():
    """The throwaway estimator's module: the linear filter's functions under its name
    (so its numbers are the linear estimator's, bit for bit)."""
    m = types.ModuleType(TWIN.runner)
    m.prepare = linear_estimator.prepare
    m.run = lambda batch, z, u: linear_estimator.run(batch, z, u)
    m.run_augmented = linear_estimator.run_augmented
    return m


@pytest.fixture
def twin(monkeypatch):
    """The registry with :data:`TWIN` at the end and its tables re-derived (and copied
    into the modules that import the names list), its module importable."""
    from mcstudy.config import scenario
    from mcstudy.io import scenario as loader
    from mcstudy.studies import montecarlo
    monkeypatch.setattr(declared, "REGISTRY", declared.REGISTRY + (TWIN,))
    for name, table in declared.derived_tables().items():
        monkeypatch.setattr(declared, name, table)
    for module in (scenario, loader):
        monkeypatch.setattr(module, "ESTIMATORS", declared.ESTIMATORS)
    monkeypatch.setitem(sys.modules, TWIN.runner, _twin_module())
    monkeypatch.setattr(montecarlo, "_SETUPS", {})      # (twin's setup ends with the test)
    return TWIN


def test_a_registered_estimator_reaches_a_run_and_the_documents(twin, tmp_path):
    from mcstudy.config import budget
    f = _file(tmp_path, SMALL.replace("seeds = 4", 'seeds = 4\nestimators = ["linear", '
                                                    '"twin"]'))
    sc = mcstudy.load_scenario(f)                       # the loader accepts the name
    assert sc.montecarlo.estimators == ("linear", "twin")
    assert isinstance(runner("twin"), Runner)
    mc = mcstudy.run_montecarlo(sc, flight=False)
    doc = mc.to_dict()
    assert list(doc["estimators"]) == ["linear", "twin"]
    a, b = mc.result.estimators["linear"], mc.result.estimators["twin"]
    for fld in dataclasses.fields(a):
        if fld.name != "name":
            np.testing.assert_array_equal(getattr(a, fld.name), getattr(b, fld.name),
                                          err_msg=fld.name)
    assert doc["estimators"]["twin"] == doc["estimators"]["linear"]
    assert set(mc.to_frame()["estimator"]) == {"linear", "twin"}
    t = budget.montecarlo(sc, 100, estimators=("twin",))[1].seconds
    assert t == pytest.approx(budget.montecarlo(sc, 100, estimators=("linear",))[1].seconds
                              * 2e-6 / 1.5e-6, rel=1e-12)
    # the command line: the name is a choice, and the run's folder has its rows
    out = tmp_path / "out"
    cli = mcstudy_in_process("run", f, "--estimator", "twin", "--truth", "linear", "--json",
                             "--quiet", "--out", out)
    assert cli.returncode == 0, cli.stderr
    cdoc = json.loads(cli.stdout)
    assert list(cdoc["estimators"]) == ["twin"]
    assert cdoc["estimators"]["twin"]["expected_consistent"]     # exact for the linear truth
    assert {line.split(",")[0] for line in (out / "seeds.csv").read_text().splitlines()[1:]
            } == {"twin"}


def test_a_registered_estimator_is_refused_what_it_cannot_run(twin, tmp_path):
    from mcstudy.studies import api
    key = "accel_bias_instability_mgal"
    f = _file(tmp_path, SMALL + GYRO.format(key=key).replace("gyro_drift_instability_deg"
                                                             "_per_h = 0.01", f"{key} = 5.0"))
    sc = mcstudy.load_scenario(f)
    with pytest.raises(ScenarioError) as e:
        api.montecarlo_config(sc, estimators="twin")
    assert str(e.value) == (
        f"{f}: [filter] consider: '{key}': the twin estimator neither considers nor "
        "estimates sources; run the linear estimator ([montecarlo] estimators = "
        "[\"linear\"])")
    closed = mcstudy.load_scenario(_file(tmp_path, SMALL + '[calibration]\nscheme = '
                                         '"closed-loop"\n', "closed.toml"))
    with pytest.raises(ScenarioError, match=r"\[calibration\] scheme: the twin estimator "
                                            "runs the open-loop scheme only"):
        api.montecarlo_config(closed, estimators="twin")
    assert api.montecarlo_config(closed, estimators="linear").estimators == ("linear",)


def test_the_engine_hands_runners_the_batch(twin, monkeypatch, tmp_path):
    """run_chunk calls each runner's run with the Batch of the setup and the record."""
    from mcstudy.studies.montecarlo import run_chunk
    seen = []
    m = sys.modules[TWIN.runner]

    def run(batch, z, u):
        seen.append(batch)
        return linear_estimator.run(batch, z, u)
    monkeypatch.setattr(m, "run", run)
    sc = mcstudy.load_scenario(_file(tmp_path, SMALL))
    cfg = dataclasses.replace(sc.montecarlo, estimators=("twin",), max_iterations=3)
    r = run_chunk(sc, cfg, np.arange(2))
    assert list(r.per_estimator) == ["twin"] and len(seen) == 1
    b = seen[0]
    assert isinstance(b, Batch) and b.max_iterations == 3 and b.prepared is not None
    assert b.prepared.cov.shape[-1] == 23


def test_the_manual_names_every_registered_estimator():
    from conftest import ROOT
    docs = ROOT / "docs"
    theory = (docs / "theory" / "estimators.md").read_text(encoding="utf-8")
    rows = {"scenario.md": "| `[montecarlo]` | `estimators` |", "cli.md": "| `--estimator "}
    lines = {f: next(line for line in (docs / f).read_text(encoding="utf-8").splitlines()
                     if line.startswith(start)) for f, start in rows.items()}
    for name in declared.ESTIMATORS:
        assert re.search(rf"^## `{re.escape(name)}`", theory, re.MULTILINE), name
        for f, line in lines.items():
            assert f"`{name}`" in line, (f, name)
