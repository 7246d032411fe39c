"""How the estimators of :data:`mcstudy.config.estimators.REGISTRY` run: the
:class:`Runner` protocol their modules follow, the :class:`Batch` of seed-independent
setup a run hands them, and :func:`runner`, the one lookup from a name to its module.

The Monte Carlo engine (:func:`mcstudy.studies.montecarlo.run_chunk`) calls, for each
estimator run, ``prepare`` once per process (seed-independent setup, cached), then
``run`` on each batch of seeds, or ``run_augmented`` when the scenario's ``[filter]``
considers or estimates sources.
"""

import importlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from mcstudy.config import estimators as declared

#: the package whose modules run estimators (a declaration's ``runner`` lies inside it)
RUNNERS_PACKAGE = "mcstudy.estimation"


@dataclass(frozen=True)
class Batch:
    """What a run gives an estimator besides the measurements.

    Attributes
    ----------
    model : mcstudy.estimation.covariance.NormalizedModel
        The normalized error model of the scenario's program.
    inputs : mcstudy.sim.truth.TruthInputs
        The nonlinear model's inputs on the filter grid.
    steps : ndarray of int
        The filter steps of the statistics' time grid.
    prepared : object
        What the estimator's ``prepare(model, steps)`` returned.
    max_iterations : int
        ``[montecarlo] max_iterations``: the iteration limit of an iterative estimator.
    """

    model: object
    inputs: object
    steps: object
    prepared: object
    max_iterations: int


@runtime_checkable
class Runner(Protocol):
    """The functions of an estimator's module (the module is the runner)."""

    def prepare(self, model, steps):
        """Seed-independent setup (cached per process, shared by the worker threads), or
        None."""

    def run(self, batch, z, u):
        """The estimates of a batch of seeds: ``z`` (S, N, 2) normalized measurements,
        ``u`` (S, N + 1, 3) the closed loop's corrections or None (open loop). Returns
        :class:`mcstudy.estimation.estimators.Estimates` on ``batch.steps``; each
        seed's numbers must not depend on the seeds beside it."""

    def run_augmented(self, batch, aug, z):
        """As :meth:`run`, with the augmented filter ``aug``
        (:func:`mcstudy.estimation.augmented.prepare_augmented`) that considers or
        estimates the scenario's ``[filter]`` sources (open loop only)."""


def runner(name):
    """The :class:`Runner` (module) of the estimator named ``name``.

    Raises
    ------
    KeyError
        When no estimator has that name (names are checked where they are read).
    ValueError
        When its declaration names a module outside :data:`RUNNERS_PACKAGE`.
    """
    module = declared.estimator(name).runner
    if not module.startswith(RUNNERS_PACKAGE + "."):
        raise ValueError(f"estimator {name!r}: runner {module!r} is not a module of "
                         f"{RUNNERS_PACKAGE}")
    return importlib.import_module(module)
