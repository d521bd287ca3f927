"""Particle generation: node-centred boxes in 1-, 2- and 3-D, with face tags.

Axes: the beam (depth) direction is always the last axis. A 1-D body is a column along z,
a 2-D body lies in the (x, z) plane, a 3-D body in (x, y, z). Faces are named ``x-``, ``x+``,
``y-``, ``y+``, ``z-``, ``z+`` (``z-`` is the irradiated front face, ``z+`` the back face).

Particles sit on a node-centred lattice: n_a nodes per axis from the origin to origin + L_a,
so particles lie on every face, edge and corner. Each particle's volume is the trapezoidal
(tensor-product) weight: dx^d inside, halved once per face it lies on, so the volumes add up
to the box volume exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .operators import Constraints

AXES: dict[int, tuple[str, ...]] = {1: ("z",), 2: ("x", "z"), 3: ("x", "y", "z")}


def face_names(dim: int) -> list[str]:
    """Face names of a dim-D box, in bit order of :attr:`Box.face_mask`."""
    return [f"{a}{s}" for a in AXES[dim] for s in "-+"]


@dataclass
class Box:
    """A box of particles. ``face_mask`` bit 2a (2a + 1) marks the min (max) face of axis a."""

    points: np.ndarray
    volumes: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, ...]
    lengths: np.ndarray
    origin: np.ndarray
    face_mask: np.ndarray
    faces: list[str] = field(default_factory=list)

    @property
    def dim(self) -> int:
        return self.points.shape[1]

    @property
    def size(self) -> int:
        return self.points.shape[0]

    def face_bit(self, name: str) -> int:
        try:
            return 1 << self.faces.index(name)
        except ValueError:
            raise ValueError(f"unknown face {name!r}: the faces are {', '.join(self.faces)}") from None

    def on_face(self, name: str) -> np.ndarray:
        """Boolean mask of the particles on face ``name``."""
        return (self.face_mask & self.face_bit(name)) != 0

    @property
    def boundary(self) -> np.ndarray:
        """Boolean mask of the particles on any face."""
        return self.face_mask != 0

    def outward_normal(self, name: str) -> np.ndarray:
        k = self.faces.index(name)
        n = np.zeros(self.dim)
        n[k // 2] = 1.0 if k % 2 else -1.0
        return n

    def constraints(self, faces=None) -> Constraints:
        """Constraints whose directions are the outward normals of the listed faces (default
        all) at every particle on them: one direction per face (edges 2, corners 3)."""
        names = self.faces if faces is None else list(faces)
        bits = sum(self.face_bit(f) for f in names)
        ids = np.flatnonzero(self.face_mask & bits)
        d = self.dim
        counts = np.zeros(ids.size, dtype=np.int8)
        dirs = np.zeros((ids.size, d, d))
        for name in self.faces:  # axis order, min face before max face
            if name not in names:
                continue
            on = (self.face_mask[ids] & self.face_bit(name)) != 0
            dirs[on, counts[on]] = self.outward_normal(name)
            counts[on] += 1
        return Constraints(ids.astype(np.int32), counts, dirs)


def box(lengths, counts=None, spacing=None, origin=None, jitter: float = 0.0,
        jitter_faces: bool = True, seed: int = 0) -> Box:
    """Node-centred lattice filling a box.

    lengths: (d,) edge lengths [m] (d = 1, 2, 3; axes as in :data:`AXES`). Give either
    ``counts`` (particles per axis, >= 2) or ``spacing`` [m] (a scalar or per axis; each length
    must be a multiple of it). ``jitter`` moves each coordinate by a uniform random amount in
    ±jitter·dx (reproducible with ``seed``), never off its face: a face particle moves only
    along the face, and only if ``jitter_faces``.
    """
    L = np.atleast_1d(np.asarray(lengths, dtype=np.float64))
    d = L.size
    if d not in (1, 2, 3):
        raise ValueError(f"lengths: a box has 1, 2 or 3 axes, got {d}")
    if not (np.isfinite(L).all() and (L > 0).all()):
        raise ValueError(f"lengths: must be positive and finite, got {L.tolist()}")
    if (counts is None) == (spacing is None):
        raise ValueError("box: give exactly one of counts or spacing")
    if counts is not None:
        n = np.broadcast_to(np.asarray(counts), (d,)).astype(np.int64)
        if (n < 2).any():
            raise ValueError(f"counts: need at least 2 particles per axis, got {n.tolist()}")
    else:
        dx = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (d,))
        if not (np.isfinite(dx).all() and (dx > 0).all()):
            raise ValueError(f"spacing: must be positive and finite, got {dx.tolist()}")
        ratio = L / dx
        n = np.rint(ratio).astype(np.int64) + 1
        if (np.abs(ratio - np.rint(ratio)) > 1e-6 * np.maximum(ratio, 1)).any() or (n < 2).any():
            raise ValueError(
                f"spacing: each length must be a whole multiple (>= 1) of the spacing; "
                f"lengths {L.tolist()} / spacing {dx.tolist()} = {ratio.tolist()}")
    if not 0 <= jitter < 0.5:
        raise ValueError(f"jitter: must be in [0, 0.5) particle spacings, got {jitter!r}")
    o = np.zeros(d) if origin is None else np.asarray(origin, dtype=np.float64).reshape(d)
    h = L / (n - 1)
    axes = [o[a] + h[a] * np.arange(n[a]) for a in range(d)]
    # Particle order: the last axis (depth) fastest, so a column along z is contiguous.
    grids = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([g.ravel() for g in grids], axis=1)
    idx = np.stack([g.ravel() for g in np.meshgrid(*[np.arange(k) for k in n], indexing="ij")], axis=1)
    face_mask = np.zeros(len(pts), dtype=np.int32)
    vol = np.ones(len(pts))
    for a in range(d):
        lo, hi = idx[:, a] == 0, idx[:, a] == n[a] - 1
        face_mask |= np.where(lo, 1 << (2 * a), 0) | np.where(hi, 1 << (2 * a + 1), 0)
        vol *= np.where(lo | hi, 0.5 * h[a], h[a])
    if jitter > 0:
        rng = np.random.default_rng(seed)
        shift = rng.uniform(-jitter, jitter, size=pts.shape) * h
        on_axis_face = np.stack([(face_mask >> (2 * a)) & 3 != 0 for a in range(d)], axis=1)
        movable = ~on_axis_face
        if not jitter_faces:
            movable &= (face_mask == 0)[:, None]
        pts = pts + np.where(movable, shift, 0.0)
    return Box(np.ascontiguousarray(pts), vol, h, tuple(int(k) for k in n), L, o, face_mask,
               face_names(d))
