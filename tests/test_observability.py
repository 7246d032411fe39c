"""Observability views: known null spaces, the stationary baseline, budgets, verdicts."""

import json

import numpy as np
import pytest
from conftest import ROOT, mcstudy_in_process

from mcstudy.config.scenario import Program, Segment
from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.kalman import covariance_pass, information_matrix
from mcstudy.model.errormodel import LAYOUT
from mcstudy.studies.observability import (
    analyze_observability,
    earth_rate_off,
    first_below,
    format_terms,
    information_directions,
    null_space_basis,
    observability_matrix,
    sparse_basis,
    stationary_baseline,
    verdict_of,
)


def test_hand_made_system_with_a_sum_null_space():
    """Three constant states; the first two enter only as their sum: the information
    view finds exactly the direction (1, -1, 0) / sqrt 2 as an exact null."""
    rng = np.random.default_rng(0)
    n_steps = 50
    phi = np.zeros((n_steps, 1, 3))
    phi[:, 0, 0] = 1.0                               # state 0 'moves' with identity
    h = np.zeros((n_steps, 1, 3))
    a = rng.standard_normal(n_steps)
    h[:, 0, 0] = h[:, 0, 1] = a
    h[:, 0, 2] = rng.standard_normal(n_steps)
    dirs = information_directions(information_matrix(phi, h, np.array([0.3])))
    null = [d for d in dirs if d.exact_null]
    assert len(null) == 1
    v = null[0].vector * np.sign(null[0].vector[0])
    np.testing.assert_allclose(v, [2**-0.5, -(2**-0.5), 0.0], atol=1e-12)
    assert null[0].ratio == pytest.approx(1.0)
    assert all(d.ratio < 0.5 for d in dirs if not d.exact_null)


def test_observability_matrix_is_the_stacked_powers_of_a(paper):
    """The stationary baseline's observability matrix (python-control's ``obsv``) is
    ``[H; H A; ...; H A^(n-1)]`` with each power of ``A`` formed independently, within a
    relative 1e-12 of the largest entry of each block row, for its own pair (A, H) and
    for random pairs of other shapes (a 1-D ``H`` is one row)."""
    from mcstudy.model.errormodel import continuous_matrix, measurement_matrix
    site, sd = paper.site, paper.prior.sd_si
    a = continuous_matrix(site.omega_x, site.f_x) * sd[None, :] / sd[:, None] / (
        site.earth_rate_rad_per_s)
    h = measurement_matrix(site.f_x) * sd
    rng = np.random.default_rng(3)
    for aa, hh in [(a, h), (rng.normal(size=(5, 5)), rng.normal(size=(3, 5))),
                   (rng.normal(size=(4, 4)), rng.normal(size=4))]:
        hh2 = np.atleast_2d(hh)
        n, p = aa.shape[0], hh2.shape[0]
        got = observability_matrix(aa, hh)
        assert got.shape == (n * p, n) and got.dtype == np.float64
        for k in range(n):
            want = hh2 @ np.linalg.matrix_power(aa, k)
            block = got[k * p:(k + 1) * p]
            np.testing.assert_allclose(block, want, rtol=0,
                                       atol=1e-12 * max(np.abs(want).max(), 1e-300))


def test_stationary_rank_equals_information_rank(paper):
    st = stationary_baseline(paper.site, paper.prior)
    hold = Program((Segment((0.0, 0.0, 0.0), 10800.0),))
    m = normalized_model(paper.site, paper.sensors, paper.prior, hold)
    dirs = information_directions(information_matrix(m.phi_dyn, m.h, m.r))
    assert st.rank == sum(not d.exact_null for d in dirs)
    assert st.rank == 5          # two tilts-with-offsets, two tilt rates, one azimuth rate
    assert st.unobservable.shape == (23, 18)
    # the unobservable subspace is the info matrix's null space
    null = null_space_basis(dirs)
    proj = null @ np.linalg.pinv(null)
    np.testing.assert_allclose(proj @ st.unobservable, st.unobservable, atol=1e-8)
    # the accelerometer scale errors and alpha are invisible when level and still
    for lbl in ("delta_1", "delta_2", "alpha"):
        e = np.zeros(23)
        e[LAYOUT.index(lbl)] = 1.0
        np.testing.assert_allclose(proj @ e, e, atol=1e-8)


def test_earth_rate_off_exposes_the_known_null_directions(paper):
    res = analyze_observability(earth_rate_off(paper), noise_factors=())
    null = null_space_basis(res.directions)
    assert null.shape[1] == 4
    proj = null @ np.linalg.pinv(null)
    # eigenvectors of a cluster at round-off are accurate to about eps * lambda_max / gap;
    # the next eigenvalue is 3e-12 lambda_max, so allow 1e-5 (measured: 3e-8)
    atol = 1e-5
    # initial azimuth
    e3 = np.zeros(23)
    e3[LAYOUT.index("beta_3")] = 1.0
    np.testing.assert_allclose(proj @ e3, e3, atol=atol)
    # a row of Gamma against a drift: Gamma_i1 = Gamma_i2 = Gamma_i3 = c, nu_i = -w c,
    # in normalized states (w = 60 deg/h in every segment of the paper program)
    sd = paper.prior.sd_si
    w = np.linalg.norm(paper.program.rates[0])
    for i in range(3):
        v = np.zeros(23)
        for j in range(3):
            v[LAYOUT.index(f"gamma_{i + 1}{j + 1}")] = 1.0 / sd[LAYOUT.index("gamma_11")]
        v[LAYOUT.index(f"nu_{i + 1}")] = -w / sd[LAYOUT.index(f"nu_{i + 1}")]
        v /= np.linalg.norm(v)
        np.testing.assert_allclose(proj @ v, v, atol=atol)
    # with Earth rate on, none of these is exactly null
    on = analyze_observability(paper, noise_factors=())
    assert not any(d.exact_null for d in on.directions)


def test_information_ratio_is_the_covariance_ratio_of_the_constants(paper):
    """With the identity prior, posterior = (I + Y)^-1: the diagonal from the directions
    equals the Joseph pass for every constant parameter."""
    m = normalized_model(paper.site, paper.sensors, paper.prior, paper.program)
    dirs = information_directions(information_matrix(m.phi_dyn, m.h, m.r))
    v = np.array([d.vector for d in dirs])
    r2 = np.array([d.ratio for d in dirs]) ** 2
    from_info = np.sqrt(np.einsum("di,d->i", v**2, r2))
    cp = covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23))
    np.testing.assert_allclose(from_info[3:], np.sqrt(np.diag(cp.p_final))[3:], rtol=1e-5)


def test_error_budget_splits_the_variance(paper):
    res = analyze_observability(paper, noise_factors=())
    np.testing.assert_allclose(res.budget.sum(axis=1), 1.0, rtol=1e-9)
    assert np.all(res.budget > -1e-9)
    # tilts and zero offsets at the end: the zero-offset prior dominates (they trade)
    for lbl in ("beta_1", "df_1"):
        assert res.budget[LAYOUT.index(lbl), LAYOUT.groups.index("df")] > 0.5


def test_error_budget_noise_share_by_direct_propagation(site, sensors, prior, short_program):
    """Noise share = covariance propagated from zero prior with the same gains."""
    from mcstudy.studies.observability import error_budget
    m = normalized_model(site, sensors, prior, short_program)
    cp = covariance_pass(m.phi_dyn, m.h, m.r, np.eye(23))
    budget = error_budget(m, cp.gains, cp.p_final)
    c = np.zeros((23, 23))
    for k in range(m.phi_dyn.shape[0]):
        phi = np.eye(23)
        phi[:3] = m.phi_dyn[k]
        a = (np.eye(23) - cp.gains[k] @ m.h[k]) @ phi
        c = a @ c @ a.T + cp.gains[k] @ np.diag(m.r) @ cp.gains[k].T
    np.testing.assert_allclose(budget[:, -1], np.diag(c) / np.diag(cp.p_final), rtol=1e-6,
                               atol=1e-9)


def test_verdicts_and_first_below():
    assert [verdict_of(r) for r in (0.1, 0.49, 0.5, 0.89, 0.9, 1.0)] == \
        ["estimated", "estimated", "partly", "partly", "not estimated", "not estimated"]
    t = np.arange(5.0)
    hist = np.array([[1, 1], [0.8, 1], [0.4, 1], [0.05, 0.95], [0.05, 0.95]])
    np.testing.assert_array_equal(first_below(t, hist, 0.5), [2.0, np.nan])
    assert format_terms([("df_1", 0.6), ("gamma_13", -0.5), ("rho_3", 0.3)]) == \
        "0.6 df_1 - 0.5 gamma_13 + 0.3 rho_3"


def test_sparse_basis_has_pivots():
    b = np.linalg.qr(np.random.default_rng(3).standard_normal((6, 2)))[0]
    s = sparse_basis(b)
    assert s.shape == (6, 2)
    assert np.linalg.matrix_rank(np.hstack([b, s])) == 2     # same span


def test_observability_json_contract(tmp_path):
    proc = mcstudy_in_process("observability", ROOT / "scenarios" / "ci-consistency.toml",
                              "--json", "--seeds", "12", "--jobs", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["scenario"] == "ci-consistency"
    assert [p["label"] for p in doc["parameters"]] == list(LAYOUT.labels)
    p = doc["parameters"][0]
    assert set(p) >= {"label", "ratio", "mc_ratio", "verdict", "views_agree"}
    assert p["verdict"] in ("estimated", "partly", "not estimated")
    assert isinstance(p["mc_ratio"], float) and doc["mc_seeds"] == 12
    w = doc["weak_directions"][0]
    assert set(w) >= {"ratio", "exact_null", "terms"} and {"label", "coef"} <= set(w["terms"][0])
    st = doc["stationary"]
    assert st["n_states"] == 23 and st["rank"] == 5 and len(st["unobservable"]) == 18
    assert len(doc["earth_rate_off"]["exact_null_directions"]) >= 1
    # no Monte Carlo available: mc_ratio is null (run from an empty folder)
    proc = mcstudy_in_process("observability", ROOT / "scenarios" / "ci-consistency.toml",
                              "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["parameters"][0]["mc_ratio"] is None


def _golden_observability_text():
    return (ROOT / "tests" / "golden" / "data" / "observability.json").read_text()


def test_observability_figures_round_trip_through_their_document(paper):
    """The typed observability result and its document are one: to_dict() of from_dict()
    is the golden document to the byte once written, and from_dict() of a JSON-parsed
    to_dict() is the result (with and without the Monte Carlo view, the structural case
    and the scheme); observability_dict is the same document without the last three
    keys."""
    from mcstudy.studies.observability import ObservabilityFigures, observability_dict
    text = _golden_observability_text()
    figures = ObservabilityFigures.from_dict(json.loads(text))
    assert json.dumps(figures.to_dict(), indent=1) + "\n" == text
    assert figures.noise_sensitivity["0.1x"].verdicts[0] in ("estimated", "partly",
                                                              "not estimated")
    assert figures.weak_directions[0].exact_null and figures.weak_directions[0].eigenvalue is None
    res = analyze_observability(paper, np.full(LAYOUT.n, 0.5), 20, noise_factors=(0.1,))
    structural = analyze_observability(earth_rate_off(paper), noise_factors=())
    for args, kw in (((res,), {}), ((res, structural, "iterated", 20), {"scheme": "open-loop"})):
        fresh = ObservabilityFigures.of(paper, *args, **kw)
        doc = fresh.to_dict()
        back = ObservabilityFigures.from_dict(json.loads(json.dumps(doc)))
        assert back == fresh and back.to_dict() == doc
        assert ("earth_rate_off" in doc) == (len(args) > 1) and ("scheme" in doc) == bool(kw)
        assert list(doc)[-2:] == ["mc_estimator", "mc_seeds"]
        views = observability_dict(paper, *args[:2])
        assert json.dumps(views) == json.dumps({k: v for k, v in doc.items()
                                                if k not in ("scheme", "mc_estimator",
                                                             "mc_seeds")})
    assert fresh.parameters[0].mc_ratio == 0.5 and fresh.parameters[0].verdict_montecarlo
    assert len(fresh.parameters[0].mc_ratio_ci) == 2 and fresh.mc_seeds == 20
    assert fresh.correlation[3][3] == pytest.approx(1.0, abs=1e-12)
    assert fresh.earth_rate_off.stationary.n_states == LAYOUT.n
