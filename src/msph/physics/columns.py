"""Particle columns along the beam (z), for the gas-flux integral (3) and the laser (§4).

A column is the set of particles with the same lateral lattice position (for a non-lattice
cloud, the same bin of one spacing in x-y), ordered by z. Integrals along columns are
summed by the C++ core in one pass over all columns (no loop in Python).
"""

from __future__ import annotations

import numpy as np

from .. import _core


class Columns:
    def __init__(self, points: np.ndarray, lateral_spacing):
        n, d = points.shape
        self.z = points[:, -1].copy()
        if d == 1:
            col = np.zeros(n, dtype=np.int64)
        else:
            lat = points[:, :-1]
            dx = np.broadcast_to(np.asarray(lateral_spacing, dtype=float), (d - 1,))
            bins = np.rint((lat - lat.min(axis=0)) / dx).astype(np.int64)
            _, col = np.unique(bins, axis=0, return_inverse=True)
            col = col.ravel()
        self.column_of = col
        self.count = int(col.max()) + 1 if n else 0
        self.order = np.lexsort((self.z, col))  # by column, then z ascending (front first)
        self.set_alive(np.ones(n, dtype=bool))

    def set_alive(self, alive: np.ndarray) -> None:
        """Restrict the columns to the live particles (after ablation)."""
        o = self.order[alive[self.order]]
        self._o = o
        c = self.column_of[o]
        first = np.r_[True, c[1:] != c[:-1]] if o.size else np.zeros(0, dtype=bool)
        last = np.r_[c[1:] != c[:-1], True] if o.size else np.zeros(0, dtype=bool)
        self.front = o[first]  # first live particle of each non-empty column
        self.empty_columns = self.count - self.front.size
        self.back = o[last]
        self._last = last.astype(np.uint8)  # o[k] ends its column

    def integral_to_back(self, f: np.ndarray) -> np.ndarray:
        """F_i = integral of f from z_i to the column's back end (trapezoidal rule), summed
        from the back end of each column separately (C++ ``column_integral_to_back``: the same
        bits whatever columns a rank holds)."""
        return _core.column_integral_to_back(self._o, self._last, self.z,
                                             np.ascontiguousarray(f, dtype=np.float64))

    def integral_from_front(self, f: np.ndarray) -> np.ndarray:
        """F_i = integral of f from the column's front (its first live particle) to z_i."""
        total = self.integral_to_back(f)
        return total[self.front_of_particle()] - total

    def front_of_particle(self) -> np.ndarray:
        """Id of the front particle of each live particle's column (-1 for dead particles)."""
        out = -np.ones(self.z.size, dtype=np.int64)
        o = self._o
        c = self.column_of[o]
        first = np.r_[True, c[1:] != c[:-1]]
        start_idx = np.maximum.accumulate(np.where(first, np.arange(o.size), 0))
        out[o] = o[start_idx]
        return out

    def crossing_depth(self, values: np.ndarray, column: int, level: float,
                       z_front: float, empty_depth: float) -> float:
        """Depth below z_front where ``values`` first reaches ``level`` going from the front
        of column ``column`` into the body (linear interpolation); the depth of its front if
        the front value already reaches it, the column's depth if none does, ``empty_depth``
        if the column has been ablated away."""
        o = self._o[self.column_of[self._o] == column]
        if o.size == 0:
            return float(empty_depth)
        v, z = values[o], self.z[o]
        k = np.flatnonzero(v >= level)
        if k.size == 0:
            return float(z[-1] - z_front)
        k = int(k[0])
        if k == 0:
            return float(z[0] - z_front)
        t = (level - v[k - 1]) / (v[k] - v[k - 1])
        return float(z[k - 1] + t * (z[k] - z[k - 1]) - z_front)
