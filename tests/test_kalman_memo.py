"""The covariance_pass memo and the positive-definiteness check: exact, deterministic tests.

A memo hit must be the fresh computation bit for bit; any input the key covers (the
transitions, H, R, P0, their shapes, the grid) that differs must give the fresh result;
a caller that writes into a result must not change what a later call returns; and the
last ``_PASSES_KEPT`` passes are reused (the docstring's promise), not recomputed.
"""

import dataclasses

import numpy as np
import pytest

from mcstudy.estimation import kalman
from mcstudy.estimation.kalman import NumericalHealthError, _check, covariance_pass


def _problem(seed, n_steps=6, p=2, n=4, m=2):
    rng = np.random.default_rng(seed)
    phi_dyn = np.zeros((n_steps, p, n))
    phi_dyn[:, :, :p] = np.eye(p) + 0.1 * rng.standard_normal((n_steps, p, p))
    phi_dyn[:, :, p:] = 0.2 * rng.standard_normal((n_steps, p, n - p))
    h = rng.standard_normal((n_steps, m, n))
    r = 0.5 + rng.random(m)
    a = rng.standard_normal((n, n))
    p0 = a @ a.T + n * np.eye(n)
    return phi_dyn, h, r, p0


def _fresh(*args, **kw):
    kalman._PASSES.clear()
    return covariance_pass(*args, **kw)


def _differing(a, b):
    """The fields in which two CovariancePass results differ (values, shapes, dtypes):
    empty when they are equal bit for bit."""
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            same = (isinstance(x, np.ndarray) and isinstance(y, np.ndarray)
                    and x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y))
        else:
            same = type(x) is type(y) and x == y
        if not same:
            out.append(f.name)
    return out


@pytest.fixture(autouse=True)
def _empty_memo():
    kalman._PASSES.clear()
    yield
    kalman._PASSES.clear()


def test_a_memo_hit_equals_a_fresh_pass_bit_for_bit():
    args = _problem(1)
    fresh = _fresh(*args, grid_steps=[2, 4, 6])
    assert fresh.variances.shape == (7, 4) and fresh.gains.shape == (6, 4, 2)
    assert fresh.p_grid.shape == (3, 4, 4) and fresh.max_asymmetry > 0.0
    for steps in ([2, 4, 6], [4], [6, 2], []):
        got = covariance_pass(*args, grid_steps=steps)
        assert _differing(got, _fresh(*args, grid_steps=steps)) == []
        covariance_pass(*args, grid_steps=[2, 4, 6])      # back in the memo for the next


def test_the_memo_is_used_for_the_last_passes(monkeypatch):
    a, b, c = _problem(1), _problem(2), _problem(3)
    covariance_pass(*a, grid_steps=[1, 3])
    covariance_pass(*b, grid_steps=[2])
    calls = []
    real = kalman._joseph_pass
    monkeypatch.setattr(kalman, "_joseph_pass", lambda *x: calls.append(1) or real(*x))
    covariance_pass(*a, grid_steps=[3])                   # a subset of the kept steps: hit
    covariance_pass(*b, grid_steps=[2])
    assert calls == []
    covariance_pass(*a, grid_steps=[2])                   # a step not kept: recomputed
    assert calls == [1]
    covariance_pass(*c)                                   # evicts b, the least recent
    assert calls == [1, 1]
    covariance_pass(*a, grid_steps=[2])                   # a hit (hits do not reorder)
    assert calls == [1, 1]
    covariance_pass(*b, grid_steps=[2])
    assert calls == [1, 1, 1]


@pytest.mark.parametrize("which", ["phi_dyn", "h", "r", "p0"])
def test_any_changed_input_gives_the_fresh_result(which):
    args = list(_problem(4))
    covariance_pass(*args, grid_steps=[3])
    i = ["phi_dyn", "h", "r", "p0"].index(which)
    changed = args[i].copy()
    changed.flat[-1] *= 1.5                              # one component, same shape
    args[i] = changed
    got = covariance_pass(*args, grid_steps=[3])
    assert _differing(got, _fresh(*args, grid_steps=[3])) == []
    # and the original inputs still give their own result afterwards
    assert not np.array_equal(got.p_final, _fresh(*_problem(4), grid_steps=[3]).p_final)


def test_inputs_with_the_same_bytes_but_other_shapes_do_not_collide():
    """(N=2, p=2, m=1) and (N=1, p=1, m=4) with n=3: the concatenated bytes of phi_dyn, h,
    r and p0 are identical, only the shapes tell them apart."""
    rng = np.random.default_rng(5)
    flat = 0.5 + rng.random(19)
    p0 = np.diag([2.0, 3.0, 4.0])
    a = (flat[:12].reshape(2, 2, 3), flat[12:18].reshape(2, 1, 3), flat[18:], p0)
    b = (flat[:3].reshape(1, 1, 3), flat[3:15].reshape(1, 4, 3), flat[15:], p0)
    fa, fb = _fresh(*a), _fresh(*b)
    kalman._PASSES.clear()
    assert _differing(covariance_pass(*a), fa) == []
    assert _differing(covariance_pass(*b), fb) == []


def test_integer_prior_is_read_as_float():
    phi_dyn, h, r, p0 = _problem(6)
    p0_int = np.diag([4, 9, 1, 16])
    got = _fresh(phi_dyn, h, r, p0_int)
    assert _differing(got, _fresh(phi_dyn, h, r, p0_int.astype(float))) == []
    assert _differing(covariance_pass(phi_dyn, h, r, p0_int), got) == []


def test_writing_into_a_result_does_not_change_later_results():
    args = _problem(7)
    want = _fresh(*args, grid_steps=[1, 5])
    kalman._PASSES.clear()
    for _ in range(2):                                    # the computing call, then a hit
        got = covariance_pass(*args, grid_steps=[1, 5])
        for name in ("p_final", "variances", "gains", "p_grid"):
            getattr(got, name)[...] = -1.0
    assert _differing(covariance_pass(*args, grid_steps=[1, 5]), want) == []


def test_a_hit_reports_the_min_eigenvalue_of_its_own_grid():
    """Step 1 measures state 1 almost exactly, then the transition grows it threefold
    per step unmeasured: the smallest eigenvalue is at step 1, not at the end (a hit
    for the end alone must not report the step-1 eigenvalue it remembered)."""
    n_steps, n = 4, 2
    phi_dyn = np.tile(np.diag([1.0, 3.0]), (n_steps, 1, 1))
    h = np.zeros((n_steps, 1, n))
    h[0, 0, 1] = 1.0
    h[1:, 0, 0] = 0.01                                    # state 0: variance 1 per look
    r, p0 = np.array([1e-4]), np.eye(n)
    with_first = _fresh(phi_dyn, h, r, p0, grid_steps=[1])
    end_only = _fresh(phi_dyn, h, r, p0)
    assert with_first.min_eigenvalue < 0.5 * end_only.min_eigenvalue
    covariance_pass(phi_dyn, h, r, p0, grid_steps=[1])
    assert _differing(covariance_pass(phi_dyn, h, r, p0), end_only) == []


def _tol(n, top, k):
    return n * np.finfo(float).eps * max(1.0, top) * np.sqrt(max(k, 1))


@pytest.mark.parametrize("top,mid,k", [(100.0, 1.0, 4), (0.5, 0.25, 1), (0.5, 0.25, 0),
                                       (100.0, 1.0, 9), (4.0, 2.0, 25)])
def test_positive_definiteness_tolerance_is_n_eps_top_eigenvalue_sqrt_k(top, mid, k):
    """Eigenvalues of a diagonal matrix are its diagonal exactly, so the edges of the
    tolerance ``n eps max(1, lambda_max) sqrt(max(k, 1))`` can be probed exactly."""
    tol = _tol(3, top, k)
    assert _check(np.diag([-0.9 * tol, mid, top]), k) == -0.9 * tol
    for lam in (-1.1 * tol, -tol):                        # at the edge it is already lost
        with pytest.raises(NumericalHealthError, match=f"step {k}"):
            _check(np.diag([lam, mid, top]), k)
    assert _check(np.diag([0.1, mid, top]), k) == 0.1
    with pytest.raises(NumericalHealthError, match="non-finite"):
        _check(np.diag([np.nan, mid, top]), k)
