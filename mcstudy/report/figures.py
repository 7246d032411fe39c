"""The report's figures: each spec draws one or more figures of a study through
:mod:`mcstudy.plotting`; :func:`render_figures` turns them into PNG bytes, from the cache
where they are there."""

from functools import partial
from itertools import chain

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
    return [b / units.HOUR for b in steps["covariance"].result.segment_boundaries_s[1:-1]]


def fig_program(steps):
    cov = steps["covariance"]
    return {"program": program_figure(cov.frames["program_path"],
                                      cov.result.segment_boundaries_s)}


def fig_ratio_bars(steps):
    return {"ratio_bars": ratio_bars_figure(steps["covariance"].frames["parameters"],
                                            steps["observability"].result)}


def fig_ratio_history(steps):
    cov = steps["covariance"]
    return {"sigma_over_prior": ratio_history_figure(cov.frames["ratio_history"],
                                                     cov.result.segment_boundaries_s)}


def fig_correlation(steps):
    return {"correlation": correlation_figure(steps["observability"].result.correlation)}


def fig_consistency(steps, estimators=None):
    """The consistency figure of each of ``estimators`` (default: every estimator run)."""
    mc = steps["montecarlo"]
    table = steps["covariance"].frames["parameters"]
    prior = dict(zip(table["label"], table["prior_sd"]))
    seeds = mc.doc["seeds"]
    return {f"consistency_{est}": consistency_figure(
        consistency_frame(mc.frames["timegrid"], prior, seeds, est), seeds, boundaries_h(steps),
        est) for est in (estimators or mc.doc["estimators"])}


def fig_nees(steps):
    mc = steps["montecarlo"]
    return {"nees": nees_figure(mc.frames["nees"], mc.doc, boundaries_h(steps))}


def fig_group_nees(steps):
    return {"group_nees": group_nees_figure(steps["montecarlo"].frames["nees"])}


def fig_flight_rms(steps):
    return {"flight_rms": flight_rms_figure(steps["flight"].result, steps["montecarlo"].doc)}


def fig_flight_budget(steps):
    return {"flight_budget": flight_budget_figure(steps["flight"].result)}


def fig_end_to_end(steps):
    mc = steps["montecarlo"]
    return {"end_to_end": end_to_end_figure(mc.frames["flight_seeds"], mc.doc)}


def fig_sweep(steps):
    """The sweep's heat maps and line plots, as PNG bytes at the sweep's resolution."""
    sw = steps["sweep"]
    frame = sw.frames["sweep"].assign(flight_duration_h=steps["flight"].result.duration_h)
    return {f"sweep_{name}": png_bytes(fig, SWEEP_DPI)
            for name, fig in sweep_figures(frame, sw.result.axes).items()}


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


#: the steps each spec draws from (a spec is drawn once they have all finished)
SPEC_STEPS = {"program": ("covariance",), "ratio_bars": ("covariance", "observability"),
              "sigma_over_prior": ("covariance",), "correlation": ("observability",),
              "consistency": ("covariance", "montecarlo"), "nees": ("covariance", "montecarlo"),
              "group_nees": ("montecarlo",), "flight_rms": ("flight", "montecarlo"),
              "flight_budget": ("flight",), "end_to_end": ("montecarlo",),
              "sweep": ("sweep", "flight"), "robustness": ("robustness",),
              "detection": ("detection",)}


def figure_specs(steps):
    """The report's figure specs ``(name, function)`` that the finished ``steps`` can
    draw (all of them once every step ran), in report order; each function maps the
    steps to ``{figure name: matplotlib Figure or PNG bytes}``. Each estimator's
    consistency figure is a spec of its own (``consistency_<estimator>``)."""
    specs = [("program", fig_program), ("ratio_bars", fig_ratio_bars),
             ("sigma_over_prior", fig_ratio_history), ("correlation", fig_correlation)]
    if "montecarlo" in steps:
        specs += [(f"consistency_{est}", partial(fig_consistency, estimators=(est,)))
                  for est in steps["montecarlo"].doc["estimators"]]
    specs += [("nees", fig_nees), ("group_nees", fig_group_nees),
              ("flight_rms", fig_flight_rms), ("flight_budget", fig_flight_budget),
              ("end_to_end", fig_end_to_end), ("sweep", fig_sweep),
              ("robustness", fig_robustness), ("detection", fig_detection)]
    return [(name, func) for name, func in specs
            if all(s in steps for s in SPEC_STEPS[_base(name)])]


def _base(spec):
    """The :data:`SPEC_STEPS` entry of a spec (``consistency_linear``: ``consistency``)."""
    return "consistency" if spec.startswith("consistency_") else spec


#: specs drawn first on a pool (the costliest: a worker never ends on a long figure)
COSTLY_FIRST = ("consistency", "sweep", "sigma_over_prior", "nees", "ratio_bars",
                "group_nees")
#: niceness of the processes that draw figures while the study still computes: they
#: take the cores the study leaves idle and yield them to it otherwise
EARLY_NICENESS = 10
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

    from mcstudy.config.budget import workers
    if "fork" not in multiprocessing.get_all_start_methods() or n_specs < 1:
        return 0
    n = workers(jobs, n_specs)
    return n if n > 1 else 0


def _cost_order(specs):
    """``specs`` with the costliest first (:data:`COSTLY_FIRST`)."""
    return sorted(specs, key=lambda s: COSTLY_FIRST.index(_base(s)) if _base(s) in COSTLY_FIRST
                  else len(COSTLY_FIRST))


def _start_pool(steps, todo, workers, niceness=0):
    """A pool of ``workers`` processes forked now (they inherit ``steps``) and the future
    of each spec of ``todo`` on it, the costliest submitted first."""
    import multiprocessing
    import os
    import warnings
    from concurrent.futures import ProcessPoolExecutor
    global _POOL_STEPS
    _POOL_STEPS = steps
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=os.nice if niceness else None,
                               initargs=(niceness,) if niceness else ())
    try:
        with warnings.catch_warnings():    # the workers fork here (this process's thread
            warnings.simplefilter("ignore", DeprecationWarning)      # pools are idle)
            futures = {s: pool.submit(_draw_inherited, s) for s in _cost_order(todo)}
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        _POOL_STEPS = None
    return pool, futures


def _draw_on_pool(steps, todo, workers):
    """``{spec: PNG bytes dict}`` of the specs ``todo``, drawn by ``workers`` forked
    processes (each figure is drawn alone, so its PNG is the serial one byte for byte)."""
    pool, futures = _start_pool(steps, todo, workers)
    try:
        for spec in todo:
            yield spec, futures[spec].result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


class EarlyFigures:
    """Draws the figures of a study's finished steps while its later steps compute.

    Passed as ``on_step`` to :func:`mcstudy.studies.pipeline.study`: after each step, the
    specs that the finished steps can draw and the cache does not hold are handed to
    processes forked at that moment (they inherit the steps so far, as the pool of
    :func:`render_figures` inherits all of them) at niceness :data:`EARLY_NICENESS`, so
    they fill the cores the study leaves idle; :func:`render_figures` collects them.
    Each figure is still drawn alone on a fresh process: its PNG bytes are those drawn
    at the end, or serially. Nothing is started where the figures would be drawn
    serially (``jobs`` 1, one core, no fork). At most :func:`_pool_workers` processes
    are alive at once over all steps (a pool whose figures are drawn is shut down; when
    no slot is free, the step's figures are left to :func:`render_figures`). Use as a
    context manager (the processes are shut down on leaving).

    Parameters
    ----------
    cache : mcstudy.report.cache.ReportCache
    jobs : int
        Most processes one step's figures are drawn on.
    """

    def __init__(self, cache, jobs):
        self.cache, self.jobs = cache, int(jobs)
        self.futures, self.pools, self.seen = {}, [], set()

    def __call__(self, steps):
        new = [s for s, _ in figure_specs(steps) if s not in self.seen]
        self.seen.update(new)
        todo = [s for s in new if self.cache.load_figures(s) is None]
        cap = _pool_workers(self.jobs, max(2, len(todo)))
        if not todo or not cap:
            return
        for entry in [e for e in self.pools if all(f.done() for f in e[2])]:
            entry[0].shutdown(wait=True)         # its figures are drawn: free its slots
            self.pools.remove(entry)
        free = cap - sum(n for _, n, _ in self.pools)
        if free < 1:
            return                               # drawn by render_figures
        n = min(free, len(todo))
        pool, futures = _start_pool(dict(steps), todo, n, EARLY_NICENESS)
        self.pools.append((pool, n, list(futures.values())))
        self.futures.update(futures)

    def busy(self):
        """Processes of the pools whose figures are not all drawn yet."""
        return sum(n for _, n, futures in self.pools if not all(f.done() for f in futures))

    def close(self):
        """Shut the processes down (the figures not yet drawn are dropped)."""
        for pool, _, _ in self.pools:
            pool.shutdown(wait=True, cancel_futures=True)
        self.pools, self.futures = [], {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def render_figures(steps, cache, ctx=None, early=None):
    """Every figure as PNG bytes, from the cache where it is there, from ``early`` (an
    :class:`EarlyFigures` that ran beside the study) where it drew it; the others are
    drawn on ``ctx.jobs`` forked processes (PNG bytes identical to drawing them here).

    Returns
    -------
    dict
        Figure name to PNG bytes, in report order.
    """
    ctx = ctx or RunContext()
    specs = [spec for spec, _ in figure_specs(steps)]
    pending = dict(early.futures) if early is not None else {}
    found = {spec: None if spec in pending else cache.load_figures(spec) for spec in specs}
    todo = [spec for spec in specs if found[spec] is None and spec not in pending]
    workers = _pool_workers(ctx.jobs, len(todo))
    if workers and early is not None:      # the early pools still drawing hold their slots
        workers = max(0, workers - early.busy())
        workers = workers if workers > 1 else 0
    with progress_bar(ctx, len(specs), "figure", "figures") as bar:
        bar.update(len(specs) - len(todo) - len(pending))
        drawn = (_draw_on_pool(steps, todo, workers) if workers else
                 ((spec, draw_spec(steps, spec)) for spec in todo))
        late = ((spec, pending[spec].result()) for spec in specs if spec in pending)
        for spec, pngs in chain(drawn, late):
            cache.save_figures(spec, pngs)
            found[spec] = pngs
            bar.update(1)
    out = {}
    for spec in specs:
        out.update(found[spec])
    return out
