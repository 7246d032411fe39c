"""One-line mutants of the compiled (numba) kernels, which mutmut does not mutate (it
skips decorated functions), and the tests that must kill each.

Each mutant names a file, a compiled top-level function, the exact text of one of its
lines (stripped; it must occur exactly once in that function) and the replacement. The
list is data: :mod:`tests.mutants.runner` applies each to a copy of the tree and runs
its tests; ``--check`` (and ``tests/test_kernel_mutants.py``) fails when a line is no
longer found, so the list cannot go stale silently. ``equivalent`` gives the reason a
mutant cannot change a result; such a mutant is still run and reported.

``python -m tests.mutants.kernels [--check] [--only ID] [--json FILE]``
"""

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    function: str
    original: str
    replacement: str
    tests: tuple
    kind: str            # sign, index, factor, term
    equivalent: str = ""


KALMAN = ("tests/test_kalman.py::test_pass_equals_filterpy_step_by_step",
          "tests/test_kalman.py::test_pass_equals_dense_loop_and_information_form",
          "tests/test_kalman.py::test_pass_reports_its_health_and_names_bad_input",
          "tests/test_kernel_mutants.py::test_joseph_pass_with_process_noise_and_consider_states")
TRUTH = ("tests/test_kernels.py::test_attitude_product_is_the_numpy_sum_of_products",
         "tests/test_kernels.py::test_nonlinear_truth_is_the_numpy_reference",
         "tests/test_kernels.py::test_constant_gyro_error_is_a_drift",
         "tests/test_kernels.py::test_additive_accelerometer_error_adds_to_the_measurements",
         "tests/test_truth.py::test_nonlinear_truth_matches_solve_ivp",
         "tests/test_truth.py::test_compiled_kernel_equals_numpy_reference")
LINEAR_TRUTH = ("tests/test_kernel_mutants.py::test_linear_truth_is_the_linear_recursion",
                "tests/test_truth.py::test_linear_model_is_first_order_of_truth")
GN = ("tests/test_kernel_mutants.py::test_gauss_newton_step_is_the_regularized_solve",
      "tests/test_kernels.py::test_normal_equations_add_step_by_step",
      "tests/test_kernels.py::test_normal_equations_of_one_channel_rows_are_the_full_sums",
      "tests/test_kernels.py::test_iterations_of_a_seed_do_not_depend_on_its_batch",
      "tests/test_kernels.py::test_one_gauss_newton_pass_is_the_normal_equations_of_the_truth",
      "tests/test_kernels.py::test_a_second_gauss_newton_pass_linearizes_about_the_first_estimate",
      "tests/test_estimators.py::test_iterated_on_noise_free_data_converges_to_the_truth",
      "tests/test_estimators.py::test_iterated_reaches_the_covariance_analysis_sigmas")
LINEAR_FILTER = ("tests/test_estimators.py::test_batched_linear_filter_equals_filterpy_per_seed",
                 "tests/test_kernels.py::test_batched_closed_loop_filter_is_run_linear")
LOOP_FILTER = ("tests/test_kernels.py::test_batched_closed_loop_filter_is_run_linear",)
NEES = ("tests/test_kernels.py::test_fast_nees_is_numpy_nees",
        "tests/test_statistic_mutants.py::test_fast_nees_kernels_are_the_numpy_factor_and_solve",
        "tests/test_statistic_mutants.py::test_fast_nees_leaves_a_matrix_without_a_factor_to_numpy")
PROCESSES = ("tests/test_mismatch.py::test_compiled_process_streams_are_numpys_to_the_bit",
             "tests/test_mismatch.py::test_compiled_normals_cover_numpys_rare_branches",
             "tests/test_mismatch.py::test_process_streams_are_their_own")
GIVEN = ("tests/test_kernel_mutants.py::test_given_gain_pass_is_the_dense_joseph_recursion",)
AUGMENTED = ("tests/test_kernel_mutants.py::test_augmented_filter_kernel_is_the_recursion",)

K, T, B = "mcstudy/estimation/kalman.py", "mcstudy/sim/truth.py", "mcstudy/sim/batched.py"
G, E = "mcstudy/estimation/gauss_newton.py", "mcstudy/estimation/estimators.py"
L, N = "mcstudy/estimation/loopfilter.py", "mcstudy/estimation/fastnees.py"
P, S = "mcstudy/sim/processes.py", "mcstudy/estimation/suboptimal.py"
A = "mcstudy/estimation/augmented.py"

MUTANTS = [
    # the Joseph pass
    Mutant("kalman-prediction-sign", K, "_joseph_pass", "acc += top[a, c] * F[b, c]",
           "acc -= top[a, c] * F[b, c]", KALMAN, "sign"),
    Mutant("kalman-process-noise-dropped", K, "_joseph_pass", "P[i, i] += q[i]",
           "P[i, i] += 0.0 * q[i]", KALMAN, "term"),
    Mutant("kalman-decay-one-factor", K, "_joseph_pass", "P[i, j] *= diag[i] * diag[j]",
           "P[i, j] *= diag[i]", KALMAN, "factor"),
    Mutant("kalman-innovation-noise-doubled", K, "_joseph_pass", "s[c, c] += r[c]",
           "s[c, c] += 2.0 * r[c]", KALMAN, "factor"),
    Mutant("kalman-consider-mask-dropped", K, "_joseph_pass", "K[i, c] = acc * mask[i]",
           "K[i, c] = acc", KALMAN, "term"),
    Mutant("kalman-joseph-noise-term", K, "_joseph_pass", "kk = K[i, c] * K[j, c] * r[c]",
           "kk = K[i, c] * K[j, c]", KALMAN, "factor"),
    Mutant("kalman-variance-row-off-by-one", K, "_joseph_pass", "variances[k + 1, i] = P[i, i]",
           "variances[k, i] = P[i, i]", KALMAN, "index"),
    Mutant("kalman-worst-asymmetry-comparison", K, "_joseph_pass", "if d > worst[0]:",
           "if d < worst[0]:", KALMAN, "sign"),
    # the Rodrigues formula and the logarithm
    Mutant("truth-exp-sign", B, "exp_neg_batch", "out[0, 1, s] = -a * v2 + b * v0 * v1",
           "out[0, 1, s] = a * v2 + b * v0 * v1", TRUTH, "sign"),
    Mutant("truth-log-sign", B, "log_into", "w1 = 0.5 * (m[0, 2] - m[2, 0])",
           "w1 = 0.5 * (m[2, 0] - m[0, 2])", TRUTH, "sign"),
    Mutant("truth-log-series-term", B, "log_into",
           "f = 1.0 + theta * theta / 6.0 if s < 1e-8 else theta / s",
           "f = 1.0 if s < 1e-8 else theta / s", TRUTH, "term",
           equivalent="the branch runs for s < 1e-8, where theta = atan2(s, c) < 1.1e-8 for "
           "the small rotations of the truth (c > 0): theta^2 / 6 < 2.1e-17 is below half "
           "an ulp of 1.0, so 1 + theta^2 / 6 rounds to 1.0 exactly"),
    Mutant("truth-linear-transition-sign", T, "_linear_kernel", "xb[a, s] += c * x[j, s]",
           "xb[a, s] -= c * x[j, s]", LINEAR_TRUTH, "sign"),
    Mutant("truth-linear-loop-rate-index", T, "_linear_kernel",
           "rate[i, s] = u[i, s] + (x[3 + 3 * i, s] * u[0, s] + x[4 + 3 * i, s]",
           "rate[i, s] = u[i, s] + (x[3 + 3 * i, s] * u[1, s] + x[4 + 3 * i, s]",
           LINEAR_TRUTH, "index"),
    Mutant("truth-linear-accel-error-sign", T, "_linear_kernel",
           "z[s, k, c] += accel_err[k, c, s]", "z[s, k, c] -= accel_err[k, c, s]",
           LINEAR_TRUTH, "sign"),
    # the nonlinear truth
    Mutant("batched-exp-sign", B, "exp_neg_batch", "out[1, 2, s] = -a * v0 + b * v1 * v2",
           "out[1, 2, s] = -a * v0 - b * v1 * v2", TRUTH, "sign"),
    Mutant("batched-cross-index", B, "attitude_step_batch",
           "c[2, s] = base[0, s] * fp[1, s] - base[1, s] * fp[0, s]",
           "c[2, s] = base[0, s] * fp[1, s] - base[1, s] * fp[1, s]", TRUTH, "index"),
    Mutant("truth-cross-sign", B, "attitude_step_batch",
           "c[1, s] = base[2, s] * fp[0, s] - base[0, s] * fp[2, s]",
           "c[1, s] = base[2, s] * fp[0, s] + base[0, s] * fp[2, s]", TRUTH, "sign"),
    Mutant("truth-magnus-second-order-dropped", B, "attitude_step_batch",
           "fq[q, i, s] = fp[i, s] - t * c[i, s] + ht * cc[i, s]",
           "fq[q, i, s] = fp[i, s] - t * c[i, s]", TRUTH, "term"),
    Mutant("truth-rotate-index", B, "rotate_batch",
           "ci[i, j, s] = (rot[i, 0, s] * tmp[0, s] + rot[i, 1, s] * tmp[1, s]",
           "ci[i, j, s] = (rot[i, 0, s] * tmp[1, s] + rot[i, 1, s] * tmp[1, s]", TRUTH, "index"),
    Mutant("batched-magnus-commutator-dropped", B, "attitude_step_batch",
           "base[i, s] = c1 * (wq[0, i, s] + wq[1, i, s]) + c2 * c[i, s]",
           "base[i, s] = c1 * (wq[0, i, s] + wq[1, i, s])", TRUTH, "term"),
    Mutant("batched-gyro-matrix-transposed", B, "start_batch",
           "ig[i, j, s] = (1.0 if i == j else 0.0) + p[s, 3 + 3 * i + j]",
           "ig[i, j, s] = (1.0 if i == j else 0.0) + p[s, 3 + 3 * j + i]", TRUTH, "index"),
    Mutant("batched-offset-index", B, "truth_batch_kernel",
           "z[s, k, 0] = ((1.0 + pt[18, s]) * fz[0, s] + pt[20, s]) + noise[s, k, 0] - fy0",
           "z[s, k, 0] = ((1.0 + pt[18, s]) * fz[0, s] + pt[21, s]) + noise[s, k, 0] - fy0",
           TRUTH, "index"),
    Mutant("truth-loop-tilt-sign", B, "loop_update_batch", "e2 = -z[s, k, 0] / g",
           "e2 = z[s, k, 0] / g", TRUTH + LINEAR_TRUTH[:1], "sign"),
    Mutant("truth-measurement-step-off-by-one", B, "truth_batch_kernel",
           "fy0, fy1 = f_y[k + 1, 0], f_y[k + 1, 1]", "fy0, fy1 = f_y[k, 0], f_y[k + 1, 1]",
           TRUTH, "index"),
    Mutant("batched-loop-integrator-index", B, "loop_update_batch",
           "u[1, s] = -(gains[0] * e2 + gains[1] * integ[1, s])",
           "u[1, s] = -(gains[0] * e2 + gains[1] * integ[0, s])", TRUTH + LINEAR_TRUTH[:1],
           "index"),
    Mutant("batched-gyro-error-dropped", B, "truth_batch_kernel",
           "nu_k[i, s] = nu[i, s] + gyro_err[s, k, i]", "nu_k[i, s] = nu[i, s]", TRUTH, "term"),
    Mutant("batched-misalignment-transposed", B, "misalignment_into", "one[i, j] = ci[i, j, s]",
           "one[i, j] = ci[j, i, s]", TRUTH, "index"),
    # the Gauss-Newton passes
    Mutant("gn-exact-sum-sign", G, "_sums_exact", "y = g[i, a] + v * rb[kk, c, a]",
           "y = g[i, a] - v * rb[kk, c, a]", GN, "sign"),
    Mutant("gn-finite-sum-term-dropped", G, "_sums_finite",
           "y = y + ji[3, 0, a] * rb[3, 0, a] + ji[3, 1, a] * rb[3, 1, a]",
           "y = y + ji[3, 0, a] * rb[3, 0, a]", GN, "term"),
    Mutant("gn-channel-step-index", G, "_add_channel", "y = y + u[5, c, a] * v[5, c, a]",
           "y = y + u[5, c, a] * v[4, c, a]", GN, "index"),
    Mutant("gn-one-channel-skip-inverted", G, "_sums_one_channel",
           "if j >= 18 and ONE_CHANNEL[j - 18] != ci:", "if j >= 18 and ONE_CHANNEL[j - 18] == ci:",
           GN, "sign"),
    Mutant("gn-finiteness-probe-dropped", G, "normal_equations", "t += v - v", "t += 0.0",
           GN, "term"),
    Mutant("gn-noise-weight-dropped", G, "normal_equations", "v = x * rc", "v = x", GN, "factor"),
    Mutant("gn-shared-residual-sign", G, "shared_gradients", "rk = z[s, k, c] - pred[k, c]",
           "rk = z[s, k, c] + pred[k, c]", GN, "sign"),
    Mutant("gn-step-convergence-unnormalized", G, "gn_step",
           "v = abs(d[i]) / np.sqrt(p0[i, i])", "v = abs(d[i])", GN, "factor"),
    Mutant("gn-step-prior-sign", G, "gn_step", "y = np.linalg.solve(L, g - x)",
           "y = np.linalg.solve(L, g + x)", GN, "sign"),
    Mutant("gn-batch-debalance-sign", G, "gn_pass_batch",
           "new[0, j, a] += step_s * (rho[1, a] * u2 - rho[2, a] * u1)",
           "new[0, j, a] += step_s * (rho[1, a] * u2 + rho[2, a] * u1)", GN, "sign"),
    Mutant("gn-pass-jacobian-index", G, "gn_pass_batch",
           "jb[22, kb, 1, a] = fz[0, a] * sd[22]", "jb[22, kb, 1, a] = fz[1, a] * sd[22]", GN,
           "index"),
    Mutant("gn-pass-misalignment-term-dropped", G, "gn_pass_batch",
           "a12 = -fz[0, a] * (1.0 + d2) + al * fz[1, a]", "a12 = -fz[0, a] * (1.0 + d2)", GN,
           "term"),
    Mutant("gn-pass-sensitivity-sign", G, "gn_pass_batch",
           "sens_rec[s, rec, 1, j] = s1 + 0.5 * (bb2 * s0 - bb0 * s2)",
           "sens_rec[s, rec, 1, j] = s1 - 0.5 * (bb2 * s0 - bb0 * s2)", GN, "sign"),
    Mutant("gn-batch-channel-weight-index", G, "gn_batch_kernel",
           "rinv[0], rinv[1] = 1.0 / r[0], 1.0 / r[1]", "rinv[0], rinv[1] = 1.0 / r[0], 1.0 / r[0]",
           GN + ("tests/test_kernel_mutants.py"
                 "::test_iterated_weighs_each_channel_by_its_own_noise",),
           "index"),
    # the linear filter
    Mutant("linear-innovation-sign", E, "_linear_filter_kernel",
           "innov[c, s] = z[s, k, c] - acc[s]",
           "innov[c, s] = z[s, k, c] + acc[s]", LINEAR_FILTER, "sign"),
    Mutant("linear-known-input-sign", E, "_linear_filter_kernel", "xb[a, s] += inp[s, k, a]",
           "xb[a, s] -= inp[s, k, a]", LINEAR_FILTER, "sign"),
    # the closed-loop filter
    Mutant("loop-times-ht-transposed", L, "_times_ht", "acc[s] += a[i, j, s] * hc",
           "acc[s] += a[j, i, s] * hc", LOOP_FILTER, "index"),
    Mutant("loop-input-column-scale", L, "_closed_filter_kernel",
           "F[a, col, s] = F[a, col, s] + ((bu * u[s, k, j]) * sc) / sa",
           "F[a, col, s] = F[a, col, s] + ((bu * u[s, k, j]) * sa) / sc", LOOP_FILTER, "factor"),
    Mutant("loop-joseph-gain-index", L, "_closed_filter_kernel",
           "kk = K[i, c, s] * K[j, c, s] * rc", "kk = K[i, c, s] * K[i, c, s] * rc",
           LOOP_FILTER, "index"),
    Mutant("loop-grid-transposed", L, "_closed_filter_kernel", "p_grid[s, g, i, j] = P[i, j, s]",
           "p_grid[s, g, i, j] = P[j, i, s]", LOOP_FILTER, "index",
           equivalent="P is exactly symmetric when it is kept: the update writes the same v "
           "into P[i, j, s] and P[j, i, s]"),
    # NEES
    Mutant("nees-pivot-sign", N, "_cholesky_into", "d -= L[j, k] * L[j, k]",
           "d += L[j, k] * L[j, k]", NEES, "sign"),
    Mutant("nees-pivot-check", N, "_cholesky_into", "if not d > 0.0:", "if d < 0.0:", NEES,
           "sign"),
    Mutant("nees-factor-index", N, "_cholesky_into", "acc -= L[i, k] * L[j, k]",
           "acc -= L[i, k] * L[i, k]", NEES, "index"),
    Mutant("nees-factor-offset-dropped", N, "_cholesky_into", "acc = cov[lo + i, lo + j]",
           "acc = cov[i, j]", NEES, "index"),
    Mutant("nees-factor-unscaled", N, "_cholesky_into", "L[i, j] = acc / ljj", "L[i, j] = acc",
           NEES, "factor"),
    Mutant("nees-solve-term-dropped", N, "_whitened_norm2", "acc -= L[i, k] * y[k]",
           "acc -= 0.0 * y[k]", NEES, "term"),
    Mutant("nees-solve-unscaled", N, "_whitened_norm2", "y[i] = acc / L[i, i]", "y[i] = acc",
           NEES, "factor"),
    Mutant("nees-solve-offset-dropped", N, "_whitened_norm2", "acc = e[lo + i]", "acc = e[i]",
           NEES, "index"),
    Mutant("nees-square-dropped", N, "_whitened_norm2", "res += y[i] * y[i]", "res += y[i]",
           NEES, "factor"),
    Mutant("nees-shared-covariance-seed", N, "_nees_kernel",
           "out[s, q, g] = _whitened_norm2(L, err[s, q], lo, m, y)",
           "out[s, q, g] = _whitened_norm2(L, err[0, q], lo, m, y)", NEES, "index"),
    Mutant("nees-per-seed-covariance-seed", N, "_nees_kernel",
           "out[c, q, g] = _whitened_norm2(L, err[c, q], lo, m, y)",
           "out[c, q, g] = _whitened_norm2(L, err[0, q], lo, m, y)", NEES, "index"),
    Mutant("nees-block-end", N, "_nees_kernel", "m = bounds[g + 1] - lo", "m = bounds[g + 1]",
           NEES, "index"),
    # the process streams (drawn by numpy's Generator) and their errors
    Mutant("proc-initial-sd-dropped", P, "_add_source", "x[j] = gen.standard_normal() * sp0",
           "x[j] = gen.standard_normal()", PROCESSES, "factor"),
    Mutant("proc-initial-rate-dropped", P, "_add_source", "rate[0, axes[j]] += x[j]",
           "rate[0, axes[j]] += 0.0 * x[j]", PROCESSES, "term"),
    Mutant("proc-gauss-markov-decay-dropped", P, "_add_source",
           "x[j] = gen.standard_normal() * sq + a * x[j]", "x[j] = gen.standard_normal() * sq + x[j]",
           PROCESSES, "factor"),
    Mutant("proc-constant-diagonal-index", P, "_add_source", "accel[i, 1] += d[i, 1, 1] * x1",
           "accel[i, 1] += d[i, 0, 0] * x1", PROCESSES, "index"),
    Mutant("proc-unit-channel-index", P, "_add_source", "accel[i, 1] += x[1]",
           "accel[i, 1] += x[0]", PROCESSES, "index"),
    Mutant("proc-general-row-index", P, "_add_source", "acc += d[i, c, j] * x[j]",
           "acc += d[i, 0, j] * x[j]", PROCESSES, "index"),
    Mutant("proc-rate-step-off-by-one", P, "_add_source", "rate[i + 1, axes[j]] += x[j]",
           "rate[i, axes[j]] += x[j]", PROCESSES, "index"),
    # the suboptimal filter's given-gain pass
    Mutant("given-process-noise-dropped", S, "_given_gain_pass", "P[i, i] += q[i]",
           "P[i, i] += 0.0 * q[i]", GIVEN, "term"),
    Mutant("given-update-sign", S, "_given_gain_pass", "M[i, j] -= kc * phtT[c, j]",
           "M[i, j] += kc * phtT[c, j]", GIVEN, "sign"),
    Mutant("given-cross-decay-dropped", S, "_given_gain_pass", "v = top[a, j] * diag[j]",
           "v = top[a, j]", GIVEN, "factor"),
    Mutant("given-joseph-noise-term", S, "_given_gain_pass", "kk = kic * KT[c, j] * rc",
           "kk = kic * KT[c, j]", GIVEN, "factor"),
    # the augmented (estimated-process) filter
    Mutant("augmented-decay-squared", A, "_filter_kernel", "x[i] *= diag[i]",
           "x[i] *= diag[i] * diag[i]", AUGMENTED, "factor"),
    Mutant("augmented-innovation-sign", A, "_filter_kernel", "innov[c] = z[s, k, c] - acc",
           "innov[c] = z[s, k, c] + acc", AUGMENTED, "sign"),
]


if __name__ == "__main__":
    from tests.mutants.runner import main
    sys.exit(main(MUTANTS))
