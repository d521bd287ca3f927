"""Conduction in flux form on the particle lattice (PHYSICS.md §7.1).

The energy balance of particle i is

    V_i d(rho h)_i/dt = sum_j Q_ij + sum_faces (heat through the faces deposited in i) + ...,
    Q_ij = G_ij (T_j - T_i),   G_ij = G_ji,

so the heat that leaves a particle enters its neighbour exactly and the sum of all exchanges
is zero to round-off. The pair conductances come from the MSPH second-derivative weights of the
lattice interior (:func:`interior_stencil`): for constant K the row of particle i is exactly
MSPH's ``V_i K : Hess T`` (quadratics exact, second order). Faces -- the box faces and the
column fronts left by ablation -- fold the stencil back into the body (mirror images; odd
for a prescribed temperature), conductivity jumps take the harmonic mean of each principal
conductivity along the pair's segment (series resistances), and the negative MSPH weights
are capped where the conductivity changes sharply so that the operator never has a growing
mode. The loops are C++ (``cpp/conduction.cpp``, whose header explains the construction);
this module builds the stencil and the data they read, and the heat that crosses a face
(:func:`face_fractions`): deposited in the face particle and the one behind it in the
proportions of the folded stencil (0.71/0.29 in 3-D with the cubic spline at h/dx = 1.2),
which keeps the flux boundary second order; all in the face particle alone would be first
order (measured in ``tests/test_conduction.py``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy.sparse is imported where it is used: it costs ~0.15 s to load
    import scipy.sparse as sp

from .. import _core
from .kernels import support

#: Negative MSPH weights take at most (1 + CAP) times the smallest conductivity in the two
#: rows' supports (see cpp/conduction.hpp). Fields whose contrast within a support is below
#: 1 + CAP are untouched; the random and layered fields of tests/test_conduction.py have no
#: growing mode with it (they have, up to +0.5 k/(rho c dx^2), without).
CAP = 0.2


@dataclass(frozen=True)
class Stencil:
    """The interior MSPH second-derivative stencil of a lattice: ``offsets`` (n, d) integer
    lattice offsets (the centre left out) and ``W`` (n, d, d) with
    ``K : Hess f (x) = sum_o (K : W(o)) (f(x + o) - f(x))`` for constant K (1/m^2)."""

    offsets: np.ndarray
    W: np.ndarray
    spacing: np.ndarray
    kernel: str
    h_over_dx: float

    @property
    def dim(self) -> int:
        return self.offsets.shape[1]

    @property
    def reach(self) -> np.ndarray:
        """Largest |offset| per axis (lattice layers)."""
        return np.abs(self.offsets).max(axis=0)

    def principal(self, Rd: np.ndarray) -> np.ndarray:
        """(n, 3) weights on the material's principal axes, W'_a = sum_bc Rd_ba Rd_ca W_bc:
        K : W = sum_a k_a W'_a for K = Rd diag(k) Rd^T (Rd: the rows of R for the body's axes)."""
        Rd = np.asarray(Rd, dtype=np.float64)
        return np.ascontiguousarray(np.einsum("ba,nbc,ca->na", Rd, self.W, Rd))

    def mixed(self, Rd: np.ndarray) -> np.ndarray:
        """(n,) weights of the in-plane off-diagonal component in the principal frame,
        w12 = 2 W'_12 = 2 sum_bc Rd_b0 Rd_c1 W_bc: K : W = sum_a K_aa W'_a + K_12 w12 for a
        tensor K given in that frame with K_13 = K_23 = 0 (plies turned about z)."""
        Rd = np.asarray(Rd, dtype=np.float64)
        return np.ascontiguousarray(2.0 * np.einsum("b,nbc,c->n", Rd[:, 0], self.W, Rd[:, 1]))


def _symmetries(dim: int, spacing: np.ndarray):
    """The lattice's symmetries (signed permutation matrices): reflections of every axis and
    permutations of axes with the same spacing."""
    out = []
    for perm in itertools.permutations(range(dim)):
        if any(spacing[a] != spacing[perm[a]] for a in range(dim)):
            continue
        for signs in itertools.product((1, -1), repeat=dim):
            M = np.zeros((dim, dim))
            for a in range(dim):
                M[a, perm[a]] = signs[a]
            out.append(M)
    return out


@lru_cache(maxsize=16)
def _stencil_cached(kernel: str, h_over_dx: float, spacing: tuple) -> Stencil:
    from . import geometry, operators

    dx = np.asarray(spacing, dtype=np.float64)
    dim = dx.size
    h = h_over_dx * float(dx.max())
    reach = np.floor(support(kernel) * h / dx + 1e-9).astype(int)
    n = 2 * reach + 3  # a patch whose centre has its whole support inside
    box = geometry.box(dx * (n - 1), counts=n)
    centre = int(np.ravel_multi_index(tuple(n // 2), tuple(n)))
    op = operators.build(box.points, box.volumes, h, kernel, lattice_spacing=dx, check=False)
    status = op.status
    if status[centre] != 0 or not op.condition_numbers[centre] <= operators.DEFAULT_COND_LIMIT:
        why = {1: "too few neighbours in the support", 2: "a singular Taylor system"}.get(int(status[centre]),
                                                                                         "an ill-conditioned Taylor system")
        raise ValueError(f"the interior MSPH system of the lattice is unsolvable ({why})")
    ip, idx, w = op.weights()
    nb = idx[ip[centre]:ip[centre + 1]]
    off = np.rint((box.points[nb] - box.points[centre]) / dx).astype(np.int32)
    pairs = operators.hessian_pairs(dim)
    Wf = np.zeros((nb.size, dim, dim))
    for p, (a, b) in enumerate(pairs):  # D_ab = sum_j w_j f_j; K : H counts a != b twice
        Wf[:, a, b] = w[ip[centre]:ip[centre + 1], dim + p]
        Wf[:, b, a] = w[ip[centre]:ip[centre + 1], dim + p]
    keep = np.any(off != 0, axis=1)
    off, Wf = off[keep], Wf[keep]
    # exact lattice symmetry: W(M o) = M W(o) M^T for every symmetry M (the MSPH weights have
    # it up to round-off). Per orbit of offsets: the group average in the representative's
    # frame, each entry an exactly rounded sum (math.fsum: a function of the multiset of
    # values, so entries that symmetry makes equal come out bitwise equal, and those it makes
    # 0 exactly 0), then mapped to every member (a signed permutation of entries: exact).
    group = [(M, np.rint(M).astype(int)) for M in _symmetries(dim, dx)]
    # an offset at the kernel's support radius can fall in on one side and out on its mirror
    # image by round-off (h/dx = 2: |o| = 4 exactly): such an orbit, whose weights the kernel
    # makes 0 there, is left out whole, so that the stencil keeps every symmetry
    index = {tuple(o): k for k, o in enumerate(off)}
    whole = np.array([all(tuple(Mi @ o) in index for _, Mi in group) for o in off], dtype=bool)
    off, Wf = off[whole], Wf[whole]
    index = {tuple(o): k for k, o in enumerate(off)}
    sym = np.full_like(Wf, np.nan)
    for k, o in enumerate(off):
        if not np.isnan(sym[k, 0, 0]):
            continue  # in an orbit already done
        terms = [M.T @ Wf[index[tuple(Mi @ o)]] @ M for M, Mi in group]
        avg = np.array([[math.fsum(t[a, b] for t in terms) / len(group) for b in range(dim)]
                        for a in range(dim)])
        for M, Mi in group:
            sym[index[tuple(Mi @ o)]] = M @ avg @ M.T
    return Stencil(off, sym, dx.copy(), kernel, float(h_over_dx))


def interior_stencil(kernel: str, h_over_dx: float, spacing) -> Stencil:
    """The interior MSPH second-derivative stencil of a lattice of this spacing (cached)."""
    return _stencil_cached(kernel, float(h_over_dx), tuple(float(s) for s in np.atleast_1d(spacing)))


def face_fractions(stencil: Stencil, axis: int) -> np.ndarray:
    """(R, d): how the heat crossing a face with its normal along ``axis`` is shared by the
    face particle (row 0) and the R - 1 behind it, per conductivity component: particle m
    receives ``sum_a (K_aa / K_nn) f[m, a]`` of it. Derivation: the mirror fold reproduces a
    quadratic field only if the stencil points beyond the face carry the odd part of the
    field, T(-s) = T(s) - 2 s dT/dn; with (K grad T).n = q that is a source
    V_m K : W(o) 2 s q / K_nn in row m, per unit face area
        f[m, a] = (V_m / V) sum_{o: o_n < -m} 2 (-o_n - m) dx_n^2 W_aa(o),
    with V_m / V = 1/2 for the face particle. The normal components add up to 1 and the
    others to 0 over the rows (exactly, up to round-off)."""
    o, W = stencil.offsets, stencil.W
    R = int(stencil.reach[axis])
    dxn = stencil.spacing[axis]
    d = stencil.dim
    f = np.zeros((R, d))
    for m in range(R):
        beyond = o[:, axis] < -m
        s = 2.0 * (-o[beyond, axis] - m) * dxn**2
        for a in range(d):
            f[m, a] = (0.5 if m == 0 else 1.0) * np.sum(s * W[beyond, a, a])
    # exact sums: the normal fractions add up to 1, the tangential ones to 0
    f[-1, axis] = 1.0 - f[:-1, axis].sum()
    for a in range(d):
        if a != axis:
            f[-1, a] = -f[:-1, a].sum()
    return f


def symbol_max(stencil: Stencil, k: np.ndarray, Rd: np.ndarray, samples: int = 17, k12: float = 0.0) -> float:
    """Largest value of the Fourier symbol sum_o (K : W(o)) (cos(xi . o) - 1) over the
    Brillouin zone (1/m^2 x W/(m K)), K = Rd (diag(k) + k12 (e1 e2^T + e2 e1^T)) Rd^T:
    positive = a mode that grows whatever the time step (PHYSICS.md §7)."""
    Wp = stencil.principal(Rd) @ np.asarray(k, dtype=np.float64)
    if k12 != 0.0:
        Wp = Wp + k12 * stencil.mixed(Rd)
    xs = np.linspace(0.0, np.pi, samples)
    grid = np.stack(np.meshgrid(*[xs] * stencil.dim, indexing="ij"), axis=-1).reshape(-1, stencil.dim)
    S = (np.cos(grid @ stencil.offsets.T) - 1.0) @ Wp
    return float(S.max())


class Conduction:
    """The flux-form conduction operator of one window of a lattice (C++ ``LatticeConduction``).

    ``gshape`` global nodes per axis, ``wlo``/``wshape`` this window's first global node and
    its nodes, ``spacing`` (m); ``stencil`` (:func:`interior_stencil`); ``Rd`` (d, 3) the
    material's principal axes on the body's axes; ``face_odd`` (2d) True for the faces with a
    prescribed temperature, in the order x-, x+, (y-, y+,) z-, z+. ``mixed``: plies at angles
    that are not quarter turns of each other, whose tensors in the principal frame have an
    in-plane off-diagonal component K_12 (:meth:`set_mixed`)."""

    def __init__(self, gshape, wlo, wshape, spacing, stencil: Stencil, Rd, face_odd, cap: float = CAP,
                 mixed: bool = False):
        self.stencil = stencil
        self.Rd = np.ascontiguousarray(Rd, dtype=np.float64)
        self.weights = stencil.principal(self.Rd)
        self._core = _core.LatticeConduction(
            np.asarray(gshape, dtype=np.int64), np.asarray(wlo, dtype=np.int64),
            np.asarray(wshape, dtype=np.int64), np.asarray(spacing, dtype=np.float64),
            np.ascontiguousarray(stencil.offsets, dtype=np.int32), self.weights,
            np.asarray(face_odd, dtype=np.int8), float(cap))
        self.size = self._core.size
        self.mixed = bool(mixed)
        if self.mixed:
            self._core.use_mixed(stencil.mixed(self.Rd))

    def set_geometry(self, fronts: np.ndarray, dirichlet: np.ndarray, volumes: np.ndarray) -> None:
        """The z index of the first live node of every global column, the particles held at a
        prescribed temperature, the particle volumes (window)."""
        self._core.set_fronts(np.ascontiguousarray(fronts, dtype=np.int32))
        self._core.set_dirichlet(np.ascontiguousarray(dirichlet, dtype=np.uint8))
        self._core.set_volumes(np.ascontiguousarray(volumes, dtype=np.float64))

    def use_halves(self) -> None:
        """Layered bodies (before :meth:`build`): path means by half cells along z, see
        :meth:`set_halves`."""
        self._core.use_halves()

    def set_halves(self, k_lo: np.ndarray, split: np.ndarray, Rc: np.ndarray) -> None:
        """Per stage, before :meth:`row_minima`: the principal conductivities of the front half
        of every cell (N, 3; :meth:`apply`'s k is the back half's), the cells whose halves differ
        (the particles on interfaces) and the contact resistance at their centre planes
        (m^2 K/W). See cpp/conduction.hpp."""
        self._core.set_halves(np.ascontiguousarray(k_lo, dtype=np.float64),
                              np.ascontiguousarray(split, dtype=np.uint8), np.ascontiguousarray(Rc, dtype=np.float64))

    def set_stretch(self, f_lo: np.ndarray, f_hi: np.ndarray) -> None:
        """Graded layers (after :meth:`use_halves`): the static factors (N, 3) by which the front
        and back halves' physical conductivities are multiplied on the mapped lattice
        (msph.numerics.geometry.DepthMap), so that the cap acts on the physical conductivities
        only. See cpp/conduction.hpp."""
        self._core.set_stretch(np.ascontiguousarray(f_lo, dtype=np.float64),
                               np.ascontiguousarray(f_hi, dtype=np.float64))

    def set_mixed(self, k12: np.ndarray, k12_lo: np.ndarray | None = None) -> None:
        """Mixed plies, per stage before :meth:`row_minima`: the in-plane off-diagonal component
        K_12 (W/(m K), principal frame) of every cell (the back half of a split cell) and of the
        front halves (``k12_lo``, read at split cells; default ``k12``). Its path means are in
        cpp/conduction.hpp (``use_mixed``)."""
        k12 = np.ascontiguousarray(k12, dtype=np.float64)
        self._core.set_mixed(k12, k12 if k12_lo is None else np.ascontiguousarray(k12_lo, dtype=np.float64))

    def set_active(self, rows: np.ndarray) -> None:
        """The rows :meth:`apply` computes (e.g. a rank's own particles; default all)."""
        self._core.set_active(np.ascontiguousarray(rows, dtype=np.uint8))

    def build(self) -> None:
        self._core.build()

    def update(self, columns) -> np.ndarray:
        """Re-assemble after the fronts of these global columns moved (set_geometry first);
        returns the rows re-assembled or dropped."""
        return self._core.update(np.ascontiguousarray(columns, dtype=np.int32))

    @property
    def read_axes(self) -> tuple[bool, bool, bool]:
        """Per principal axis, whether some term weighs it (W'_a != 0): the axes along the body
        (1-D and 2-D bodies weigh only those)."""
        return self._core.read_axes()

    def row_minima(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(kmin (N, 3), uniform (N,)): per row the smallest principal conductivities over the
        cells it reads (itself, its partners, the cells of their paths), and whether all of
        them have the row's own k (then every path mean is k: :meth:`apply` skips them). Only
        the :attr:`read_axes` are compared; the others' kmin is NaN (except in layered, graded
        and mixed-ply bodies, which take all three)."""
        return self._core.row_minima(np.ascontiguousarray(k, dtype=np.float64))

    def apply(self, T, k, bounds, Tface) -> tuple[np.ndarray, np.ndarray]:
        """(Q, Q_D) per particle (W; per m or m^2 in 2-D/1-D): the exchanges sum_j Q_ij (with
        the couplings to prescribed face temperatures ``Tface``, 2d values) and the part of it
        that comes from prescribed-temperature particles and faces. ``bounds``: from
        :meth:`row_minima` for the same k."""
        kmin, uniform = bounds
        return self._core.apply(np.ascontiguousarray(T, dtype=np.float64), np.ascontiguousarray(k, dtype=np.float64),
                                kmin, uniform, np.ascontiguousarray(Tface, dtype=np.float64))

    def positive_rate(self, kmax) -> np.ndarray:
        """Per row, sum over its terms of |scale| sum_a max(W'_a, 0) kmax_a / V: half the
        Gershgorin radius of the positive part of the operator (see Simulation.check_time_step).
        ``kmax``: (3,) for every row, or (N, 3) per row (the largest k over the cells it reads);
        with mixed plies a fourth value, a bound on |K_12|, adds sum |scale| |w12| kmax_12."""
        kmax = np.ascontiguousarray(kmax, dtype=np.float64)
        if kmax.ndim == 2:
            return self._core.positive_rate_rows(kmax)
        return self._core.positive_rate(kmax)

    def matrix(self, k, kmin=None) -> sp.csr_matrix:
        """The assembled exchange matrix L (Q = L T for zero face temperatures)."""
        import scipy.sparse as sp
        k = np.ascontiguousarray(k, dtype=np.float64)
        if kmin is None:
            kmin = self.row_minima(k)[0]
        r, c, v = self._core.matrix(k, np.ascontiguousarray(kmin, dtype=np.float64))
        return sp.csr_matrix((v, (r, c)), shape=(self.size, self.size))

    @property
    def assembled(self) -> np.ndarray:
        return self._core.assembled().astype(bool)

    @property
    def averaged(self) -> np.ndarray:
        """Rows with an averaged (not mirror-symmetric) pair weight."""
        return self._core.averaged().astype(bool)

    @property
    def class_count(self) -> int:
        """Distinct term lists (rows with the same list share it)."""
        return int(self._core.class_count)

    @property
    def storage_bytes(self) -> int:
        return int(self._core.storage_bytes())

    @property
    def general_blocks(self) -> tuple[int, int, bool]:
        """The last :meth:`apply`'s general blocks (rows that read path means, eight or four
        at a time): along columns, across columns, and whether they read the copies in the
        transposed window (where rows across columns are consecutive). For tests."""
        a, b, t = self._core.general_blocks()
        return int(a), int(b), bool(t)
