"""Ablation (PHYSICS.md §6): removal of surface particles and the surfaces they expose.

A surface particle (on the front face, or exposed by earlier removals) is removed when
- ``T >= T_abl`` (and, if ``tau_max`` is set, once charred: tau <= tau_max), or
- with a latent heat L > 0: once it has reached T_abl its temperature is held there and the
  excess ``rho cp (T - T_abl)`` accumulates; it is removed when the accumulated energy
  reaches ``rho L``.
A removed particle's enthalpy (and accumulated energy) is booked as "removed by ablation".
The live lattice face-neighbours of a removed particle become surface particles, with the
outward normal ``n_i = -m_i/|m_i|``, ``m_i = sum_j (x_j - x_i) W_ij V_j`` over their live
neighbours (the kernel gradient of the particle indicator). Like the faces of the original
box (node-centred lattice, trapezoidal volumes), a surface particle keeps only the part of its
cell inside the body: its volume is halved once per side on which its lattice neighbour is
gone, and the part that left is booked as removed. Without this the exposed particle would
carry a full cell while its Taylor system, which holds the flux condition, heats it like half a
cell: the energy ledger would not close and the recession would be too fast.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .. import kernels


def candidates(T, tau, spec):
    """Which of the particles (their T and tau) meet the temperature (and char) condition."""
    ok = T >= spec.temperature
    if spec.tau_max is not None:
        ok &= tau <= spec.tau_max
    return ok


def lattice_neighbours(shape, ids: np.ndarray):
    """Face neighbours on the box lattice: yields (axis, side, neighbour ids, valid mask)."""
    idx = np.stack(np.unravel_index(ids, shape), axis=1)
    for a in range(len(shape)):
        for side in (-1, 1):
            j = idx.copy()
            j[:, a] += side
            valid = (j[:, a] >= 0) & (j[:, a] < shape[a])
            jj = np.where(valid[:, None], j, 0)
            yield a, side, np.ravel_multi_index(tuple(jj.T), shape), valid


def exposed_by(shape, alive: np.ndarray, removed: np.ndarray) -> np.ndarray:
    """Live lattice face-neighbours of the removed particles (sorted, unique)."""
    out = [nb[valid & alive[nb]] for _, _, nb, valid in lattice_neighbours(shape, removed)]
    return np.unique(np.concatenate(out)) if out else np.zeros(0, dtype=np.int64)


def surface_volumes(shape, alive: np.ndarray, box_volumes: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Volume of each particle's cell left inside the body: its box volume halved once per
    side whose lattice neighbour has been removed."""
    v = box_volumes[ids].copy()
    for _, _, nb, valid in lattice_neighbours(shape, ids):
        v[valid & ~alive[nb]] *= 0.5
    return v


def indicator_normals(points, volumes, alive, ids, h: float, kernel: str) -> np.ndarray:
    """Outward unit normals -m_i/|m_i| of the particles ``ids`` (live neighbours only),
    vectorised over all pairs within the support."""
    d = points.shape[1]
    live = np.flatnonzero(alive)
    R = kernels.support(kernel) * h * (1 - 1e-12)
    pairs = cKDTree(points[ids]).sparse_distance_matrix(cKDTree(points[live]), R, output_type="coo_matrix")
    i, j, r = pairs.row, live[pairs.col], pairs.data
    order = np.lexsort((j, i))  # sums in neighbour-id order: the same bits in any MPI window
    i, j, r = i[order], j[order], r[order]
    w, _, _ = kernels.evaluate(kernel, d, r, h)
    m = np.zeros((ids.size, d))
    np.add.at(m, i, (points[j] - points[ids][i]) * (w * volumes[j])[:, None])
    nrm = np.linalg.norm(m, axis=1)
    out = np.zeros((ids.size, d))
    out[:, -1] = -1.0  # an isolated particle: face the beam
    ok = nrm > 0
    out[ok] = -m[ok] / nrm[ok, None]
    return out
