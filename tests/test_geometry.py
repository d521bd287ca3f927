"""Box particle generation and face tags."""

import numpy as np
import pytest

from msph.numerics import geometry


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_volumes_add_up_and_faces(dim):
    L = np.array([0.01, 0.02, 0.005][:dim])
    b = geometry.box(L, spacing=L / np.array([5, 10, 4][:dim]))
    assert b.volumes.sum() == pytest.approx(np.prod(L), rel=1e-12)
    assert b.faces == geometry.face_names(dim)
    for k, name in enumerate(b.faces):
        axis, upper = k // 2, k % 2
        on = b.on_face(name)
        coord = b.points[:, axis]
        target = L[axis] if upper else 0.0
        np.testing.assert_array_equal(on, np.isclose(coord, target, atol=1e-15))
    # the last axis is depth: a column along z is contiguous
    assert np.all(np.diff(b.points[: b.shape[-1], -1]) > 0)


def test_jitter_keeps_particles_on_their_faces():
    b0 = geometry.box([1, 1, 1], counts=6)
    b = geometry.box([1, 1, 1], counts=6, jitter=0.2, seed=3)
    moved = np.abs(b.points - b0.points)
    assert moved.max() <= 0.2 * 0.2 + 1e-15 and moved.max() > 0.1 * 0.2
    for k, name in enumerate(b.faces):
        on = b.on_face(name)
        np.testing.assert_array_equal(b.points[on, k // 2], b0.points[on, k // 2])
    bi = geometry.box([1, 1, 1], counts=6, jitter=0.2, seed=3, jitter_faces=False)
    np.testing.assert_array_equal(bi.points[bi.boundary], b0.points[b0.boundary])


def test_constraints_one_normal_per_face():
    b = geometry.box([1, 1, 1], counts=4)
    c = b.constraints()
    assert set(c.ids) == set(np.flatnonzero(b.boundary))
    counts = dict(zip(c.ids, c.counts))
    assert counts[0] == 3  # corner (0, 0, 0): x-, y-, z-
    np.testing.assert_array_equal(c.directions[list(c.ids).index(0)], -np.eye(3))
    front = b.constraints(["z-"])
    assert np.all(front.counts == 1)
    np.testing.assert_array_equal(front.directions[:, 0], np.tile([0, 0, -1.0], (len(front.ids), 1)))


@pytest.mark.parametrize("kw, match", [
    (dict(lengths=[1, 1], spacing=0.3), "whole multiple"),
    (dict(lengths=[1, -1], counts=3), "positive"),
    (dict(lengths=[1, 1], counts=1), "at least 2"),
    (dict(lengths=[1, 1]), "exactly one"),
    (dict(lengths=[1, 1, 1, 1], counts=3), "1, 2 or 3"),
    (dict(lengths=[1], counts=3, jitter=0.7), "jitter"),
])
def test_bad_box(kw, match):
    with pytest.raises(ValueError, match=match):
        geometry.box(**kw)


def test_unknown_face():
    with pytest.raises(ValueError, match="unknown face 'top'"):
        geometry.box([1, 1], counts=3).on_face("top")
