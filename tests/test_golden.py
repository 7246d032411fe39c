"""The full report of a small scenario against a stored copy made before the layout move.

``tests/golden/`` holds what the pre-move code (commit 934df8e, the last one with the
single ``report.py``) wrote for ``tests/data/golden.toml``: every CSV and JSON of the
report, the normalized ``index.html``, the frames of each step (the study's output) and,
per figure, its pixel size and the SHA-256 of its PNG bytes (PNG output is deterministic
on one installation). The test runs the same scenario through today's code
(:func:`mcstudy.studies.pipeline.study` and :func:`mcstudy.report.build_report`) and
compares every number exactly. Only fields that are timing, dates, versions, the git
revision, paths or the code fingerprint are masked (:data:`MASKED_KEYS`,
:data:`MASKED_ITEMS`).

Regenerate (only when a change of numbers is intended and explained)::

    git worktree add /tmp/golden-src 934df8e
    PYTHONPATH=/tmp/golden-src python tests/test_golden.py --write tests/golden
"""

import base64
import hashlib
import json
import re
import sys
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "data" / "golden.toml"
GOLDEN = HERE / "golden"

#: JSON keys whose values are timing, dates or versions (masked at any depth).
MASKED_KEYS = {"wall_time_s", "compute_wall_s", "this_run_s", "computed_at", "version"}
#: Items of the provenance and scenario tables that name the machine, the time, a path,
#: a version, the git revision or the code fingerprint.
MASKED_ITEMS = {"git revision", "scenario file", "cache key", "written at (UTC)", "platform",
                "mcstudy version"}
MASK = "<masked>"
#: Figures redrawn without seaborn's figure-level functions (which draw through pyplot):
#: their data are compared through the tables and step frames, their PNG bytes are not.
REDRAWN = {"sigma_over_prior", "group_nees", "sweep_ratios_lines"}
STUDY_DOCS = {}  #: ``Study.to_dict()`` of the fresh run


def _masked_item(item):
    return item in MASKED_ITEMS or item.startswith("version of ")


def _mask_json(obj):
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if k in MASKED_KEYS:
                out[k] = MASK
            elif k == "provenance" and isinstance(v, dict):
                out[k] = {i: MASK if _masked_item(i) else x for i, x in v.items()}
            else:
                out[k] = _mask_json(v)
        return out
    if isinstance(obj, list):
        return [_mask_json(v) for v in obj]
    return obj


def _mask_csv(name, text):
    """Mask the value column of provenance/scenario items and the timing columns."""
    import csv
    import io
    rows = list(csv.reader(io.StringIO(text)))
    head = rows[0]
    for row in rows[1:]:
        if head == ["item", "value"] and _masked_item(row[0]):
            row[1] = MASK
        for j, col in enumerate(head):
            if col in MASKED_KEYS:
                row[j] = MASK
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def _png_info(data):
    return {"width": int.from_bytes(data[16:20], "big"),
            "height": int.from_bytes(data[20:24], "big"),
            "sha256": hashlib.sha256(data).hexdigest()}


def _normalize_html(text, figures):
    """Images as their figure name and hash, the provenance section's table cells out."""
    def img(m):
        data = base64.b64decode(m.group(1))
        return f'<img src="png:{hashlib.sha256(data).hexdigest()[:16]}"'
    text = re.sub(r'<img src="data:image/png;base64,([^"]+)"', img, text)
    start = text.index('<section id="provenance">')
    end = text.index("</section>", start)
    prov = re.sub(r"<td>[^<]*</td>", "<td></td>", text[start:end])
    return text[:start] + prov + text[end:]


def snapshot(out, study_frames):
    """Everything compared, as ``{relative path: text}`` (masked, normalized).

    Parameters
    ----------
    out : path
        The report folder.
    study_frames : dict
        ``{step: {frame name: CSV text}}``.
    """
    out = Path(out)
    snap = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        if rel.startswith(".cache") or not p.is_file():
            continue
        if p.suffix == ".csv":
            snap[rel] = _mask_csv(p.name, p.read_text())
        elif p.suffix == ".json":
            snap[rel] = json.dumps(_mask_json(json.loads(p.read_text())), indent=1) + "\n"
        elif p.suffix == ".md":
            snap[rel] = p.read_text()
    figures = {p.stem: _png_info(p.read_bytes()) for p in sorted((out / "figures").iterdir())}
    figures["report_root/sigma_over_prior"] = _png_info((out / "sigma_over_prior.png")
                                                        .read_bytes())
    snap["figures.json"] = json.dumps(figures, indent=1) + "\n"
    snap["index.html"] = _normalize_html((out / "index.html").read_text(encoding="utf-8"),
                                         figures)
    for step, frames in study_frames.items():
        for name, text in frames.items():
            snap[f"study/{step}/{name}.csv"] = text
    path = str(SCENARIO)
    return {k: v.replace(path, "<scenario>") for k, v in snap.items()}


def run_report(out):
    """The golden scenario's report into ``out`` with whichever mcstudy is importable:
    ``(out, study frames)``."""
    try:
        from mcstudy.io.scenario import load_scenario
        from mcstudy.report import build_report
        from mcstudy.studies.pipeline import study
    except ImportError:                       # the code before the split of the report
        try:
            from mcstudy.io.scenario import load_scenario
            from mcstudy.report.core import build_report
        except ImportError:                   # the code before the layout move
            from mcstudy.scenario import load_scenario

            from mcstudy.report import build_report
        build_report(load_scenario(SCENARIO), out, jobs=1)
        root = next((Path(out) / ".cache" / "report").glob("*-src*"))
        frames = {d.name: {p.stem: p.read_text() for p in sorted(d.glob("*.csv"))}
                  for d in sorted(root.iterdir()) if (d / "meta.json").is_file()}
        return out, frames
    st = study(load_scenario(SCENARIO), jobs=1, cache_dir=Path(out) / ".cache")
    build_report(st, out)
    STUDY_DOCS.update(st.to_dict())
    frames = {name: {n: df.to_csv(index=False) for n, df in sorted(data.frames.items())}
              for name, data in sorted(st.steps.items()) if data.frames}
    return out, frames


def write_golden(dest):
    dest = Path(dest)
    with tempfile.TemporaryDirectory() as tmp:
        out, frames = run_report(Path(tmp) / "out")
        snap = snapshot(out, frames)
    for rel, text in snap.items():
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        (dest / rel).write_text(text)
    print(f"wrote {len(snap)} files into {dest}")


def _stored():
    return {p.relative_to(GOLDEN).as_posix(): p.read_text() for p in sorted(GOLDEN.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def fresh(golden_serial_report):
    out, frames = golden_serial_report       # run_report's, shared with test_report_speed
    return snapshot(out, frames)


def test_the_same_files(fresh):
    assert sorted(fresh) == sorted(_stored())


@pytest.mark.parametrize("rel", sorted(k for k in _stored() if k.endswith((".csv", ".md"))))
def test_tables_are_identical(fresh, rel):
    """CSV text written from float64 is their shortest round-trip repr: equal text, equal
    numbers."""
    old, new = _stored()[rel].splitlines(), fresh[rel].splitlines()
    assert len(new) == len(old), rel
    for i, (a, b) in enumerate(zip(old, new)):
        assert a == b, f"{rel} line {i + 1}:\n  stored {a}\n  now    {b}"


def _extends(new, old, where="$"):
    """``new`` holds every key and value of ``old``, exactly; documents may gain keys (the
    public contract is extended, never reshaped), nothing else may change. Returns the
    first difference as text, or ''."""
    if isinstance(old, dict):
        if not isinstance(new, dict):
            return f"{where}: {type(new).__name__} instead of an object"
        for k, v in old.items():
            if k not in new:
                return f"{where}.{k}: missing"
            why = _extends(new[k], v, f"{where}.{k}")
            if why:
                return why
        return ""
    if isinstance(old, list):
        if not isinstance(new, list) or len(new) != len(old):
            return f"{where}: list of another length"
        for i, (a, b) in enumerate(zip(new, old)):
            why = _extends(a, b, f"{where}[{i}]")
            if why:
                return why
        return ""
    return "" if new == old else f"{where}: {new!r} instead of {old!r}"


def test_extends_catches_a_changed_or_missing_value():
    assert _extends({"a": [1, {"b": 2}], "new": 3}, {"a": [1, {"b": 2}]}) == ""
    assert _extends({"a": [1, {"b": 3}]}, {"a": [1, {"b": 2}]}) == "$.a[1].b: 3 instead of 2"
    assert _extends({"a": [1]}, {"a": [1], "c": 0}) == "$.c: missing"
    assert _extends({"a": [1, 2]}, {"a": [1]}) == "$.a: list of another length"


@pytest.mark.parametrize("rel", sorted(k for k in _stored() if k.endswith(".json")
                                       and k != "figures.json"))
def test_documents_are_identical(fresh, rel):
    """Every stored number is reproduced exactly; keys added since are allowed."""
    why = _extends(json.loads(fresh[rel]), json.loads(_stored()[rel]))
    assert not why, f"{rel}: {why}"


def test_study_to_dict_holds_the_documents_written(fresh):
    steps = STUDY_DOCS["steps"]
    names = {"covariance": "analyze"}
    assert list(steps) == ["covariance", "montecarlo", "observability", "flight", "sweep",
                           "closedloop"]
    for step, doc in steps.items():
        stored = json.loads(_stored()[f"data/{names.get(step, step)}.json"])
        why = _extends(_mask_json(json.loads(json.dumps(doc))), stored)
        assert not why, f"{step}: {why}"
    assert STUDY_DOCS["settings"]["tilts_deg"] == [10.0, 45.0]


def test_figures(fresh):
    old, new = json.loads(_stored()["figures.json"]), json.loads(fresh["figures.json"])
    assert list(new) == list(old)
    for name, info in old.items():
        if name.split("/")[-1] in REDRAWN:
            for k in ("width", "height"):       # the same figure, redrawn: about the size
                assert abs(new[name][k] - info[k]) <= 0.15 * info[k], (name, k)
        else:
            assert new[name] == info, name


def test_html_is_identical_apart_from_redrawn_figures(fresh):
    old, new = _stored()["index.html"], fresh["index.html"]
    pat = r'<img src="png:[0-9a-f]+" alt="([^"]*)" width="\d+" height="\d+">'
    figs = json.loads(_stored()["figures.json"])
    redrawn = {figs[n]["sha256"][:16] for n in REDRAWN if n in figs}

    def strip(text, hashes):
        def one(m):
            h = m.group(0).split("png:")[1][:16]
            return f'<img redrawn alt="{m.group(1)}">' if h in hashes else m.group(0)
        return re.sub(pat, one, text)
    new_hashes = {json.loads(fresh["figures.json"])[n]["sha256"][:16] for n in REDRAWN
                  if n in figs}
    a, b = strip(old, redrawn).splitlines(), strip(new, new_hashes).splitlines()
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b)):
        assert x == y, f"index.html line {i + 1}:\n  stored {x[:300]}\n  now    {y[:300]}"


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--write":
        sys.exit("usage: python tests/test_golden.py --write tests/golden")
    write_golden(sys.argv[2])
