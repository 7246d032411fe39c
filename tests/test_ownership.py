"""``mcstudy report`` (and :func:`mcstudy.build_report`) never moves, hides or deletes a
file it did not write: the manifest is file-level, every file of the user's anywhere in
the folder (sub-folders and symbolic links included) is refused before the work unless
``--force``, and with ``--force`` it is left byte-identical where it was.

One study of the tiny scenario is computed once (the shared cold report of
:func:`conftest.tiny_report`, whose cache is copied) and rendered into fresh folders.
"""

import json
import os
import shutil
from pathlib import Path

import pytest
from conftest import mcstudy_in_process

from mcstudy.config.scenario import ScenarioError
from mcstudy.io.outdir import MANIFEST, claim
from mcstudy.io.scenario import load_scenario
from mcstudy.report import build
from mcstudy.studies import pipeline


@pytest.fixture(scope="module")
def shared(tiny_report, tmp_path_factory):
    """(scenario file, the study, its cache folder) with every step and figure cached."""
    proc, scenario, out = tiny_report
    assert proc.returncode == 0, proc.stderr
    cache = tmp_path_factory.mktemp("ownership") / ".cache"
    shutil.copytree(out / ".cache", cache)
    st = pipeline.study(load_scenario(scenario), cache_dir=cache)
    return scenario, st, cache


def report(shared, out):
    """The report of the shared study into ``out`` (cached: no computation)."""
    _, st, cache = shared
    return build.build_report(st, out, cache_dir=cache)


def cli(argv, capsys):
    """``mcstudy`` in-process, in the current folder: (exit status, stdout, stderr)."""
    proc = mcstudy_in_process(*argv, cwd=os.getcwd())
    return proc.returncode, proc.stdout, proc.stderr


def cli_report(shared, out, capsys, *extra):
    """``mcstudy report`` into ``out``, its steps and figures taken from the shared
    cache (copied to ``out/.cache``, where the command looks)."""
    scenario, _, cache = shared
    if not (Path(out) / ".cache").exists():
        shutil.copytree(cache, Path(out) / ".cache")
    return cli(["report", scenario, "--out", out, "--quiet", *extra], capsys)


def refused(code, out, err, *words):
    """Exit 2, one line on stderr naming ``words``, nothing on stdout, no traceback."""
    assert code == 2, (code, err)
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


def listed(folder, key="files"):
    return set(json.loads((Path(folder) / MANIFEST).read_text()).get(key, []))


def snapshot(folder):
    """{relative path: bytes, or the target of a symbolic link} of every entry under
    ``folder`` that mcstudy does not own (not the manifest, not the top-level cache, not a
    file or folder the manifest lists), symbolic links not followed; folders as
    ``"<folder>"``."""
    folder = Path(folder)
    owned = listed(folder) | listed(folder, "folders") if (folder / MANIFEST).is_file() \
        else set()
    snap = {}
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        if rel == Path("."):
            dirs[:] = [d for d in dirs if d != ".cache"]
        for name in dirs + files:
            p = Path(root) / name
            r = (rel / name).as_posix()
            if r == MANIFEST or (r in owned and not p.is_symlink()):   # a link is not ours
                continue
            if p.is_symlink():
                snap[r] = ("link", os.readlink(p))
            elif p.is_dir():
                snap[r] = "<folder>"
            else:
                snap[r] = p.read_bytes()
    return snap


def put_users_files(folder, outside):
    """The user's files in ``figures/``, ``tables/``, ``data/``, at the top level, in a
    folder of their own, and a symbolic link inside to a file outside."""
    folder = Path(folder)
    outside.write_text("outside, never touched\n")
    files = {"figures/mine.png": b"\x89PNG mine", "tables/notes.txt": b"my table notes\n",
             "data/extra.json": b'{"mine": 1}\n', "notes.md": b"# my notes\n",
             "figures/drafts/a.png": b"draft"}
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    os.symlink(outside, folder / "tables" / "link.csv")
    return files


def test_manifest_lists_files_never_folders(shared, tmp_path):
    out = tmp_path / "r"
    report(shared, out)
    names = listed(out)
    assert "index.html" in names and "figures/nees.png" in names
    assert "data/report.json" in names and "tables/claims.csv" in names
    for n in names:
        assert (out / n).is_file() and not (out / n).is_symlink(), n
    doc = json.loads((out / MANIFEST).read_text())
    assert set(doc["folders"]) == {"figures", "tables", "data"}
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()
               and ".cache" not in p.relative_to(out).parts and p.name != MANIFEST}
    assert on_disk == names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_rerun_refuses_the_users_files_in_sub_folders_and_keeps_them_with_force(
        shared, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli_report(shared, out, capsys)[0] == 0
    put_users_files(out, tmp_path / "outside.txt")
    before = snapshot(out)
    ours = {n: (out / n).read_bytes() for n in listed(out)}
    refused(*cli_report(shared, out, capsys), "data/extra.json", "figures/drafts/a.png",
            "--force")
    assert snapshot(out) == before
    assert {n: (out / n).read_bytes() for n in listed(out)} == ours
    code, stdout, err = cli_report(shared, out, capsys, "--force")
    assert code == 0, err
    assert snapshot(out) == before
    assert (tmp_path / "outside.txt").read_text() == "outside, never touched\n"
    assert not listed(out) & set(before)
    assert not [p for p in out.iterdir() if p.name.startswith(".mcstudy-tmp")]


def test_api_keeps_the_users_files_beside_the_report(shared, tmp_path):
    out = tmp_path / "r"
    report(shared, out)
    put_users_files(out, tmp_path / "outside.txt")
    before = snapshot(out)
    report(shared, out)                              # the API writes as --force does
    assert snapshot(out) == before
    assert (out / "index.html").is_file()


@pytest.mark.parametrize("where", ["figures/nees.png", "index.html", "data/report.json",
                                   "tables/claims.csv"])
def test_a_report_file_at_a_users_path_is_refused_with_force(shared, tmp_path, capsys,
                                                             where):
    out = tmp_path / "r"
    (out / where).parent.mkdir(parents=True)
    (out / where).write_bytes(b"mine")
    before = snapshot(out)
    refused(*cli_report(shared, out, capsys, "--force"), where, "did not write")
    assert snapshot(out) == before
    assert not (out / MANIFEST).exists()
    assert sorted(p.name for p in out.iterdir()) == sorted({where.split("/")[0], ".cache"})


@pytest.mark.parametrize("kind", ["file", "symlink"])
def test_a_users_entry_where_a_report_folder_goes_is_refused_before_the_work(
        shared, tmp_path, capsys, kind):
    out, elsewhere = tmp_path / "r", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    if kind == "file":
        (out / "figures").write_text("a file named figures")
    else:
        os.symlink(elsewhere, out / "figures")
    before = snapshot(out)
    scenario = shared[0]
    refused(*cli(["report", scenario, "--out", out, "--force", "--quiet"], capsys),
            "figures")
    assert snapshot(out) == before and list(elsewhere.iterdir()) == []


def test_out_dot_in_a_folder_with_the_users_notes(shared, tmp_path, capsys, monkeypatch):
    here = tmp_path / "here"
    here.mkdir()
    (here / "notes.txt").write_text("my notes\n")
    (here / "sub").mkdir()
    (here / "sub" / "more.txt").write_text("more\n")
    monkeypatch.chdir(here)
    shutil.copytree(shared[2], here / ".cache")
    before, parent = snapshot(here), sorted(p.name for p in tmp_path.iterdir())
    refused(*cli(["report", shared[0], "--out", ".", "--quiet"], capsys), "notes.txt")
    assert snapshot(here) == before and not (here / MANIFEST).exists()
    code, _, err = cli(["report", shared[0], "--out", ".", "--quiet", "--force"], capsys)
    assert code == 0, err
    assert snapshot(here) == before
    assert (here / "index.html").is_file() and "index.html" in listed(here)
    assert sorted(p.name for p in tmp_path.iterdir()) == parent   # nothing hidden beside
    assert not [p for p in here.iterdir() if p.name.startswith(".mcstudy-tmp")]
    code, _, err = cli(["report", shared[0], "--out", ".", "--quiet", "--force"], capsys)
    assert code == 0, err                                          # and again
    assert snapshot(here) == before


def test_out_dot_dot_from_a_sub_folder(shared, tmp_path, capsys, monkeypatch):
    top = tmp_path / "top"
    (top / "work").mkdir(parents=True)
    (top / "paper.tex").write_text("\\documentclass{article}\n")
    (top / "work" / "run.sh").write_text("#!/bin/sh\n")
    monkeypatch.chdir(top / "work")
    shutil.copytree(shared[2], top / ".cache")
    before, beside = snapshot(top), sorted(p.name for p in tmp_path.iterdir())
    refused(*cli(["report", shared[0], "--out", "..", "--quiet"], capsys), "paper.tex")
    assert snapshot(top) == before
    code, _, err = cli(["report", shared[0], "--out", "..", "--quiet", "--force"], capsys)
    assert code == 0, err
    assert snapshot(top) == before and (top / "index.html").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == beside


def test_relative_and_empty_paths_of_the_api(shared, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.txt").write_text("x")
    with pytest.raises(ScenarioError, match="empty path"):
        report(shared, "")
    with pytest.raises(ValueError):
        build.build_report_for_scenario(shared[1].scenario, "")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.txt"]
    res = report(shared, "rel/out")
    assert res.out == Path("rel/out") and (tmp_path / "rel/out/index.html").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.txt", "rel"]


def test_only_its_own_stale_files_and_empty_folders_are_removed(shared, tmp_path):
    out = tmp_path / "r"
    report(shared, out)
    doc = json.loads((out / MANIFEST).read_text())
    (out / "figures" / "gone.png").write_bytes(b"an old figure of ours")
    (out / "old" / "deep").mkdir(parents=True)
    (out / "old" / "deep" / "t.csv").write_text("ours")
    (out / "kept").mkdir()                               # the user's empty folder
    doc["files"] += ["figures/gone.png", "old/deep/t.csv", "../outside.txt", "/etc/hostname"]
    doc["folders"] += ["old", "old/deep", "kept/../.."]
    (out / MANIFEST).write_text(json.dumps(doc))
    (tmp_path / "outside.txt").write_text("never ours")
    report(shared, out)
    assert not (out / "figures" / "gone.png").exists() and not (out / "old").exists()
    assert (out / "kept").is_dir() and (tmp_path / "outside.txt").read_text() == "never ours"
    assert (out / "figures" / "nees.png").is_file()
    assert "figures/gone.png" not in listed(out)


def test_a_listed_path_that_became_a_symlink_is_the_users(shared, tmp_path):
    out = tmp_path / "r"
    report(shared, out)
    target = tmp_path / "target.png"
    target.write_bytes(b"the user's")
    (out / "figures" / "nees.png").unlink()
    os.symlink(target, out / "figures" / "nees.png")        # listed, but now a link
    before = snapshot(out)
    assert "figures/nees.png" in before
    with pytest.raises(ScenarioError, match="figures/nees.png"):
        report(shared, out)
    assert snapshot(out) == before and target.read_bytes() == b"the user's"
    (out / "figures" / "nees.png").unlink()
    os.symlink(target, out / "figures" / "extra.png")
    os.replace(out / "tables", tmp_path / "tables-real")
    os.symlink(tmp_path / "tables-real", out / "tables")          # a whole folder
    real = snapshot(tmp_path / "tables-real")
    with pytest.raises(ScenarioError, match="tables"):
        claim(out, "report", shared[1].scenario.hash, force=True, names=build.REPORT_NAMES)
    with pytest.raises(ScenarioError, match="tables"):
        report(shared, out)
    assert snapshot(tmp_path / "tables-real") == real
    (out / "tables").unlink()
    before = snapshot(out)
    report(shared, out)
    assert snapshot(out) == before and os.readlink(out / "figures" / "extra.png") == str(target)
    assert target.read_bytes() == b"the user's"


def test_an_old_folder_level_manifest_is_read_safely(shared, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli_report(shared, out, capsys)[0] == 0
    doc = json.loads((out / MANIFEST).read_text())
    top = sorted({n.split("/")[0] for n in doc["files"]})
    old = {"command": "report", "scenario_hash": doc["scenario_hash"], "files": top}
    (out / MANIFEST).write_text(json.dumps(old))              # a folder-level manifest
    (out / "figures" / "notes.txt").write_text("mine")
    (out / "figures" / "sub").mkdir()
    (out / "figures" / "sub" / "x.png").write_bytes(b"mine too")
    (out / "figures" / "retired.png").write_bytes(b"a figure no longer drawn")
    refused(*cli_report(shared, out, capsys), "figures/notes.txt", "figures/sub/x.png")
    (out / "figures" / "notes.txt").unlink()
    shutil.rmtree(out / "figures" / "sub")
    code, _, err = cli_report(shared, out, capsys)     # the report's own names: no refusal
    assert code == 0, err
    assert (out / "figures" / "retired.png").read_bytes() == b"a figure no longer drawn"
    names = listed(out)
    assert "figures/nees.png" in names and "figures" not in names
    assert "figures/retired.png" not in names          # kept, and not claimed as ours


def test_a_folder_of_only_mcstudys_files_is_replaced_as_one_set(shared, tmp_path):
    """The report's files appear together: staged beside and swapped in whole (a new
    folder), the cache carried over, nothing left beside; with a file of the user's in
    the folder the commit is file by file and that file is byte-identical."""
    out = tmp_path / "r"
    report(shared, out)
    (out / ".cache").mkdir()
    (out / ".cache" / "kept.bin").write_bytes(b"cache")
    first = os.stat(out).st_ino
    ours = {n: (out / n).read_bytes() for n in listed(out)}
    report(shared, out)
    assert os.stat(out).st_ino != first                           # swapped in whole
    assert (out / ".cache" / "kept.bin").read_bytes() == b"cache"
    assert listed(out) == set(ours)                  # (the page's timings differ)
    assert {n: (out / n).read_bytes() for n in ours if n.startswith("figures/")} == {
        n: b for n, b in ours.items() if n.startswith("figures/")}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]
    (out / "notes.md").write_text("mine\n")
    before, ino = snapshot(out), os.stat(out).st_ino
    report(shared, out)
    assert os.stat(out).st_ino == ino and snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_a_failed_whole_set_commit_leaves_the_old_report(shared, tmp_path, monkeypatch):
    out = tmp_path / "r"
    report(shared, out)
    ours = {n: (out / n).read_bytes() for n in listed(out)}
    real = build.write_outputs

    def half(folder, *a):
        real(folder, *a)
        raise OSError(28, "No space left on device", str(folder / "index.html"))
    monkeypatch.setattr(build, "write_outputs", half)
    with pytest.raises(ScenarioError, match="No space left on device"):
        report(shared, out)
    assert {n: (out / n).read_bytes() for n in listed(out)} == ours
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]
