"""The full report of a small scenario against a stored copy, within the equality contract.

``tests/golden/`` holds what mcstudy wrote for ``tests/data/golden.toml``: every CSV and
JSON of the report, the normalized ``index.html``, the frames of each step (the study's
output) and, per figure, its pixel size. The test runs the same scenario through today's
code (:func:`mcstudy.studies.pipeline.study` and :func:`mcstudy.report.build_report`) and
compares it with the stored copy as ``docs/theory/equality.md`` states: keys, text,
integers, verdicts, counts and shapes exactly; every floating-point number within the
tolerance of its kind (:func:`tolerance`), through the one comparison of
``tests/equality.py``. PNG bytes are not a golden (they follow the CPU's round-off): a
figure is compared by its size, and its data through the tables and step frames. Fields
that are timing, dates, versions, the git revision, paths or the code fingerprint are
masked (:data:`MASKED_KEYS`, :data:`MASKED_ITEMS`).

Regenerate (only when a change of numbers is intended and explained): ::

    .venv/bin/python tests/test_golden.py --check    # what changed, and by how much
    .venv/bin/python tests/test_golden.py --write    # the same, then rewrites tests/golden/

Both print every difference beyond tolerance and, per file, the largest relative change of
any number; review them before committing the new copy.
"""

import base64
import hashlib
import json
import re
import sys
import tempfile
from pathlib import Path

import pytest
from equality import (
    Tolerance,
    csv_differences,
    csv_max_relative,
    differences,
    max_relative,
    text_differences,
)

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


def snapshot(out, study_frames, scenario=SCENARIO):
    """Everything compared, as ``{relative path: text}`` (masked, normalized).

    Parameters
    ----------
    out : path
        The report folder.
    study_frames : dict
        ``{step: {frame name: CSV text}}``.
    scenario : path
        The scenario file the report was made of (its path is masked).
    """
    out = Path(out)
    snap = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        # the cache and the manifest of what mcstudy wrote (docs/guide/input-ranges.md)
        if rel.startswith((".cache", ".mcstudy-")) or not p.is_file():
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
    path = str(scenario)
    return {k: v.replace(path, "<scenario>") for k, v in snap.items()}


def run_report(out):
    """The golden scenario's report into ``out``: ``(out, study frames)``."""
    from mcstudy.io.scenario import load_scenario
    from mcstudy.report import build_report
    from mcstudy.studies.pipeline import study
    st = study(load_scenario(SCENARIO), jobs=1, cache_dir=Path(out) / ".cache")
    build_report(st, out)
    STUDY_DOCS.update(st.to_dict())
    frames = {name: {n: df.to_csv(index=False) for n, df in sorted(data.frames.items())}
              for name, data in sorted(st.steps.items()) if data.frames}
    return out, frames


#: Deterministic figures (covariance analysis, observability, sweep, flight covariance).
#: The golden program's three segments are alike (900 deg/h, 200 s each), so it has exact
#: null directions; round-off breaks that symmetry at the ulp level and the posterior of
#: the directions next to them moves about 5e5 times as much (4-ulp inputs move a
#: posterior sd by 3.9e-10): relative 1e-8 is 50 ulps of input round-off through that.
COVARIANCE = Tolerance(1e-8, 0.0, "ulp round-off times the ~5e5 amplification of the "
                       "nearly-null directions")
#: Monte Carlo figures: the same amplification, then the estimators (the linear filter's
#: NEES of 3e4 against the nonlinear truth, the iterated estimator's stopping rule) and
#: averages of 6 seeds; 4-ulp inputs move them by up to 6e-8.
MONTE_CARLO = Tolerance(1e-6, 0.0, "the estimators amplify input round-off ~6e7 times")
#: Differences of nearly equal figures (relative differences, such as the flight
#: validation's linear against nonlinear, 1e-4), shares of an error budget and
#: correlation coefficients: absolute, since each is a fraction of a whole known to
#: relative 1e-8 (a small share or correlation is the difference of large terms).
DIFFERENCE = Tolerance(0.0, 1e-8, "a fraction of a whole known to 1e-8 relative")
#: Eigenvalues of the prior-normalized information along the weak directions: absolute,
#: since each is known to the round-off of the largest (about 700 here, a ratio of 0.037)
#: times the amplification above; measured 3.5e-10 between two machines.
EIGENVALUE = Tolerance(1e-8, 1e-8, "round-off of the largest eigenvalue, ~700")
#: Coefficients of the weak directions (eigenvectors whose eigenvalues are 5e-6 apart):
#: an eigenvector moves by the matrix's round-off over the gap, about 1e-10 / 5e-6.
DIRECTION = Tolerance(0.0, 1e-4, "eigenvectors of eigenvalues 5e-6 apart")
#: The projector onto the exact null space against the stored one (largest entry of the
#: difference): the null space is 1e-5 from the weakest observable directions in ratio,
#: and its basis is printed to terms of 1e-6 and above.
NULL_SPACE_ATOL = 1e-4

#: Files whose numbers come out of the Monte Carlo estimators.
MONTE_CARLO_FILES = {
    "data/montecarlo.json", "data/closedloop.json", "tables/anees.csv",
    "tables/group_nees.csv", "tables/consistency_effect.csv", "tables/closed_loop.csv",
    "tables/consistency_parameters.csv", "tables/end_to_end.csv"}
MONTE_CARLO_WORDS = ("montecarlo", "mc_", "nees", "inflation", "end_to_end", "rms_over_sd",
                     "seeds", "monte_carlo")


def tolerance(rel, where):
    """The :class:`~equality.Tolerance` of the number at ``where`` (a JSON path or a CSV
    column) of the file ``rel``."""
    w = where.lower()
    if any(k in w for k in ("relative_difference", "share", "budget", "correlation",
                            "validation")):
        return DIFFERENCE
    if "coef" in w:
        return DIRECTION
    if "eigenvalue" in w:
        return EIGENVALUE
    if rel in MONTE_CARLO_FILES or any(k in rel.lower() or k in w for k in MONTE_CARLO_WORDS):
        return MONTE_CARLO
    return COVARIANCE


#: A printed linear combination of parameters (``0.51 gamma_11 + 0.51 gamma_13 - 0.46 nu_1``).
COMBINATION = re.compile(r"-?\d[\d.]*(?:e[-+]?\d+)? (?:(?:beta|gamma|nu|rho|delta|df)_\d+"
                         r"|alpha)(?: [-+] \d[\d.]*(?:e[-+]?\d+)? (?:(?:beta|gamma|nu|"
                         r"rho|delta|df)_\d+|alpha))*")


def _canonical_combination(text):
    """A printed combination with its terms in label order (terms of nearly equal size
    swap places under round-off)."""
    terms = []
    parts = re.findall(r"([-+]?) ?(\d[\d.]*(?:e[-+]?\d+)?) ((?:beta|gamma|nu|rho|delta|df)_"
                       r"\d+|alpha)", text)
    for sign, coef, label in parts:
        terms.append((label, ("-" if sign == "-" else "") + coef))
    return " + ".join(f"{c} {lbl}" for lbl, c in sorted(terms))


def _canonical_text(text, nulls):
    """``text`` with every exact null direction's combination masked (``nulls``: the
    combinations of that report) and every other combination in canonical order."""
    for c in sorted(nulls, key=len, reverse=True):
        text = text.replace(c, "<exact null direction>")
    return COMBINATION.sub(lambda m: _canonical_combination(m.group(0)), text)


def _null_combinations(snap):
    doc = json.loads(snap["data/observability.json"])
    return {d["combination"] for lst in _null_lists(doc) for d in lst}


def _null_lists(doc):
    """The observability document's lists that hold exact null directions."""
    lists = [[d for d in doc["weak_directions"] if d["exact_null"]]]
    if doc.get("earth_rate_off"):
        lists.append(doc["earth_rate_off"]["exact_null_directions"])
    return lists


def null_projectors(doc):
    """The projector onto each exact null space of an observability document (built from
    the printed terms of its basis), as 23 x 23 arrays."""
    import numpy as np

    from mcstudy.model.errormodel import LAYOUT
    out = []
    for lst in _null_lists(doc):
        v = np.zeros((len(lst), len(LAYOUT.labels)))
        for i, d in enumerate(lst):
            for t in d["terms"]:
                v[i, LAYOUT.labels.index(t["label"])] = t["coef"]
        q = np.linalg.qr(v.T)[0] if len(lst) else np.zeros((len(LAYOUT.labels), 0))
        out.append(q @ q.T)
    return out


def _canonical_observability(doc):
    """The observability document with the exact null directions (a basis of their space:
    any rotation of it is as right, see :func:`null_projectors`) reduced to their count,
    the terms of the other directions in label order and the stationary unobservable
    vectors in sorted order."""
    doc = json.loads(json.dumps(doc))

    def weak(lst):
        out = []
        for d in lst:
            if d["exact_null"]:
                out.append({"exact_null": True, "ratio": d["ratio"]})
            else:
                d["terms"] = sorted(d["terms"], key=lambda t: t["label"])
                d["combination"] = _canonical_combination(d["combination"])
                out.append(d)
        return out
    doc["weak_directions"] = weak(doc["weak_directions"])
    if "stationary" in doc:
        doc["stationary"]["unobservable"] = sorted(doc["stationary"]["unobservable"])
    e = doc.get("earth_rate_off")
    if e:
        e["exact_null_directions"] = len(e["exact_null_directions"])
        e["weak_directions"] = weak(e["weak_directions"])
        if "stationary" in e:
            e["stationary"]["unobservable"] = sorted(e["stationary"]["unobservable"])
    return doc


def _figure_sizes(text):
    return {k: {"width": v["width"], "height": v["height"]}
            for k, v in json.loads(text).items()}


def _strip_png_hashes(text):
    return re.sub(r'<img src="png:[0-9a-f]+"', '<img src="png"', text)


def compare(new, old):
    """Every difference of a snapshot ``new`` from a stored ``old`` beyond the contract:
    ``{relative path: [lines]}`` (empty when they agree)."""
    out = {}
    missing = sorted(set(old) - set(new))
    extra = sorted(set(new) - set(old))
    if missing or extra:
        out["(files)"] = [f"missing {m}" for m in missing] + [f"new {e}" for e in extra]
    nulls_new, nulls_old = _null_combinations(new), _null_combinations(old)
    for rel in sorted(set(old) & set(new)):
        a, b = new[rel], old[rel]
        tol = lambda where, rel=rel: tolerance(rel, where)   # noqa: E731
        if rel == "figures.json":
            why = differences(_figure_sizes(a), _figure_sizes(b), COVARIANCE, "figures")
        elif rel == "data/observability.json":
            da, db = json.loads(a), json.loads(b)
            why = _null_space_differences(da, db) + differences(
                _canonical_observability(da), _canonical_observability(db), tol, rel)
        elif rel.endswith(".json"):
            why = differences(json.loads(a), json.loads(b), tol, rel)
        elif rel.endswith(".csv"):
            why = csv_differences(_canonical_text(a, nulls_new), _canonical_text(b, nulls_old),
                                  tol, rel)
        else:
            if rel == "index.html":
                a, b = _strip_png_hashes(a), _strip_png_hashes(b)
            why = text_differences(_canonical_text(a, nulls_new), _canonical_text(b, nulls_old),
                                   tol(""), rel)
        if why:
            out[rel] = why
    return out


def _null_space_differences(new, old):
    import numpy as np
    pa, pb = null_projectors(new), null_projectors(old)
    if [p.trace().round() for p in pa] != [p.trace().round() for p in pb]:
        return ["exact null spaces of another dimension"]
    worst = max((float(np.abs(x - y).max()) for x, y in zip(pa, pb)), default=0.0)
    if worst > NULL_SPACE_ATOL:
        return [f"exact null space moved by {worst:.2g} (tolerance {NULL_SPACE_ATOL:g})"]
    return []


def summary(new, old):
    """Per file, the largest relative change of any number (for the regeneration
    command): ``[(relative path, relative change, where)]``."""
    rows = []
    for rel in sorted(set(old) & set(new)):
        if new[rel] == old[rel]:
            continue
        if rel.endswith(".json"):
            r, where = max_relative(json.loads(new[rel]), json.loads(old[rel]))
        elif rel.endswith(".csv"):
            r, where = csv_max_relative(new[rel], old[rel])
        else:
            r, where = float("nan"), "text"
        rows.append((rel, r, where))
    return rows


def _stored_snapshot():
    return {p.relative_to(GOLDEN).as_posix(): p.read_text() for p in sorted(GOLDEN.rglob("*"))
            if p.is_file()}


def _unperturbed_hash(snap):
    """Under the portability run (``MCSTUDY_PERTURB_ULPS``, ``make test-portable``) the
    scenario's inputs are moved by a few ulps, and so is its hash (of the inputs, not a
    computed figure): the snapshot then names the unperturbed inputs' hash instead."""
    import os

    from mcstudy.io.scenario import PERTURB_ENV, load_scenario
    if not os.environ.get(PERTURB_ENV):
        return snap
    moved = load_scenario(SCENARIO).hash
    ulps = os.environ.pop(PERTURB_ENV)
    try:
        plain = load_scenario(SCENARIO).hash
    finally:
        os.environ[PERTURB_ENV] = ulps
    return {k: v.replace(moved, plain) for k, v in snap.items()}


def _for_storage(snap):
    """What is stored: the snapshot without the PNG hashes (not a golden)."""
    snap = dict(snap)
    snap["figures.json"] = json.dumps(_figure_sizes(snap["figures.json"]), indent=1) + "\n"
    snap["index.html"] = _strip_png_hashes(snap["index.html"])
    return snap


def regenerate(write):
    """Compute today's snapshot, print what changed against the stored one and by how
    much, and with ``write`` replace the stored copy. Returns the exit status."""
    import os

    from mcstudy.io.scenario import PERTURB_ENV
    if write and os.environ.get(PERTURB_ENV):
        print(f"refusing to write a golden copy with {PERTURB_ENV} set")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out, frames = run_report(Path(tmp) / "out")
        snap = _unperturbed_hash(_for_storage(snapshot(out, frames)))
    old = _stored_snapshot()
    beyond = compare(snap, old)
    for rel, lines in beyond.items():
        print(f"beyond tolerance: {rel}")
        for line in lines:
            print(f"  {line}")
    for rel, r, where in summary(snap, old):
        print(f"changed: {rel}: largest relative change {r:.3g} ({where})")
    print(f"{len(beyond)} files beyond tolerance, {len(snap)} files")
    if write:
        for p in GOLDEN.rglob("*"):
            if p.is_file() and p.relative_to(GOLDEN).as_posix() not in snap:
                p.unlink()
        for rel, text in snap.items():
            (GOLDEN / rel).parent.mkdir(parents=True, exist_ok=True)
            (GOLDEN / rel).write_text(text)
        print(f"wrote {len(snap)} files into {GOLDEN}")
    return 1 if beyond and not write else 0


@pytest.fixture(scope="module")
def fresh(golden_serial_report):
    out, frames = golden_serial_report       # run_report's, shared with test_report_speed
    return _unperturbed_hash(_for_storage(snapshot(out, frames)))


@pytest.fixture(scope="module")
def stored():
    return _stored_snapshot()


def test_the_same_files(fresh, stored):
    assert sorted(fresh) == sorted(stored)


@pytest.mark.parametrize("rel", sorted(_stored_snapshot()))
def test_every_file_within_the_contract(fresh, stored, rel):
    """Text, keys, integers and sizes exactly; every float within :func:`tolerance`."""
    why = compare({rel: fresh[rel], "data/observability.json": fresh["data/observability.json"]},
                  {rel: stored[rel], "data/observability.json": stored["data/observability.json"]})
    why = why.get(rel, [])
    assert not why, "\n".join(why)


def test_study_to_dict_holds_the_documents_written(fresh, stored):
    steps = STUDY_DOCS["steps"]
    names = {"covariance": "analyze"}
    assert list(steps) == ["covariance", "montecarlo", "observability", "flight", "sweep",
                           "closedloop"]
    for step, doc in steps.items():
        rel = f"data/{names.get(step, step)}.json"
        new = _unperturbed_hash({rel: json.dumps(_mask_json(json.loads(json.dumps(doc)))),
                                 "data/observability.json": fresh["data/observability.json"]})
        if step == "observability":
            new["data/observability.json"] = new[rel]
        why = compare(new, {rel: stored[rel],
                            "data/observability.json": stored["data/observability.json"]})
        assert not why.get(rel), f"{step}: {why.get(rel)}"
    assert STUDY_DOCS["settings"]["tilts_deg"] == [10.0, 45.0]


def test_the_contract_catches_a_changed_number(stored):
    """A number changed beyond its tolerance in a table, a document or the page, a
    changed word, a changed integer and a rotated null space are each reported; a change
    within tolerance and a reordered null basis are not."""
    import numpy as np
    base = dict(stored)
    assert compare(base, stored) == {}
    rel = "study/covariance/parameters.csv"
    lines = base[rel].splitlines()
    head, row = lines[0].split(","), lines[1].split(",")
    j = head.index("posterior_sd")
    x = float(row[j])
    for factor, caught in ((1 + 1e-9, False), (1 + 1e-6, True)):
        row2 = list(row)
        row2[j] = repr(x * factor)
        changed = dict(base, **{rel: "\n".join([lines[0], ",".join(row2)] + lines[2:]) + "\n"})
        assert (rel in compare(changed, stored)) is caught, factor
    doc = json.loads(base["data/montecarlo.json"])
    doc["estimators"]["iterated"]["anees"] *= 1 + 1e-4
    assert "data/montecarlo.json" in compare(dict(base, **{"data/montecarlo.json":
                                                           json.dumps(doc)}), stored)
    doc = json.loads(base["data/montecarlo.json"])
    doc["estimators"]["iterated"]["consistent"] = not doc["estimators"]["iterated"]["consistent"]
    assert "data/montecarlo.json" in compare(dict(base, **{"data/montecarlo.json":
                                                           json.dumps(doc)}), stored)
    html = base["index.html"].replace("exact null directions", "exact zero directions", 1)
    assert "index.html" in compare(dict(base, **{"index.html": html}), stored)
    obs = json.loads(base["data/observability.json"])
    nulls = obs["earth_rate_off"]["exact_null_directions"]
    obs["earth_rate_off"]["exact_null_directions"] = nulls[::-1]          # another basis
    assert "data/observability.json" not in compare(
        dict(base, **{"data/observability.json": json.dumps(obs)}), stored)
    terms = nulls[0]["terms"]
    terms[0]["coef"], terms[-1]["coef"] = terms[-1]["coef"], terms[0]["coef"]  # another space
    obs["earth_rate_off"]["exact_null_directions"] = nulls
    assert "data/observability.json" in compare(
        dict(base, **{"data/observability.json": json.dumps(obs)}), stored)
    doc = json.loads(stored["data/observability.json"])
    for p, lst in zip(null_projectors(doc), _null_lists(doc)):   # projectors of the spans
        np.testing.assert_allclose(p @ p, p, atol=1e-12)
        assert round(float(np.trace(p))) == len(lst)


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in ("--write", "--check"):
        sys.exit("usage: python tests/test_golden.py --check | --write")
    sys.path.insert(0, str(HERE))
    sys.exit(regenerate(sys.argv[1] == "--write"))
