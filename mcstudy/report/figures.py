"""The report's figures: each spec draws one or more figures of a study through
:mod:`mcstudy.plotting`; :func:`render_figures` turns them into PNG bytes, from the cache
where they are there."""

from mcstudy import units
from mcstudy.plotting.calibration import (
    correlation_figure,
    program_figure,
    ratio_bars_figure,
    ratio_history_figure,
)
from mcstudy.plotting.consistency import (
    consistency_figure,
    consistency_frame,
    group_nees_figure,
    nees_figure,
)
from mcstudy.plotting.flight import (
    end_to_end_figure,
    flight_budget_figure,
    flight_rms_figure,
)
from mcstudy.plotting.style import png_bytes
from mcstudy.plotting.sweep import DPI as SWEEP_DPI
from mcstudy.plotting.sweep import sweep_figures
from mcstudy.studies.pipeline import RunContext, progress_bar


def boundaries_h(steps):
    """The program's inner segment boundaries, h."""
    return [b / units.HOUR for b in steps["covariance"].doc["segment_boundaries_s"][1:-1]]


def fig_program(steps):
    cov = steps["covariance"]
    return {"program": program_figure(cov.frames["program_path"],
                                      cov.doc["segment_boundaries_s"])}


def fig_ratio_bars(steps):
    return {"ratio_bars": ratio_bars_figure(steps["covariance"].frames["parameters"],
                                            steps["observability"].doc)}


def fig_ratio_history(steps):
    cov = steps["covariance"]
    return {"sigma_over_prior": ratio_history_figure(cov.frames["ratio_history"],
                                                     cov.doc["segment_boundaries_s"])}


def fig_correlation(steps):
    return {"correlation": correlation_figure(steps["observability"].doc["correlation"])}


def fig_consistency(steps):
    mc = steps["montecarlo"]
    table = steps["covariance"].frames["parameters"]
    prior = dict(zip(table["label"], table["prior_sd"]))
    seeds = mc.doc["seeds"]
    return {f"consistency_{est}": consistency_figure(
        consistency_frame(mc.frames["timegrid"], prior, seeds, est), seeds, boundaries_h(steps),
        est) for est in mc.doc["estimators"]}


def fig_nees(steps):
    mc = steps["montecarlo"]
    return {"nees": nees_figure(mc.frames["nees"], mc.doc, boundaries_h(steps))}


def fig_group_nees(steps):
    return {"group_nees": group_nees_figure(steps["montecarlo"].frames["nees"])}


def fig_flight_rms(steps):
    return {"flight_rms": flight_rms_figure(steps["flight"].doc, steps["montecarlo"].doc)}


def fig_flight_budget(steps):
    return {"flight_budget": flight_budget_figure(steps["flight"].doc["budget_km"])}


def fig_end_to_end(steps):
    mc = steps["montecarlo"]
    return {"end_to_end": end_to_end_figure(mc.frames["flight_seeds"], mc.doc)}


def fig_sweep(steps):
    """The sweep's heat maps and line plots, as PNG bytes at the sweep's resolution."""
    sw = steps["sweep"]
    frame = sw.frames["sweep"].assign(flight_duration_h=steps["flight"].doc["duration_h"])
    return {f"sweep_{name}": png_bytes(fig, SWEEP_DPI)
            for name, fig in sweep_figures(frame, sw.doc["axes"]).items()}


def fig_robustness(steps):
    from mcstudy.plotting.robustness import optimism_figure, payoff_curves_figure
    rb = steps["robustness"]
    out = {}
    if len(rb.frames["payoff_curves"]):
        out["robustness_payoff"] = payoff_curves_figure(
            rb.frames["payoff_curves"], rb.doc["mismatch_free_flight_rms_km"],
            rb.doc["payoff_factor"])
    if len(rb.frames["optimism"]):
        out["robustness_optimism"] = optimism_figure(rb.frames["optimism"])
    return out


def fig_detection(steps):
    from mcstudy.plotting.detection import detection_figure
    return {"detection": detection_figure(steps["detection"].frames["detection"])}


def figure_specs(steps):
    """The report's figure specs ``(name, function)``; each function maps the steps to
    ``{figure name: matplotlib Figure or PNG bytes}``."""
    specs = [("program", fig_program), ("ratio_bars", fig_ratio_bars),
             ("sigma_over_prior", fig_ratio_history), ("correlation", fig_correlation),
             ("consistency", fig_consistency), ("nees", fig_nees),
             ("group_nees", fig_group_nees), ("flight_rms", fig_flight_rms),
             ("flight_budget", fig_flight_budget), ("end_to_end", fig_end_to_end)]
    if "sweep" in steps:
        specs.append(("sweep", fig_sweep))
    if "robustness" in steps:
        specs.append(("robustness", fig_robustness))
    if "detection" in steps:
        specs.append(("detection", fig_detection))
    return specs


#: specs drawn first on a pool (the costliest: a worker never ends on a long figure)
COSTLY_FIRST = ("consistency", "sweep", "sigma_over_prior", "nees", "ratio_bars",
                "group_nees")
_POOL_STEPS = None  #: the steps a forked drawing worker inherits (set only around a pool)


def draw_spec(steps, spec):
    """One spec's figures as PNG bytes."""
    func = dict(figure_specs(steps))[spec]
    return {n: f if isinstance(f, bytes) else png_bytes(f) for n, f in func(steps).items()}


def _draw_inherited(spec):
    return draw_spec(_POOL_STEPS, spec)


def _pool_workers(jobs, n_specs):
    """Drawing processes worth starting (0: draw here): forked ones only, so that a
    worker inherits the imported libraries and the steps instead of loading them."""
    import multiprocessing
    import os
    if "fork" not in multiprocessing.get_all_start_methods():
        return 0
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    n = min(int(jobs), n_specs, cores)
    return n if n > 1 else 0


def _draw_on_pool(steps, todo, workers):
    """``{spec: PNG bytes dict}`` of the specs ``todo``, drawn by ``workers`` forked
    processes (each figure is drawn alone, so its PNG is the serial one byte for byte)."""
    import multiprocessing
    import warnings
    from concurrent.futures import ProcessPoolExecutor
    global _POOL_STEPS
    order = sorted(todo, key=lambda s: COSTLY_FIRST.index(s) if s in COSTLY_FIRST
                   else len(COSTLY_FIRST))
    _POOL_STEPS = steps
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))
    try:
        with warnings.catch_warnings():    # the workers fork here (this process's thread
            warnings.simplefilter("ignore", DeprecationWarning)      # pools are idle)
            futures = {s: pool.submit(_draw_inherited, s) for s in order}
        for spec in todo:
            yield spec, futures[spec].result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        _POOL_STEPS = None


def render_figures(steps, cache, ctx=None):
    """Every figure as PNG bytes, from the cache where it is there; the others are drawn
    on ``ctx.jobs`` forked processes (PNG bytes identical to drawing them here).

    Returns
    -------
    dict
        Figure name to PNG bytes, in report order.
    """
    ctx = ctx or RunContext()
    specs = [spec for spec, _ in figure_specs(steps)]
    found = {spec: cache.load_figures(spec) for spec in specs}
    todo = [spec for spec in specs if found[spec] is None]
    workers = _pool_workers(ctx.jobs, len(todo))
    with progress_bar(ctx, len(specs), "figure", "figures") as bar:
        bar.update(len(specs) - len(todo))
        drawn = (_draw_on_pool(steps, todo, workers) if workers else
                 ((spec, draw_spec(steps, spec)) for spec in todo))
        for spec, pngs in drawn:
            cache.save_figures(spec, pngs)
            found[spec] = pngs
            bar.update(1)
    out = {}
    for spec in specs:
        out.update(found[spec])
    return out
