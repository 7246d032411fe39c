"""The ``linear`` estimator: the linear Kalman filter of the paper's model, one
covariance for all seeds (a :class:`mcstudy.estimation.registry.Runner`)."""

from mcstudy.estimation.estimators import prepare_linear, run_linear
from mcstudy.estimation.loopfilter import run_linear_closed


def prepare(model, steps):
    """The filter's gains and covariances (:func:`prepare_linear`)."""
    return prepare_linear(model, steps)


def run(batch, z, u):
    """:func:`run_linear`; on closed-loop records the seeds batched in one loop
    (:func:`mcstudy.estimation.loopfilter.run_linear_closed`, the same bits)."""
    if u is not None:
        return run_linear_closed(batch.prepared, z, u)
    return run_linear(batch.prepared, z, u=u)


def run_augmented(batch, aug, z):
    """:func:`mcstudy.estimation.augmented.run_augmented_linear`."""
    from mcstudy.estimation.augmented import run_augmented_linear
    return run_augmented_linear(aug, z)
