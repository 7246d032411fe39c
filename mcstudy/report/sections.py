"""The report's sections: one :class:`Section` each, listed once, in page order, in
:data:`SECTIONS`. The page order, the numbering ("3. Observability"), the navigation and
the headline findings of the summary all derive from that list; a section's body is a
function of the :class:`ReportContext` returning its parts (paragraphs, lists, notes,
tables and figures of :mod:`mcstudy.report.html`).

Adding a section is one module holding its body (and, if it has any, its headline
findings) and one :class:`Section` line in :data:`SECTIONS` (docs/developer/add-section.md).
"""

from collections.abc import Callable
from dataclasses import dataclass, replace

from mcstudy.report import claims, detection, html, provenance, robustness
from mcstudy.report.html import section


@dataclass(frozen=True)
class ReportContext:
    """What a section renders from.

    Attributes
    ----------
    page : mcstudy.report.html.HtmlPage
        Collects the tables (written as CSV) and embeds the figures.
    scenario : mcstudy.config.Scenario
    steps : dict
        Step name to :class:`mcstudy.studies.pipeline.StepData`, the steps that ran.
    claims : pandas.DataFrame or None
        The paper's claims against ours (:func:`mcstudy.report.claims.claims_frame`).
    notes : tuple of str
        What the report left out, and why.
    sweep_note : str or None
        Why the sweep was left out.
    headlines : tuple of str
        The headline findings of the applicable sections (:func:`headlines`), set before
        the bodies render.
    provenance, step_times : pandas.DataFrame or None
        The provenance and the wall time of each step
        (:func:`mcstudy.report.provenance.provenance_frames`), set for the sections
        rendered after the others (``Section.after_page``).
    """

    page: object
    scenario: object
    steps: dict
    claims: object = None
    notes: tuple = ()
    sweep_note: str | None = None
    headlines: tuple = ()
    provenance: object = None
    step_times: object = None


def always(ctx):
    """Every report has the section."""
    return True


def with_step(step):
    """A section that applies when the study ran ``step``."""
    def applies(ctx):
        return step in ctx.steps
    applies.__name__ = f"with_{step}"
    return applies


@dataclass(frozen=True)
class Section:
    """One section of the report.

    Attributes
    ----------
    id : str
        The section's HTML id and navigation anchor.
    title : str
        Its heading, without the number.
    nav : str
        Its label in the navigation.
    body : callable
        ``body(ctx)``: the section's parts (a list, see :mod:`mcstudy.report.html`).
    applies : callable
        ``applies(ctx)``: whether this report has the section (:func:`always` by
        default; :func:`with_step` for a section of an optional step).
    headlines : callable, optional
        ``headlines(ctx)``: its sentences among the summary's headline findings.
    headline_rank : int
        Where those sentences go among the headline findings (lowest first; equal ranks
        in page order).
    numbered : bool
        The heading carries the section's number (the numbered sections count 1, 2, ...
        in page order, the others are skipped).
    after_page : bool
        Rendered after the other sections, once the page's wall time is known
        (``ctx.provenance`` and ``ctx.step_times`` set): the provenance.
    """

    id: str
    title: str
    nav: str
    body: Callable
    applies: Callable = always
    headlines: Callable | None = None
    headline_rank: int = 100
    numbered: bool = True
    after_page: bool = False


#: The report's sections, in page order.
SECTIONS = (
    Section("summary", "Summary", "Summary", html.summary_parts),
    Section("claims", "The paper's claims against ours", "Paper vs ours", html.claims_parts,
            headlines=claims.claims_headlines, headline_rank=4),
    Section("observability", "Observability", "Observability", html.observability_parts,
            headlines=claims.observability_headlines, headline_rank=2),
    Section("consistency", "Consistency", "Consistency", html.consistency_parts,
            headlines=claims.consistency_headlines, headline_rank=1),
    Section("flight", "Flight", "Flight", html.flight_parts,
            headlines=claims.flight_headlines, headline_rank=3),
    Section("sensitivity", "Sensitivity", "Sensitivity", html.sensitivity_parts),
    Section("closed-loop", "Closed-loop against open-loop calibration", "Closed loop",
            html.closed_loop_parts, numbered=False),
    Section("provenance", "Provenance", "Provenance", provenance.provenance_parts,
            after_page=True),
    Section("robustness", "Robustness to unmodeled instrument errors", "Robustness",
            robustness.robustness_parts, applies=with_step("robustness")),
    Section("detection", "Detection power of the residual verdict", "Detection",
            detection.detection_parts, applies=with_step("detection")),
)


def applicable(ctx, sections=None):
    """The sections of this report, in page order (``sections``: :data:`SECTIONS` as it
    is when called)."""
    return [s for s in (SECTIONS if sections is None else sections) if s.applies(ctx)]


def headings(sections):
    """Section id to heading: ``"<n>. <title>"`` for the numbered sections (counted in
    the order given), the title for the others."""
    out, n = {}, 0
    for s in sections:
        n += s.numbered
        out[s.id] = f"{n}. {s.title}" if s.numbered else s.title
    return out


def navigation(sections):
    """The navigation: ``(id, label)`` per section, in the order given."""
    return tuple((s.id, s.nav) for s in sections)


def headlines(ctx, sections):
    """The summary's headline findings: each section's sentences, by ``headline_rank``
    then page order."""
    ranked = sorted((s for s in sections if s.headlines is not None),
                    key=lambda s: s.headline_rank)
    return tuple(line for s in ranked for line in s.headlines(ctx))


def render(ctx, after_page=lambda ctx: ctx, sections=None):
    """The page's sections as HTML.

    Parameters
    ----------
    ctx : ReportContext
    after_page : callable
        ``after_page(ctx)``: the context of the sections rendered last (``after_page``),
        called once the others are rendered (what the provenance reports).
    sections : sequence of Section, optional
        :data:`SECTIONS` by default.

    Returns
    -------
    nav : tuple
        ``(id, label)`` per section, for :func:`mcstudy.report.html.html_document`.
    bodies : list of str
        Each section's HTML, in page order.
    ctx : ReportContext
        The context the last sections rendered from (what ``after_page`` returned).
    """
    secs = applicable(ctx, sections)
    heads = headings(secs)
    ctx = replace(ctx, headlines=headlines(ctx, secs))
    out = {s.id: section(s.id, heads[s.id], s.body(ctx)) for s in secs if not s.after_page}
    late = after_page(ctx)
    out.update({s.id: section(s.id, heads[s.id], s.body(late)) for s in secs if s.after_page})
    return navigation(secs), [out[s.id] for s in secs], late


def section_html(sid, ctx, sections=None):
    """One section of this report as HTML, numbered as on the page (its body alone
    renders: a section rendered after the page needs ``ctx.provenance``)."""
    secs = applicable(ctx, sections)
    s = next(s for s in secs if s.id == sid)
    return section(s.id, headings(secs)[s.id], s.body(replace(ctx, headlines=())))
