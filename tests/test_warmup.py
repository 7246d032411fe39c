"""The kernels' warm-up (mcstudy/cli/warmup.py): the stamp that tells a cold cache from a
warm one, the one-line notice of a command that has to compile, and the list of kernel
modules against the sources. The warm-up's own compile (about 200 CPU seconds) is not run
here: ``make venv`` runs it, and it checks itself that it reached every kernel."""

import io
import json
import os
import re
import subprocess
import sys

import pytest
from conftest import ROOT

from mcstudy.cli import warmup
from mcstudy.cli.main import main

#: a decorator that makes a numba-compiled function
COMPILED = re.compile(r"^\s*@(numba\.)?(njit|jit|vectorize|guvectorize|cfunc|stencil)\b",
                      re.MULTILINE)


def test_kernel_modules_are_the_modules_that_compile():
    package = ROOT / "mcstudy"
    found = {p.relative_to(package).as_posix() for p in package.rglob("*.py")
             if COMPILED.search(p.read_text())}
    assert found == set(warmup.KERNEL_MODULES)


@pytest.fixture
def stamp(tmp_path, monkeypatch):
    """The stamp's path, in a folder of the test's own (numba's cache is left as it is:
    the modules imported already keep theirs)."""
    path = tmp_path / "numba" / warmup.STAMP_NAME
    monkeypatch.setattr(warmup, "stamp_path", lambda: path)
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    return path


@pytest.fixture
def fake_compile(monkeypatch):
    """The warm-up replaced by one that writes the stamp only; the calls it got."""
    calls = []

    def fake(verbose=False):
        calls.append(1)
        path = warmup.stamp_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"key": warmup.kernels_key()}))
        return 1.0, 1.0, 0
    monkeypatch.setattr(warmup, "_timed_warm_up", fake)
    return calls


def test_the_stamp_is_beside_the_numba_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert warmup.stamp_path() == tmp_path / warmup.STAMP_NAME
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert warmup.stamp_path() == warmup.PACKAGE_DIR / "__pycache__" / warmup.STAMP_NAME


def test_ready_only_with_the_current_key(stamp):
    path = stamp
    assert not warmup.kernels_ready()                       # no stamp
    path.parent.mkdir(parents=True)
    path.write_text("{not json")
    assert not warmup.kernels_ready()
    path.write_text(json.dumps({"key": "0" * 64}))
    assert not warmup.kernels_ready()                       # another key
    path.write_text(json.dumps({"key": warmup.kernels_key()}))
    assert warmup.kernels_ready()


def test_the_key_follows_the_kernel_sources_and_numbas_settings(tmp_path, monkeypatch):
    for rel in (*warmup.KERNEL_MODULES, "cli/warmup.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    monkeypatch.setattr(warmup, "PACKAGE_DIR", tmp_path)
    monkeypatch.delenv("NUMBA_CPU_NAME", raising=False)
    key = warmup.kernels_key()
    assert warmup.kernels_key() == key
    (tmp_path / "sim/truth.py").write_text("x = 12\n")       # numba's index: size, time
    edited = warmup.kernels_key()
    assert edited != key
    monkeypatch.setenv("NUMBA_CPU_NAME", "generic")
    assert warmup.kernels_key() not in (key, edited)


def test_a_cold_command_says_so_once_and_a_warm_one_says_nothing(stamp, fake_compile,
                                                                tmp_path, capsys):
    """The notice comes before the command starts (here: a scenario it refuses, exit 2,
    so that nothing else runs); a command run in process (the tests) never compiles
    beforehand."""
    bad = tmp_path / "bad.toml"
    bad.write_text('schema_version = 1\nname = "bad"\n')
    refused = f"mcstudy: error: {bad}: [site] latitude_deg: missing"
    assert main(["analyze", str(bad), "--json"], compile_first=True) == 2
    assert capsys.readouterr().err.splitlines() == [warmup.NOTICE, refused]
    assert fake_compile == [1]
    assert main(["analyze", str(bad), "--json"], compile_first=True) == 2
    assert capsys.readouterr().err.splitlines() == [refused] and fake_compile == [1]
    stamp.unlink()                                           # the caches cleared
    assert main(["analyze", str(bad), "--json"]) == 2
    assert capsys.readouterr().err.splitlines() == [refused] and fake_compile == [1]


def test_a_failed_warm_up_is_one_line_and_the_command_goes_on(stamp, monkeypatch,
                                                               tmp_path, capsys):
    def broken(verbose=False):
        raise RuntimeError("no compiler")
    monkeypatch.setattr(warmup, "_timed_warm_up", broken)
    bad = tmp_path / "bad.toml"
    bad.write_text('schema_version = 1\nname = "bad"\n')
    assert main(["analyze", str(bad)], compile_first=True) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == warmup.NOTICE and "(no compiler)" in err[1] and len(err) == 3
    assert not stamp.exists()


def test_ensure_compiled_and_the_make_venv_step(stamp, fake_compile, capsys):
    out = io.StringIO()
    assert warmup.ensure_compiled(out) is True and out.getvalue() == warmup.NOTICE + "\n"
    assert warmup.ensure_compiled(out) is False and len(out.getvalue().splitlines()) == 1
    assert warmup.main([]) == 0 and fake_compile == [1]
    assert "compiled already" in capsys.readouterr().out
    assert warmup.main(["--force"]) == 0 and fake_compile == [1, 1]
    assert capsys.readouterr().out.splitlines()[-1].startswith("mcstudy: kernels compiled in")


def test_nothing_compiles_without_the_jit(stamp, monkeypatch):
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "1")
    assert warmup.kernels_ready()


def test_the_console_script_compiles_first_unless_a_test_started_it(monkeypatch):
    from mcstudy.cli.main import _compile_first
    assert not _compile_first()                              # (this test's own process)
    monkeypatch.delenv("PYTEST_CURRENT_TEST")
    monkeypatch.delenv("MCSTUDY_COMPILE_FIRST", raising=False)
    assert _compile_first()
    monkeypatch.setenv("MCSTUDY_COMPILE_FIRST", "0")
    assert not _compile_first()


def test_a_warm_console_command_prints_nothing_more(tmp_path, monkeypatch):
    """``python -m mcstudy`` as a user starts it (no PYTEST_CURRENT_TEST), its stamp
    current: stderr is the command's own line only."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))     # (the key's part of it)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTEST_CURRENT_TEST", "MCSTUDY_COMPILE_FIRST")}
    (tmp_path / warmup.STAMP_NAME).write_text(json.dumps({"key": warmup.kernels_key()}))
    bad = tmp_path / "bad.toml"
    bad.write_text('schema_version = 1\nname = "bad"\n')
    proc = subprocess.run([sys.executable, "-m", "mcstudy", "analyze", str(bad)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr == f"mcstudy: error: {bad}: [site] latitude_deg: missing\n"
