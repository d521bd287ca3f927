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


@dataclass(frozen=True)
class Lattice:
    """The node-centred lattice of a box, without its particles: ``shape`` nodes per axis,
    ``spacing`` (m) between them, from ``origin`` to ``origin + lengths``. Particle ids run
    over the nodes with the last axis (depth) fastest."""

    lengths: np.ndarray
    shape: tuple[int, ...]
    spacing: np.ndarray
    origin: np.ndarray

    @property
    def dim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def axis(self, a: int) -> np.ndarray:
        """Node coordinates along axis a (the same floats for a whole box and any part)."""
        return self.origin[a] + self.spacing[a] * np.arange(self.shape[a])

    def nearest(self, positions: np.ndarray) -> np.ndarray:
        """Id of the node nearest to each position (per axis: the lattice is separable)."""
        pos = np.atleast_2d(np.asarray(positions, dtype=float))
        idx = [np.clip(np.rint((pos[:, a] - self.origin[a]) / self.spacing[a]), 0, self.shape[a] - 1)
               .astype(np.int64) for a in range(self.dim)]
        return np.ravel_multi_index(tuple(idx), self.shape)

    def points(self, ids: np.ndarray) -> np.ndarray:
        idx = np.unravel_index(np.asarray(ids, dtype=np.int64), self.shape)
        return np.stack([self.axis(a)[idx[a]] for a in range(self.dim)], axis=1)


def lattice(lengths, counts=None, spacing=None, origin=None) -> Lattice:
    """Validated lattice of a box: give either ``counts`` (particles per axis, >= 2) or
    ``spacing`` [m] (a scalar or per axis; each length must be a multiple of it)."""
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
    o = np.zeros(d) if origin is None else np.asarray(origin, dtype=np.float64).reshape(d)
    return Lattice(L, tuple(int(k) for k in n), L / (n - 1), o)


def box_part(lat: Lattice, ranges=None) -> Box:
    """The particles of the lattice nodes in the index ranges ``[(lo, hi), ...]`` per axis
    (default: all) as a :class:`Box` -- a whole box, or one MPI rank's window of it. A part
    has the same coordinates, volumes and face tags as those particles in the whole box;
    ``shape`` is the part's, ``lengths`` and ``origin`` the whole box's."""
    d = lat.dim
    n = lat.shape
    ranges = [(0, k) for k in n] if ranges is None else [(int(lo), int(hi)) for lo, hi in ranges]
    h = lat.spacing
    sub = [np.arange(lo, hi) for lo, hi in ranges]
    idx = np.stack([g.ravel() for g in np.meshgrid(*sub, indexing="ij")], axis=1)
    pts = np.stack([lat.axis(a)[idx[:, a]] for a in range(d)], axis=1)
    face_mask = np.zeros(len(pts), dtype=np.int32)
    vol = np.ones(len(pts))
    for a in range(d):
        lo, hi = idx[:, a] == 0, idx[:, a] == n[a] - 1
        face_mask |= np.where(lo, 1 << (2 * a), 0) | np.where(hi, 1 << (2 * a + 1), 0)
        vol *= np.where(lo | hi, 0.5 * h[a], h[a])
    return Box(np.ascontiguousarray(pts), vol, h.copy(), tuple(hi - lo for lo, hi in ranges),
               lat.lengths, lat.origin, face_mask, face_names(d))


def box(lengths, counts=None, spacing=None, origin=None, jitter: float = 0.0,
        jitter_faces: bool = True, seed: int = 0) -> Box:
    """Node-centred lattice filling a box.

    lengths: (d,) edge lengths [m] (d = 1, 2, 3; axes as in :data:`AXES`). Give either
    ``counts`` (particles per axis, >= 2) or ``spacing`` [m] (a scalar or per axis; each length
    must be a multiple of it). ``jitter`` moves each coordinate by a uniform random amount in
    ±jitter·dx (reproducible with ``seed``), never off its face: a face particle moves only
    along the face, and only if ``jitter_faces``.
    """
    if not 0 <= jitter < 0.5:
        raise ValueError(f"jitter: must be in [0, 0.5) particle spacings, got {jitter!r}")
    lat = lattice(lengths, counts, spacing, origin)
    b = box_part(lat)
    if jitter > 0:
        d, h, face_mask = lat.dim, lat.spacing, b.face_mask
        rng = np.random.default_rng(seed)
        shift = rng.uniform(-jitter, jitter, size=b.points.shape) * h
        on_axis_face = np.stack([(face_mask >> (2 * a)) & 3 != 0 for a in range(d)], axis=1)
        movable = ~on_axis_face
        if not jitter_faces:
            movable &= (face_mask == 0)[:, None]
        b.points = np.ascontiguousarray(b.points + np.where(movable, shift, 0.0))
    return b


class DepthMap:
    """Graded resolution along z as a mapped lattice (``[[layers]]`` with their own spacing).

    The particles stay on the uniform lattice of the computation, z index k at xi = k dxi, and
    plane k lies at the physical depth ``planes[k]``; between two planes the map z(xi) is
    linear, of slope s = (planes[k + 1] - planes[k]) / dxi, the *stretch* of that segment. In
    xi the heat equation keeps its form with

        k' = (s k_lateral, s k_lateral, k_z / s),   rho cp' = s rho cp,

    (a flux per unit lateral area is the same in both), so the lattice's conduction operator is
    used as it is: each half of a cell takes the stretch of its own segment (the halves of the
    path means, cpp/conduction.hpp), the heat Q_ij it returns is the physical heat, and the
    energy equation divides it by the physical volume V = A (s_front + s_back) dxi / 2.
    That is the node-centred finite volume of a graded grid in 1-D; docs/numerics.md."""

    def __init__(self, planes, dxi: float):
        self.planes = np.asarray(planes, dtype=np.float64)
        self.dxi = float(dxi)
        if self.planes.size < 2 or not (np.diff(self.planes) > 0).all():
            raise ValueError("DepthMap: the planes must increase, at least two")
        #: the stretch of each segment between planes k and k + 1
        self.stretch = np.diff(self.planes) / self.dxi

    @property
    def count(self) -> int:
        return int(self.planes.size)

    def halves(self, zidx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s of the front half, s of the back half) of the cells of planes ``zidx`` (a face
        cell's missing half takes the other's)."""
        z = np.asarray(zidx, dtype=np.int64)
        s = self.stretch
        front = s[np.clip(z - 1, 0, s.size - 1)]
        back = s[np.clip(z, 0, s.size - 1)]
        return front, back

    def depth(self, zidx) -> np.ndarray:
        """The physical depth of planes ``zidx`` below the front, m."""
        return self.planes[np.asarray(zidx, dtype=np.int64)]

    def index_of(self, z) -> np.ndarray:
        """The (fractional) plane index of physical depths z (linear between planes; outside
        the body: extrapolated with the end segments' stretch)."""
        z = np.asarray(z, dtype=np.float64)
        k = np.arange(self.planes.size, dtype=np.float64)
        u = np.interp(z, self.planes, k)
        lo, hi = self.planes[0], self.planes[-1]
        u = np.where(z < lo, (z - lo) / (self.stretch[0] * self.dxi), u)
        return np.where(z > hi, k[-1] + (z - hi) / (self.stretch[-1] * self.dxi), u)
