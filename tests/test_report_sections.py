"""The report's section registry (:mod:`mcstudy.report.sections`): the page order, the
numbering, the navigation and the summary's headline findings derive from
:data:`~mcstudy.report.sections.SECTIONS`, and a section registered there is on the page
without any other change. Every check is exact and needs no study (the whole report with
a section added: tests/test_report_detection.py)."""

import re
from dataclasses import dataclass

from mcstudy.report import sections
from mcstudy.report.html import html_document
from mcstudy.report.sections import (
    SECTIONS,
    ReportContext,
    Section,
    applicable,
    headings,
    navigation,
    render,
    section_html,
    with_step,
)

#: the headings of a report with every optional step
ALL = {"summary": "1. Summary", "claims": "2. The paper's claims against ours",
       "observability": "3. Observability", "consistency": "4. Consistency",
       "flight": "5. Flight", "sensitivity": "6. Sensitivity",
       "closed-loop": "Closed-loop against open-loop calibration",
       "provenance": "7. Provenance",
       "robustness": "8. Robustness to unmodeled instrument errors",
       "detection": "9. Detection power of the residual verdict"}


@dataclass(frozen=True)
class FakeScenario:
    name: str = "fake"


def ctx(*steps):
    return ReportContext(page=None, scenario=FakeScenario(), steps=dict.fromkeys(steps))


def text(s):
    return lambda c: [{"kind": "p", "text": s}]


def test_ids_are_unique_and_every_section_renders_something():
    ids = [s.id for s in SECTIONS]
    assert len(ids) == len(set(ids))
    assert all(s.title and s.nav and callable(s.body) for s in SECTIONS)


def test_the_registry_numbers_the_sections_of_each_report():
    assert headings(applicable(ctx("robustness", "detection"))) == ALL
    assert list(headings(applicable(ctx()))) == list(ALL)[:8]
    without = headings(applicable(ctx("detection")))
    assert without["detection"] == "8. Detection power of the residual verdict"
    assert "robustness" not in without
    assert navigation(applicable(ctx("robustness")))[-2:] == (
        ("provenance", "Provenance"), ("robustness", "Robustness"))


def test_one_section_renders_numbered_as_on_its_page():
    html = section_html("closed-loop", ctx())
    assert html.startswith('<section id="closed-loop">\n<h2>Closed-loop against open-loop '
                           'calibration</h2>\n<p class="note">')


def test_a_registered_section_is_in_the_navigation_the_body_and_the_summary(monkeypatch):
    """A throwaway registry: the page follows it, the numbers skip the unnumbered
    section, the headline findings go by rank, and the section rendered after the page
    sees what ``after_page`` gave it."""
    registry = (
        Section("top", "Top", "Top", lambda c: [{"kind": "ul", "items": c.headlines}]),
        Section("a", "Alpha", "A", text("alpha body"), headlines=lambda c: ["line a"],
                headline_rank=2),
        Section("aside", "Aside", "Aside", text("aside body"), numbered=False),
        Section("late", "Late", "Late", lambda c: [{"kind": "p", "text": c.notes[0]}],
                after_page=True),
        Section("b", "Beta", "B", text("beta body"), applies=with_step("b"),
                headlines=lambda c: ["line b"], headline_rank=1),
        Section("c", "Gamma", "C", text("never"), applies=with_step("absent")),
    )
    monkeypatch.setattr(sections, "SECTIONS", registry)
    seen = []

    def after_page(c):
        seen.append(sorted(c.steps))
        return ReportContext(c.page, c.scenario, c.steps, notes=("late body",))

    nav, body, done = render(ctx("b"), after_page)
    assert done.notes == ("late body",)
    assert seen == [["b"]]
    assert nav == (("top", "Top"), ("a", "A"), ("aside", "Aside"), ("late", "Late"),
                   ("b", "B"))
    page = html_document(FakeScenario(), body, nav)
    assert re.findall(r'<a href="#([\w-]+)">', page) == [i for i, _ in nav]
    assert re.findall(r'<section id="([\w-]+)">', page) == [i for i, _ in nav]
    assert re.findall(r"<h2>([^<]+)</h2>", page) == ["1. Top", "2. Alpha", "Aside", "3. Late",
                                                     "4. Beta"]
    assert "<ul><li>line b</li><li>line a</li></ul>" in page
    assert "<p>late body</p>" in page and "never" not in page
