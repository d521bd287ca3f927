"""Fixed-radius neighbour search (cell-linked list, O(N), OpenMP; ``cpp/neighbours.cpp``)."""

from __future__ import annotations

import numpy as np

from .. import _core
from ._checks import as_points


def neighbours(points, radius: float):
    """All pairs closer than ``radius`` (strictly), each particle its own neighbour.

    Returns ``(offsets, indices)`` in CSR form: the neighbours of particle i are
    ``indices[offsets[i]:offsets[i+1]]``, sorted by id.
    """
    x = as_points(points)
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be positive and finite, got {radius!r}")
    return _core.neighbours(x, float(radius))
