"""Flight error model: textbook responses, the nonlinear navigation, end to end."""

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT, mcstudy_in_process, perturbed

from mcstudy.config.scenario import FlightConfig, Site
from mcstudy.model.flight import (
    N_NAV,
    flight_model,
    gyrocompass_map,
    initial_covariance,
    system_matrix,
    trajectory,
)
from mcstudy.physics.earth import EARTH_RADIUS_M
from mcstudy.sim.navigation import simulate_navigation
from mcstudy.studies.flight import end_to_end, scenario_flight, validate
from mcstudy.studies.montecarlo import run_montecarlo

STILL = FlightConfig(speed_m_per_s=0.0, duration_h=1.0)


def test_no_errors_stay_zero(paper):
    cfg = FlightConfig()
    m = flight_model(cfg, paper.site, np.radians(90.0))
    x = m.phi0 @ np.zeros(27)
    assert np.all(x == 0.0)
    nl = simulate_navigation(cfg, paper.site, m.c_pn, np.zeros(20), np.zeros(3), m.times_s)
    assert np.abs(nl[:, :2]).max() * EARTH_RADIUS_M < 1e-3      # m, over an hour
    assert np.abs(nl[:, 2:4]).max() < 1e-6                       # m/s


def test_east_drift_gives_the_textbook_schuler_response():
    """Earth rate off, vehicle at rest, constant east gyro drift nu: the north position
    error is R nu (t - sin(w_s t) / w_s), w_s = sqrt(g / R) (Titterton and Weston 12.3)."""
    site = Site(perturbed("site", "latitude_deg", np.radians(50.0)),
                perturbed("site", "gravity_m_per_s2", 9.81), 0.0)
    m = flight_model(STILL, site, 0.0, grid_every_s=30.0)
    nu = 1e-7                                                    # rad/s, about 0.02 deg/h
    x0 = np.zeros(27)
    x0[N_NAV + 9] = nu                                           # nu_1: east on a north platform
    north = EARTH_RADIUS_M * (m.phi0 @ x0)[:, 0]
    t = m.times_s
    ws = np.sqrt(site.gravity_m_per_s2 / EARTH_RADIUS_M)
    ref = EARTH_RADIUS_M * nu * (t - np.sin(ws * t) / ws)
    # The system matrix is constant, so the Magnus step is exact and only round-off is
    # left: expm's backward error, a few ulps of ||A|| (g), lands on the Schuler loop's
    # smallest couplings (1/R), which moves ws^2 = g/R and the scale of dlat by up to
    # kappa = ||A||_1 / min|A_ij| ulps; the error is that times (|ref| + |ws dref/dws|).
    a = system_matrix(trajectory(STILL, site, np.zeros(1)), m.c_pn, 0.0)[0]
    kappa = np.linalg.norm(a, 1) / np.abs(a[a != 0.0]).min()
    dref_dws = EARTH_RADIUS_M * nu * (np.sin(ws * t) / ws**2 - t * np.cos(ws * t) / ws)
    tol = 4 * 2.0**-52 * kappa * (np.abs(ref) + np.abs(ws * dref_dws))
    assert np.all(np.abs(north - ref) <= tol), np.max(np.abs(north - ref) - tol)
    # and the nonlinear navigation says the same to first order (nu is tiny)
    nl = simulate_navigation(STILL, site, m.c_pn, x0[N_NAV:], np.zeros(3), t)
    np.testing.assert_allclose(EARTH_RADIUS_M * nl[:, 0], ref, rtol=0,
                               atol=1e-5 * np.abs(ref).max())


def test_linear_model_agrees_with_nonlinear_navigation_for_small_errors(paper):
    cfg = FlightConfig()
    m = flight_model(cfg, paper.site, np.radians(90.0))
    rng = np.random.default_rng(4)
    g = gyrocompass_map(paper.site, m.c_pn)
    for scale, tol in ((0.01, 1e-3), (1.0, 0.1)):
        theta = rng.standard_normal(20) * paper.prior.sd_si[3:] * scale
        phi0 = g @ theta
        lin = m.phi0 @ np.r_[np.zeros(4), phi0, theta]
        nl = simulate_navigation(cfg, paper.site, m.c_pn, theta, phi0, m.times_s)
        rel = np.abs(lin[:, :4] - nl[:, :4]).max(axis=0) / np.abs(nl[:, :4]).max(axis=0)
        # first order: the difference shrinks with the errors (second-order terms)
        assert rel.max() < tol, (scale, rel)
    # the README's claim: linear and nonlinear position errors agree to 3.1 % over the 3
    # random draws `mcstudy flight` makes (deterministic: draws from seed 0)
    assert validate(cfg, paper.site, m, paper.prior.sd_si, draws=3).max() <= 0.031


def test_gyrocompass_attitude_is_a_steady_state(paper):
    """At rest, the gyrocompass attitude nulls the velocity rates (leveling) and the east
    tilt rate (gyrocompassing). The north tilt still drifts at nu_N - u sin(lat) phi_E:
    a gyrocompass does not estimate the north drift."""
    site = paper.site
    c_pn = np.eye(3)
    traj = trajectory(STILL, site, np.zeros(1))
    a = system_matrix(traj, c_pn, site.earth_rate_rad_per_s)[0]
    theta = np.random.default_rng(0).standard_normal(20) * paper.prior.sd_si[3:]
    x0 = np.r_[np.zeros(4), gyrocompass_map(site, c_pn) @ theta, theta]
    rate = a @ x0
    np.testing.assert_allclose(rate[2:5], 0.0, atol=1e-18)       # dV_E', dV_N', phi_E'
    lat, u = site.latitude_rad, site.earth_rate_rad_per_s
    assert rate[5] == pytest.approx(a[5, N_NAV:] @ theta - u * np.sin(lat) * x0[4], rel=1e-9)


def test_initial_covariances(paper):
    cov = np.diag(paper.prior.sd_si ** 2)
    c_pn = np.eye(3)
    sd_b = paper.prior.sd_si[:3]
    p_prior, _ = initial_covariance("prior", cov, paper.site, c_pn, beta_sd=sd_b)
    np.testing.assert_allclose(np.sqrt(np.diag(p_prior)[4:7]), sd_b)
    p_lap, _ = initial_covariance("level-azimuth-prior", cov, paper.site, c_pn, beta_sd=sd_b)
    p_gc, _ = initial_covariance("gyrocompass", cov, paper.site, c_pn, beta_sd=sd_b)
    np.testing.assert_allclose(p_lap[4:6, 4:6], p_gc[4:6, 4:6])
    assert p_lap[6, 6] == pytest.approx(sd_b[2] ** 2)
    # gyrocompass tilt = offset / g: 10 mGal / 9.81 m/s^2 = 1.02e-5 rad
    assert np.sqrt(p_gc[5, 5]) == pytest.approx(1e-4 / 9.81, rel=1e-3)
    with pytest.raises(ValueError):
        initial_covariance("nonsense", cov, paper.site, c_pn, beta_sd=sd_b)


def test_end_to_end_rms_matches_the_covariance_prediction():
    """The consistent estimator's seeds, flown with their own residual errors, give an
    RMS whose 99.9 % interval contains the covariance prediction, and a reliability
    (fraction under the threshold) whose 99.9 % Clopper-Pearson interval contains the
    reliability the predicted Gaussian gives (10^6 draws of it: error 5e-4). Test
    false-alarm rate at most 2e-3 (1e-3 each; the RMS interval's Satterthwaite
    approximation is good to a few per cent of that rate at 120 seeds)."""
    from mcstudy.io.scenario import load_scenario
    ci = load_scenario(ROOT / "scenarios" / "ci-consistency.toml")
    ci = replace(ci, flight=FlightConfig())
    r = run_montecarlo(ci, replace(ci.montecarlo, seeds=120, estimators=("iterated",)), jobs=2)
    res, L_end = scenario_flight(ci)
    e2e = end_to_end(res, r.true_final, r.estimators["iterated"].estimate_final,
                     ci.prior.sd_si, L_end, ci.site)
    lo, hi = e2e.rms_interval_m(0.999)
    assert lo <= e2e.predicted_m <= hi, (lo, e2e.predicted_m, hi)
    x = np.random.default_rng(0).standard_normal((10**6, 2)) @ np.linalg.cholesky(
        e2e.predicted_cov_m2).T
    predicted = float(np.mean(np.linalg.norm(x, axis=1) < e2e.threshold_m))
    rlo, rhi = e2e.reliability_interval(0.999)
    assert rlo <= predicted <= rhi, (rlo, predicted, rhi)
    assert 0.2 < predicted < 0.9            # the threshold is informative here


def test_flight_json_contract(tmp_path):
    proc = mcstudy_in_process("flight", ROOT / "scenarios" / "paper.toml", "--json",
                              "--validate", "1")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["scenario"] == "paper" and doc["duration_s"] == 3600.0
    r = doc["rms_position_km"]
    assert r["uncalibrated"] > r["calibrated"] > 0
    assert doc["improvement"] == pytest.approx(r["uncalibrated"] / r["calibrated"])
    s = doc["series"]
    assert s["time_s"][0] == 0 and s["time_s"][-1] == 3600.0
    assert len(s["uncalibrated_km"]) == len(s["time_s"]) == len(s["calibrated_km"])
    assert s["uncalibrated_km"][-1] == pytest.approx(r["uncalibrated"])
    assert set(doc["budget_km"]) == {"uncalibrated", "calibrated"} and "nu" in \
        doc["budget_km"]["uncalibrated"]
    assert doc["assumptions"] == {**doc["assumptions"], "uncalibrated_attitude": "gyrocompass",
                                  "calibrated_attitude": "calibration",
                                  "platform_azimuth": "as-calibrated"}
    assert doc["validation"]["draws"] == 1


def test_flight_verdict_rates_are_stated_and_exact():
    """The end-to-end verdicts' stated rates: the prediction check misses a correct
    prediction 5 % of the time (its power at ratio 1 is its false-alarm rate, exactly, in
    the Satterthwaite model), and more often the further the truth is; the reliability
    interval's power is an exact binomial sum, verified by simulation (4000 draws; test
    false-alarm rate 1e-3)."""
    from stats_check import assert_rate

    from mcstudy.estimation.consistency import binomial_interval
    from mcstudy.studies.flight import EndToEnd, prediction_power, reliability_rates
    e2e = EndToEnd(np.ones(120), 1.0, np.diag([1.0, 0.5]), 2.0)
    same = prediction_power(e2e, 1.0)
    assert same == {"rms_ratio_1": pytest.approx(0.05, rel=1e-9)}
    p11 = prediction_power(e2e)
    assert set(p11) == {"rms_ratio_1.1", "rms_ratio_0.909"} and min(p11.values()) > 0.05
    r = reliability_rates(120, 0.7)
    assert r["false_alarm"] == 0.05
    draws = np.random.default_rng(3).binomial(120, 0.7, size=4000)
    cis = {k: binomial_interval(k, 120) for k in np.unique(draws)}
    lo_miss = sum(not (cis[k][0] <= 0.6 <= cis[k][1]) for k in draws)
    hi_miss = sum(not (cis[k][0] <= 0.8 <= cis[k][1]) for k in draws)
    assert_rate(min(lo_miss, hi_miss), 4000, r["power"]["shift_0.1"], fa=2e-3,
                what="reliability power")


def test_cumulative_simpson_is_scipys_bit_for_bit():
    """The latitude quadrature without scipy.integrate gives scipy's numbers exactly, on
    uneven and even grids of both parities (and short inputs go to scipy)."""
    from scipy.integrate import cumulative_simpson as scipy_cumulative_simpson

    from mcstudy.model.flight import cumulative_simpson
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 5, 10, 7201, 7202):
        y = rng.standard_normal(n)
        for x in (np.cumsum(rng.random(n)) + 0.1, np.linspace(0.0, 3600.0, n)):
            np.testing.assert_array_equal(cumulative_simpson(y, x),
                                          scipy_cumulative_simpson(y, x=x, initial=0.0))
    with pytest.raises(ValueError):
        cumulative_simpson(np.ones(4), np.array([0.0, 1.0, 1.0, 2.0]))


def test_prefetched_flight_model_is_the_inline_one():
    """A flight model prefetched on a background thread (as ``run`` does beside the
    seeds) is the one flight_model then returns, with the in-line computation's numbers;
    a prefetch that fails leaves the error to the caller's own computation."""
    from mcstudy.io.scenario import load_scenario
    from mcstudy.model import flight as mf
    sc = load_scenario(ROOT / "scenarios" / "ci-consistency.toml")
    cfg = replace(FlightConfig(), duration_h=0.04)
    mf.prefetch_flight_model(cfg, sc.site, 0.7)
    got = mf.flight_model(cfg, sc.site, 0.7)
    assert not mf._PENDING
    np.testing.assert_array_equal(got.phi0, mf._flight_model(cfg, sc.site, 0.7, 60.0).phi0)
    assert mf.flight_model(cfg, sc.site, 0.7) is got
    bad = replace(cfg, step_s=float("nan"))
    mf.prefetch_flight_model(bad, sc.site, 0.7)
    with pytest.raises(ValueError):
        mf.flight_model(bad, sc.site, 0.7)


def _golden_flight_doc():
    return json.loads((ROOT / "tests" / "golden" / "data" / "flight.json").read_text())


def test_flight_figures_round_trip_through_their_document(paper):
    """The typed flight result and its document are one: to_dict() of from_dict() is the
    document, to the byte once written, and from_dict() of a JSON-parsed to_dict() is the
    result (with and without the validation and the report's fields)."""
    from mcstudy.studies.flight import FlightFigures
    doc = _golden_flight_doc()
    assert "duration_h" in doc and "config_source" in doc
    figures = FlightFigures.from_dict(doc)
    assert json.dumps(figures.to_dict()) == json.dumps(doc)
    res, _ = scenario_flight(paper)
    for val in (None, np.array([0.01, 0.03])):
        fresh = FlightFigures.of(paper, res, val)
        back = FlightFigures.from_dict(json.loads(json.dumps(fresh.to_dict())))
        assert back == fresh and back.to_dict() == fresh.to_dict()
        assert ("validation" in fresh.to_dict()) == (val is not None)
        assert "duration_h" not in fresh.to_dict() and "config_source" not in fresh.to_dict()
    assert fresh.validation.draws == 2 and fresh.validation.max_relative_difference == 0.03
    assert fresh.rms_position_km.calibrated == fresh.series.calibrated_km[-1]
    assert fresh.assumptions.attitude("uncalibrated") == "gyrocompass"
