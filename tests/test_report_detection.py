"""The report's detection-power section (issue 16 item 5, ``[report] detection_records``),
the consistency section's effect sizes and ``mcstudy run``'s text leading with them
(issue 14), and the Ljung-Box statistic the residual verdict computes.

One report of a short program (720 s, 8 seeds, 3 records per source) runs once,
in-process, and the tests read its files. Every check here is exact (no statistical
claim is tested: the rates are read back, not judged).
"""

import csv
import json
import re

import numpy as np
import pytest
from conftest import mcstudy_in_process, small_scenario_text

from mcstudy.io.scenario import load_scenario

SMALL = small_scenario_text("small-detection", """\
[montecarlo]
seeds = 8
master_seed = 5
grid_every_s = 120
[flight]
duration_h = 0.25
[report]
sweep_tilt_deg = []
sweep_segments = []
flight_validate_draws = 0
detection_records = 3
""", head='description = "a short program for the detection section"\n')

SENTENCE = re.compile(r"an? (\w+) large enough to cost half the flight payoff \(([^ ]+) .*?\) "
                      r"is detected in (\d+)% of records \(95% interval (\d+)-(\d+)%\)")


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The small scenario's report: (output folder, scenario file, study)."""
    from mcstudy.report import build_report
    from mcstudy.studies.pipeline import study
    parent = tmp_path_factory.mktemp("detection")
    path = parent / "small.toml"
    path.write_text(SMALL)
    out = parent / "out"
    st = study(load_scenario(path), jobs=2, cache_dir=out / ".cache")
    build_report(st, out)
    return out, path, st


@pytest.fixture(scope="module")
def page(report):
    return (report[0] / "index.html").read_text(encoding="utf-8")


# --------------------------------------------------------------------------------------
# detection power


def test_the_detection_section_appears_with_its_table_figure_and_data(report, page):
    out = report[0]
    assert '<section id="detection">' in page and 'href="#detection"' in page
    assert "Detection power of the residual verdict" in page
    assert (out / "tables" / "detection.csv").is_file()
    assert (out / "figures" / "detection.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((out / "data" / "detection.json").read_text())
    assert doc["records_per_level"] == 3 and doc["estimator"] == "iterated"
    assert doc["limits_from"] == "tolerance"          # no robustness section here
    table = rows(out / "tables" / "detection.csv")
    from mcstudy.config.mismatch import SOURCES
    assert [r["source"] for r in table] == ["none", *SOURCES]
    assert all(int(r["records"]) == 3 for r in table)
    for r in table[1:]:                               # each source at its payoff limit
        assert float(r["of_payoff_limit"]) == 1.0
        assert float(r["level"]) == doc["limits"][r["source"]]["payoff"]
        assert float(r["rate"]) == int(r["rejected"]) / 3


def test_each_sentence_states_the_tables_number(report, page):
    out = report[0]
    doc = json.loads((out / "data" / "detection.json").read_text())
    table = {r["source"]: r for r in rows(out / "tables" / "detection.csv")}
    assert len(doc["sentences"]) == len(table) - 1
    for text in doc["sentences"]:
        m = SENTENCE.fullmatch(text)
        assert m, text
        src, level, pct, lo, hi = m.groups()
        r = table[src]
        assert int(pct) == round(100 * float(r["rate"]))
        assert (int(lo), int(hi)) == (round(100 * float(r["rate_ci_low"])),
                                      round(100 * float(r["rate_ci_high"])))
        assert float(level) == float(f"{float(r['level']):.3g}")
        assert (text[0].upper() + text[1:]).replace("'", "&#x27;") in page


def test_the_registry_gives_the_pages_order_numbers_and_navigation(report, page):
    from mcstudy.report.sections import ReportContext, applicable, headings
    secs = applicable(ReportContext(None, report[2].scenario, report[2].steps))
    ids = [s.id for s in secs]
    assert ids[-2:] == ["provenance", "detection"]    # no robustness section here
    assert re.findall(r'<nav><ul>(.*?)</ul></nav>', page) == ["".join(
        f'<li><a href="#{s.id}">{s.nav}</a></li>' for s in secs)]
    assert re.findall(r'<section id="([\w-]+)">\n<h2>([^<]+)</h2>', page) == [
        (i, h.replace("'", "&#x27;")) for i, h in headings(secs).items()]


def test_a_section_added_to_the_registry_is_on_the_page(report, tmp_path, monkeypatch):
    """One Section more in the registry (nothing else changed): in the navigation, in
    the body with the next number, and its headline among the summary's findings."""
    from mcstudy.report import build_report, sections
    from mcstudy.report.html import note
    from mcstudy.report.sections import Section
    out, _, st = report
    extra = Section("extra", "Extra check", "Extra",
                    lambda ctx: [note(f"{len(ctx.steps)} steps ran.")],
                    headlines=lambda ctx: ["Extra: one headline more."])
    monkeypatch.setattr(sections, "SECTIONS", (*sections.SECTIONS, extra))
    build_report(st, tmp_path / "out", cache_dir=out / ".cache")
    html = (tmp_path / "out" / "index.html").read_text(encoding="utf-8")
    assert html.index('<li><a href="#detection">Detection</a></li><li><a href="#extra">'
                      'Extra</a></li></ul></nav>') > 0
    assert html.endswith(f'<section id="extra">\n<h2>9. Extra check</h2>\n<p class="note">'
                         f'{len(st.steps)} steps ran.</p>\n</section>\n</main>\n</body>\n'
                         '</html>\n')
    summary = html[html.index('<section id="summary">'):html.index('<section id="claims">')]
    assert "<li>Extra: one headline more.</li></ul>" in summary


def test_a_warm_report_loads_the_detection_step_from_the_cache(report):
    from mcstudy.studies.pipeline import study
    out, path, cold = report
    warm = study(load_scenario(path), jobs=1, cache_dir=out / ".cache")
    assert warm.detection.meta["source"] == "cache"
    assert warm.detection.doc == json.loads(json.dumps(cold.detection.doc))


def test_detection_limits_given_are_used(monkeypatch):
    """The report's step passes the robustness section's limits: nothing is recomputed
    and the rows are placed against them."""
    from mcstudy.studies import detection
    sc = load_scenario_text(SMALL)
    key = "accel_bias_instability_mgal"
    limits = {key: {"consistency": None, "payoff": 300.0}}

    def no(*args, **kw):
        raise AssertionError("source_limits called although the limits were given")
    monkeypatch.setattr(detection, "source_limits", no)
    res = detection.detection_power(sc, sources=[key], records=1, limits=limits)
    assert [r["level"] for r in res.rows[1:]] == list(np.geomspace(3.0, 300.0, 5))
    res = detection.detection_power(sc, sources=[key], levels={key: [300.0]}, records=2,
                                    limits=limits)
    assert res.limits == limits
    assert [r["of_payoff_limit"] for r in res.rows] == [None, 1.0]
    (text,) = res.payoff_sentences()
    r = res.rows[1]
    assert text == (f"an {key} large enough to cost half the flight payoff (300 mGal, at "
                    "which the calibrated flight's RMS position error doubles) is detected "
                    f"in {100 * r['rate']:.0f}% of records (95% interval "
                    f"{100 * r['rate_ci'][0]:.0f}-{100 * r['rate_ci'][1]:.0f}%)")


def load_scenario_text(text, name="small.toml"):
    import tomllib

    from mcstudy.io.scenario import parse_scenario
    return parse_scenario(tomllib.loads(text), name)


@pytest.mark.parametrize("line,what", [
    ("detection_records = 0", "whole number >= 1"),
    ("detection_records = -2", "whole number >= 1"),
    ("detection_records = 2.5", "whole number >= 1"),
    ("detection_records = true", "whole number >= 1"),
    ('detection_records = "3"', "whole number >= 1"),
    ('robustness_detail = "some"', "expected one of 'full', 'limits'"),
    ("robustness_detail = 1", "expected one of 'full', 'limits'"),
])
def test_bad_report_values_name_the_file_section_and_key(tmp_path, line, what):
    from mcstudy.config.scenario import ScenarioError
    from mcstudy.studies.settings import report_settings
    path = tmp_path / "bad.toml"
    path.write_text(SMALL.replace("detection_records = 3", line))
    with pytest.raises(ScenarioError) as e:
        report_settings(load_scenario(path))
    key = line.split(" =")[0]
    text = str(e.value)
    assert text.startswith(f"{path}: [report] {key}: ") and what in text and "\n" not in text


@pytest.mark.parametrize("line", ["detection_records = 0", 'robustness_detail = "all"'])
def test_bad_report_value_is_one_line_exit_2_nothing_written(tmp_path, line):
    path = tmp_path / "bad.toml"
    path.write_text(SMALL.replace("detection_records = 3", line))
    proc = mcstudy_in_process("report", path, "--out", tmp_path / "out")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert str(path) in proc.stderr and f"[report] {line.split(' =')[0]}:" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_robustness_limits_only():
    """``robustness_detail = "limits"``: the ignoring filter's limits exactly as
    ``tolerance`` gives them, no considered / estimated limits, curves or optimism, and
    the section says what it left out and what its confirmation can tell. Exact: the
    2-seed confirmation is read back, not judged (no statistical claim, no false-alarm
    rate)."""
    from mcstudy.report.html import HtmlPage
    from mcstudy.report.sections import ReportContext, section_html
    from mcstudy.studies.pipeline import StepData
    from mcstudy.studies.robustness import robustness_study
    from mcstudy.studies.tolerance import tolerance
    sc = load_scenario_text(SMALL)
    src = ["accel_bias_instability_mgal", "gyro_drift_instability_deg_per_h"]
    doc, frames = robustness_study(sc, confirm_seeds=2, sources=src, detail="limits")
    assert doc["detail"] == "limits"
    assert all(len(frames[k]) == 0 for k in ("optimism", "payoff_curves", "roles"))
    ref = tolerance(sc, src, confirm_seeds=0, roles=())
    t = frames["tolerance"]
    assert list(t["payoff_limit"]) == [s.payoff_limit for s in ref.sources]
    assert list(t["consistency_limit"]) == [s.consistency_limit["iterated"]["level"]
                                            for s in ref.sources]
    assert t["considered_payoff_limit"].isna().all() and list(t["mc_seeds"]) == [2, 2]
    page = HtmlPage({})
    html = section_html("robustness",
                        ReportContext(page, sc, {"robustness": StepData(doc, frames)}))
    assert "robustness_detail = &quot;limits&quot;" in html and "tolerates" in html
    assert "confirmed by a Monte Carlo run of 2 seeds" in html
    assert set(page.tables) == {"robustness_tolerance"}


def test_ljung_box_is_statsmodels_bit_for_bit():
    """The residual verdict's Ljung-Box statistic and p-value are exactly those of
    statsmodels' ``acorr_ljungbox`` (contiguous and strided series, short and long)."""
    from statsmodels.stats.diagnostic import acorr_ljungbox

    from mcstudy.studies.residuals import ljung_box
    rng = np.random.default_rng(7)
    for n in (12, 50, 731, 10800):
        x = rng.standard_normal((n, 2)) * 3.0 + 0.5
        x[:, 1] += np.cumsum(x[:, 0]) * 0.01               # a correlated one
        lags = min(20, max(1, n // 5))
        for c in range(2):
            lb = acorr_ljungbox(x[:, c], lags=[lags], return_df=True)
            assert ljung_box(x[:, c], lags) == (float(lb["lb_stat"].iloc[0]),
                                                float(lb["lb_pvalue"].iloc[0]))


# --------------------------------------------------------------------------------------
# consistency: the effect size first (issue 14)


def test_consistency_tables_carry_the_effect_size_and_the_rates(report):
    out = report[0]
    mc = json.loads((out / "data" / "montecarlo.json").read_text())
    effect = rows(out / "tables" / "consistency_effect.csv")
    anees = {r["estimator"]: r for r in rows(out / "tables" / "anees.csv")}
    groups = {r["group"]: r for r in rows(out / "tables" / "group_nees.csv")}
    assert len(effect) == len(mc["estimators"]) * 8
    for r in effect:
        e = mc["estimators"][r["estimator"]]
        v = e if r["scope"] == "overall" else e["groups"][r["scope"]]
        assert float(r["inflation"]) == v["inflation"]
        assert [float(r["inflation_ci_low"]), float(r["inflation_ci_high"])] == \
            v["inflation_ci"]
        assert r["equivalent"] == str(v["equivalent"])
        assert [float(r["margin_low"]), float(r["margin_high"])] == [0.9025, 1.1025]
        assert float(r["anees"]) == v["anees"] and r["in_band"] == str(v["consistent"])
        assert float(r["band_false_alarm"]) == v["false_alarm"] == 0.05
        for c in ("0.9", "1.1"):
            assert float(r[f"band_power_inflation_{c}"]) == v["power"][f"inflation_{c}"]
    for n, e in mc["estimators"].items():
        a = anees[n]
        assert float(a["inflation"]) == e["inflation"]
        assert a["joint_consistent"] == str(e["joint"]["consistent"])
        assert float(a["joint_false_alarm"]) == e["joint"]["false_alarm"]
        for g, v in e["groups"].items():
            assert float(groups[g][f"{n}_inflation"]) == v["inflation"]
            assert float(groups[g][f"{n}_inflation_ci_high"]) == v["inflation_ci"][1]
            assert groups[g][f"{n}_equivalent"] == str(v["equivalent"])
    # the columns the tables had before are still the first ones, in their order
    assert list(anees["iterated"])[:9] == [
        "estimator", "seeds", "anees", "band_low", "band_high", "consistent",
        "expected_consistent", "diverged_seeds", "mean_iterations"]


def test_the_consistency_section_leads_with_the_effect_size(report, page):
    mc = json.loads((report[0] / "data" / "montecarlo.json").read_text())
    sec = page[page.index('<section id="consistency">'):]
    sec = sec[:sec.index("</section>")]
    items = re.findall(r"<li>(.*?)</li>", sec)
    assert len(items) == len(mc["estimators"])
    for item, (n, e) in zip(items, mc["estimators"].items()):
        lo, hi = e["inflation_ci"]
        assert item.startswith(f"{n}: NEES inflation {e['inflation']:.3g} (95% interval "
                               f"{lo:.3g}-{hi:.3g}); sigmas right within 5%")
        assert item.index("Per group") < item.index("Band verdict") < item.index("joint")
    assert sec.index("consistency_effect.csv") < sec.index("anees.csv")
    summary = page[page.index('<section id="summary">'):page.index('<section id="claims">')]
    assert "Consistency: the iterated estimator: NEES inflation" in summary


def test_run_text_leads_with_the_effect_size(tmp_path):
    """Exact: the text is compared with the same run's own document (6 seeds; no
    statistical claim, so no false-alarm rate)."""
    sc = tmp_path / "s.toml"
    sc.write_text(SMALL.split("[report]")[0])
    proc = mcstudy_in_process("run", sc, "--seeds", "6", "--estimator", "iterated", "--out",
                   tmp_path / "mc", "--quiet")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "mc" / "summary.json").read_text())
    e = doc["estimators"]["iterated"]
    lines = proc.stdout.splitlines()
    lo, hi = e["inflation_ci"]
    assert lines[1].startswith(f"iterated: NEES inflation {e['inflation']:.3f} (95% interval "
                               f"{lo:.3f}-{hi:.3f}; sigmas right within 5%: ")
    assert lines[2].startswith("  band (false alarm 0.05; power ") and "ANEES" in lines[2]
    assert lines[3].startswith("  joint verdict") and lines[3].endswith(
        "consistent" if e["joint"]["consistent"] else "INCONSISTENT")
