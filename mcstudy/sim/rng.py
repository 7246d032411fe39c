"""Random streams: one master seed, one independent child stream per seed index.

Each seed's generator is ``Generator(PCG64(SeedSequence(master_seed, spawn_key=(i,))))``,
so seed ``i`` can be replayed alone and results do not depend on how seeds are split
among workers or chunks (workers receive integer indices, never generators).
"""

import numpy as np

#: Version of the random streams: the generator, the seeding and the draw order. Saved
#: Monte Carlo chunks record it, so a chunk drawn from other streams is never reused.
STREAM = "pcg64-seedsequence-spawn_key-1"


def seed_generator(master_seed, index):
    """The generator of seed ``index`` under ``master_seed``."""
    return np.random.Generator(np.random.PCG64(
        np.random.SeedSequence(int(master_seed), spawn_key=(int(index),))))


def draw_seed(prior_sd, noise_sd, n_steps, master_seed, index):
    """True parameters and accelerometer noise of one seed.

    Draw order (fixed, part of the reproducibility contract): the 23 parameters, then
    the noise of both accelerometers at t_1..t_N, step by step.

    Parameters
    ----------
    prior_sd : array_like, shape (23,)
        Prior sigmas, SI.
    noise_sd : float
        Per-sample accelerometer noise sigma, m/s^2.
    n_steps : int
    master_seed, index : int

    Returns
    -------
    params : ndarray, shape (23,), SI
    noise : ndarray, shape (n_steps, 2), m/s^2
    """
    rng = seed_generator(master_seed, index)
    params = rng.standard_normal(len(prior_sd)) * np.asarray(prior_sd)
    noise = rng.standard_normal((n_steps, 2)) * noise_sd
    return params, noise


def draw_batch(prior_sd, noise_sd, n_steps, master_seed, indices):
    """:func:`draw_seed` for several seed indices, stacked on a leading seed axis."""
    pairs = [draw_seed(prior_sd, noise_sd, n_steps, master_seed, i) for i in indices]
    return np.array([p for p, _ in pairs]), np.array([n for _, n in pairs])
