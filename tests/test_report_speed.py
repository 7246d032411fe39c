"""The cold report's speed-ups (issue 17) change no byte of it.

``mcstudy report --jobs 2`` draws the figures of each finished step on forked, niced
processes while the later steps compute (:class:`mcstudy.report.figures.EarlyFigures`,
the study's ``on_step``). These tests make no statistical claim: they compare bytes.
"""

import os
from pathlib import Path

import pytest

from mcstudy.io.scenario import load_scenario
from mcstudy.report import figures
from mcstudy.studies import pipeline

GOLDEN_TOML = Path(__file__).resolve().parent / "data" / "golden.toml"


def _forks_two():
    return len(os.sched_getaffinity(0)) >= 2 and figures._pool_workers(2, 2) == 2


@pytest.fixture(scope="module")
def early_report(tiny_report):
    """The golden scenario's report with ``--jobs 2`` (figures drawn beside the study), by
    the console script (:func:`conftest.tiny_report`)."""
    proc, _, out = tiny_report
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def test_early_report_is_the_serial_report(early_report, tiny_report, golden_serial_report,
                                           monkeypatch):
    """Every CSV, JSON, figure and the page of the ``jobs=2`` report are those of the
    ``jobs=1`` report (drawn serially at the end), byte for byte once tests/test_golden.py
    masks timing, dates, versions and paths (and the provenance's worker count); all
    figures are there, in report order."""
    import test_golden
    from test_golden import snapshot
    monkeypatch.setattr(test_golden, "MASKED_ITEMS", test_golden.MASKED_ITEMS | {
        "worker processes"})
    if not _forks_two():
        pytest.skip("needs 2 cores and the fork start method")
    serial = golden_serial_report[0]     # jobs=1, the report test_golden checks
    a, b = snapshot(early_report, {}, tiny_report[1]), snapshot(serial, {})
    assert sorted(a) == sorted(b)
    for rel in b:
        assert a[rel] == b[rel], rel
    assert len(list((early_report / "figures").glob("*.png"))) >= 10


def test_on_step_sees_each_step_once_in_order(early_report):
    """``study(on_step=...)`` is called after every step with the steps so far."""
    seen = []
    st = pipeline.study(load_scenario(GOLDEN_TOML), cache_dir=early_report / ".cache",
                        on_step=lambda steps: seen.append(list(steps)))
    order = list(st.steps)
    assert seen == [order[:i + 1] for i in range(len(order))]


def test_specs_wait_for_their_steps(early_report):
    """A spec is offered only once the steps it reads have finished; with all steps,
    every spec (one consistency spec per estimator)."""
    st = pipeline.study(load_scenario(GOLDEN_TOML), cache_dir=early_report / ".cache")
    steps = st.steps
    assert [s for s, _ in figures.figure_specs({"covariance": steps["covariance"]})] == [
        "program", "sigma_over_prior"]
    full = [s for s, _ in figures.figure_specs(steps)]
    assert [s for s in full if s.startswith("consistency_")] == [
        f"consistency_{e}" for e in steps["montecarlo"].doc["estimators"]]
    for spec in full:
        assert set(figures.SPEC_STEPS[figures._base(spec)]) <= set(steps), spec


def test_early_figures_start_nothing_with_one_job(early_report, tmp_path):
    """``jobs=1`` draws serially at the end, as before: no process is started."""
    from mcstudy.report.cache import ReportCache
    st = pipeline.study(load_scenario(GOLDEN_TOML), cache_dir=early_report / ".cache")
    with figures.EarlyFigures(ReportCache(tmp_path / "report", st.cache_key), 1) as early:
        early(st.steps)
        assert early.pools == [] and early.futures == {}


def _seedwise_error(grid, p_grid, p_final, n_steps):
    """The error the seed-by-seed health checks raise (None when all pass)."""
    from mcstudy.estimation.kalman import NumericalHealthError, _min_eigenvalue
    try:
        for s in range(p_final.shape[0]):
            _min_eigenvalue(grid, p_grid[s], p_final[s], n_steps)
    except NumericalHealthError as e:
        return str(e)
    return None


def test_batched_health_check_raises_as_the_seedwise_checks():
    """The closed-loop filter's batched check passes and fails exactly where each seed's
    own :func:`mcstudy.estimation.kalman._min_eigenvalue` does, with its message."""
    import numpy as np

    from mcstudy.estimation.kalman import NumericalHealthError
    from mcstudy.estimation.loopfilter import _health_check
    rng = np.random.default_rng(7)
    S, G, n, n_steps = 5, 4, 6, 100
    a = rng.standard_normal((S, G + 1, n, n))
    mats = a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(n)
    grid = np.array([10, 20, 40, 80])
    cases = {"healthy": mats.copy()}
    cases["non-finite"] = mats.copy()
    cases["non-finite"][3, 2, 1, 4] = np.nan
    cases["indefinite"] = mats.copy()
    cases["indefinite"][1, G] -= 50.0 * np.eye(n)
    cases["two seeds"] = mats.copy()
    cases["two seeds"][4, 0, 0, 0] = np.inf
    cases["two seeds"][2, 3] = -np.eye(n)
    for name, m in cases.items():
        p_grid, p_final = m[:, :G], m[:, G]
        want = _seedwise_error(grid, p_grid, p_final, n_steps)
        assert (want is None) == (name == "healthy"), name
        if want is None:
            _health_check(grid, p_grid, p_final, n_steps)
        else:
            with pytest.raises(NumericalHealthError) as err:
                _health_check(grid, p_grid, p_final, n_steps)
            assert str(err.value) == want, name


def test_robustness_limits_step_is_read_back_from_the_cache(tmp_path):
    """``robustness_detail = "limits"`` leaves three frames empty; the step cache reads
    them back (a warm report does not recompute the step), with the columns ``"full"``
    fills."""
    from test_report_detection import SMALL, load_scenario_text

    from mcstudy.studies.cache import StepCache
    from mcstudy.studies.robustness import EMPTY_COLUMNS, robustness_study
    sc = load_scenario_text(SMALL)
    doc, frames = robustness_study(sc, confirm_seeds=0, sources=[
        "accel_bias_instability_mgal"], detail="limits")
    cache = StepCache(tmp_path / "report", "key")
    cache.save("robustness", doc, frames, {"wall_time_s": 1.0})
    loaded = cache.load("robustness")
    assert loaded is not None and loaded[0] == doc
    for name, cols in EMPTY_COLUMNS.items():
        assert list(loaded[1][name].columns) == cols and len(loaded[1][name]) == 0
