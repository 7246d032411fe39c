"""Covariance analysis of whole programs: the paper program and structural properties."""

import numpy as np
import pytest

from mcstudy.estimation.covariance import analyze, analyze_model, normalized_model
from mcstudy.estimation.kalman import covariance_pass, information_posterior
from mcstudy.model.errormodel import LAYOUT


@pytest.fixture(scope="module")
def paper_result(paper):
    return analyze(paper.site, paper.sensors, paper.prior, paper.program)


def test_kalman_equals_information_form_on_paper_program(paper, paper_result):
    m = normalized_model(paper.site, paper.sensors, paper.prior, paper.program)
    info = information_posterior(m.phi_dyn, m.h, m.r, np.eye(23))
    sd_info = np.sqrt(np.diag(info)) * m.prior_sd
    # two algebraically equal forms; the information form loses ~1e-8 relative here
    np.testing.assert_allclose(paper_result.posterior_sd, sd_info, rtol=1e-6, atol=0)


def test_result_shapes_units_and_bounds(paper, paper_result):
    r = paper_result
    assert r.steps == 10800 and r.duration_s == 10800.0
    assert r.sd_history.shape == (10801, 23)
    np.testing.assert_allclose(r.sd_history[0], paper.prior.sd_si, rtol=1e-15)
    assert np.all(r.ratio > 0) and np.all(r.ratio <= 1.0 + 1e-12)
    np.testing.assert_allclose(r.p_final, r.p_final.T, rtol=0, atol=0)
    assert np.linalg.eigvalsh(r.correlation)[0] > 0
    np.testing.assert_allclose(np.diag(r.correlation), 1.0, rtol=1e-12)
    assert r.min_eigenvalue > 0
    assert abs(np.degrees(r.max_tilt_rad) - 45.0) < 1e-6
    # the paper's segments (0.75 h, 1.5 h, 0.75 h) and the health figures of the pass:
    # the smallest eigenvalue of the normalized covariance over the checks is at most the
    # final one's; an update's asymmetry before symmetrization is round-off
    np.testing.assert_array_equal(r.segment_boundaries_s, [0.0, 2700.0, 8100.0, 10800.0])
    final = np.linalg.eigvalsh(r.p_final / np.outer(r.prior_sd, r.prior_sd))[0]
    assert isinstance(r.min_eigenvalue, float) and r.min_eigenvalue <= final * (1 + 1e-9)
    assert isinstance(r.max_asymmetry, float) and 0.0 <= r.max_asymmetry < 1e-12


def test_constant_parameters_never_lose_information(paper_result):
    const = paper_result.ratio_history[:, 3:]
    assert np.all(np.diff(const, axis=0) <= 1e-12)


def test_level_tilts_are_seen_at_once(paper_result):
    """Physics check: at t = 1 s a level platform's tilts are measured to about
    noise / (g * sqrt(1 + (noise... ))) -- bounded by the zero offset they trade against."""
    r = paper_result.ratio_history[1]
    i1, i2, i3 = (LAYOUT.index(lbl) for lbl in ("beta_1", "beta_2", "beta_3"))
    assert r[i1] < 0.1 and r[i2] < 0.1          # horizontal tilts: from gravity at once
    assert r[i3] > 0.99                           # azimuth: not from one sample


@pytest.mark.parametrize("call, every", [
    (lambda m, s, prog: analyze(*s, prog), 60),                   # analyze's default
    (lambda m, s, prog: analyze(*s, prog, grid_every_s=30.0), 30),
    (lambda m, s, prog: analyze_model(m, prog, 1.0), 60),         # analyze_model's default
    (lambda m, s, prog: analyze_model(m, prog, 1.0, 59.6), 60),   # rounded, not truncated
    (lambda m, s, prog: analyze_model(m, prog, 2.0, 150.0), 75),  # the interval over the step
    (lambda m, s, prog: analyze_model(m, prog, 1.0, 0.2), 1),     # at least every step
])
def test_the_kept_grid_is_every_interval_and_the_result_is_the_pass(
        monkeypatch, site, sensors, prior, short_program, call, every):
    """The pass keeps the covariance at steps every, 2 every, ... N (every = the grid
    interval over the filter step, rounded, at least 1), and the result carries the
    pass's own figures and the program's segment boundaries."""
    from mcstudy.estimation import covariance
    seen = []

    def spy(*args, **kwargs):
        seen.append((list(kwargs["grid_steps"]), covariance_pass(*args, **kwargs)))
        return seen[-1][1]

    m = normalized_model(site, sensors, prior, short_program)
    monkeypatch.setattr(covariance, "covariance_pass", spy)
    r = call(m, (site, sensors, prior), short_program)
    n = m.disc.steps
    assert n == 1200 and len(seen) == 1
    grid, cp = seen[0]
    assert grid == list(range(every, n + 1, every))
    assert r.min_eigenvalue == cp.min_eigenvalue and r.max_asymmetry == cp.max_asymmetry
    assert r.gains_normalized is cp.gains
    np.testing.assert_array_equal(r.segment_boundaries_s, short_program.boundaries_s)


def _golden_analysis_text():
    from conftest import ROOT
    return (ROOT / "tests" / "golden" / "data" / "analyze.json").read_text()


def _small_scenario(extra=""):
    import tomllib

    from conftest import small_scenario_text

    from mcstudy.io.scenario import parse_scenario
    return parse_scenario(tomllib.loads(small_scenario_text("small-analysis", extra)),
                          "small.toml")


def test_analysis_figures_round_trip_through_their_document():
    """The typed covariance analysis and its document are one: to_dict() of from_dict()
    is the report's golden document to the byte once written, and from_dict() of a
    JSON-parsed to_dict() is the result, for a closed loop (its note) and for a truth
    that differs from the filter's model (true_sd, optimism, expected ANEES, mismatch);
    analysis_dict and AnalysisStudy.to_dict() are that document, and so is the document
    the suboptimal-filter analysis adds to the plain one (with_truth)."""
    import json

    from mcstudy.estimation.suboptimal import analyze_mismatch, with_truth
    from mcstudy.studies.analysis import (
        CLOSED_LOOP_NOTE,
        AnalysisFigures,
        analysis_dict,
    )
    from mcstudy.studies.api import analyze as analyze_study
    text = _golden_analysis_text()
    golden = AnalysisFigures.from_dict(json.loads(text))
    assert json.dumps(golden.to_dict(), indent=1) + "\n" == text
    assert golden.scheme is None and golden.health is None and golden.mismatch is None
    assert golden.parameters[0].true_sd is None and len(golden.parameters) == LAYOUT.n
    assert golden.segment_boundaries_s[0] == 0.0
    assert golden.segment_boundaries_s[-1] == golden.duration_s
    closed = _small_scenario('\n[calibration]\nscheme = "closed-loop"\n')
    noisy = _small_scenario("\n[truth]\naccel_noise_mgal_per_rthz = 16.0\n")
    for sc in (closed, noisy):
        res = analyze_study(sc)
        fig = res.figures
        doc = fig.to_dict()
        assert json.dumps(doc) == json.dumps(res.to_dict()) == json.dumps(with_truth(
            analysis_dict(sc, res.covariance), sc, analyze_mismatch(sc)))
        assert json.dumps(doc) == json.dumps(analysis_dict(sc, res.covariance, res.mismatch))
        back = AnalysisFigures.from_dict(json.loads(json.dumps(doc)))
        assert back == fig and back.to_dict() == doc
        assert [p.label for p in back.parameters] == list(LAYOUT.labels)
        assert back.parameters[0].true_sd > 0 and back.expected_anees > 0
    assert AnalysisFigures.of(closed, analyze_study(closed).covariance).note == CLOSED_LOOP_NOTE
    assert back.mismatch.roles == {} and back.mismatch.truth == noisy.truth.to_dict()
    assert back.note is None and back.health.checked_every_s == 60.0
