"""Measured false-alarm rates (and powers) of the joint and the record verdicts, against
the rates they state. Each measurement is a count of rejections over independent
repetitions with its exact 99.9% Clopper-Pearson interval (``stats_check``): a test fails
when the interval lies above the stated false-alarm rate (or below a stated power), which
happens with probability at most 5e-4 when the statement holds."""

import numpy as np
import pytest
from conftest import ROOT
from scipy import stats
from stats_check import (
    assert_interval_not_above,
    assert_interval_not_below,
    clopper_pearson,
)

from mcstudy.estimation.consistency import joint_verdict
from mcstudy.io.scenario import load_scenario
from mcstudy.model.errormodel import LAYOUT

CI = ROOT / "scenarios" / "ci-consistency.toml"
SLICES = tuple(LAYOUT.group_slices[g] for g in LAYOUT.groups)
DOFS = tuple(s.stop - s.start for s in SLICES)


def _report(what, k, n, stated):
    lo, hi = clopper_pearson(k, n)
    print(f"{what}: {k}/{n} = {k / n:.4f}, 99.9% interval [{lo:.4f}, {hi:.4f}], "
          f"stated {stated:g}")


def _nees_studies(rng, studies, seeds, p, c=1.0):
    """Overall and group ANEES of ``studies`` Monte Carlo studies of ``seeds`` seeds whose
    errors are N(0, c P): exact chi-square NEES (times ``c``), each group's from its
    marginal covariance, so the groups are as correlated as the covariance ``P`` makes
    them. Returns shapes (studies,) and (studies, 7)."""
    chol = np.linalg.cholesky(p)
    inv = np.linalg.inv(p)
    ginv = [np.linalg.inv(p[s, s]) for s in SLICES]
    e = np.sqrt(c) * rng.standard_normal((studies, seeds, LAYOUT.n)) @ chol.T
    overall = np.einsum("sni,ij,snj->sn", e, inv, e).mean(axis=1)
    groups = np.stack([np.einsum("sni,ij,snj->sn", e[..., s], g, e[..., s]).mean(axis=1)
                       for s, g in zip(SLICES, ginv)], axis=-1)
    return overall, groups


def _ci_posterior():
    """The CI scenario's final covariance (correlated groups), prior-normalized."""
    from mcstudy.estimation.covariance import analyze
    sc = load_scenario(CI)
    p = analyze(sc.site, sc.sensors, sc.prior, sc.program).p_final
    sd = np.sqrt(np.diag(p))
    return p / np.outer(sd, sd)


def holm_power(n_seeds, dof, c, alpha=0.05, m=8):
    """Power of the overall band at ``alpha / m`` (Holm's first step) against inflation
    ``c``, from scipy.stats alone: ``N ANEES / c`` is chi-square of ``N dof``."""
    k = n_seeds * dof
    lo, hi = stats.chi2.ppf([alpha / m / 2, 1 - alpha / m / 2], k)
    return float(stats.chi2.cdf(lo / c, k) + stats.chi2.sf(hi / c, k))


@pytest.mark.slow
def test_holm_joint_verdict_false_alarm_and_power_measured():
    """The Holm joint verdict (overall and 7 group bands, 5% family-wise) on 20000
    simulated studies of 60 consistent seeds with the CI scenario's correlated posterior:
    its false-alarm rate is not above 0.05; on 2000 studies each inflated (deflated) by
    10 % it rejects at least as often as its stated power, which equals the closed form
    :func:`holm_power`. Three interval checks at 5e-4 each."""
    rng = np.random.default_rng(20250)
    p = _ci_posterior()
    rejected = 0
    for _ in range(4):                                  # 4 x 5000 studies (memory)
        overall, groups = _nees_studies(rng, 5000, 60, p)
        rejected += sum(not joint_verdict(a, g, 60, LAYOUT.n, DOFS)["consistent"]
                        for a, g in zip(overall, groups))
    _report("Holm joint verdict false alarm", rejected, 20000, 0.05)
    assert_interval_not_above(rejected, 20000, 0.05, what="Holm joint verdict false alarm")
    for c in (1.1, 0.9):
        overall, groups = _nees_studies(rng, 2000, 60, p, c)
        verdicts = [joint_verdict(a, g, 60, LAYOUT.n, DOFS) for a, g in zip(overall, groups)]
        stated = verdicts[0]["power"][f"inflation_{c:g}"]
        assert stated == pytest.approx(holm_power(60, LAYOUT.n, c), rel=1e-9)
        rejected = sum(not v["consistent"] for v in verdicts)
        _report(f"Holm joint verdict power at {c}", rejected, 2000, stated)
        assert_interval_not_below(rejected, 2000, stated, what=f"Holm power at {c}")


def _white_residuals(rng, n):
    """Residuals of a correctly modelled record at their exact distribution: the linear
    filter's whitened innovations of a linear-Gaussian model, independent N(0, I_2)."""
    from mcstudy.studies.records import Residuals
    e = rng.standard_normal((n, 2))
    nis = np.sum(e * e, axis=1)
    return Residuals(e, nis, np.arange(1.0, n + 1.0), e * e, float(nis.sum()), 2 * n,
                     "innovations")


def _chi_square_only(t):
    """The decision of a test by its approximate reference alone (the verdict before the
    exact p-values): Ljung-Box's chi-square, Greenhall's limits."""
    if t.name == "whiteness":
        return min(t.detail["p_values"]) >= t.false_alarm_rate / 2
    if t.name == "allan":
        return all(a <= lim for row in t.detail["adev"] for a, lim in
                   zip(row, t.detail["limit"]))
    return t.passed


def _count(verdicts, what, stated):
    """Rejections (joint and per test) of the verdict and of its chi-square-only rule on
    the same records, printed with their intervals."""
    from mcstudy.studies.residuals import TESTS
    n = len(verdicts)
    joint = sum(not all(t.passed for t in v) for v in verdicts)
    per = {name: sum(not v[i].passed for v in verdicts) for i, name in enumerate(TESTS)}
    _report(what, joint, n, stated)
    for name in TESTS:
        _report(f"  {name}", per[name], n, stated / len(TESTS))
    old = sum(not all(_chi_square_only(t) for t in v) for v in verdicts)
    _report(f"{what}, chi-square references only", old, n, stated)
    for name in ("whiteness", "allan"):
        k = sum(not _chi_square_only(next(t for t in v if t.name == name)) for v in verdicts)
        _report(f"  {name}, chi-square reference only", k, n, stated / len(TESTS))
    return joint, per


@pytest.mark.slow
def test_record_verdict_false_alarm_on_white_residuals():
    """The record verdict (five tests at 1% each, 5% family-wise) on 10000 exact
    residual sets of a 180-step record (the 180 s program of tests/test_records.py at
    1 Hz: short, where Ljung-Box's chi-square and Greenhall's degrees of freedom are
    furthest from exact): the joint rate's 99.9% interval is not above 0.05 (5e-4), and
    each test's 99.99% interval is not above its 0.01 (5e-5 each). The chi-square
    Ljung-Box alone rejected 230 of 10000 such sets (interval 0.019-0.028)."""
    from types import SimpleNamespace

    from mcstudy.studies.residuals import FALSE_ALARM, TESTS, residual_verdict
    sc = SimpleNamespace(sensors=SimpleNamespace(step_s=1.0, accel_noise_m_per_s2_per_rthz=1e-4),
                         program=SimpleNamespace(duration_s=180.0))
    rng = np.random.default_rng(180)
    n = 10000
    joint, per = _count([residual_verdict(_white_residuals(rng, 180), sc) for _ in range(n)],
                        "record verdict false alarm, white residuals, 180 steps", FALSE_ALARM)
    assert_interval_not_above(joint, n, FALSE_ALARM, what="record verdict false alarm")
    for name in TESTS:
        assert_interval_not_above(per[name], n, FALSE_ALARM / len(TESTS), fa=1e-4, what=name)


@pytest.mark.slow
@pytest.mark.parametrize("program", ["ci", "tiny"])
def test_record_verdict_false_alarm_on_simulated_records(program, tmp_path):
    """2000 records simulated from the nonlinear truth with the filter's own model
    (``mcstudy simulate``): the CI scenario (1 h at 1 Hz) and the 180 s program of
    tests/test_records.py, judged by the default ``iterated`` estimator's residuals: the
    verdict's 99.9% interval is not above its stated 5% (5e-4 each). Seeds
    100000-101999 (not those of the other record tests)."""
    from test_records import TINY

    from mcstudy.studies.records import FALSE_ALARM, estimate_record, simulate_record
    if program == "ci":
        sc = load_scenario(CI)
    else:
        (tmp_path / "tiny.toml").write_text(TINY)
        sc = load_scenario(tmp_path / "tiny.toml")
    n = 2000
    verdicts = [estimate_record(sc, simulate_record(sc, 100000 + s)).tests for s in range(n)]
    joint, _ = _count(verdicts, f"record verdict false alarm, {program} records",
                      FALSE_ALARM)
    assert_interval_not_above(joint, n, FALSE_ALARM, what="record verdict false alarm")


@pytest.mark.parametrize("gap", [False, True])
def test_whitened_smoother_residuals_are_the_exact_whitening(tmp_path, gap):
    """Exact, in the linear model of the 180 s program: for whitened measurements z the
    MAP residuals r = z - J x_hat, whitened, equal (I + J J^T)^(-1/2) z (a dense
    eigen-decomposition of the 360 x 360 matrix), from the residuals alone or with the
    well-observed directions from the estimate, and their squared norm is the smoother's
    cost |r|^2 + |x_hat|^2; with a gap the Jacobian's rows are the valid steps'. J is
    built here from the discretized model."""
    from test_records import TINY

    from mcstudy.estimation.covariance import normalized_model
    from mcstudy.studies.records import whitened_smoother_residuals
    (tmp_path / "tiny.toml").write_text(TINY)
    sc = load_scenario(tmp_path / "tiny.toml")
    m = normalized_model(sc.site, sc.sensors, sc.prior, sc.program)
    cur, rows = np.eye(LAYOUT.n), []
    for k in range(m.phi_dyn.shape[0]):
        cur = cur.copy()
        cur[:3] = m.phi_dyn[k] @ cur
        rows.append(m.h[k] @ cur / np.sqrt(m.r)[:, None])
    valid = np.ones(len(rows), dtype=bool)
    if gap:
        valid[50:80] = False
    jac = np.concatenate([r for r, v in zip(rows, valid) if v])
    z = np.random.default_rng(6).standard_normal(len(jac))
    xhat = np.linalg.solve(np.eye(LAYOUT.n) + jac.T @ jac, jac.T @ z)
    r = z - jac @ xhat
    lam, vec = np.linalg.eigh(np.eye(len(jac)) + jac @ jac.T)
    expected = vec @ ((vec.T @ z) / np.sqrt(lam))
    w = whitened_smoother_residuals(sc, r.reshape(-1, 2), valid)
    np.testing.assert_allclose(w.reshape(-1), expected, atol=1e-6)   # cond(J) ~ 1e5
    assert np.sum(w ** 2) == pytest.approx(r @ r + xhat @ xhat, rel=1e-10)
    w = whitened_smoother_residuals(sc, r.reshape(-1, 2), valid, xhat)  # from the estimate
    np.testing.assert_allclose(w.reshape(-1), expected, atol=1e-6)
    assert np.sum(w ** 2) == pytest.approx(r @ r + xhat @ xhat, rel=1e-10)
