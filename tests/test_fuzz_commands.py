"""Fuzz of every command with its oracles: hostile values and file-system situations.

hypothesis draws a command of ``mcstudy`` (all of them), its flags with small, extreme and
malformed values, and the situation it meets on disk: the user's files inside the output
target (at its top and in the sub-folders mcstudy writes), beside it, reached through a
symbolic link inside it, the target being the user's file or a link to the user's folder,
and a second copy of the scenario. Each case runs in-process (``main(argv)``) in a fresh
folder. The oracles, for every case:

- every file of the user's (all that existed before, and every link's target) is
  byte-identical after, and still there;
- the child processes alive at any moment never exceed the cores, plus the two
  resource trackers a pool may start (multiprocessing's and loky's), which do no work;
- the peak resident memory of this process and its children grows by at most the
  memory budget in force (``MCSTUDY_MAX_MEMORY_GB``, lowered here);
- the wall time stays under :data:`TIME_LIMIT_S`, with the time budget
  (``MCSTUDY_MAX_HOURS``) lowered to 7.2 s: what the budget lets through ends in time;
- the exit status is 0, 1 (only ``check``: a failed verdict) or 2, with no traceback;
  at 2, nothing on stdout and one line on stderr.

The Python API gets the same treatment (:func:`test_fuzz_api_arguments`): hostile
arguments (the scenario too: a number, None, an empty or missing path, a folder) give a
result or one :class:`mcstudy.config.scenario.ScenarioError`,
``ValueError`` or ``TypeError`` whose text is one line naming the argument, never another
exception.

``make test`` runs a short profile; ``make test-slow`` the long one
(``FUZZ_FS_LONG_EXAMPLES``: 1,000 cases; ``FUZZ_API_LONG_EXAMPLES``: 1,000).
"""

import contextlib
import hashlib
import os
import tempfile
import threading
import time
from pathlib import Path

import psutil
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_fuzz import BAD_ARG, BASE, BUDGET_ENV, COMMANDS, FLAGS_WITHOUT_VALUE, SMALL, _call

from mcstudy.config.limits import cores

SHORT_EXAMPLES = int(os.environ.get("FUZZ_FS_SHORT_EXAMPLES", "4"))
LONG_EXAMPLES = int(os.environ.get("FUZZ_FS_LONG_EXAMPLES", "1000"))
SHORT_API_EXAMPLES = int(os.environ.get("FUZZ_API_SHORT_EXAMPLES", "8"))
LONG_API_EXAMPLES = int(os.environ.get("FUZZ_API_LONG_EXAMPLES", "1000"))
TIME_LIMIT_S = 90.0
#: the memory budget of the fuzzed commands, GB (every accepted case is far below it)
MEMORY_GB = 2.0
#: processes besides the workers that pools may start: the resource trackers of
#: multiprocessing and of loky (joblib), one each
HELPERS = 2

#: every command and the flags it takes (test_fuzz's, and those it does not fuzz)
ALL_COMMANDS = dict(COMMANDS, **{
    "report": ["--out", "--jobs", "--quiet", "--force"],
    "tolerance": ["--json", "--jobs", "--sources", "--payoff-factor", "--confirm-seeds"],
    "detection": ["--sources", "--records", "--rate-hz", "--estimator", "--jobs", "--json",
                  "--out", "--force"],
    "simulate": ["--seed", "--rate-hz", "--increments", "--master-seed", "--out", "--force"],
    "estimate": ["--estimator", "--json", "--report", "--force"],
})
NO_VALUE = FLAGS_WITHOUT_VALUE | {"--increments"}
VALUES = dict(SMALL, **{
    "--sources": ["accel_noise_mgal_per_rthz", "", "bogus", "accel_bias_instability_mgal"],
    "--records": ["1", "2", "0", "100000000"], "--rate-hz": ["1", "2", "0.5", "1e9"],
    "--payoff-factor": ["2", "1", "0.5", "nan"], "--confirm-seeds": ["0", "2", "-1"],
    "--seed": ["0", "3", "-1"], "--master-seed": ["1", "-1", "18446744073709551616"],
    "--report": ["page", ".", "", "notes.txt"],
    "--out": ["out", ".", "out/sub", "link", "notes.txt", "record.csv", ""],
})
#: commands whose cost grows without bound in a value: only small or refused values
COSTLY = {"--seeds", "--budget", "--polish", "--validate", "--tilt-deg", "--segments",
          "--set", "--duration-h", "--records", "--rate-hz", "--confirm-seeds"}
#: what the user has on disk before the command: (relative path, kind)
SITUATIONS = st.lists(st.sampled_from([
    ("out/notes.md", "file"), ("out/figures/mine.png", "file"),
    ("out/tables/mine.csv", "file"), ("out/data/mine.json", "file"),
    ("out/index.html", "file"), ("out/summary.json", "file"), ("out/.cache/x", "file"),
    ("out.partial/mine.txt", "file"), ("beside.txt", "file"), ("page/index.html", "file"),
    ("out/escape", "link-to-file"), ("link", "link-to-dir"), ("record.csv", "file"),
    ("reports/fuzz/mine.txt", "file"), ("scenarios/mine.toml", "file"),
]), max_size=4, unique=True)


@st.composite
def cases(draw):
    """A command line and the user's files it meets."""
    command = draw(st.sampled_from(sorted(ALL_COMMANDS)))
    argv = [command, draw(st.sampled_from(["scenario.toml"] * 8 + ["", "missing.toml", "."]))]
    if command == "estimate":
        argv.append(draw(st.sampled_from(["record.csv", "record.csv", "missing.csv", "."])))
    for flag in draw(st.lists(st.sampled_from(ALL_COMMANDS[command] + ["--bogus"]),
                              max_size=4, unique=True)):
        argv.append(flag)
        if flag in NO_VALUE or flag == "--bogus":
            continue
        small = st.sampled_from(VALUES.get(flag, ["1"]))
        argv.append(draw(small if flag in COSTLY else st.one_of(small, small, BAD_ARG)))
    _cheap(command, argv)
    return argv, draw(SITUATIONS)


def _cheap(command, argv):
    """Flags that keep an accepted case within seconds (appended when not drawn)."""
    extra = {"sweep": [("--tilt-deg", "10")],
             "design": [("--budget", "1"), ("--polish", "0"), ("--seeds", "0"),
                        ("--duration-h", "0.1"), ("--max-rate-deg-per-h", "2700")],
             "flight": [("--validate", "0")], "check": [("--seeds", "2")],
             "tolerance": [("--confirm-seeds", "0"), ("--sources", "accel_noise_mgal_per_rthz")],
             "detection": [("--records", "1"), ("--sources", "accel_noise_mgal_per_rthz")],
             "simulate": [("--seed", "0"), ("--out", "made.csv")]}
    for flag, value in extra.get(command, []):
        if flag not in argv:
            argv += [flag, value]


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _user_files(root):
    """{path: sha256} of every regular file under ``root`` (links not followed)."""
    out = {}
    for dirpath, _, filenames in os.walk(root):
        for f in filenames:
            p = Path(dirpath) / f
            if p.is_file() and not p.is_symlink():
                out[p] = _digest(p)
    return out


def _lay_out(work, outside, situation):
    """Create the user's files of ``situation`` in ``work`` (link targets in ``outside``)."""
    (work / "scenario.toml").write_text(tomli_w.dumps(BASE))
    (work / "notes.txt").write_text("the user's own notes\n")
    (outside / "precious.txt").write_text("a file outside the work folder\n")
    (outside / "folder").mkdir()
    (outside / "folder" / "kept.txt").write_text("the user's folder\n")
    for rel, kind in situation:
        p = work / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if kind == "file":
            p.write_text(f"the user's {rel}\n")
        elif kind == "link-to-file":
            p.symlink_to(outside / "precious.txt")
        elif kind == "link-to-dir":
            p.symlink_to(outside / "folder", target_is_directory=True)
    if any(rel == "record.csv" for rel, _ in situation):
        (work / "record.csv").write_text("t_s,f_x_m_per_s2,f_y_m_per_s2\n0,0,0\n")


class _Watch:
    """Polls this process's children and resident memory while a command runs. Only the
    children started meanwhile count (an earlier call's reusable loky workers do not)."""

    def __init__(self, period_s=0.02):
        self.me, self.period_s = psutil.Process(), period_s
        self.before = set()
        self.before = {c.pid for c in self._children()}
        self.base_rss = self._rss()
        self.peak_rss, self.most_children = self.base_rss, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _rss(self):
        total = self.me.memory_info().rss
        for child in self._children():
            with contextlib.suppress(psutil.Error):
                total += child.memory_info().rss
        return total

    def _children(self):
        try:
            return [c for c in self.me.children(recursive=True)
                    if c.pid not in self.before and c.status() != "zombie"]
        except psutil.Error:
            return []

    def _run(self):
        while not self._stop.is_set():
            self.most_children = max(self.most_children, len(self._children()))
            self.peak_rss = max(self.peak_rss, self._rss())
            self._stop.wait(self.period_s)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def check_command(argv, situation):
    """Run one case and assert every oracle of the module docstring."""
    with tempfile.TemporaryDirectory(prefix="mcstudy-fuzz-fs-") as tmp:
        work, outside = Path(tmp) / "work", Path(tmp) / "outside"
        work.mkdir()
        outside.mkdir()
        _lay_out(work, outside, situation)
        before = _user_files(Path(tmp))
        old = os.getcwd()
        os.chdir(work)
        try:
            with _Watch() as watch:
                code, out, err, elapsed = _call(argv)
        finally:
            os.chdir(old)
        after = {p: _digest(p) for p in before if p.is_file()}
    where = f"argv={argv!r} situation={situation!r}"
    lost = sorted(str(p) for p in before if p not in after)
    changed = sorted(str(p) for p in after if after[p] != before[p])
    assert not lost and not changed, f"user files lost {lost} or changed {changed}: {where}"
    assert watch.most_children <= cores() + HELPERS, (
        f"{watch.most_children} child processes on {cores()} cores: {where}")
    grown_gb = (watch.peak_rss - watch.base_rss) / 2**30
    assert grown_gb <= MEMORY_GB, f"memory grew by {grown_gb:.2f} GB: {where}"
    assert elapsed < TIME_LIMIT_S, f"took {elapsed:.1f} s: {where}"
    assert code in ((0, 1, 2) if argv[0] == "check" else (0, 2)), (
        f"exit {code}: {err[-2000:]} {where}")
    assert "Traceback" not in err, f"{err[-3000:]} {where}"
    if code == 2:
        assert out == "", f"stdout on exit 2: {out[:500]} {where}"
        assert len(err.strip().splitlines()) == 1, f"stderr: {err!r} {where}"
    return code


#: the time budget of the fuzzed commands, hours (7.2 s): a case over it is refused
#: (exit 2, the budget path being fuzzed), so every accepted case is quick, and the time
#: oracle checks the estimate: an accepted case ends within :data:`TIME_LIMIT_S`
TIME_BUDGET_H = 0.002


@pytest.fixture(autouse=True)
def _budgets(monkeypatch):
    for k, v in dict(BUDGET_ENV, MCSTUDY_MAX_MEMORY_GB=str(MEMORY_GB),
                     MCSTUDY_MAX_HOURS=str(TIME_BUDGET_H)).items():
        monkeypatch.setenv(k, v)


COMMON = dict(deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much,
                                     HealthCheck.function_scoped_fixture])


def _command_case(case):
    from hypothesis import event
    code = check_command(*case)
    event(f"{case[0][0]}: exit {code}")     # (shown by --hypothesis-show-statistics)


test_fuzz_commands_on_disk = settings(max_examples=SHORT_EXAMPLES, **COMMON)(
    given(cases())(_command_case))
test_fuzz_commands_on_disk_long = pytest.mark.slow(settings(max_examples=LONG_EXAMPLES,
                                                            **COMMON)(
    given(cases())(_command_case)))


def test_every_command_is_fuzzed():
    """The fuzz covers every command the console script has."""
    import re

    from mcstudy.cli.main import build_parser
    usage = re.search(r"\{([a-z,-]+)\}", build_parser().format_usage()).group(1)
    assert set(usage.split(",")) == set(ALL_COMMANDS)


@pytest.mark.parametrize("situation", [
    [("out/notes.md", "file"), ("out/figures/mine.png", "file"), ("out/escape", "link-to-file")],
    [("link", "link-to-dir")],
])
def test_the_oracles_hold_for_run_into_the_users_folders(situation):
    """The two hardest situations, always run: the user's files inside ``--out`` (also in
    a sub-folder and behind a link), and ``--out`` a link to the user's folder."""
    target = "link" if situation == [("link", "link-to-dir")] else "out"
    check_command(["run", "scenario.toml", "--out", target, "--force", "--quiet"], situation)


def test_the_oracles_catch_a_command_that_writes_into_a_users_file(monkeypatch):
    """A command that writes into a file it does not own fails the oracle (the oracle
    itself is tested)."""
    def clobber(argv):
        Path("notes.txt").write_text("overwritten\n")
        return 0
    import test_fuzz
    monkeypatch.setattr(test_fuzz, "main", clobber)
    with pytest.raises(AssertionError, match="changed"):
        check_command(["analyze", "scenario.toml"], [])


API_CALLS = {
    "run_montecarlo": ("seeds", "jobs", "chunk_size", "estimators", "backend"),
    "sweep": ("tilt_deg", "segments", "jobs"),
    "compare_schemes": ("seeds", "jobs"),
    "design": ("budget", "max_tilt_deg", "jobs"),
    "flight": ("validate",),
    "analyze": (),
}
HOSTILE = st.one_of(st.sampled_from([0, -1, 1.5, "2", "iterated", "bogus", None, [], [0],
                                     float("nan"), float("inf"), 10**12, True, 2]),
                    st.integers(-3, 3), st.text(max_size=6))


@st.composite
def api_calls(draw):
    name = draw(st.sampled_from(sorted(API_CALLS)))
    keys = draw(st.lists(st.sampled_from(API_CALLS[name]), unique=True, max_size=3)) \
        if API_CALLS[name] else []
    kwargs = {k: draw(HOSTILE) for k in keys}
    scenario = draw(st.sampled_from(["scenario"] * 6 + [123, None, "", "missing.toml", ".",
                                                        b"scenario.toml", 1.5]))
    return name, kwargs, scenario


def _api_case(call):
    import mcstudy
    from mcstudy.config.scenario import ScenarioError
    name, kwargs, given_scenario = call
    func = getattr(mcstudy, name)
    with tempfile.TemporaryDirectory(prefix="mcstudy-fuzz-api-") as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(tomli_w.dumps(BASE))
        scenario = (mcstudy.load_scenario(path) if given_scenario == "scenario" else
                    given_scenario)
        cheap = {"run_montecarlo": {"seeds": 2}, "compare_schemes": {"seeds": 2},
                 "sweep": {"tilt_deg": [10.0]}, "flight": {"validate": 0},
                 "design": {"budget": 1, "polish": 0, "seeds": 0, "duration_h": 0.1,
                            "max_rate_deg_per_h": 2700.0}}.get(name, {})
        args = dict(cheap, **kwargs)
        t0 = time.perf_counter()
        with _Watch() as watch:
            try:
                func(scenario, **args)
            except (ScenarioError, ValueError, TypeError) as e:
                text = str(e)
                assert text and "\n" not in text.strip(), f"{name}({args!r}): {text!r}"
                assert "np.float64" not in text, f"{name}({args!r}): {text!r}"
                named = list(args) + ([] if given_scenario == "scenario" else [
                    "scenario", str(given_scenario) or "empty path"])
                assert any(k in text for k in named), f"{name}({args!r}) names none: {text!r}"
        elapsed = time.perf_counter() - t0
    assert elapsed < TIME_LIMIT_S, f"{name}({args!r}) took {elapsed:.1f} s"
    assert watch.most_children <= cores() + HELPERS, f"{name}({args!r})"


test_fuzz_api_arguments = settings(max_examples=SHORT_API_EXAMPLES, **COMMON)(
    given(api_calls())(_api_case))
test_fuzz_api_arguments_long = pytest.mark.slow(settings(max_examples=LONG_API_EXAMPLES,
                                                         **COMMON)(given(api_calls())(_api_case)))
