"""Verified resume: a saved Monte Carlo chunk is used again only when it proves what it
holds (its seeds, the scenario hash, the settings, the random streams and a checksum of
its arrays); any other is recomputed with one note naming the file and why, and the
result is bit-identical to a fresh run.

One fresh run (8 seeds in two chunks, the linear estimator) is computed once per module;
each test damages a copy of its checkpoint in one way and resumes from it.
"""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT

import mcstudy.studies.montecarlo as mc
from mcstudy.io.checkpoint import (
    PROOF_KEY,
    Unproven,
    load_arrays,
    read_proven_json,
    save_arrays,
    write_proven_json,
)
from mcstudy.io.scenario import load_scenario

CI = ROOT / "scenarios" / "ci-consistency.toml"


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """(scenario, config, its checkpoint folder, the fresh result)."""
    sc = load_scenario(CI)
    cfg = replace(sc.montecarlo, seeds=8, chunk_size=4, estimators=("linear",))
    ck = tmp_path_factory.mktemp("proof") / "ck"
    result = mc.run_montecarlo(sc, cfg, checkpoint=ck)
    return sc, cfg, ck, result


def _same(a, b):
    da, db = mc.summary_dict(a), mc.summary_dict(b)
    da.pop("wall_time_s"), db.pop("wall_time_s")
    assert da == db
    for name in a.estimators:
        for k in ("nees_grid", "rms_error", "mean_sd", "estimate_final"):
            np.testing.assert_array_equal(getattr(a.estimators[name], k),
                                          getattr(b.estimators[name], k))


def _resume(fresh, tmp_path, damage, monkeypatch):
    """Copy the checkpoint, ``damage(folder)`` it, resume: (result, notes, chunks run)."""
    sc, cfg, ck, _ = fresh
    folder = tmp_path / "ck"
    shutil.copytree(ck, folder)
    damage(folder)
    notes, runs = [], []
    real = mc.run_chunk
    monkeypatch.setattr(mc, "run_chunk",
                        lambda s, c, idx: runs.append(int(idx[0])) or real(s, c, idx))
    res = mc.run_montecarlo(sc, cfg, checkpoint=folder, note=notes.append)
    return res, notes, runs


A, B = "chunk-0000000-0000003.npz", "chunk-0000004-0000007.npz"


def test_an_intact_checkpoint_is_reused_without_a_word(fresh, tmp_path, monkeypatch):
    res, notes, runs = _resume(fresh, tmp_path, lambda f: None, monkeypatch)
    assert notes == [] and runs == []
    _same(res, fresh[3])


def test_a_chunk_copied_over_another_is_recomputed(fresh, tmp_path, monkeypatch):
    res, notes, runs = _resume(fresh, tmp_path,
                               lambda f: shutil.copyfile(f / B, f / A), monkeypatch)
    assert runs == [0]
    assert len(notes) == 1 and A in notes[0] and "holds seeds 4-7, not 0-3" in notes[0]
    _same(res, fresh[3])


def test_an_edited_value_fails_the_checksum(fresh, tmp_path, monkeypatch):
    def edit(folder):
        with np.load(folder / B) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["linear/nees"] = arrays["linear/nees"].copy()
        arrays["linear/nees"][0, -1] += 1.0                  # the proof kept as it was
        np.savez(folder / B, **arrays)
    res, notes, runs = _resume(fresh, tmp_path, edit, monkeypatch)
    assert runs == [4]
    assert len(notes) == 1 and B in notes[0] and "checksum" in notes[0]
    _same(res, fresh[3])


def test_a_flipped_byte_is_damage(fresh, tmp_path, monkeypatch):
    def flip(folder):
        data = bytearray((folder / A).read_bytes())
        data[len(data) // 2] ^= 0xFF
        (folder / A).write_bytes(bytes(data))
    res, notes, runs = _resume(fresh, tmp_path, flip, monkeypatch)
    assert runs == [0]
    assert len(notes) == 1 and A in notes[0]
    assert "damaged" in notes[0] or "checksum" in notes[0]
    _same(res, fresh[3])


def test_a_truncated_chunk_is_recomputed(fresh, tmp_path, monkeypatch):
    def cut(folder):
        data = (folder / B).read_bytes()
        (folder / B).write_bytes(data[:len(data) // 3])
    res, notes, runs = _resume(fresh, tmp_path, cut, monkeypatch)
    assert runs == [4] and len(notes) == 1 and "damaged" in notes[0]
    _same(res, fresh[3])


def test_a_changed_seed_range_in_the_proof_is_caught(fresh, tmp_path, monkeypatch):
    """A proof rewritten to claim seeds 0-3 over the arrays of seeds 4-7 (the checksum
    recomputed too): the arrays' seeds do not match."""
    sc, cfg, _, _ = fresh

    def forge(folder):
        arrays = load_arrays(folder / B)
        save_arrays(folder / A, arrays, mc.chunk_identity(sc, cfg, np.arange(0, 4)))
    res, notes, runs = _resume(fresh, tmp_path, forge, monkeypatch)
    assert runs == [0] and len(notes) == 1 and "do not match its seeds" in notes[0]
    _same(res, fresh[3])


def test_an_old_chunk_without_proof_is_recomputed(fresh, tmp_path, monkeypatch):
    def strip(folder):
        save_arrays(folder / A, load_arrays(folder / A))          # no identity: no proof
    res, notes, runs = _resume(fresh, tmp_path, strip, monkeypatch)
    assert runs == [0] and len(notes) == 1 and "no proof" in notes[0]
    _same(res, fresh[3])


def test_a_chunk_of_another_scenario_or_settings_is_recomputed(fresh, tmp_path,
                                                               monkeypatch):
    sc, cfg, _, _ = fresh
    other = replace(sc, sensors=replace(sc.sensors, accel_noise_m_per_s2_per_rthz=2e-4))

    def foreign(folder):
        arrays = load_arrays(folder / A)
        save_arrays(folder / A, arrays, mc.chunk_identity(other, cfg, np.arange(0, 4)))
        save_arrays(folder / B, load_arrays(folder / B),
                    mc.chunk_identity(sc, replace(cfg, master_seed=1), np.arange(4, 8)))
    res, notes, runs = _resume(fresh, tmp_path, foreign, monkeypatch)
    assert sorted(runs) == [0, 4] and len(notes) == 2
    assert "another scenario" in notes[0] and A in notes[0]
    assert "other settings" in notes[1] and B in notes[1]
    _same(res, fresh[3])


def test_the_settings_that_do_not_change_values_are_not_part_of_the_proof(fresh):
    sc, cfg, _, _ = fresh
    a = mc.chunk_identity(sc, cfg, np.arange(4))
    assert a == mc.chunk_identity(sc, replace(cfg, seeds=100, chunk_size=9), np.arange(4))
    assert a != mc.chunk_identity(sc, replace(cfg, max_iterations=3), np.arange(4))
    assert a["seeds"] == [0, 3, 4] and a["scenario_hash"] == sc.hash and a["stream"]


def test_the_command_line_notes_the_file_on_stderr(fresh, tmp_path):
    from conftest import mcstudy_in_process
    sc, cfg, ck, _ = fresh
    out = tmp_path / "o"
    partial = tmp_path / "o.partial"
    shutil.copytree(ck, partial)
    shutil.copyfile(partial / B, partial / A)
    proc = mcstudy_in_process("run", str(CI), "--seeds", "8", "--chunk-size", "4",
                              "--estimator", "linear", "--out", str(out), "--json",
                              "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if A in ln]
    assert len(lines) == 1 and lines[0].startswith("mcstudy: note: ")
    assert "holds seeds 4-7, not 0-3; recomputing it" in lines[0]
    doc = json.loads(proc.stdout)
    want = mc.summary_dict(fresh[3])
    assert doc["estimators"]["linear"]["anees"] == want["estimators"]["linear"]["anees"]


def test_proven_json_round_trip_and_refusals(tmp_path):
    f = tmp_path / "a.json"
    ident = {"kind": "x", "scenario_hash": "a" * 64}
    write_proven_json(f, {"v": [1, 2]}, ident)
    assert read_proven_json(f, ident) == {"v": [1, 2]}
    with pytest.raises(Unproven, match="another scenario"):
        read_proven_json(f, {**ident, "scenario_hash": "b" * 64})
    f.write_text(f.read_text().replace("[1, 2]", "[1, 3]"))
    with pytest.raises(Unproven, match="checksum"):
        read_proven_json(f, ident)
    f.write_text(json.dumps({"v": [1, 2]}))
    with pytest.raises(Unproven, match="no proof"):
        read_proven_json(f, ident)
    f.write_text("{")
    with pytest.raises(Unproven, match="damaged"):
        read_proven_json(f, ident)
    save_arrays(tmp_path / "p.npz", {"x": np.arange(3)}, {"seeds": [0, 2, 3]})
    with np.load(tmp_path / "p.npz") as z:
        assert PROOF_KEY in z.files
    assert list(load_arrays(tmp_path / "p.npz")) == ["x"]
