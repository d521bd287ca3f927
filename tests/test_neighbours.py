"""Cell-linked-list neighbour search vs brute force."""

import numpy as np
import pytest

import msph
from msph.numerics.neighbours import neighbours


def brute_force(x, radius):
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    return [np.flatnonzero(row < radius * radius) for row in d2]


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("cloud", ["uniform", "clustered", "lattice"])
def test_cell_list_equals_brute_force(dim, cloud, rng):
    n = {1: 300, 2: 800, 3: 1500}[dim]
    if cloud == "uniform":
        x = rng.uniform(-1.0, 2.0, size=(n, dim))
    elif cloud == "clustered":
        x = np.concatenate([rng.normal(0, 0.05, size=(n // 2, dim)),
                            rng.uniform(0, 3, size=(n - n // 2, dim))])
    else:  # exact ties at the radius are excluded (strict inequality) in both
        m = round(n ** (1 / dim))
        x = np.stack(np.meshgrid(*([np.arange(m) * 0.1] * dim), indexing="ij"), -1).reshape(-1, dim)
    for radius in (0.07, 0.2, 0.31):
        offsets, idx = neighbours(x, radius)
        ref = brute_force(x, radius)
        assert len(offsets) == len(x) + 1
        for i in range(len(x)):
            np.testing.assert_array_equal(idx[offsets[i]:offsets[i + 1]], ref[i])


def test_independent_of_thread_count(rng):
    x = rng.uniform(size=(5000, 3))
    try:
        msph.set_num_threads(1)
        a = neighbours(x, 0.08)
        msph.set_num_threads(2)
        b = neighbours(x, 0.08)
    finally:
        msph.set_num_threads(2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("bad, match", [
    ([[0.0, np.nan], [1.0, 1.0]], "non-finite"),
    ([[0.0, np.inf]], "non-finite"),
    (np.zeros((3, 4)), "shape"),
    ("abc", "not an array of numbers"),
])
def test_bad_points(bad, match):
    with pytest.raises(ValueError, match=match):
        neighbours(bad, 1.0)


@pytest.mark.parametrize("radius", [0.0, -1.0, np.nan])
def test_bad_radius(radius):
    with pytest.raises(ValueError, match="radius"):
        neighbours(np.zeros((4, 2)), radius)
