"""Laser irradiation (PHYSICS.md §4): beam along +z, incident intensity I0(x, y, t) = P(t) S(x, y).

Spatial profiles (r = lateral distance from the beam centre):
  gaussian  S = I_peak exp(-2 r^2 / w^2)    (w: 1/e^2 radius; I_peak = 2 P / (pi w^2) in 3-D)
  top_hat   S = I_peak for r <= R           (I_peak = P / (pi R^2) in 3-D)
  uniform   S = I_peak
Temporal profiles: continuous between ``on`` and ``off``; pulsed (repetition rate, pulse
length, between on and off); a table of [t, factor] rows.

Absorption along each particle column (the first live particle is the column's front):
  surface  the absorbed intensity a I0 enters through the flux condition of the front particle
           (on its beam-facing constraint, times the cosine of its normal with the beam);
  volume   Beer-Lambert from the front: I(z) = a I0 exp(-∫_{z_s}^{z} mu dz'), q_laser = mu I.
The absorptance a (and mu) mix virgin and char values like every property (§3.2). All column
work is vectorised over columns.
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


def beer_lambert(columns, mu: np.ndarray, absorbed_front: np.ndarray) -> np.ndarray:
    """q_laser = mu I(z), I(z) = I_a exp(-∫_{z_s}^{z} mu dz') per column (§4, volume mode).

    ``absorbed_front``: a I0 of each particle's column (the intensity that enters), W/m^2."""
    tau = columns.integral_from_front(mu)
    return mu * absorbed_front * np.exp(-tau)


def mixed(material, rho, T, which: str) -> np.ndarray:
    """Absorptance (``which='absorptance'``) or extinction coefficient mixed by x_v."""
    pv = getattr(material.virgin, which)
    pc = getattr(material.char, which)
    return material.mix(pv(T), pc(T), material.virgin_fraction(rho))
