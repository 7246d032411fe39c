"""The full report (``mcstudy report``): its files, the HTML, the tables, the cache, the
atomic write, bad input, and a real browser (headless Chromium).

The default tests run the golden scenario (three 200 s segments at 900 deg/h, 6 seeds, a
quarter-hour flight, a 2 x 2 sweep) once, cold, through the console script with
``--jobs 2``, and reuse its output.
"""

import csv
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from conftest import TINY, mcstudy_in_process

from mcstudy.config.scenario import ScenarioError
from mcstudy.io.atomic import atomic_directory
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT
from mcstudy.report import build
from mcstudy.report.cache import cache_key
from mcstudy.report.claims import labels_text
from mcstudy.report.html import CLOSED_LOOP_NOTE
from mcstudy.report.sections import ReportContext, section_html
from mcstudy.studies import settings

SECTION_IDS = ["summary", "claims", "observability", "consistency", "flight", "sensitivity",
               "closed-loop", "provenance"]
COMPUTING_STEPS = ["covariance", "montecarlo", "observability", "flight", "sweep", "closedloop"]


def write_scenario(folder, text=TINY, name="tiny.toml"):
    path = Path(folder) / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def cold(tiny_report):
    """One cold report of the tiny scenario through the console script (shared with
    tests/test_cli.py: :func:`conftest.tiny_report`): (process, scenario file, output
    folder)."""
    proc, scenario, out = tiny_report
    assert proc.returncode == 0, proc.stderr
    return proc, scenario, out


@pytest.fixture(scope="module")
def page(cold):
    return (cold[2] / "index.html").read_text(encoding="utf-8")


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------------------
# files


def test_writes_index_figures_tables_and_data(cold):
    proc, _, out = cold
    assert str(out) in proc.stdout
    for name in ("index.html", "covariance.csv", "covariance.md", "sigma_over_prior.png"):
        assert (out / name).is_file(), name
    assert {p.name for p in (out / "data").iterdir()} == {
        "analyze.json", "montecarlo.json", "observability.json", "flight.json", "sweep.json", "closedloop.json",
        "report.json"}
    for png in (out / "figures").iterdir():
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    # assembled beside the destination and moved into place: nothing else left there
    assert sorted(p.name for p in out.parent.iterdir()) == ["out", "tiny.toml"]


def test_no_progress_bar_when_stderr_is_not_a_terminal(cold):
    proc, _, _ = cold
    assert "seed/s" not in proc.stderr and "point/s" not in proc.stderr
    assert "%|" not in proc.stderr


def test_every_table_is_also_a_csv(cold, page):
    _, _, out = cold
    linked = set(re.findall(r'href="tables/([\w.-]+\.csv)"', page))
    written = {p.name for p in (out / "tables").iterdir()}
    assert linked and linked <= written
    assert page.count('<table class="dataframe data') == len(set(
        re.findall(r'<p class="caption">[^<]*<a href="tables/([\w.-]+\.csv)"', page)))
    for name in written:
        rows = read_csv(out / "tables" / name)
        assert rows, name


def test_every_figure_is_embedded_and_beside_the_html(cold, page):
    _, _, out = cold
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert len(srcs) == len(list((out / "figures").iterdir())) >= 12
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    for name in re.findall(r'href="figures/([\w.-]+\.png)"', page):
        assert (out / "figures" / name).is_file()


# --------------------------------------------------------------------------------------
# the HTML


class _Structure(HTMLParser):
    """Checks that tags nest and close properly, and collects ids and section texts."""

    VOID = {"meta", "img", "br", "hr", "link", "input", "source", "wbr"}

    def __init__(self):
        super().__init__()
        self.stack, self.errors, self.ids, self.sections = [], [], [], {}
        self.doctype = None
        self._section = None

    def handle_decl(self, decl):
        self.doctype = decl

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if "id" in attrs:
            self.ids.append(attrs["id"])
        if tag == "section":
            self._section = attrs.get("id")
            self.sections[self._section] = ""
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}> with open {self.stack[-3:]}")
            return
        self.stack.pop()
        if tag == "section":
            self._section = None

    def handle_data(self, data):
        if self._section is not None:
            self.sections[self._section] += data


def test_html_is_well_formed_html5(page):
    s = _Structure()
    s.feed(page)
    s.close()
    assert s.doctype == "DOCTYPE html"
    assert not s.errors, s.errors[:5]
    assert s.stack == []
    assert len(s.ids) == len(set(s.ids)), "ids must be unique"
    assert '<html lang="en">' in page and '<meta charset="utf-8">' in page
    assert "<title>mcstudy report: golden</title>" in page


def test_html_is_self_contained(page):
    assert "http://" not in page and "https://" not in page and "//cdn" not in page
    assert "@import" not in page and "@font-face" not in page
    assert not re.search(r'<(script|link|iframe)[^>]+(src|href)=', page)


def test_every_section_is_there_and_not_empty(page):
    s = _Structure()
    s.feed(page)
    assert list(s.sections) == SECTION_IDS
    for sid, text in s.sections.items():
        assert len(" ".join(text.split())) > 40, sid


def test_closed_loop_section_compares_the_schemes(page):
    assert "closed_loop.csv" in page and "closed_loop_ratios.csv" in page
    assert "Recommendation:" in page
    assert CLOSED_LOOP_NOTE not in page


def test_closed_loop_section_without_its_step_is_a_note():
    html = section_html("closed-loop", ReportContext(None, None, {}))
    assert CLOSED_LOOP_NOTE in html and 'class="note"' in html


# --------------------------------------------------------------------------------------
# the numbers come from the run


def test_claims_quote_the_paper_and_give_our_computed_figures(cold):
    _, _, out = cold
    rows = {r["topic"]: r for r in read_csv(out / "tables" / "claims.csv")}
    assert list(rows) == ["Which parameters are estimated", "Effect of tilt",
                          "Effect of segment count", "Flight RMS, uncalibrated",
                          "Flight RMS, calibrated"]
    assert rows["Flight RMS, uncalibrated"]["paper"] == "30 km at 1 h"
    assert rows["Flight RMS, calibrated"]["paper"] == "at most 1.2 km at 1 h"
    assert "zero offsets" in rows["Which parameters are estimated"]["paper"]
    flight = json.loads((out / "data" / "flight.json").read_text())
    for case in ("uncalibrated", "calibrated"):
        km = flight["rms_position_km"][case]
        assert f"{km:.3g} km" in rows[f"Flight RMS, {case}"]["mcstudy"]
    assert "0.25 h" in rows["Flight RMS, calibrated"]["explanation"]   # not the paper's 1 h
    obs = json.loads((out / "data" / "observability.json").read_text())
    df1 = next(p for p in obs["parameters"] if p["label"] == "df_1")["ratio"]
    assert f"df_1 {df1:.2f}" in rows["Which parameters are estimated"]["explanation"]
    for r in rows.values():
        assert r["verdict"] and r["assumptions"]


def test_tables_match_the_raw_results(cold):
    _, _, out = cold
    mc = json.loads((out / "data" / "montecarlo.json").read_text())
    assert mc["seeds"] == 6 and set(mc["estimators"]) == {"linear", "iterated"}
    anees = {r["estimator"]: r for r in read_csv(out / "tables" / "anees.csv")}
    for name, e in mc["estimators"].items():
        assert float(anees[name]["anees"]) == pytest.approx(e["anees"], rel=1e-12)
        assert anees[name]["consistent"] == str(e["consistent"])
    obs = read_csv(out / "tables" / "observability.csv")
    assert [r["label"] for r in obs] == list(LAYOUT.labels)
    cov = read_csv(out / "covariance.csv")
    for a, b in zip(obs, cov):
        assert float(a["ratio_cov"]) == pytest.approx(float(b["ratio"]), rel=1e-9)
    points = read_csv(out / "tables" / "sweep_points.csv")
    assert {(r["tilt_deg"], r["segments"]) for r in points} == {
        ("10.0", "1"), ("10.0", "3"), ("45.0", "1"), ("45.0", "3")}


def test_provenance(cold):
    _, scenario, out = cold
    prov = {r["item"]: r["value"] for r in read_csv(out / "tables" / "provenance.csv")}
    sc = load_scenario(scenario)
    assert prov["scenario hash (physical content)"] == sc.hash
    assert prov["master seed"] == "20091" and prov["seeds"] == "6"
    assert prov["mcstudy version"] and prov["git revision"]
    assert prov["version of numpy"][0].isdigit()
    times = read_csv(out / "tables" / "step_times.csv")
    assert [r["step"] for r in times] == COMPUTING_STEPS + ["figures", "page"]
    assert all(r["source"] == "computed" for r in times)


# --------------------------------------------------------------------------------------
# cache, atomic write


def test_warm_report_reuses_the_cache(cold, tmp_path):
    _, scenario, out = cold
    warm = tmp_path / "warm"
    shutil.copytree(out, warm)
    before = {n: (warm / "data" / f"{n}.json").read_text() for n in (
        "montecarlo", "observability", "flight", "sweep")}
    proc = mcstudy_in_process("report", scenario, "--out", warm)   # (the console script:
    assert proc.returncode == 0, proc.stderr                        # the cold fixture)
    times = {r["step"]: r for r in read_csv(warm / "tables" / "step_times.csv")}
    for step in COMPUTING_STEPS + ["figures"]:
        assert times[step]["source"] == "cache", step
        line = next(x for x in proc.stdout.splitlines()[1:] if x.split()[0] == step)
        assert "from cache" in line, line
    for n, text in before.items():
        assert (warm / "data" / f"{n}.json").read_text() == text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["warm"]


def test_cache_key_follows_the_scenario_and_the_seeds(cold, tmp_path):
    _, scenario, _ = cold
    a = load_scenario(scenario)
    b = load_scenario(write_scenario(tmp_path, TINY.replace(
        "latitude_deg = 50.0", "latitude_deg = 50.0    # a comment changes nothing"), "b.toml"))
    c = load_scenario(write_scenario(tmp_path, TINY.replace("seeds = 6", "seeds = 7"), "c.toml"))
    d = load_scenario(write_scenario(tmp_path, TINY.replace("latitude_deg = 50.0",
                                                            "latitude_deg = 51.0"), "d.toml"))
    assert cache_key(a) == cache_key(b)
    assert len({cache_key(x) for x in (a, c, d)}) == 3
    assert "seeds7" in cache_key(c)


def test_an_interrupted_report_leaves_the_old_one_whole(cold, tmp_path, monkeypatch):
    _, scenario, out = cold
    dest = tmp_path / "dest"
    shutil.copytree(out, dest)
    old = (dest / "index.html").read_bytes()
    real = build.write_outputs

    def write_then_fail(folder, *args):
        real(folder, *args)
        raise KeyboardInterrupt                     # as if stopped at the last moment
    monkeypatch.setattr(build, "write_outputs", write_then_fail)
    with pytest.raises(KeyboardInterrupt):
        build.build_report_for_scenario(load_scenario(scenario), dest)   # cached: no computation
    assert (dest / "index.html").read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dest"]


def test_foreign_entries_of_the_folder_are_kept(tmp_path):
    dest = tmp_path / "r"
    (dest / "montecarlo").mkdir(parents=True)
    (dest / "montecarlo" / "summary.json").write_text("{}")
    (dest / "index.html").write_text("old")
    with atomic_directory(dest, carry_over=True) as tmp:
        (tmp / "index.html").write_text("new")
    assert (dest / "index.html").read_text() == "new"
    assert (dest / "montecarlo" / "summary.json").read_text() == "{}"
    assert [p.name for p in tmp_path.iterdir()] == ["r"]


# --------------------------------------------------------------------------------------
# settings and bad input


def test_bad_report_key_is_one_line_exit_2_nothing_written(tmp_path):
    bad = write_scenario(tmp_path, TINY.replace("flight_validate_draws", "flight_validate_drws"),
                         "bad.toml")
    out = tmp_path / "reports" / "out"
    proc = mcstudy_in_process("report", bad, "--out", out, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    line = proc.stderr
    assert line.count("\n") == 1 and "Traceback" not in line
    assert str(bad) in line and "[report] flight_validate_drws" in line
    assert "did you mean 'flight_validate_draws'" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


@pytest.mark.parametrize("line,key", [
    ("sweep_tilt_deg = [10.0, true]", "sweep_tilt_deg"),
    ("sweep_tilt_deg = 10.0", "sweep_tilt_deg"),
    ("sweep_tilt_deg = [0.0]", "sweep_tilt_deg"),
    ("sweep_segments = [1, 4]", "sweep_segments"),
    ("sweep_segments = [1.5]", "sweep_segments"),
    ("flight_validate_draws = -1", "flight_validate_draws"),
])
def test_bad_report_values_name_the_key(tmp_path, line, key):
    text = TINY.split("[report]")[0] + "[report]\n" + line + "\n"
    path = write_scenario(tmp_path, text)
    with pytest.raises(ScenarioError, match=re.escape(f"[report] {key}:")) as e:
        settings.report_settings(load_scenario(path))
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_default_settings_fit_the_program(tmp_path):
    base = TINY.split("[report]")[0]
    s = settings.report_settings(load_scenario(write_scenario(tmp_path, base)))
    assert s.tilts_deg == settings.DEFAULT_TILTS_DEG and s.segments == (1, 2, 3)
    assert s.validate_draws == settings.DEFAULT_VALIDATE_DRAWS and not s.notes
    one = base.split("[[program]]")[0] + "[[program]]\naxis = \"z\"\nrate_deg_per_h = 900.0\n" \
        "duration_s = 200.0\n"
    s = settings.report_settings(load_scenario(write_scenario(tmp_path, one, "one.toml")))
    assert s.tilts_deg == () and s.segments == () and len(s.notes) == 2
    grid, note = settings.plan_sweep(load_scenario(tmp_path / "one.toml"), s)
    assert grid is None and "no sweep axis" in note


def test_labels_text_names_whole_groups():
    assert labels_text(["df_1", "df_2", "rho_3"]) == "rho_3, all of df (2)"
    assert labels_text([]) == "none"


# --------------------------------------------------------------------------------------
# a real browser


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def test_renders_in_headless_chromium(cold, tmp_path):
    browser = chromium()
    if browser is None:
        pytest.skip("Chromium not installed: no chromium, chromium-browser or google-chrome "
                    "on PATH (.ci/run installs the Debian package 'chromium')")
    _, _, out = cold
    proc = subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
         "--virtual-time-budget=10000", "--dump-dom", (out / "index.html").as_uri()],
        capture_output=True, text=True, timeout=120)
    dom = proc.stdout
    assert "<section" in dom, proc.stderr[-2000:]
    n_img = len(re.findall(r"<img ", (out / "index.html").read_text()))
    assert f'data-images-loaded="{n_img}/{n_img}"' in dom
    assert dom.count('data-loaded="yes"') == n_img and 'data-loaded="no"' not in dom
    s = _Structure()
    s.feed(dom)
    assert list(s.sections) == SECTION_IDS
    for sid, text in s.sections.items():
        assert len(" ".join(text.split())) > 40, sid


#: the specs test_figures_drawn_on_processes_are_the_serial_pngs draws on the pool
POOL_DRAWN = ("ratio_bars", "nees", "flight_rms", "program")


def test_figures_drawn_on_processes_are_the_serial_pngs(cold, tmp_path, monkeypatch):
    """``--jobs 2`` draws the figures the cache lacks on forked processes: the PNG bytes
    are those the cold report (``--jobs 1``, drawn in its own process) wrote, and all
    are there. The cache is the cold report's own without the figures of
    :data:`POOL_DRAWN`, which the pool draws (that every figure drawn on a forked
    process is the serial one is tests/test_report_speed.py's whole golden report)."""
    import os
    import shutil

    from mcstudy.report import figures
    from mcstudy.report.cache import ReportCache
    from mcstudy.studies import pipeline
    _, scenario, out = cold
    if len(os.sched_getaffinity(0)) < 2 or figures._pool_workers(2, 2) != 2:
        pytest.skip("needs 2 cores and the fork start method")
    st = pipeline.study(load_scenario(scenario), cache_dir=out / ".cache")   # cached steps
    shutil.copytree(out / ".cache" / "report", tmp_path / "report")
    cache = ReportCache(tmp_path / "report", st.cache_key)
    for spec in POOL_DRAWN:
        assert cache.load_figures(spec) is not None, spec
        shutil.rmtree(cache.figures / spec)
    calls = []
    real = figures._draw_on_pool
    monkeypatch.setattr(figures, "_draw_on_pool",
                        lambda steps, todo, workers: calls.append((list(todo), workers))
                        or real(steps, todo, workers))
    pngs = figures.render_figures(st.steps, cache, pipeline.RunContext(jobs=2))
    order = [spec for spec, _ in figures.figure_specs(st.steps)]
    assert calls == [([s for s in order if s in POOL_DRAWN], 2)]
    serial = {p.stem: p.read_bytes() for p in (out / "figures").glob("*.png")}
    assert set(pngs) == set(serial) and len(pngs) >= 10
    for name, data in pngs.items():
        assert data == serial[name], name
