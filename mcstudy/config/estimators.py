"""The estimators: one :class:`Estimator` declaration each, in :data:`REGISTRY`.

A declaration says what the rest of the package needs to know about an estimator before
it runs: its name (the one of ``[montecarlo] estimators``, ``--estimator`` and the keys of
the ``estimators`` table of the documents), the truth model it is exact for, the
``[truth]`` sources it can consider or estimate, its cost, and the module of
:mod:`mcstudy.estimation` that runs it (:class:`mcstudy.estimation.registry.Runner`).
Everything else derives from :data:`REGISTRY`: the names accepted at the edges
(:data:`ESTIMATORS`), the estimators ``mcstudy check`` expects to be consistent, the
refusal of a source an estimator cannot handle, the time budget and the grouping of
chunks. The names are compared only here and at those edges.
"""

from dataclasses import dataclass

#: source kinds (:data:`mcstudy.config.mismatch.REGISTRY`'s ``kind``) as messages name them
KIND_WORDS = {"accel": "accelerometer-like", "base": "base", "gyro": "gyro"}


@dataclass(frozen=True)
class Estimator:
    """What the package knows of an estimator before it runs.

    Attributes
    ----------
    name : str
        The name in scenario files, on the command line and in the documents.
    label : str
        A human name, "linear Kalman filter".
    model : {"nonlinear", "linear"}
        The truth model (``[montecarlo] truth``) the estimator is exact for: by default
        ``mcstudy check`` expects it to be consistent against that truth.
    handles : tuple of str
        The source kinds (``"accel"``, ``"base"``, ``"gyro"``) it can consider or
        estimate (``[filter] consider`` / ``estimate``) with augmented states; a source
        of another kind is refused before any work. Empty: none.
    closed_loop : bool
        Whether it runs on closed-loop records (``[calibration] scheme``); refused
        before any work otherwise.
    covariance : {"shared", "per-seed"}
        Whether its covariance is one for all seeds (a linear filter's) or one per seed
        (an estimate linearized about each seed's own trajectory).
    seconds_per_seed_step : float
        One core's time per seed and program step, s (measured, with a safety factor):
        the time budget of a Monte Carlo run.
    lanes : bool
        Whether its batched kernel runs the seeds as the lanes of its inner loops, so
        that one call on more seeds costs less per seed: the local engine then gives it
        several chunks at once (:data:`mcstudy.studies.montecarlo.GROUP_CHUNKS`).
    runner : str
        The module of :mod:`mcstudy.estimation` that runs it, a
        :class:`mcstudy.estimation.registry.Runner`.
    """

    name: str
    label: str
    model: str
    handles: tuple
    closed_loop: bool
    covariance: str
    seconds_per_seed_step: float
    lanes: bool
    runner: str


#: The estimators, in the order of the documents' default ``estimators`` table.
#: Costs: measured 0.74 us linear and 5.3 us iterated per seed-step on one thread, x2.
REGISTRY = (
    Estimator("linear", "linear Kalman filter", "linear", ("accel", "base", "gyro"), True,
              "shared", 1.5e-6, False, "mcstudy.estimation.linear_estimator"),
    Estimator("iterated", "iterated Gauss-Newton smoother", "nonlinear", ("accel", "base"),
              True, "per-seed", 11e-6, True, "mcstudy.estimation.iterated_estimator"),
)


def derived_tables(registry=None):
    """The tables that derive from a registry (default :data:`REGISTRY`):
    ``ESTIMATORS`` (the names, in order) and ``BY_NAME`` (name -> declaration)."""
    registry = REGISTRY if registry is None else registry
    return {"ESTIMATORS": tuple(e.name for e in registry),
            "BY_NAME": {e.name: e for e in registry}}


_TABLES = derived_tables()
#: The names accepted by ``[montecarlo] estimators``, ``--estimator`` and the API.
ESTIMATORS = _TABLES["ESTIMATORS"]
#: name -> :class:`Estimator`
BY_NAME = _TABLES["BY_NAME"]


def estimator(name):
    """The :class:`Estimator` named ``name`` (KeyError when there is none)."""
    return BY_NAME[name]


def matching(names, truth):
    """Those of ``names`` exact for the truth model ``truth``, in order."""
    return tuple(n for n in names if n in BY_NAME and BY_NAME[n].model == truth)


def refusal(names, kinds, closed):
    """Why the estimators ``names`` cannot run: ``(name, index, why)`` for the first of
    them that cannot handle the source kind ``kinds[index]`` (a source considered or
    estimated), or cannot run the closed-loop scheme when ``closed``; None when all can.

    ``index`` is None for the closed-loop scheme."""
    for n in names:
        e = BY_NAME.get(n)
        if e is None:                    # (unknown names are refused where they are read)
            continue
        if closed and not e.closed_loop:
            return n, None, f"the {n} estimator runs the open-loop scheme only"
        for i, kind in enumerate(kinds):
            if kind not in e.handles:
                can = " and ".join(KIND_WORDS[k] for k in e.handles)
                alt = next((o.name for o in BY_NAME.values() if kind in o.handles), None)
                why = (f"the {n} estimator considers or estimates {can} sources only, not "
                       f"{KIND_WORDS[kind]} ones" if can else
                       f"the {n} estimator neither considers nor estimates sources")
                if alt:
                    why += (f"; run the {alt} estimator ([montecarlo] estimators = "
                            f"[\"{alt}\"])")
                return n, i, why
    return None
