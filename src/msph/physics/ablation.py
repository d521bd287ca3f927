"""Ablation (PHYSICS.md §6): removal of surface particles and the surfaces they expose.

A surface particle (on the front face, or exposed by earlier removals) is removed when
- ``T >= T_abl`` (and, if ``tau_max`` is set, once charred: tau <= tau_max), or
- with a latent heat L > 0: once it has reached T_abl its temperature is held there and the
  excess ``rho cp (T - T_abl)`` accumulates; it is removed when the accumulated energy
  reaches ``rho L``.
A removed particle's enthalpy (and accumulated energy) is booked as "removed by ablation".
The particles left within ~one spacing of a removed one become surface particles, with the
outward normal ``n_i = -m_i/|m_i|``, ``m_i = sum_j (x_j - x_i) W_ij V_j`` over their live
neighbours (the kernel gradient of the particle indicator).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .. import kernels


def candidates(T, tau, eligible, spec):
    """Particles meeting the temperature (and char) condition."""
    ok = eligible & (T >= spec.temperature)
    if spec.tau_max is not None:
        ok &= tau <= spec.tau_max
    return ok


def exposed_by(points, removed_ids, affected_ids, spacing_min: float) -> np.ndarray:
    """Among ``affected_ids``, those within 1.2 spacings of a removed particle."""
    if removed_ids.size == 0 or affected_ids.size == 0:
        return np.zeros(0, dtype=np.int64)
    tree = cKDTree(points[removed_ids])
    dist, _ = tree.query(points[affected_ids], k=1)
    return affected_ids[dist < 1.2 * spacing_min]


def indicator_normals(points, volumes, alive, ids, h: float, kernel: str) -> np.ndarray:
    """Outward unit normals -m_i/|m_i| of the particles ``ids`` (live neighbours only)."""
    d = points.shape[1]
    live = np.flatnonzero(alive)
    tree = cKDTree(points[live])
    R = kernels.support(kernel) * h
    out = np.zeros((ids.size, d))
    for k, i in enumerate(ids):
        nb = live[tree.query_ball_point(points[i], R * (1 - 1e-12))]
        dx = points[nb] - points[i]
        w, _, _ = kernels.evaluate(kernel, d, np.linalg.norm(dx, axis=1), h)
        m = (dx * (w * volumes[nb])[:, None]).sum(axis=0)
        nrm = np.linalg.norm(m)
        out[k] = -m / nrm if nrm > 0 else np.eye(d)[-1] * -1.0
    return out
