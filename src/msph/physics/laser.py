"""Laser irradiation (PHYSICS.md §4): beam along +z, incident intensity I0(x, y, t) = P(t) S(x, y).

Spatial profiles (r = lateral distance from the beam centre):
  gaussian  S = I_peak exp(-2 r^2 / w^2)    (w: 1/e^2 radius; I_peak = 2 P / (pi w^2) in 3-D)
  top_hat   S = I_peak for r <= R           (I_peak = P / (pi R^2) in 3-D)
  uniform   S = I_peak
Temporal profiles: continuous between ``on`` and ``off``; pulsed (repetition rate, pulse
length, between on and off); a table of [t, factor] rows.

Absorption along each particle column (the first live particle is the column's front):
  surface  the absorbed power a I0 A of the column's front face (A: the column's cross
           section, whatever the front's depth) enters as heat through the front's slot
           (:mod:`msph.physics.boundary`);
  volume   Beer-Lambert from the front, I(z) = a I0 exp(-∫_{z_s}^{z} mu dz'), absorbed cell by
           cell (:meth:`Columns.beer_lambert`): every particle takes what the beam loses in
           its cell, so the power absorbed is exactly what enters minus what leaves the back.
The absorptance a (and mu) mix virgin and char values like every property (§3.2).
"""

from __future__ import annotations

import numpy as np

from .properties import Property


class Laser:
    def __init__(self, spec, box):
        self.spec = spec
        self.dim = box.dim
        lat_centre = box.origin[:-1] + 0.5 * box.lengths[:-1]
        self.centre = np.asarray(spec.centre, dtype=float) if spec.centre is not None else lat_centre
        self.profile = spec.profile
        self.radius = spec.radius
        if spec.peak_intensity is not None:
            self.peak = float(spec.peak_intensity)
        elif spec.profile == "gaussian":
            self.peak = 2.0 * spec.power / (np.pi * spec.radius**2)
        else:
            self.peak = spec.power / (np.pi * spec.radius**2)
        self.mode = spec.absorption
        self._table = Property(spec.table, "laser.table") if spec.temporal == "table" else None
        self._at = None  # (ids, spatial profile there): see intensity_at

    def temporal(self, t: float) -> float:
        s = self.spec
        if s.temporal == "table":
            return float(max(self._table(np.float64(t)), 0.0))
        off = np.inf if s.off is None else s.off
        if not (s.on <= t < off):
            return 0.0
        if s.temporal == "pulsed":
            period = 1.0 / s.repetition_rate
            return 1.0 if ((t - s.on) % period) < s.pulse_length else 0.0
        return 1.0

    def spatial(self, points: np.ndarray) -> np.ndarray:
        """S at the lateral position of each point, W/m^2."""
        if self.dim == 1 or self.profile == "uniform":
            return np.full(points.shape[0], self.peak)
        r2 = ((points[:, :-1] - self.centre) ** 2).sum(axis=1)
        if self.profile == "gaussian":
            return self.peak * np.exp(-2.0 * r2 / self.radius**2)
        return np.where(r2 <= self.radius**2, self.peak, 0.0)

    def intensity(self, points: np.ndarray, t: float) -> np.ndarray:
        """I0(x, y, t), W/m^2."""
        f = self.temporal(t)
        return np.zeros(points.shape[0]) if f == 0.0 else f * self.spatial(points)

    def intensity_at(self, ids: np.ndarray, points: np.ndarray, t: float) -> np.ndarray:
        """:meth:`intensity` at points[ids] (the column fronts), the spatial profile kept while
        the very ids array stays the same: a front moves only in depth, so its lateral
        position, hence S, changes only when the solver's front list is rebuilt (ablation)."""
        if self._at is None or self._at[0] is not ids:
            self._at = (ids, self.spatial(points[ids]))
        f = self.temporal(t)
        return np.zeros(ids.size) if f == 0.0 else f * self._at[1]


def mixed(material, rho, T, which: str) -> np.ndarray:
    """Absorptance (``which='absorptance'``) or extinction coefficient mixed by x_v."""
    pv = getattr(material.virgin, which)
    pc = getattr(material.char, which)
    return material.mix(pv(T), pc(T), material.virgin_fraction(rho))
