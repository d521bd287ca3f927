"""MSPH corrected-derivative operators (PHYSICS.md §7, paper eqs. 4-14).

For every particle i MSPH solves the Taylor system ``B F = T`` (eqs. 11-14) whose unknowns
are the value, the gradient and the Hessian of a field at x_i (10 unknowns in 3-D, 6 in 2-D,
3 in 1-D). The particles are fixed, so the solution is a fixed linear map of the neighbour
values: :func:`build` computes its weights once (in C++, ``cpp/msph_operator.cpp``) and the
operator applies them to any field::

    op = msph.numerics.operators.build(points, volumes, h, kernel="cubic_spline")
    g = op.gradient(T)      # (N, d)
    H = op.hessian(T)       # (N, d(d+1)/2): xx, yy, zz, xy, yz, xz (2-D: xx, yy, xy)
    L = op.laplacian(T)     # (N,)
    op.remove(ids)          # ablation: local rebuild of the particles that lost a neighbour

Boundary constraints (PHYSICS.md §5): a particle may carry up to d directions m_k along
which the derivative ``gamma_k = m_k . grad f`` is given (a flux condition). Its Taylor system
then takes gamma as known (the matching Phi rows are dropped) and every derivative becomes
``sum_j w_ij f_j + sum_k c_ik gamma_ik``; pass the gamma values as ``gamma`` (N, d) in the
order of each particle's directions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy.sparse is imported where it is used: it costs ~0.15 s to load
    import scipy.sparse as sp

from .. import _core
from ._checks import as_field, as_ids, as_points
from .kernels import kernel_id, support

#: Default kernel and smoothing length: the cheapest choice whose interior Laplacian symbol is
#: non-positive in 1-, 2- and 3-D and whose flux boundary treatment has no growing mode
#: (PHYSICS.md §7, re-measured in tests/test_stability.py).
DEFAULT_KERNEL = "cubic_spline"
DEFAULT_H_OVER_DX = 1.2

#: Largest accepted 1-norm condition number of a (scaled, dimensionless) Taylor system.
DEFAULT_COND_LIMIT = 1e10

_STATUS = {0: "ok", 1: "too few neighbours", 2: "singular Taylor system",
           3: "dependent constraint directions", 4: "removed"}

#: Safe h/dx ranges per kernel, quoted in error messages (PHYSICS.md §7 table).
_REMEDY = {
    "cubic_spline": "use h/dx between 1.1 and 1.25 (default 1.2)",
    "wendland_c2": "use h/dx between 1.2 and 1.5 (1.3 recommended)",
    "quintic_spline": "use h/dx = 1.0 or switch to wendland_c2 (the quintic spline is "
                      "anti-diffusive in 3-D for h/dx > 1.0)",
}


class OperatorError(ValueError):
    """Some particles' MSPH systems are unsolvable or ill-conditioned.

    ``particles`` holds their ids, ``reasons`` one text per id.
    """

    def __init__(self, message: str, particles: np.ndarray, reasons: list[str]):
        super().__init__(message)
        self.particles = particles
        self.reasons = reasons


def hessian_pairs(dim: int) -> list[tuple[int, int]]:
    """Axis pairs of the Hessian components, in the order of eq. (12)."""
    return {1: [(0, 0)], 2: [(0, 0), (1, 1), (0, 1)],
            3: [(0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2)]}[dim]


@dataclass(frozen=True)
class Constraints:
    """Per-particle directions along which the derivative is prescribed.

    ``ids`` (m,), ``counts`` (m,) in 0..d, ``directions`` (m, d, d): the first ``counts[k]`` rows
    of ``directions[k]`` are used (normalised by the core).
    """

    ids: np.ndarray
    counts: np.ndarray
    directions: np.ndarray

    @classmethod
    def from_arrays(cls, ids, counts, directions, n: int, dim: int) -> "Constraints":
        ids_a = np.asarray(ids)
        if ids_a.ndim != 1 or not np.issubdtype(ids_a.dtype, np.integer):
            raise ValueError("constraints: ids must be a 1-D integer array")
        if ids_a.size and (ids_a.min() < 0 or ids_a.max() >= n):
            raise ValueError(f"constraints: particle id out of range [0, {n})")
        if np.unique(ids_a).size != ids_a.size:
            raise ValueError("constraints: repeated particle id")
        counts_a = np.asarray(counts)
        dirs = np.asarray(directions, dtype=np.float64)
        m = ids_a.size
        if counts_a.shape != (m,) or dirs.shape != (m, dim, dim):
            raise ValueError(
                f"constraints: expected counts ({m},) and directions ({m}, {dim}, {dim}), "
                f"got {counts_a.shape} and {dirs.shape}")
        if m and (counts_a.min() < 0 or counts_a.max() > dim):
            raise ValueError(f"constraints: counts must be in 0..{dim}")
        used = np.arange(dim)[None, :] < counts_a[:, None]
        norms = np.linalg.norm(dirs, axis=2)
        if (used & ~(np.isfinite(norms) & (norms > 0))).any():
            raise ValueError("constraints: directions must be finite and non-zero")
        return cls(ids_a.astype(np.int32), counts_a.astype(np.int8), np.ascontiguousarray(dirs))


class Operator:
    """Assembled MSPH operator of a fixed particle cloud (see the module docstring)."""

    def __init__(self, core, points: np.ndarray, volumes: np.ndarray, kernel: str,
                 cond_limit: float):
        self._core = core
        self.points = points
        self.volumes = volumes
        self.kernel = kernel
        self.cond_limit = cond_limit
        self._rows_version = 0  # bumped when neighbour rows change (removals)
        self._same_rows = None  # (other operator, versions, answer)

    # -- description ---------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return self._core.dim

    @property
    def h(self) -> float:
        return self._core.h

    @property
    def size(self) -> int:
        """Number of particles, removed ones included (ids are stable)."""
        return self._core.size

    @property
    def alive(self) -> np.ndarray:
        """Boolean mask of the particles not removed."""
        return self._core.alive().astype(bool)

    @property
    def neighbour_counts(self) -> np.ndarray:
        """Neighbours per particle (itself included; 0 for removed particles)."""
        return self._core.row_len()

    @property
    def status(self) -> np.ndarray:
        """Per particle: 0 a solved Taylor system, else why not (see ``_STATUS``; 4: removed)."""
        return self._core.status()

    @property
    def condition_numbers(self) -> np.ndarray:
        """1-norm condition number of each particle's dimensionless Taylor system."""
        return self._core.condition()

    @property
    def constraint_counts(self) -> np.ndarray:
        return self._core.constraint_count()

    @property
    def storage_bytes(self) -> int:
        """Memory held by the operator (weights, neighbour lists, particle data)."""
        return self._core.storage_bytes()

    def neighbours(self, i: int) -> np.ndarray:
        """Neighbour ids of particle i, sorted."""
        indptr, idx, _ = self._core.csr()
        return idx[indptr[i]:indptr[i + 1]]

    # -- application ---------------------------------------------------------------------------
    def _gamma(self, gamma):
        if gamma is None:
            return None
        g = np.ascontiguousarray(gamma, dtype=np.float64)
        if g.shape != (self.size, self.dim):
            raise ValueError(f"gamma: expected shape ({self.size}, {self.dim}), got {g.shape}")
        return g

    def derivatives(self, f, gamma=None, cross=None) -> np.ndarray:
        """(N, d + d(d+1)/2): the gradient then the Hessian of f; NaN rows for removed ids.
        ``cross`` (N booleans, optional): the rows where the mixed second derivatives (the last
        d(d-1)/2 columns) are wanted; the others get 0 there -- for a conductivity without
        cross terms, which does not use them (in 3-D 3 of 9 components, about a fifth of the
        pass)."""
        if cross is not None:
            cross = np.ascontiguousarray(cross, dtype=np.uint8)
        return self._core.apply(as_field(f, self.size), self._gamma(gamma), cross)

    def gradient(self, f, gamma=None) -> np.ndarray:
        """(N, d) gradient of f."""
        return self.derivatives(f, gamma)[:, : self.dim]

    def gradients(self, F) -> np.ndarray:
        """(m, N, d) gradients of the m columns of F (N, m), m <= 8, without constraints: one
        pass over the neighbour lists for all of them; each equals ``gradient(F[:, c])``
        bit for bit."""
        return self.gradient_rows(F).transpose(1, 0, 2)

    def _fields(self, F) -> np.ndarray:
        F = np.ascontiguousarray(F, dtype=np.float64)
        if F.ndim != 2 or F.shape[0] != self.size or not 1 <= F.shape[1] <= 8:
            raise ValueError(f"F: expected shape ({self.size}, m) with 1 <= m <= 8, got {F.shape}")
        return F

    def derivatives_and_gradients(self, f, grad_op: "Operator", F, rows=None,
                                  cross=None) -> tuple[np.ndarray, np.ndarray]:
        """``(derivatives(f), grad_op.gradient_rows(F))`` in one pass over the neighbour rows
        when ``grad_op`` (gradient-only) has this operator's rows -- the same bits as the two
        calls; otherwise the two calls. ``rows``: the gradients only at these particles (the
        same bits there), 0 at the others -- for a caller that knows where they can differ
        from 0 or where it uses them. ``cross``: as in :meth:`derivatives`."""
        F = self._fields(F)
        if rows is not None or cross is not None:
            if rows is None:
                return self.derivatives(f, cross=cross), grad_op.gradient_rows(F)
            rows = np.ascontiguousarray(rows, dtype=np.int64)
            G = np.zeros((self.size, F.shape[1], self.dim))
            if rows.size:
                G[rows] = grad_op.gradient_rows(F, rows)
            return self.derivatives(f, cross=cross), G
        versions = (self._rows_version, grad_op._rows_version)  # rows change only on removals
        c = self._same_rows
        if c is None or c[0] is not grad_op or c[1] != versions:
            same = grad_op.gradient_only and not self.gradient_only and bool(self._core.same_rows(grad_op._core))
            self._same_rows = (grad_op, versions, same)
        if not self._same_rows[2]:
            return self.derivatives(f), grad_op.gradient_rows(F)
        D, G = self._core.apply_fused(as_field(f, self.size), grad_op._core, F)
        return D, G.reshape(self.size, F.shape[1], self.dim)

    def neighbourhood(self, ids) -> np.ndarray:
        """Sorted ids of the live particles that have one of ``ids`` as a neighbour (the
        neighbour relation is symmetric: the union of their neighbour lists, live ``ids``
        included) -- the rows a change of those particles' values can reach."""
        return self._core.neighbourhood(as_ids(ids, self.size))

    def gradient_rows(self, F, ids=None) -> np.ndarray:
        """The same gradients laid out per particle: (N, m, d), C order; with ``ids`` only
        at those particles, (len(ids), m, d), the same bits."""
        F = self._fields(F)
        rows = None if ids is None else np.ascontiguousarray(ids, dtype=np.int64)
        out = self._core.apply_gradients(F, rows)
        return out.reshape(self.size if rows is None else rows.size, F.shape[1], self.dim)

    @property
    def stencil_count(self) -> int:
        """Distinct lattice stencils (0 without ``lattice_spacing``)."""
        return int(self._core.stencil_count())

    @property
    def stencil_of(self) -> np.ndarray:
        """(N,) stencil id of each particle, -1 where it uses its own weights (empty without
        ``lattice_spacing``)."""
        return self._core.stencil_of()

    @property
    def gradient_only(self) -> bool:
        """True if only gradient weights are stored (``build(..., gradient_only=True)``)."""
        return self._core.gradient_only

    def _need_hessian(self):
        if self.gradient_only:
            raise ValueError("this operator stores gradient weights only (gradient_only=True)")

    def hessian(self, f, gamma=None) -> np.ndarray:
        """(N, d(d+1)/2) Hessian of f, order xx, yy, zz, xy, yz, xz (eq. 12)."""
        self._need_hessian()
        return self.derivatives(f, gamma)[:, self.dim:]

    def laplacian(self, f, gamma=None) -> np.ndarray:
        """(N,) Laplacian of f (trace of the Hessian)."""
        self._need_hessian()
        return self._core.apply_laplacian(as_field(f, self.size), self._gamma(gamma))

    def laplacian_matrix(self) -> sp.csr_matrix:
        """The assembled Laplacian as an N x N sparse matrix (zero rows/columns for removed
        particles; constraint contributions excluded, i.e. gamma = 0)."""
        import scipy.sparse as sp
        self._need_hessian()
        indptr, idx, w = self._core.csr()
        lap = w[:, self.dim: 2 * self.dim].sum(axis=1)
        return sp.csr_matrix((lap, idx, indptr), shape=(self.size, self.size))

    def weights(self):
        """CSR arrays ``(indptr, indices, weights)`` with weights (nnz, d + d(d+1)/2)."""
        return self._core.csr()

    def constraint_weights(self) -> np.ndarray:
        """(N, d, ncomp) weights of the prescribed derivatives gamma_k."""
        return self._core.constraint_weights()

    # -- changes -------------------------------------------------------------------------------
    def remove(self, ids, check: bool = True) -> np.ndarray:
        """Remove particles (ablation). Recomputes the neighbour lists and weights of exactly
        the particles whose neighbour set changed and returns their ids."""
        affected = self._core.remove(as_ids(ids, self.size))
        self._rows_version += 1
        if check:
            self.check(affected)
        return affected

    def set_volumes(self, ids, volumes, check: bool = True) -> np.ndarray:
        """Change particle volumes and re-assemble every particle that has one of them as a
        neighbour (V_j enters eq. 11); returns those ids."""
        ids_a = np.asarray(ids, dtype=np.int32).ravel()
        vols = np.ascontiguousarray(volumes, dtype=np.float64).ravel()
        if ids_a.size != vols.size:
            raise ValueError("set_volumes: ids and volumes differ in length")
        if ids_a.size and (ids_a.min() < 0 or ids_a.max() >= self.size):
            raise ValueError(f"set_volumes: particle id out of range [0, {self.size})")
        if not (np.isfinite(vols).all() and (vols > 0).all()):
            raise ValueError("set_volumes: volumes must be positive and finite")
        affected = self._core.set_volumes(ids_a, vols)
        self.volumes = self.volumes.copy()
        self.volumes[ids_a] = vols
        if check:
            self.check(affected)
        return affected

    def set_constraints(self, constraints: Constraints, check: bool = True) -> None:
        """Change the constraint directions of some particles and re-assemble only those."""
        self._core.set_constraints(constraints.ids, constraints.counts, constraints.directions)
        self._core.reassemble(constraints.ids)
        if check:
            self.check(constraints.ids)

    def check(self, ids=None) -> None:
        """Raise :class:`OperatorError` naming every particle (of ``ids``, default all live
        ones) whose Taylor system is unsolvable or has a condition number above the limit."""
        status = self.status
        cond = self._core.condition()
        sel = np.arange(self.size) if ids is None else np.asarray(ids, dtype=np.int64)
        bad_status = (status[sel] != 0) & (status[sel] != 4)
        bad_cond = (status[sel] == 0) & ~(cond[sel] <= self.cond_limit)
        bad = sel[bad_status | bad_cond]
        if bad.size == 0:
            return
        counts = self._core.row_len()
        reasons = []
        for i in bad:
            why = _STATUS.get(int(status[i]), "?") if status[i] != 0 else "ill-conditioned"
            reasons.append(
                f"particle {int(i)} at {np.array2string(self.points[i], precision=6)}: {why}, "
                f"{int(counts[i])} neighbours, condition number {cond[i]:.3g}")
        shown = "\n  ".join(reasons[:10]) + (f"\n  ... and {len(reasons) - 10} more"
                                             if len(reasons) > 10 else "")
        nsys = 1 + self.dim + self.dim * (self.dim + 1) // 2
        raise OperatorError(
            f"MSPH Taylor system ({nsys} unknowns) unsolvable or ill-conditioned "
            f"(condition limit {self.cond_limit:.3g}) at {bad.size} particle(s), kernel "
            f"{self.kernel}, h = {self.h:.6g}, support radius {support(self.kernel) * self.h:.6g}:"
            f"\n  {shown}\nRemedy: give each particle more neighbours -- {_REMEDY[self.kernel]}.",
            bad, reasons)


def build(points, volumes, h: float, kernel: str = DEFAULT_KERNEL,
          constraints: Constraints | None = None, cond_limit: float = DEFAULT_COND_LIMIT,
          check: bool = True, gradient_only: bool = False, removed=None,
          lattice_spacing=None, halo=None) -> Operator:
    """Assemble the MSPH operator of a particle cloud.

    points: (N, d) coordinates [m], d = 1, 2 or 3; volumes: (N,) particle volumes V_j [m^d];
    h: smoothing length [m]; kernel: ``cubic_spline`` (default), ``wendland_c2`` or
    ``quintic_spline``. With ``check`` (default) an :class:`OperatorError` (a ValueError)
    names every particle whose Taylor system cannot be solved reliably. ``gradient_only``
    stores only the gradient weights (d per neighbour instead of d + d(d+1)/2). ``removed``:
    ids left out of the neighbour search from the start (ids of the others unchanged) -- a
    full rebuild, the reference for :meth:`Operator.remove`. ``lattice_spacing`` (d values,
    m): the cloud is (mostly) a regular lattice of this spacing; particles whose whole
    neighbourhood sits on it share *stencils* (weights solved once per distinct
    neighbourhood, at the exact offsets), which the applications read from cache instead of
    per-particle rows. The weights then differ from per-particle ones by round-off only.
    ``halo``: ids of ghost particles (another MPI rank's, present as neighbours): they take
    part as neighbours, but their own rows are not assembled and apply 0 (their owner
    computes them).
    """
    x = as_points(points)
    n, dim = x.shape
    vol = as_field(volumes, n, "volumes")
    if not (np.isfinite(vol).all() and (vol > 0).all()):
        i = int(np.flatnonzero(~(np.isfinite(vol) & (vol > 0)))[0])
        raise ValueError(f"volumes: must be positive and finite, particle {i} has {vol[i]!r}")
    try:
        h = float(h)
    except (TypeError, ValueError):
        raise ValueError(f"h: must be a number, got {h!r}") from None
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"h: smoothing length must be positive and finite, got {h!r}")
    kid = kernel_id(kernel)
    nsys = 1 + dim + dim * (dim + 1) // 2
    if n < nsys:
        raise ValueError(
            f"points: {n} particle(s) are too few for a {dim}-D MSPH system ({nsys} unknowns "
            f"need at least {nsys} particles in each support)")
    if not cond_limit > 0:
        raise ValueError(f"cond_limit must be positive, got {cond_limit!r}")
    core = _core.MsphOperator(x, vol, h, kid, bool(gradient_only))
    if lattice_spacing is not None:
        sp = np.broadcast_to(np.asarray(lattice_spacing, dtype=np.float64), (dim,)).copy()
        if not (np.isfinite(sp).all() and (sp > 0).all()):
            raise ValueError(f"lattice_spacing: must be positive and finite, got {lattice_spacing!r}")
        core.set_lattice(sp)
    if removed is not None:
        core.set_removed(as_ids(removed, n, "removed"))
    if halo is not None:
        core.set_halo(as_ids(halo, n, "halo"))
    if constraints is not None:
        c = Constraints.from_arrays(constraints.ids, constraints.counts, constraints.directions,
                                    n, dim)
        core.set_constraints(c.ids, c.counts, c.directions)
    core.build()
    op = Operator(core, x, vol, kernel, cond_limit)
    if check:
        op.check()
    return op
