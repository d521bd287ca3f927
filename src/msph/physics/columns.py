"""Particle columns along the beam (z), for the gas flux (eqs. 2-3) and the laser (§4).

A column is the set of particles with the same lateral lattice position (for a non-lattice
cloud, the same bin of one spacing in x-y), ordered by z; its first live particle is its
front. The loops along columns are the C++ core's, one pass over all columns (no loop in
Python), each column summed on its own: the same bits whatever columns a rank holds.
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
        self._members = {}  # column -> (its live particles front first, their z): column_members

    def column_members(self, column: int) -> tuple[np.ndarray, np.ndarray]:
        """The live particles of column ``column``, front first, and their z (kept until the
        next :meth:`set_alive`: a history row asks for the centre column's twice)."""
        got = self._members.get(column)
        if got is None:
            o = self._o[self.column_of[self._o] == column]
            got = self._members[column] = (o, self.z[o])
        return got

    def gas_flux(self, rho_dot: np.ndarray, V: np.ndarray, A: np.ndarray, h_g: np.ndarray,
                 central: bool = True):
        """The pyrolysis gas in flux form (C++ ``gas_flux``): (energy exchanged per particle, W;
        mass flux through each particle's front-side face, kg m^-2 s^-1; enthalpy leaving the
        front of each column, W, in the order of :attr:`front`). The gas made in a particle,
        -drho/dt V, flows to the front; through each face it carries the mean h_g of the two
        particles beside it (``central``, second order) or that of the deeper one (upwind,
        first order), through the surface the front's h_g."""
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return _core.gas_flux(self._o, self._last, f64(rho_dot), f64(V), f64(A), f64(h_g), self.front.size,
                              bool(central))

    def beer_lambert(self, mu: np.ndarray, V: np.ndarray, A: np.ndarray, I_front: np.ndarray):
        """Volume absorption (C++ ``beer_lambert``): (q, W/m^3, per particle; the intensity
        left at the back of each column). Each particle's cell, a slab of thickness V/A,
        absorbs A I (1 - exp(-mu V/A)) of the intensity I reaching it; ``I_front``: the
        absorbed intensity entering each column at its front (order of :attr:`front`)."""
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return _core.beer_lambert(self._o, self._last, f64(mu), f64(V), f64(A), f64(I_front))

    def crossing_depth(self, values: np.ndarray, column: int, level: float,
                       z_front: float, empty_depth: float) -> float:
        """Depth below z_front where ``values`` -- of the live particles of column ``column``,
        front first (:meth:`column_members`) -- first reaches ``level`` going from the front
        into the body (linear interpolation); the depth of its front if the front value
        already reaches it, the column's depth if none does, ``empty_depth`` if the column has
        been ablated away."""
        o, z = self.column_members(column)
        if o.size == 0:
            return float(empty_depth)
        v = np.asarray(values)
        k = np.flatnonzero(v >= level)
        if k.size == 0:
            return float(z[-1] - z_front)
        k = int(k[0])
        if k == 0:
            return float(z[0] - z_front)
        t = (level - v[k - 1]) / (v[k] - v[k - 1])
        return float(z[k - 1] + t * (z[k] - z[k - 1]) - z_front)
