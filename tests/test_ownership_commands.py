"""Every command that writes goes through the one output layer (:mod:`mcstudy.io.outdir`):
a target holding anything mcstudy did not write is refused before any work, and nothing
of the user's is moved, hidden or deleted, under ``--force``, ``--fresh`` and cache
pruning included. Each test snapshots every file mcstudy did not write, runs the
command, and compares byte for byte.
"""

import errno
import json
import os
import tempfile
import time
from pathlib import Path

import pytest
from conftest import ROOT, mcstudy_in_process

import mcstudy.io.outdir as outdir
import mcstudy.studies.montecarlo as mc
from mcstudy.report.cache import ReportCache
from mcstudy.studies.cache import StepCache

CI_TEXT = (ROOT / "scenarios" / "ci-consistency.toml").read_text()


def short_ci(folder, seeds=2):
    """The CI scenario with ``seeds`` seeds and the linear estimator only."""
    import re
    text, edits = re.subn(r"(?m)^seeds = \d+$", f"seeds = {seeds}", CI_TEXT)
    assert edits == 1 and 'estimators = ["linear", "iterated"]' in text
    text = text.replace('estimators = ["linear", "iterated"]', 'estimators = ["linear"]')
    f = Path(folder) / "ci.toml"
    f.write_text(text)
    return f


def snapshot(root, skip=()):
    """{relative path: bytes, link target or "<folder>"} of everything under ``root``
    but the paths in ``skip`` (and what is below them)."""
    root = Path(root)
    snap = {}
    for dirpath, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(dirpath) / name
            r = p.relative_to(root).as_posix()
            if any(r == s or r.startswith(s + "/") for s in skip):
                continue
            snap[r] = (("link", os.readlink(p)) if p.is_symlink() else
                       "<folder>" if p.is_dir() else p.read_bytes())
    return snap


def cli(*argv, cwd):
    proc = mcstudy_in_process(*argv, cwd=cwd)
    return proc.returncode, proc.stdout, proc.stderr


def assert_refused(code, out, err, *words):
    assert code == 2, (code, err)
    assert out == "" and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and ".mcstudy-" not in err, err
    for w in words:
        assert w in err, (w, err)


def _must_not_run(*a, **k):
    raise AssertionError("computed before refusing")


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a Monte Carlo chunk is computed (a refusal must come first)."""
    monkeypatch.setattr(mc, "run_chunk", _must_not_run)


# --- run ------------------------------------------------------------------------------

def test_run_force_refuses_a_users_summary_before_the_work(tmp_path, no_work):
    sc = short_ci(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    (out / "summary.json").write_text('{"mine": true}\n')
    (out / "notes.txt").write_text("notes\n")
    before = snapshot(tmp_path)
    t0 = time.perf_counter()
    assert_refused(*cli("run", sc, "--out", out, "--force", cwd=tmp_path), "summary.json",
            "did not write")
    assert time.perf_counter() - t0 < 5.0
    assert snapshot(tmp_path) == before


def test_run_into_an_unwritable_place_fails_before_the_work(tmp_path, monkeypatch,
                                                            no_work):
    """A read-only file system (simulated: every temporary folder under ``ro`` fails
    with EROFS, as it would for root too) is refused at once, in plain words."""
    sc = short_ci(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    real = tempfile.mkdtemp

    def mkdtemp(*a, dir=None, **k):
        if dir is not None and Path(dir).resolve().is_relative_to(ro.resolve()):
            raise OSError(errno.EROFS, "Read-only file system",
                          str(Path(dir) / ".mcstudy-tmp-x1y2"))
        return real(*a, dir=dir, **k)
    monkeypatch.setattr(outdir.tempfile, "mkdtemp", mkdtemp)
    for target in (ro / "new" / "o", ro):
        code, out, err = cli("run", sc, "--out", target, cwd=tmp_path)
        assert_refused(code, out, err, "not writable", "Read-only file system")
    assert snapshot(ro) == {}


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_run_into_a_read_only_folder_fails_before_the_work(tmp_path, no_work):
    sc = short_ci(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert_refused(*cli("run", sc, "--out", ro / "o", cwd=tmp_path), "not writable")
    finally:
        ro.chmod(0o755)


def test_a_commit_that_fails_names_no_temporary(tmp_path, monkeypatch):
    """A write that fails after the work (the disk filled meanwhile) is one plain line
    naming the output folder, never mcstudy's temporary name."""
    from mcstudy.config.scenario import ScenarioError
    folder = outdir.claim(tmp_path / "o", "run", "a" * 64)

    def build(tmp):
        raise OSError(errno.ENOSPC, "No space left on device",
                      str(tmp / ".summary.json.abc123"))
    with pytest.raises(ScenarioError) as e:
        folder.commit(build)
    assert "No space left on device" in str(e.value) and ".mcstudy-" not in str(e.value)
    assert ".summary.json.abc123" not in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_fresh_and_cleanup_never_delete_a_users_file_in_the_partial_folder(tmp_path,
                                                                          no_work):
    sc = short_ci(tmp_path)
    partial = tmp_path / "o.partial"
    partial.mkdir()
    (partial / "manifest.json").write_text("{}")
    (partial / "mine.txt").write_text("mine\n")
    before = snapshot(tmp_path)
    assert_refused(*cli("run", sc, "--out", tmp_path / "o", "--fresh", cwd=tmp_path),
            "o.partial", "did not write")
    assert snapshot(tmp_path) == before
    outdir.remove_checkpoint(partial)           # (as after a run): only mcstudy's files
    assert sorted(p.name for p in partial.iterdir()) == ["mine.txt"]


def test_run_fresh_removes_only_its_own_checkpoint(tmp_path):
    sc = short_ci(tmp_path)
    code, _, err = cli("run", sc, "--out", tmp_path / "o", "--chunk-size", "1",
                       "--quiet", cwd=tmp_path)
    assert code == 0, err
    (tmp_path / "mine.txt").write_text("beside\n")
    before = snapshot(tmp_path, skip=("o",))
    code, _, err = cli("run", sc, "--out", tmp_path / "o", "--fresh", "--chunk-size", "1",
                       "--quiet", cwd=tmp_path)
    assert code == 0, err
    assert snapshot(tmp_path, skip=("o",)) == before
    assert not (tmp_path / "o.partial").exists()


# --- simulate, estimate --report, detection --------------------------------------------

TINY_ARGS = ("--seed", "0")


@pytest.mark.parametrize("which", ["data", "sidecar"])
def test_simulate_force_never_replaces_a_users_file(tmp_path, which):
    sc = short_ci(tmp_path)
    rec = tmp_path / "r.csv"
    target = rec if which == "data" else tmp_path / "r.json"
    target.write_text("time_s,mine\n1,2\n" if which == "data" else '{"mine": 1}\n')
    before = snapshot(tmp_path)
    t0 = time.perf_counter()
    assert_refused(*cli("simulate", sc, *TINY_ARGS, "--out", rec, "--force", cwd=tmp_path),
            target.name, "did not write")
    assert time.perf_counter() - t0 < 5.0
    assert snapshot(tmp_path) == before


def test_simulate_force_replaces_its_own_record_but_not_an_edited_one(tmp_path):
    sc = short_ci(tmp_path)
    rec = tmp_path / "r.csv"
    assert cli("simulate", sc, *TINY_ARGS, "--out", rec, cwd=tmp_path)[0] == 0
    side = json.loads((tmp_path / "r.json").read_text())
    assert len(side["data_sha256"]) == 64
    code, _, err = cli("simulate", sc, "--seed", "1", "--out", rec, "--force", cwd=tmp_path)
    assert code == 0, err
    with open(rec, "a") as f:
        f.write("# my edit\n")                           # the user's edit of our record
    before = snapshot(tmp_path)
    assert_refused(*cli("simulate", sc, *TINY_ARGS, "--out", rec, "--force", cwd=tmp_path),
            "changed since")
    assert snapshot(tmp_path) == before


def test_estimate_report_force_never_replaces_a_users_page(tmp_path):
    sc = short_ci(tmp_path)
    rec = tmp_path / "r.csv"
    assert cli("simulate", sc, *TINY_ARGS, "--out", rec, cwd=tmp_path)[0] == 0
    page = tmp_path / "page"
    page.mkdir()
    (page / "index.html").write_text("<!DOCTYPE html>\n<p>my page</p>\n")
    before = snapshot(tmp_path)
    assert_refused(*cli("estimate", sc, rec, "--estimator", "linear", "--report", page, "--force",
                 cwd=tmp_path), "index.html", "did not write")
    assert snapshot(tmp_path) == before


def test_detection_out_refuses_before_the_work(tmp_path, monkeypatch):
    import mcstudy.studies.detection as det
    monkeypatch.setattr(det, "detection_power", _must_not_run)
    sc = short_ci(tmp_path)
    out = tmp_path / "d"
    out.mkdir()
    (out / "notes.md").write_text("mine\n")
    before = snapshot(tmp_path)
    assert_refused(*cli("detection", sc, "--out", out, cwd=tmp_path), "notes.md", "--force")
    (out / "detection.json").write_text('{"mine": 1}\n')
    before = snapshot(tmp_path)
    assert_refused(*cli("detection", sc, "--out", out, "--force", cwd=tmp_path), "detection.json",
            "did not write")
    assert snapshot(tmp_path) == before


# --- caches -------------------------------------------------------------------------------

def test_cache_pruning_removes_only_folders_of_proven_entries(tmp_path):
    root = tmp_path / "report"
    for i, key in enumerate(("k1", "k2", "k3", "k4")):
        StepCache(root, key).save("covariance", {"i": i}, {}, {"wall_time_s": 0.0})
        os.utime(root / key, (i, i))
    mine = root / "k0-mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine\n")
    (root / "k2" / "covariance" / "extra.txt").write_text("mine too\n")   # inside a key
    (root / "k3" / "mine").mkdir()
    before = {**snapshot(mine), **snapshot(root / "k2"), **snapshot(root / "k3")}
    ReportCache(root, "k4").prune(keep=1)
    assert not (root / "k1").exists()                   # ours: removed
    assert {**snapshot(mine), **snapshot(root / "k2"), **snapshot(root / "k3")} == before
    assert (root / "k4").is_dir()


def test_a_step_cache_entry_copied_from_another_key_is_recomputed(tmp_path, capsys):
    import shutil
    root = tmp_path / "report"
    StepCache(root, "a").save("flight", {"v": 1}, {}, {"wall_time_s": 0.0})
    StepCache(root, "b").save("flight", {"v": 2}, {}, {"wall_time_s": 0.0})
    assert StepCache(root, "a").load("flight")[0] == {"v": 1}
    shutil.rmtree(root / "a" / "flight")
    shutil.copytree(root / "b" / "flight", root / "a" / "flight")
    assert StepCache(root, "a").load("flight") is None
    err = capsys.readouterr().err
    assert "belongs to b/flight, not a/flight" in err and err.count("\n") == 1
    (root / "b" / "flight" / "doc.json").write_text('{"v": 3}')
    assert StepCache(root, "b").load("flight") is None
    assert "checksum" in capsys.readouterr().err


@pytest.mark.parametrize("where", [".", ".."])
def test_run_out_dot_and_dot_dot_keep_every_file_of_the_users(tmp_path, where):
    top = tmp_path / "top"
    (top / "work").mkdir(parents=True)
    sc = short_ci(top / "work")
    (top / "paper.tex").write_text("\\documentclass{article}\n")
    (top / "work" / "notes.txt").write_text("notes\n")
    here = top / "work"
    out = here if where == "." else top
    before, beside = snapshot(top), sorted(p.name for p in tmp_path.iterdir())
    assert_refused(*cli("run", sc, "--out", where, "--quiet", cwd=here), "--force")
    assert snapshot(top) == before
    code, _, err = cli("run", sc, "--out", where, "--quiet", "--force", cwd=here)
    assert code == 0, err
    ours = json.loads((out / outdir.MANIFEST).read_text())["files"]
    assert "summary.json" in ours
    prefix = "" if out == top else out.relative_to(top).as_posix() + "/"
    owned = {prefix + n for n in ours} | {prefix + outdir.MANIFEST}
    after = {k: v for k, v in snapshot(top).items() if k not in owned}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == beside      # nothing left beside
    assert not [p for p in top.rglob("*") if ".mcstudy-tmp" in p.name or
                p.name.endswith(".partial")]


def test_design_never_replaces_a_users_scenario_file(tmp_path, monkeypatch):
    import mcstudy.studies.api as api
    monkeypatch.setattr(api, "design", _must_not_run)
    sc = short_ci(tmp_path)
    mine = tmp_path / "best.toml"
    mine.write_text("# my scenario\n")
    before = snapshot(tmp_path)
    assert_refused(*cli("design", sc, "--budget", "1", "--polish", "0", "--seeds", "0",
                 "--out-scenario", mine, cwd=tmp_path), "best.toml", "did not write")
    assert snapshot(tmp_path) == before
