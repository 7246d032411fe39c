"""Seed streams: one child per index, independent of batching."""

import numpy as np

from mcstudy.sim.rng import draw_batch, draw_seed, seed_generator


def test_children_are_reproducible_and_distinct():
    a = seed_generator(20091, 3).standard_normal(5)
    b = seed_generator(20091, 3).standard_normal(5)
    c = seed_generator(20091, 4).standard_normal(5)
    d = seed_generator(20092, 3).standard_normal(5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)
    # the documented recipe: SeedSequence(master, spawn_key=(index,))
    ref = np.random.Generator(np.random.PCG64(np.random.SeedSequence(20091, spawn_key=(3,))))
    np.testing.assert_array_equal(a, ref.standard_normal(5))


def test_batch_equals_seeds_alone():
    sd = np.linspace(1.0, 2.0, 23)
    params, noise = draw_batch(sd, 0.5, 7, 11, [5, 2, 9])
    for row, idx in enumerate([5, 2, 9]):
        p, n = draw_seed(sd, 0.5, 7, 11, idx)
        np.testing.assert_array_equal(params[row], p)
        np.testing.assert_array_equal(noise[row], n)
    assert params.shape == (3, 23) and noise.shape == (3, 7, 2)
