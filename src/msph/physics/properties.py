"""Temperature-dependent property functions: constants and piecewise-linear tables.

A property is a constant or a table of (T [K], value) rows with T strictly increasing,
interpolated linearly and held constant beyond its ends (the clamp is reported once per
property by :meth:`Property.out_of_range`). :meth:`Property.integral` gives
``∫_{T_ref}^{T} P dT'`` exactly for the piecewise-linear function (used for h = h_ref + ∫cp).
"""

from __future__ import annotations

import numpy as np

from .. import _core


class Property:
    """P(T): a constant or a piecewise-linear table."""

    def __init__(self, value, name: str = "property"):
        self.name = name
        if np.ndim(value) == 0:
            self.T = None
            self.v = float(value)
            return
        a = np.asarray(value, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
            raise ValueError(f"{name}: a table needs at least two [T, value] rows")
        if np.any(np.diff(a[:, 0]) <= 0):
            raise ValueError(f"{name}: table temperatures must be strictly increasing")
        self.T = a[:, 0].copy()
        self.v = a[:, 1].copy()
        # cumulative integral at the nodes (trapezoids are exact for a linear segment)
        self._cum = np.concatenate([[0.0], np.cumsum(0.5 * (self.v[1:] + self.v[:-1]) * np.diff(self.T))])

    def core_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(nodes, values, cumulative integral at the nodes) as the C++ core's stage loops read
        a property (cpp/physics_terms.hpp ``Table``): a constant is one value."""
        if self.T is None:
            return np.zeros(1), np.array([self.v]), np.zeros(1)
        return self.T, self.v, self._cum

    @property
    def is_constant(self) -> bool:
        return self.T is None

    @property
    def range(self) -> tuple[float, float]:
        return (-np.inf, np.inf) if self.T is None else (float(self.T[0]), float(self.T[-1]))

    def __call__(self, T):
        if self.T is None:
            return np.full(np.shape(T), self.v)
        x = np.asarray(T, dtype=np.float64)
        return _core.table_values(self.T, self.v, np.ascontiguousarray(x.ravel())).reshape(x.shape)

    def _primitive(self, T):
        """∫_{T_0}^{T} P, T_0 the first node (the C++ core's table_primitive: cum_k + v_k dt
        + s_k dt^2/2 inside, linear beyond the ends)."""
        x = np.asarray(T, dtype=np.float64)
        if self.T is None:
            return self.v * x
        flat = np.ascontiguousarray(x.ravel())
        return _core.table_primitive(self.T, self.v, self._cum, flat).reshape(x.shape)

    def integral(self, T, T_ref: float):
        """∫_{T_ref}^{T} P(T') dT' (with the constant extension beyond the table)."""
        return self._primitive(T) - self._primitive(np.float64(T_ref))
