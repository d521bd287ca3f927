"""Laser irradiation (PHYSICS.md §4): beam along +z (or tilted, below), incident intensity
I0(x, y, t) = P(t) S(x, y) per unit area of the front face.

Spatial profiles (r = lateral distance from the beam centre):
  gaussian  S = I_peak exp(-2 r^2 / w^2)    (w: 1/e^2 radius; I_peak = 2 P / (pi w^2) in 3-D)
  top_hat   S = I_peak for r <= R           (I_peak = P / (pi R^2) in 3-D)
  uniform   S = I_peak
Temporal profiles: continuous between ``on`` and ``off``; pulsed (repetition rate, pulse
length, between on and off); a table of [t, factor] rows.

Moving beams: the centre c(t) moves at a constant ``velocity`` from ``centre`` at ``on``
(c = c0 + v (t - on) for t >= on), or follows a ``path`` table [t, x(, y)] interpolated
linearly (held at its end points outside it). The profile is evaluated at c(t) every step.

Oblique incidence: the beam axis makes the angle theta (``incidence``) with the face normal,
tilted towards the lateral unit vector e (``azimuth`` phi, from +x towards +y). A point of the
face at lateral offset d from the footprint centre lies at the distance
    r_perp^2 = |d|^2 - (d.e)^2 sin^2 theta
from the beam axis (the footprint is the profile stretched by 1/cos theta along e), and the
intensity per unit face area is cos theta times the beam's intensity there:
    I0 = P(t) cos(theta) S(r_perp),
so the face receives the whole beam, ∫ I0 dA = P (the Gaussian sampled on the lattice sums
to P to round-off when the footprint lies well inside the face). The footprint is taken on
the front face's plane and projected along z onto the column fronts, as at normal incidence:
in a crater, the beam is not traced to the crater floor and the walls cast no shadow.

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


def beam_centre(spec, t: float, default) -> np.ndarray:
    """The beam centre (lateral coordinates, m) at time t: ``spec.centre`` (else ``default``,
    the front face's centre), moved by ``spec.velocity`` from ``spec.on``, or the
    ``spec.path`` table interpolated linearly."""
    if spec.path is not None:
        p = np.asarray(spec.path, dtype=float)
        return np.array([np.interp(t, p[:, 0], p[:, 1 + a]) for a in range(p.shape[1] - 1)])
    c = np.asarray(spec.centre if spec.centre is not None else default, dtype=float)
    if spec.velocity is not None and t > spec.on:
        c = c + np.asarray(spec.velocity, dtype=float) * (t - spec.on)
    return c


class Laser:
    def __init__(self, spec, box):
        self.spec = spec
        self.dim = box.dim
        self._face_centre = box.origin[:-1] + 0.5 * box.lengths[:-1]
        self.moving = spec.velocity is not None or spec.path is not None
        self.profile = spec.profile
        self.radius = spec.radius
        if spec.peak_intensity is not None:
            self.peak = float(spec.peak_intensity)
        elif spec.profile == "gaussian":
            self.peak = 2.0 * spec.power / (np.pi * spec.radius**2)
        else:
            self.peak = spec.power / (np.pi * spec.radius**2)
        theta = np.deg2rad(spec.incidence)
        self.cos_incidence = float(np.cos(theta)) if spec.incidence else 1.0
        self._sin2 = float(np.sin(theta) ** 2) if spec.incidence else 0.0
        phi = np.deg2rad(spec.azimuth)
        self._tilt_dir = np.array([np.cos(phi), np.sin(phi)])[: max(self.dim - 1, 0)]
        self.mode = spec.absorption
        self._table = Property(spec.table, "laser.table") if spec.temporal == "table" else None
        self._at = None  # (ids, spatial profile there): see intensity_at

    def centre_at(self, t: float) -> np.ndarray:
        """Beam centre on the front face at time t (lateral coordinates, m)."""
        return beam_centre(self.spec, t, self._face_centre)

    @property
    def centre(self) -> np.ndarray:
        """Where the beam is when it switches on (the history's centre column is there)."""
        return self.centre_at(self.spec.on)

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

    def spatial(self, points: np.ndarray, t: float | None = None) -> np.ndarray:
        """cos(theta) S(r_perp) at the lateral position of each point, W/m^2 of face (the beam
        centre at time t; a fixed beam's at any t)."""
        if self.dim == 1 or self.profile == "uniform":
            return np.full(points.shape[0], self.cos_incidence * self.peak)
        d = points[:, :-1] - self.centre_at(self.spec.on if t is None else t)
        r2 = (d**2).sum(axis=1)
        if self._sin2:
            r2 = r2 - (d @ self._tilt_dir) ** 2 * self._sin2
        if self.profile == "gaussian":
            S = self.peak * np.exp(-2.0 * r2 / self.radius**2)
        else:
            S = np.where(r2 <= self.radius**2, self.peak, 0.0)
        return self.cos_incidence * S if self._sin2 else S

    def intensity(self, points: np.ndarray, t: float) -> np.ndarray:
        """I0(x, y, t), W/m^2 of face."""
        f = self.temporal(t)
        return np.zeros(points.shape[0]) if f == 0.0 else f * self.spatial(points, t)

    def intensity_at(self, ids: np.ndarray, points: np.ndarray, t: float) -> np.ndarray:
        """:meth:`intensity` at points[ids] (the column fronts). A fixed beam's spatial profile is
        kept while the very ids array stays the same: a front moves only in depth, so its
        lateral position, hence S, changes only when the solver's front list is rebuilt
        (ablation). A moving beam's is evaluated at every call."""
        f = self.temporal(t)
        if f == 0.0:
            return np.zeros(ids.size)
        if self.moving:
            return f * self.spatial(points[ids], t)
        if self._at is None or self._at[0] is not ids:
            self._at = (ids, self.spatial(points[ids]))
        return f * self._at[1]


def mixed(material, rho, T, which: str) -> np.ndarray:
    """Absorptance (``which='absorptance'``) or extinction coefficient mixed by x_v."""
    pv = getattr(material.virgin, which)
    pc = getattr(material.char, which)
    return material.mix(pv(T), pc(T), material.virgin_fraction(rho))
