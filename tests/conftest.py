"""Shared fixtures: the paper scenario and a short, fast program for cross-checks."""

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg  # noqa: F401  (loads scipy's BLAS, so that the limit below covers it)
from threadpoolctl import threadpool_limits

from mcstudy import units
from mcstudy.config.scenario import Program, Segment, Sensors, Site
from mcstudy.io.scenario import _roundoff, load_scenario

# One BLAS thread in each test process: the suite runs on pytest-xdist workers, and BLAS
# threads on the small matrices here only contend with them; results do not depend on it.
# Set through threadpoolctl, not the environment: the tests leave the machine's BLAS
# settings (OPENBLAS_* and the like) as they are, and the console script sets its own.
threadpool_limits(limits=1, user_api="blas")

ROOT = Path(__file__).resolve().parents[1]

#: a 12-minute program (x, z, y at 900 deg/h) at 50 deg latitude, the TOML text the
#: small scenarios of the tests share (see :func:`small_scenario_text`)
SHORT_PROGRAM_TOML = """\
[site]
latitude_deg = 50.0
[[program]]
axis = "x"
rate_deg_per_h = 900.0
duration_s = 180
[[program]]
axis = "z"
rate_deg_per_h = 900.0
duration_s = 360
[[program]]
axis = "y"
rate_deg_per_h = 900.0
duration_s = 180
"""


def small_scenario_text(name, rest, head=""):
    """A small scenario's TOML text: ``name`` (and top-level ``head`` lines), the short
    program, then ``rest`` (its ``[montecarlo]`` and other sections)."""
    return f"\nschema_version = 1\nname = \"{name}\"\n{head}" + SHORT_PROGRAM_TOML + rest


def fast_scenario_text(name, description, segments, rest=""):
    """A fast scenario's TOML text: the test site (50 deg), 1 s steps, ``segments``
    (``(axis, rate_deg_per_h, duration_s)`` each) and then ``rest``."""
    program = "".join(f'\n[[program]]\naxis = "{axis}"\nrate_deg_per_h = {rate:.1f}\n'
                      f"duration_s = {duration:.1f}\n" for axis, rate, duration in segments)
    head = (f'schema_version = 1\nname = "{name}"\ndescription = "{description}"\n\n'
            "[site]\nlatitude_deg = 50.0\n\n[sensors]\nstep_s = 1.0\n")
    return head + program + (f"\n{rest}" if rest else "")


#: the scenario of the report tests (tests/test_report.py, tests/test_cli.py): the golden
#: one (tests/data/golden.toml: three 200 s segments at 900 deg/h, 6 seeds, a
#: quarter-hour flight, a 2 x 2 sweep), so that the console script's report of it
#: (:func:`tiny_report`, ``--jobs 2``) is also the early-figures report that
#: tests/test_report_speed.py compares with the serial one of tests/test_golden.py
TINY = (ROOT / "tests" / "data" / "golden.toml").read_text()


@pytest.fixture(scope="session")
def tiny_report(tmp_path_factory):
    """One cold report of :data:`TINY` through the console script (``python -m mcstudy
    report --jobs 2``, a subprocess: figures drawn on forked processes beside the study),
    shared by the report tests of tests/test_report.py, tests/test_cli.py and
    tests/test_report_speed.py (one xdist group: :func:`pytest_collection_modifyitems`):
    (process, scenario file, output folder). The tests read it; none writes into it."""
    import subprocess
    import sys
    parent = tmp_path_factory.mktemp("report")
    scenario = parent / "tiny.toml"
    scenario.write_text(TINY)
    out = parent / "out"
    proc = subprocess.run([sys.executable, "-m", "mcstudy", "report", str(scenario), "--out",
                           str(out), "--jobs", "2"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    return proc, scenario, out


@pytest.fixture(scope="session")
def golden_serial_report(tmp_path_factory):
    """The report of tests/data/golden.toml built with ``jobs=1`` (figures drawn
    serially at the end) by tests/test_golden.py's ``run_report``: (output folder, the
    study's frames). Shared by test_golden (against the stored copies) and
    test_report_speed (the ``jobs=2`` report against it), one xdist group."""
    import test_golden
    return test_golden.run_report(tmp_path_factory.mktemp("golden") / "out")


def perturbed(section, key, value):
    """``value`` as the scenario loader returns a number read from ``[section] key``:
    unchanged, or moved by a few ulps in ``make test-portable`` (MCSTUDY_PERTURB_ULPS), so
    that the scenarios the tests build in Python are perturbed like the files."""
    return _roundoff(section, key, value)


@pytest.fixture(scope="session")
def paper():
    """The paper scenario as loaded from scenarios/paper.toml."""
    return load_scenario(ROOT / "scenarios" / "paper.toml")


@pytest.fixture(scope="session")
def short_program():
    """Three short segments at high rate about x, z and a skew axis (1200 s in all)."""
    w = 900.0 * units.DEG_PER_H

    def segment(i, rate, duration_s):
        sec = f"program #{i}"
        return Segment(tuple(perturbed(sec, "rate_vector_deg_per_h", r) for r in rate),
                       perturbed(sec, "duration_s", duration_s))
    return Program((segment(1, (w, 0.0, 0.0), 300.0), segment(2, (0.0, 0.0, -w), 600.0),
                    segment(3, (0.3 * w, 0.8 * w, 0.1 * w), 300.0)))


@pytest.fixture(scope="session")
def site():
    return Site(perturbed("site", "latitude_deg", np.radians(50.0)),
                perturbed("site", "gravity_m_per_s2", 9.81))


@pytest.fixture(scope="session")
def sensors():
    return Sensors(perturbed("sensors", "step_s", 1.0),
                   perturbed("sensors", "accel_noise_mgal_per_rthz", 10.0) * units.MGAL_PER_RTHZ)


@pytest.fixture(scope="session")
def prior(paper):
    return paper.prior


def mcstudy_in_process(*args, cwd=ROOT):
    """``mcstudy ARGS`` run by :func:`mcstudy.cli.main.main` in this process (the same
    parsing, output and exit status as the console script, without starting an
    interpreter), as a CompletedProcess: returncode, stdout, stderr."""
    import contextlib
    import io
    import subprocess

    from mcstudy.cli.main import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:             # argparse: --help, usage errors
            code = e.code
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


#: session fixtures too costly to compute on both workers, and their xdist group: the
#: modules using one run on one worker (both reports on the same: test_report_speed
#: compares them)
SHARED_FIXTURES = {"tiny_report": "reports", "golden_serial_report": "reports"}
#: modules of many quick tests, scheduled last and in this order (only the order
#: changes): the workers' last work units are short, so that they finish together
QUICK_LAST = ("test_scenario", "test_consistency", "test_errormodel", "test_program",
              "test_rng", "test_verdict_edges", "test_kalman_memo")


#: the heavy tier (``-m heavy``, ``make test-heavy``; CI runs it): tests of more than about
#: 2 s of CPU each on the 2-core machine (``pytest --durations=0``), so that ``make test``
#: stays within 90 s. Every test that uses one of :data:`HEAVY_FIXTURES` is heavy too.
HEAVY = (
    "tests/test_design.py::test_search_respects_constraints_and_beats_the_paper",
    "tests/test_plotting.py::test_multi_panel_figures_draw_into_the_given_figure",
    "tests/test_plotting.py::test_imports_and_figures_leave_backend_rcparams_and_pyplot_alone",
    "tests/test_plotting.py::test_titles_legends_and_panels_do_not_overlap",
    "tests/test_reliability.py::test_dask_cluster_gives_the_local_result",
    "tests/test_reliability.py::test_killed_run_resumes_to_identical_results",
    "tests/test_sweep.py::test_sweep_json_contract",
    "tests/test_sweep.py::test_cached_points_are_reused",
    "tests/test_examples.py::test_example_runs",
    "tests/test_truth.py::test_compiled_kernel_equals_numpy_reference",
    "tests/test_hardening.py::test_3_sigkill_of_the_parent_leaves_no_process",
    "tests/test_hardening.py::test_7_36_hour_program_covariance_at_a_tenth_of_the_noise_works",
    "tests/test_hardening.py::test_1_sweep_out_keeps_the_users_files",
    "tests/test_hardening.py::test_5_design_without_a_scenarios_folder",
    "tests/test_docs.py::test_manual_builds_strict",
    "tests/test_docs.py::test_python_blocks_of_the_manual_run",
    "tests/test_montecarlo.py::test_paper_scenario_iterated_is_consistent_at_the_covariance_sigmas",
    "tests/test_mismatch.py::test_estimating_a_gauss_markov_bias_restores_iterated_consistency",
    "tests/test_flight.py::test_linear_model_agrees_with_nonlinear_navigation_for_small_errors",
    "tests/test_closedloop.py::test_compare_schemes_with_a_shared_open_loop_is_the_same",
    "tests/test_closedloop.py::"
    "test_linear_filter_is_consistent_against_the_linear_closed_loop_truth",
    "tests/test_ownership_commands.py::test_run_fresh_removes_only_its_own_checkpoint",
    "tests/test_validation.py::test_ctrl_c_to_a_command_with_worker_processes_is_one_line",
    "tests/test_golden.py::test_the_contract_catches_a_changed_number",
    "tests/test_kernels.py::test_threads_and_processes_give_the_same_bits",
    "tests/test_sweep.py::test_grid_of_two_axes_and_set",
    "tests/test_sweep.py::test_a_cached_point_that_does_not_prove_itself_is_recomputed",
    "tests/test_gate.py::test_check_fails_when_the_truth_noise_is_10_percent_off",
    "tests/test_consistency.py::test_joint_verdict_family_wise_rate_by_simulation",
    "tests/test_records.py::test_false_alarm_rate_fast",
    "tests/test_kernel_mutants.py::test_every_kernel_mutant_applies_to_the_tree",
    "tests/test_truth.py::test_nonlinear_truth_matches_solve_ivp",
    "tests/test_api.py::test_import_and_use_keep_the_matplotlib_backend",
)
#: fixtures of a whole report or more (a name, or ``module::name`` for a module's own)
HEAVY_FIXTURES = {"tiny_report", "golden_serial_report", "test_report_detection.py::report",
                  "test_api.py::results"}


def _heavy(item):
    """Whether ``item`` belongs to the heavy tier (:data:`HEAVY`, :data:`HEAVY_FIXTURES`)."""
    base = item.nodeid.split("[")[0]
    if base in HEAVY:
        return True
    info = getattr(item, "_fixtureinfo", None)
    for name, defs in (info.name2fixturedefs.items() if info else ()):
        for d in defs:
            module = Path(str(d.baseid).split("::")[0]).name
            if name in HEAVY_FIXTURES or f"{module}::{name}" in HEAVY_FIXTURES:
                return True
    return False


def _mark_heavy(items):
    """Mark the heavy tier; a listed test that its module no longer has is an error."""
    for item in items:
        if _heavy(item):
            item.add_marker(pytest.mark.heavy)
    modules = {item.nodeid.split("::")[0]: getattr(item, "module", None) for item in items}
    stale = [t for t in HEAVY if t.split("::")[0] in modules and not hasattr(
        modules[t.split("::")[0]], t.split("::")[-1])]
    if stale:
        raise pytest.UsageError(f"tests/conftest.py HEAVY lists tests that do not exist: "
                                f"{', '.join(stale)}")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Keep each module with a module-, class- or package-scoped fixture of its own on one
    xdist worker (``--dist loadgroup``: an ``xdist_group`` mark named after the module),
    so that such a fixture is computed once, and the modules that use one of
    :data:`SHARED_FIXTURES` together on one worker (a group named after the fixture);
    every other test is scheduled on its own, which lets the two workers finish
    together (the modules of :data:`QUICK_LAST` at the end). Marks the heavy tier first
    (:func:`_mark_heavy`), before ``-m`` selects."""
    _mark_heavy(items)
    group = {}                      # module name -> its group's name
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        for name, defs in (info.name2fixturedefs.items() if info else ()):
            for d in defs:
                if name in SHARED_FIXTURES:
                    group[item.module.__name__] = SHARED_FIXTURES[name]
                elif d.scope in ("module", "class", "package") and \
                        Path(str(d.baseid).split("::")[0]).name.startswith("test_"):
                    group.setdefault(item.module.__name__, item.module.__name__)
    for item in items:
        name = group.get(getattr(getattr(item, "module", None), "__name__", None))
        if name is not None:
            item.add_marker(pytest.mark.xdist_group(name))

    def last(item):
        name = getattr(getattr(item, "module", None), "__name__", None)
        return QUICK_LAST.index(name) + 1 if name in QUICK_LAST else 0
    items.sort(key=last)                               # (stable: otherwise as collected)
