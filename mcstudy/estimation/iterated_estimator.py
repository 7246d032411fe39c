"""The ``iterated`` estimator: the Gauss-Newton MAP smoother of the nonlinear model,
one covariance per seed (a :class:`mcstudy.estimation.registry.Runner`)."""

from mcstudy.estimation.estimators import run_iterated


def prepare(model, steps):
    """Nothing (None): the smoother linearizes about each seed's own trajectory."""


def run(batch, z, u):
    """:func:`run_iterated` (``u``: the closed loop's corrections, or None)."""
    m = batch.model
    return run_iterated(batch.inputs, m.prior_sd, m.r, z, batch.steps,
                        max_iter=batch.max_iterations, u=u)


def run_augmented(batch, aug, z):
    """:func:`mcstudy.estimation.augmented.run_augmented_iterated`."""
    from mcstudy.estimation.augmented import run_augmented_iterated
    return run_augmented_iterated(aug, batch.inputs, z, batch.max_iterations)
