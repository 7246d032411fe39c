"""Budgets before work: every command and API call refuses, with exit status 2 (the API:
the same ScenarioError), an oversize value in well under a second, naming the key, the
limit and what fits, and writing nothing; every pool takes its size from one function,
capped at the cores."""

import time
from pathlib import Path

import pytest
from conftest import ROOT, mcstudy_in_process

import mcstudy
from mcstudy.config import budget, limits
from mcstudy.config.scenario import ScenarioError

PAPER = ROOT / "scenarios" / "paper.toml"
PAPER_TEXT = PAPER.read_text()


def scenario_file(tmp_path, old=None, new=None, name="s.toml"):
    text = PAPER_TEXT
    if old is not None:
        assert old in text, old
        text = text.replace(old, new, 1)
    f = tmp_path / name
    f.write_text(text)
    return f


def files(folder):
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*"))


def assert_refused_quickly(tmp_path, argv, *words, limit_s=1.0):
    """``mcstudy ARGV`` in ``tmp_path``: exit 2, one line naming ``words``, nothing on
    stdout, no file written, within ``limit_s``."""
    before = files(tmp_path)
    t0 = time.perf_counter()
    proc = mcstudy_in_process(*argv, cwd=tmp_path)
    took = time.perf_counter() - t0
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in proc.stderr, (w, proc.stderr)
    assert files(tmp_path) == before
    assert took < limit_s, took
    return proc.stderr


#: a flight of 2 h in steps of 1 ms: 7.2 million steps of the flight error model, about
#: 300 GiB (the out-of-memory killer at 24 GB before)
TINY_FLIGHT_STEP = ("duration_h = 1.0\nuncalibrated", "duration_h = 2.0\nstep_s = 0.001\n"
                    "uncalibrated")
#: a snake turning every second: the nonlinear check would run for minutes and fail
FAST_SNAKE = ("heading_period_s = 900.0", "heading_period_s = 1.0")


@pytest.fixture(scope="module", autouse=True)
def warm():
    """The imports the commands make (so that the timings measure the check alone)."""
    import mcstudy.report.figures  # noqa: F401
    import mcstudy.studies.api  # noqa: F401
    import mcstudy.studies.detection  # noqa: F401
    import mcstudy.studies.pipeline  # noqa: F401
    import mcstudy.studies.tolerance  # noqa: F401


@pytest.mark.parametrize("argv, words", [
    (["flight", "S"], ["[flight] step_s", "GiB", "MCSTUDY_MAX_MEMORY_GB",
                       "what fits: [flight] step_s >="]),
    (["run", "S", "--seeds", "2", "--out", "o"], ["[flight] step_s", "GiB"]),
    (["report", "S", "--out", "o"], ["[flight] step_s", "GiB"]),
    (["sweep", "S", "--segments", "1,2", "--out", "o"], ["[flight] step_s", "GiB"]),
    (["design", "S", "--budget", "2", "--seeds", "0", "--out-scenario", "b.toml"],
     ["[flight] step_s", "GiB"]),
])
def test_flight_step_refused_by_every_command_that_flies(tmp_path, argv, words):
    f = scenario_file(tmp_path, *TINY_FLIGHT_STEP)
    assert_refused_quickly(tmp_path, [f if a == "S" else a for a in argv], *words)


@pytest.mark.parametrize("argv, words", [
    (["flight", "S", "--validate", "1"], ["[flight] heading_period_s", "--validate 0",
                                          "heading_period_s >= 2.5 s"]),
    (["report", "S", "--out", "o"], ["[flight] heading_period_s",
                                     "[report] flight_validate_draws = 0"]),
])
def test_fast_snake_refused_before_the_nonlinear_check(tmp_path, argv, words):
    f = scenario_file(tmp_path, *FAST_SNAKE)
    assert_refused_quickly(tmp_path, [f if a == "S" else a for a in argv], *words)


def test_fast_snake_without_the_check_is_fine(tmp_path):
    f = scenario_file(tmp_path, *FAST_SNAKE)
    sc = mcstudy.load_scenario(f)
    budget.validation(sc, 0)             # nothing to check: no refusal
    assert budget.flight(sc).memory < 1e9


@pytest.mark.parametrize("argv, words", [
    (["simulate", PAPER, "--seed", "0", "--rate-hz", "1000000", "--out", "r.csv"],
     ["--rate-hz", "GiB", "what fits: --rate-hz <="]),
    (["detection", PAPER, "--records", "100000000", "--jobs", "999"],
     ["--records", "MCSTUDY_MAX_HOURS", "what fits: --records <="]),
    (["detection", PAPER, "--rate-hz", "1000000"], ["--rate-hz", "GiB"]),
    (["tolerance", PAPER, "--confirm-seeds", "100000000"],
     ["--confirm-seeds", "MCSTUDY_MAX_MEMORY_GB"]),
    (["run", PAPER, "--seeds", "100000000", "--out", "o"], ["[montecarlo] seeds"]),
    (["check", PAPER, "--seeds", "100000000"], ["[montecarlo] seeds"]),
    (["compare-schemes", PAPER, "--seeds", "100000000"], ["--seeds"]),
    (["observability", PAPER, "--seeds", "100000000"], ["--seeds"]),
    (["design", PAPER, "--budget", "10000", "--polish", "10000", "--seeds", "0",
      "--out-scenario", "b.toml"], ["--budget + --polish", "MCSTUDY_MAX_HOURS"]),
])
def test_each_command_refuses_an_oversize_flag(tmp_path, argv, words):
    assert_refused_quickly(tmp_path, argv, *words)


def test_estimate_refuses_a_huge_record_before_reading_it(tmp_path):
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:                 # sparse: 2 GiB that take no disk
        f.truncate(2 * 2**30)
    assert_refused_quickly(tmp_path, ["estimate", PAPER, big], "big.csv (its size)", "GiB",
                    "MCSTUDY_MAX_MEMORY_GB", "bytes")


@pytest.mark.parametrize("key, value", [
    ("detection_records = 10", "detection_records = 1000000"),
    ("robustness_seeds = 20", "robustness_seeds = 100000000"),
])
def test_report_section_sizes_refused(tmp_path, key, value):
    f = scenario_file(tmp_path, key, value)
    assert_refused_quickly(tmp_path, ["report", f, "--out", "o"], f"[report] {value.split()[0]}")


def test_api_calls_refuse_with_the_same_error(tmp_path, monkeypatch):
    from mcstudy.studies.detection import detection_power
    from mcstudy.studies.records import simulate_record
    from mcstudy.studies.tolerance import tolerance
    sc = mcstudy.load_scenario(PAPER)
    fl = mcstudy.load_scenario(scenario_file(tmp_path, *TINY_FLIGHT_STEP))
    snake = mcstudy.load_scenario(scenario_file(tmp_path, *FAST_SNAKE, name="f.toml"))
    calls = [
        (lambda: mcstudy.run_montecarlo(sc, seeds=10**8), r"seeds: .*seed-steps"),
        (lambda: mcstudy.flight(fl, validate=0), r"\[flight\] step_s: mcstudy.flight\(\)"),
        (lambda: mcstudy.flight(snake, validate=1), r"\[flight\] heading_period_s"),
        (lambda: mcstudy.run_montecarlo(fl, seeds=2), r"\[flight\] step_s"),
        (lambda: mcstudy.compare_schemes(sc, seeds=10**8), r"seeds"),
        (lambda: mcstudy.observability(sc, seeds=10**8), r"seeds"),
        (lambda: mcstudy.study(fl), r"\[flight\] step_s: mcstudy.study\(\)"),
        (lambda: mcstudy.design(sc, budget=10**6, polish=0, seeds=0), r"budget \+ polish"),
        (lambda: simulate_record(sc, 0, rate_hz=1e6), r"rate_hz: .*GiB"),
        (lambda: detection_power(sc, records=10**8), r"records: .*MCSTUDY_MAX_HOURS"),
        (lambda: tolerance(sc, confirm_seeds=10**8), r"confirm_seeds"),
    ]
    for call, match in calls:
        t0 = time.perf_counter()
        with pytest.raises(ScenarioError, match=match) as info:
            call()
        assert isinstance(info.value, budget.BudgetError)
        assert time.perf_counter() - t0 < 1.0


def test_environment_raises_the_time_budget(monkeypatch):
    sc = mcstudy.load_scenario(PAPER)
    parts = budget.records(sc, 10**5, None, 11)
    with pytest.raises(budget.BudgetError, match="MCSTUDY_MAX_HOURS"):
        limits.check_budget(sc, parts=parts)
    monkeypatch.setenv("MCSTUDY_MAX_HOURS", "1e9")
    est = limits.check_budget(sc, parts=parts)
    assert est.steps == 10800
    monkeypatch.setenv("MCSTUDY_MAX_HOURS", "-1")
    with pytest.raises(ScenarioError, match="MCSTUDY_MAX_HOURS"):
        limits.check_budget(sc)


def test_what_fits_does_fit(monkeypatch):
    """The value the message proposes passes the same check."""
    import re
    sc = mcstudy.load_scenario(PAPER)
    with pytest.raises(budget.BudgetError) as info:
        limits.check_budget(sc, parts=budget.records(sc, 10**5, None, 11))
    fit = int(re.search(r"--records <= (\d+)", str(info.value)).group(1))
    limits.check_budget(sc, parts=budget.records(sc, fit, None, 11))


def test_one_function_sizes_every_pool(monkeypatch):
    monkeypatch.setattr(limits, "cores", lambda: 2)
    assert budget.workers(999) == 2
    assert budget.workers(16, tasks=40) == 2
    assert budget.workers(16, tasks=1) == 1
    assert limits.capped_jobs(999, seeds=10**6, chunk_size=20) == 2
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(budget.BudgetError, match="jobs"):
            budget.workers(bad)


@pytest.mark.parametrize("site, call", [
    ("mcstudy.studies.detection", "detection"),
    ("mcstudy.studies.sweep", "sweep"),
    ("mcstudy.studies.design", "design"),
])
def test_joblib_pools_get_the_capped_count(monkeypatch, site, call):
    """``--jobs 999`` reaches joblib as the cores (here 2), for every pool of the studies
    (the Parallel object is replaced by one that records its n_jobs and runs nothing)."""
    import importlib
    module = importlib.import_module(site)
    monkeypatch.setattr(limits, "cores", lambda: 2)
    seen = []

    class Recorder:
        def __init__(self, n_jobs=None, **kw):
            seen.append(n_jobs)

        def __call__(self, tasks):
            raise _Stop

    monkeypatch.setattr(module, "Parallel", Recorder, raising=False)
    if call == "detection":
        import joblib
        monkeypatch.setattr(joblib, "Parallel", Recorder)
        sc = mcstudy.load_scenario(PAPER)
        with pytest.raises(_Stop):
            module.detection_power(sc, sources=["base_sway_arcsec"],
                                   levels={"base_sway_arcsec": [1.0, 2.0, 3.0]}, jobs=999,
                                   records=1)
    elif call == "sweep":
        from mcstudy.studies.sweep import sweep_grid
        axes, points = sweep_grid(str(PAPER), None, [1, 2, 3])
        with pytest.raises(_Stop):
            module.run_sweep(axes, points, jobs=999)
    else:
        sc = mcstudy.load_scenario(PAPER)
        c = mcstudy.studies.api.design_constraints(sc)
        with pytest.raises(_Stop):
            module.search(sc, c, budget=3, polish=0, jobs=999)
    assert seen == [2]


class _Stop(Exception):
    pass


def test_figure_and_thread_pools_are_capped(monkeypatch):
    from mcstudy.report import figures
    from mcstudy.studies import montecarlo
    monkeypatch.setattr(limits, "cores", lambda: 2)
    assert figures._pool_workers(999, 40) in (0, 2)
    assert montecarlo._workers(999, 40) == 2


def test_early_figure_pools_never_exceed_the_cap(monkeypatch):
    """However many steps finish while earlier figures are drawn, the early pools hold
    at most the capped number of processes together."""
    from concurrent.futures import Future

    from mcstudy.report import figures
    monkeypatch.setattr(limits, "cores", lambda: 2)
    started = []

    class Pool:
        def shutdown(self, **kw):
            pass

    def start(steps, todo, n, niceness=0):
        started.append(n)
        return Pool(), {s: Future() for s in todo}     # never done: the slots stay taken

    monkeypatch.setattr(figures, "_start_pool", start)
    monkeypatch.setattr(figures, "_pool_workers", lambda jobs, n: 2)

    class Cache:
        def load_figures(self, spec):
            return None
    specs = iter(range(100))
    monkeypatch.setattr(figures, "figure_specs",
                        lambda steps: [(next(specs), None), (next(specs), None)])
    early = figures.EarlyFigures(Cache(), 16)
    for _ in range(6):
        early({})
    assert sum(started) <= 2, started


def test_out_of_memory_message_names_a_budget_only_when_one_was_checked(monkeypatch):
    from mcstudy.cli import errors
    assert "MCSTUDY_MAX_MEMORY_GB" not in errors.out_of_memory([])
    sc = mcstudy.load_scenario(PAPER)
    est = budget.check(sc, [budget.program(sc)])
    text = errors.out_of_memory([est])
    assert "MCSTUDY_MAX_MEMORY_GB" in text and "[sensors] step_s" in text

    def boom(args):
        raise MemoryError
    code = errors.guarded(boom, None)
    assert code == 1
    assert budget.CHECKED == []          # forgotten at the start of each command


def test_estimates_stay_below_their_limits_for_the_shipped_scenarios():
    """Every scenario shipped in scenarios/ fits the default budgets (the coefficients
    are upper bounds, not so pessimistic that an ordinary study is refused)."""
    from mcstudy.studies.settings import check_report_budget, report_settings
    for f in sorted((ROOT / "scenarios").glob("*.toml")):
        sc = mcstudy.load_scenario(f)
        b = check_report_budget(sc, report_settings(sc), jobs=2)
        assert b.steps > 0


@pytest.mark.parametrize("jobs", [0, -1, 1.5, True])
def test_api_jobs_that_are_not_a_positive_whole_number_refused(jobs):
    sc = mcstudy.load_scenario(PAPER)
    for call in (lambda: mcstudy.run_montecarlo(sc, seeds=2, jobs=jobs),
                 lambda: mcstudy.compare_schemes(sc, seeds=2, jobs=jobs),
                 lambda: mcstudy.observability(sc, seeds=2, jobs=jobs)):
        with pytest.raises(ScenarioError, match="jobs: expected a whole number"):
            call()
