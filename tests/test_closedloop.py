"""Closed-loop calibration: zero gains, bounded tilts, the known-input model, the
comparison of the schemes."""

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import ROOT, mcstudy_in_process

from mcstudy.config.scenario import LoopConfig
from mcstudy.estimation.covariance import normalized_model
from mcstudy.estimation.estimators import grid_steps, prepare_linear, run_linear
from mcstudy.io.scenario import load_scenario
from mcstudy.model.program import max_tilt_rad
from mcstudy.sim.rng import draw_batch
from mcstudy.sim.truth import simulate_nonlinear, truth_inputs
from mcstudy.studies.montecarlo import run_montecarlo, summary_dict
from mcstudy.studies.schemes import (
    linearization_residual,
    with_scheme,
    with_small_tilts,
)


@pytest.fixture(scope="module")
def ci():
    return load_scenario(ROOT / "scenarios" / "ci-consistency.toml")


def test_zero_gains_reproduce_the_open_loop_exactly(ci):
    cfg = replace(ci.montecarlo, seeds=6, chunk_size=3)
    open_ = run_montecarlo(ci, cfg)
    zero = replace(ci, calibration=LoopConfig(scheme="closed-loop", gain_scale=0.0))
    closed = run_montecarlo(zero, cfg)
    a, b = summary_dict(open_), summary_dict(closed)
    for d in (a, b):
        d.pop("wall_time_s"), d.pop("scheme"), d.pop("scenario_hash")
    assert a == b
    # and the closed-loop code path with zero corrections is the open-loop filter
    m = normalized_model(ci.site, ci.sensors, ci.prior, ci.program)
    steps = grid_steps(m.phi_dyn.shape[0], 600)
    prep = prepare_linear(m, steps)
    ti = truth_inputs(ci.site, ci.program, 1.0)
    params, noise = draw_batch(m.prior_sd, ci.sensors.noise_sd_m_per_s2, m.phi_dyn.shape[0],
                               3, range(2))
    rec = simulate_nonlinear(ti, params, noise, record_steps=steps)
    e0 = run_linear(prep, rec.z)
    e1 = run_linear(prep, rec.z, u=np.zeros(rec.z.shape[:2] + (3,)))
    np.testing.assert_array_equal(e0.x, e1.x)
    np.testing.assert_array_equal(np.broadcast_to(e0.cov, e1.cov.shape), e1.cov)


def test_closed_loop_keeps_the_tilts_bounded(ci):
    """Bound, per seed: the initial tilt, plus what the loop leaves of the azimuth error
    when it nulls the accelerometers at a tilt (|beta_3| tan(theta_max)), plus twice the
    peak response of a critically damped loop to the drift-like rate D,
    ``D / (e w_n cos(theta_max))``, with ``D = |nu| + |Gamma| |W|_max + |rho| g``."""
    cl = replace(ci, calibration=LoopConfig(scheme="closed-loop"))
    gains = cl.calibration.gains(cl.site)
    wn = np.sqrt(gains[1])
    ti = truth_inputs(cl.site, cl.program, 1.0)
    n = len(ti.times_s) - 1
    params, noise = draw_batch(cl.prior.sd_si, cl.sensors.noise_sd_m_per_s2, n, 5, range(16))
    rec = simulate_nonlinear(ti, params, noise, loop_gains=gains)
    theta = max_tilt_rad(cl.program)
    w_max = np.max(np.linalg.norm(ti.w_nodes, axis=-1))
    g = cl.site.gravity_m_per_s2
    for s in range(16):
        p = params[s]
        drift = (np.linalg.norm(p[12:15]) + np.linalg.norm(p[3:12]) * w_max
                 + np.linalg.norm(p[15:18]) * g)
        b3 = np.abs(rec.beta[s, :, 2]).max()
        bound = (np.abs(p[:2]).max() + b3 * np.tan(theta)
                 + 2 * drift / (np.e * wn * np.cos(theta)))
        assert np.abs(rec.beta[s, :, :2]).max() <= bound, (s, bound)
        # back level, three loop periods after the end of the last tilt: settled
        assert np.abs(rec.beta[s, -1, :2]).max() < 1e-4
    assert rec.u is not None and np.all(np.isfinite(rec.u))


def test_known_input_model_matches_the_closed_loop_truth_to_first_order(ci):
    """The linear model driven by the truth's own corrections: the residual against the
    noise-free closed-loop truth is second order (halving the errors quarters it).
    Not a statistical claim: the same four seeds' draws are scaled, so the ratio is a
    property of the model for those draws (no lucky seed holds it; any seeds give 4)."""
    cl = replace(ci, calibration=LoopConfig(scheme="closed-loop"))
    res = []
    for scale in (0.2, 0.1, 0.05):
        sc = replace(cl, prior=replace(cl.prior, sd=tuple(np.array(cl.prior.sd) * scale)))
        res.append(linearization_residual(sc, seeds=4, master_seed=2))
    ratios = np.array(res[:-1]) / np.array(res[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.1)


def test_linear_filter_is_consistent_against_the_linear_closed_loop_truth(ci):
    """The control case with the loop closed: the filter with the known-input term
    (including Gamma u) is consistent; the test can fail. The CI gate (overall and
    groups over the whole time grid) at a family-wise false-alarm rate of 1e-3 (exact:
    linear-Gaussian; 200 seeds: power 0.87 against a 10 % NEES inflation, 0.94 against
    a 10 % deflation)."""
    from mcstudy.studies.montecarlo import gate_summary
    cl = replace(ci, calibration=LoopConfig(scheme="closed-loop"))
    r = run_montecarlo(cl, replace(cl.montecarlo, truth="linear",
                                   estimators=("linear",)), jobs=2)
    s = r.estimators["linear"]
    g = gate_summary(s, alpha=1e-3)
    assert g.passed, g.to_dict()


def test_closed_loop_halves_the_linearization_residual(paper):
    open_ = linearization_residual(with_scheme(paper, "open-loop"), seeds=6)
    closed = linearization_residual(with_scheme(paper, "closed-loop"), seeds=6)
    assert closed < 0.7 * open_
    assert linearization_residual(with_small_tilts(paper), seeds=6) < 0.5 * open_


def test_compare_schemes_json_contract(tmp_path):
    small = tmp_path / "s.toml"
    small.write_text((ROOT / "scenarios" / "ci-consistency.toml").read_text())
    proc = mcstudy_in_process("compare-schemes", small, "--seeds", "6", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc["schemes"]) == {"open-loop", "closed-loop"}
    for d in doc["schemes"].values():
        assert len(d["ratios"]) == 23 and d["residual_rms_mgal"] > 0
        assert set(d["anees"]) == {"linear", "iterated"}
        assert {"anees", "anees_band", "consistent"} <= set(d["anees"]["iterated"])
    for cmd in (["analyze", "--json"], ["run", "--json", "--seeds", "2", "--out",
                                        str(tmp_path / "o")]):
        out = mcstudy_in_process(cmd[0], small, *cmd[1:])
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["scheme"] == "open-loop"


def test_the_kept_prefix_is_the_shorter_run_bit_for_bit(ci):
    """``keep_prefix``: the first seeds of a longer run are the shorter run, every array
    equal (the report's closed-loop step reuses the Monte Carlo step's first seeds)."""
    cfg = replace(ci.montecarlo, seeds=7, chunk_size=3, estimators=("linear", "iterated"),
                  truth="nonlinear")
    long_ = run_montecarlo(ci, cfg, jobs=2, keep_prefix=4)
    short = run_montecarlo(ci, replace(cfg, seeds=4, chunk_size=2))
    assert long_.prefix.config == replace(cfg, seeds=4) and long_.prefix.prefix is None
    for name in cfg.estimators:
        a, b = long_.prefix.estimators[name], short.estimators[name]
        for f in ("mean_error", "rms_error", "mean_sd", "rms_over_sd", "anees",
                  "group_anees", "nees_final", "group_nees_final", "nees_grid",
                  "estimate_final", "iterations", "converged", "finite"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(long_.prefix.true_final, short.true_final)
    assert summary_dict(long_.prefix)["estimators"].keys() == {"linear", "iterated"}
    assert run_montecarlo(ci, cfg, keep_prefix=7).prefix is None      # not shorter


def test_compare_schemes_with_a_shared_open_loop_is_the_same(ci):
    """Given the open loop's run (the first seeds of a longer one), the comparison is the
    one that runs it itself; a run of other settings is not used."""
    from mcstudy.studies.schemes import compare_schemes
    cfg = replace(ci.montecarlo, seeds=9, estimators=("linear", "iterated"), truth="nonlinear")
    shared = run_montecarlo(ci, cfg, keep_prefix=5).prefix
    own = compare_schemes(ci, seeds=5, residual_seeds=3)
    assert compare_schemes(ci, seeds=5, jobs=2, residual_seeds=3, open_loop=shared) == own
    other = run_montecarlo(ci, replace(cfg, seeds=5, master_seed=cfg.master_seed + 1))
    assert compare_schemes(ci, seeds=5, residual_seeds=3, open_loop=other) == own


def _golden_closedloop_text():
    return (ROOT / "tests" / "golden" / "data" / "closedloop.json").read_text()


def test_schemes_figures_round_trip_through_their_document():
    """The typed comparison and its document are one: to_dict() of from_dict() is the
    golden document to the byte once written, from_dict() of a JSON-parsed to_dict() is
    the result, and the schemes are read by attribute in the document's order."""
    from mcstudy.studies.results import SchemesStudy
    from mcstudy.studies.schemes import SchemeAnees, SchemesFigures
    text = _golden_closedloop_text()
    doc = json.loads(text)
    figures = SchemesFigures.from_dict(doc)
    assert json.dumps(figures.to_dict(), indent=1) + "\n" == text
    assert SchemesFigures.from_dict(json.loads(json.dumps(figures.to_dict()))) == figures
    assert [name for name, _ in figures.schemes.items()] == ["open-loop", "closed-loop"]
    o = figures.schemes.open_loop
    assert o.ratios == doc["schemes"]["open-loop"]["ratios"]
    lin = o.small_tilts.anees["linear"]
    assert isinstance(lin, SchemeAnees) and isinstance(lin.anees_band, tuple)
    assert lin.anees == doc["schemes"]["open-loop"]["small_tilts"]["anees"]["linear"]["anees"]
    assert figures.schemes.closed_loop.residual_rms_mgal == (
        doc["schemes"]["closed-loop"]["residual_rms_mgal"])
    assert figures.loop.gains_k1_k2_c == tuple(doc["loop"]["gains_k1_k2_c"])
    study = SchemesStudy(None, doc)
    assert study.figures == figures and json.dumps(study.to_dict()) == json.dumps(doc)
