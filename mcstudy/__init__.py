"""mcstudy: Monte Carlo reliability and observability of platform INS calibration.

Python API (the same studies as the command line; imported on first use, so
``import mcstudy`` is instant and loads neither numba nor matplotlib)::

    import mcstudy
    sc = mcstudy.load_scenario("scenarios/paper.toml")
    cov = mcstudy.analyze(sc)                     # AnalysisStudy
    cov.to_frame()                                # 23 rows: label, unit, prior_sd, ...
    mc = mcstudy.run_montecarlo(sc, seeds=20, jobs=1, estimators=["linear"])
    mc.to_dict()                                  # the `mcstudy run --json` document
    mc.plot()                                     # ANEES against time, on a new Axes

``load_scenario``, ``analyze``, ``run_montecarlo``, ``observability``, ``flight``,
``sweep``, ``design`` and ``compare_schemes`` live in :mod:`mcstudy.studies.api`, their
results in :mod:`mcstudy.studies.results`; ``study`` (the whole pipeline of ``make
report``) and ``build_report`` come from :mod:`mcstudy.studies.pipeline` and
:mod:`mcstudy.report`.

Conventions (written once, here)
--------------------------------
Frames (all right-handed):

- ``x``: local geographic frame at the site, ENU (x1 east, x2 north, x3 up). Absolute
  rate ``omega_x = (0, u cos phi, u sin phi)``; specific force at rest ``f_x = (0, 0, g)``.
- ``y``: the model (commanded) frame, ``p_y = L p_x``, ``dL/dt = -[W0 x] L``, ``L(0) = E``.
- ``z``: the real platform, ``p_z = C p_x``; accelerometer 1 along z1, accelerometer 2 in
  the z1-z2 plane. ``beta`` is the small rotation of ``z`` from ``y``:
  ``C L^T = exp(-[beta x]) ~ E - [beta x]``.
- the inertial frame is ``x`` at t = 0; ``X(t) = exp(-[omega_x x] t)`` maps it to ``x``.

A direction cosine matrix ``mat_ab`` maps coordinates in ``b`` to ``a``
(``p_a = mat_ab p_b``); ``[v x]`` is the skew matrix of ``v`` (:func:`mcstudy.physics.rotation.skew`).

States, in this order (:data:`mcstudy.model.errormodel.LAYOUT` owns labels, slices, units):
``beta_1..3`` (rad), ``gamma_11..gamma_33`` (row-major, 1), ``nu_1..3`` (gyro drift),
``rho_1..3`` (debalance), ``delta_1, delta_2`` (1), ``df_1, df_2`` (accelerometer zero
offsets), ``alpha`` (rad).

Units: SI everywhere inside (rad, s, m/s^2, rad/s). Scenario files, tables, JSON and
reports use the units named in their keys or columns (``rate_deg_per_h``,
``accel_bias_mgal``, ...); :mod:`mcstudy.units` holds every conversion constant, and
conversion happens once, at the edges (:mod:`mcstudy.io`, :mod:`mcstudy.cli`,
:mod:`mcstudy.report`). White noise is given as a root-PSD; the per-sample standard
deviation is ``root_psd / sqrt(step_s)``.

Arrays: seeds first, time next, matrix axes last; never squeezed.

Time grid: ``t_k = k * step_s``, k = 0..N. Filter step k predicts from ``t_{k-1}`` to
``t_k`` and then takes the measurement at ``t_k`` (there is none at t_0).

Randomness: functions that draw take a ``numpy.random.Generator``; nothing uses the
global numpy state.

Layers (subpackages; imports point one way, down this list; import-linter checks it):
``cli`` (and ``bench``) -> ``report`` -> ``plotting`` -> ``studies`` (montecarlo,
observability, flight, schemes, sweep, design) -> ``estimation`` (kalman, covariance,
estimators, consistency) -> ``sim`` (rng, truth, navigation) -> ``io`` (scenario files)
-> ``model`` (program, errormodel, flight error model) -> ``physics`` (rotation, earth)
-> ``config`` (every section as a dataclass) -> ``units``. ``estimation.kalman`` is pure
linear algebra.
"""

__version__ = "0.1.0"

#: Public name -> the module it comes from. Imported on first use (module ``__getattr__``,
#: PEP 562), so ``import mcstudy`` loads neither numpy's engines, numba nor matplotlib.
#: ``study`` and ``build_report`` come from the pipeline and the report, above the studies.
_EXPORTS = {
    "load_scenario": "mcstudy.studies.api",
    "analyze": "mcstudy.studies.api",
    "run_montecarlo": "mcstudy.studies.api",
    "observability": "mcstudy.studies.api",
    "flight": "mcstudy.studies.api",
    "sweep": "mcstudy.studies.api",
    "design": "mcstudy.studies.api",
    "compare_schemes": "mcstudy.studies.api",
    "study": "mcstudy.studies.pipeline",
    "build_report": "mcstudy.report",
    "Scenario": "mcstudy.config.scenario",
    "ScenarioError": "mcstudy.config.scenario",
    "AnalysisStudy": "mcstudy.studies.results",
    "MonteCarloStudy": "mcstudy.studies.results",
    "ObservabilityStudy": "mcstudy.studies.results",
    "FlightStudy": "mcstudy.studies.results",
    "SweepStudy": "mcstudy.studies.results",
    "DesignStudy": "mcstudy.studies.results",
    "SchemesStudy": "mcstudy.studies.results",
}

__all__ = ["AnalysisStudy", "DesignStudy", "FlightStudy", "MonteCarloStudy",
           "ObservabilityStudy", "Scenario", "ScenarioError", "SchemesStudy", "SweepStudy",
           "__version__", "analyze", "build_report", "compare_schemes", "design", "flight",
           "load_scenario", "observability", "run_montecarlo", "study", "sweep"]


def __getattr__(name):
    """Import a public name on first use (the modules are named as strings, so that the
    package itself imports nothing and the layer contract sees no upward import)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mcstudy' has no attribute {name!r}")
    import importlib
    try:
        value = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise AttributeError(f"mcstudy.{name} is not available: {module}.{name} "
                             f"cannot be imported ({e})") from e
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
