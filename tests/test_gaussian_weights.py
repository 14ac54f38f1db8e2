"""The tiled Gaussian weights (contactdamage.gaussian_weights) against a dense brute force.

No dolfinx: random points in two bodies, every pair's distance computed at once. The stored
matrix and the on-the-fly product must give the brute force's average to round-off (sums
of a few hundred terms of size <= 1 in another order: 1e-15; asserted 1e-13), with exactly
its number of weights.
"""

from __future__ import annotations

import numpy as np
import pytest

from contactdamage.gaussian_weights import GaussianWeights


def _dense_average(rows, row_bodies, columns, column_bodies, volumes, s, cutoff):
    """Normalised averaging matrix from all pairs, and its number of non-zeros."""
    d2 = ((rows[:, None, :] - columns[None, :, :]) ** 2).sum(axis=2)
    inside = (d2 <= (cutoff * s) ** 2) & (row_bodies[:, None] == column_bodies[None, :])
    w = np.where(inside, np.exp(-0.5 * d2 / s**2), 0.0) * volumes[None, :]
    return w / w.sum(axis=1, keepdims=True), int(inside.sum())


@pytest.mark.parametrize("gdim, count, s, cutoff, split", [
    (2, 3000, 0.2, 3.0, 3),   # the radius spans much of the domain: bins of s
    (2, 3000, 0.1, 3.0, 2),
    (2, 3000, 0.02, 3.0, 1),  # about 30 weights a row
    (2, 400, 0.002, 3.0, 1),  # each point its only neighbour
    (3, 1500, 0.1, 4.0, 1),
])
def test_weights_equal_the_brute_force(gdim, count, s, cutoff, split):
    rng = np.random.default_rng(7)
    columns = rng.random((count, gdim)) * np.array([2.0] + [1.0] * (gdim - 1))
    bodies = rng.integers(1, 3, count).astype(float)
    volumes = rng.uniform(0.5, 1.5, count)
    rows, row_bodies = columns[::3], bodies[::3]
    expected, nonzeros = _dense_average(rows, row_bodies, columns, bodies, volumes, s, cutoff)

    weights = GaussianWeights(rows, row_bodies, columns, bodies, volumes, s, cutoff)
    assert weights.split == split
    assert weights.num_weights == nonzeros
    values = rng.standard_normal(count)
    assert not weights.stored
    assert np.abs(weights.apply(values) - expected @ values).max() < 1e-13  # on the fly
    weights.store()
    assert np.abs(weights.apply(values) - expected @ values).max() < 1e-13  # stored
    matrix = weights.matrix()
    assert matrix.nnz == nonzeros
    assert np.abs(matrix @ values - expected @ values).max() < 1e-13
    assert weights.matrix_bytes() == matrix.data.nbytes + matrix.indices.nbytes \
        + matrix.indptr.nbytes


def test_flat_points_and_foreign_bodies():
    """Points of a 2D mesh in 3D coordinates (z = 0) bin as 2D; a row point of a body no
    column has gets no weight and averages to 0, not NaN."""
    rng = np.random.default_rng(3)
    columns = np.column_stack((rng.random((800, 2)), np.zeros(800)))
    bodies = np.zeros(800)
    volumes = np.ones(800)
    rows = columns[:50].copy()
    row_bodies = np.zeros(50)
    row_bodies[:5] = 9.0
    expected, _ = _dense_average(rows[5:], row_bodies[5:], columns, bodies, volumes, 0.05, 3.0)
    weights = GaussianWeights(rows, row_bodies, columns, bodies, volumes, 0.05, 3.0)
    values = rng.random(800)
    on_the_fly = weights.apply(values)
    weights.store()
    for result in (on_the_fly, weights.apply(values), weights.matrix() @ values):
        assert np.all(result[:5] == 0.0)
        assert np.abs(result[5:] - expected @ values).max() < 1e-13
    assert np.all(weights.counts[:5] == 0)
