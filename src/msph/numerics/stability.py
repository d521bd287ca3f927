"""Growing-mode checks of assembled MSPH operators (PHYSICS.md §7).

An MSPH stencil is not diffusive by construction: depending on the kernel and h/dx the
interior Laplacian can amplify some wavenumbers, and then an explicit (or any) time
integration grows without bound whatever dt. Two checks:

- :func:`lattice_symbol`: the Fourier symbol ``S(k) = sum_j w_j cos(k . o_j)`` of the interior
  Laplacian stencil of a regular lattice (weights w_j at lattice offsets o_j). Diffusive iff
  ``max_k S(k) <= 0``. Exact for the interior of a regular lattice; cheap.
- :func:`extreme_eigenvalues`: for any cloud (boundaries, jitter, ablation craters), the most
  negative eigenvalue and the most positive real part of the assembled operator, by power
  iteration (and a shifted, deflated power iteration). The first sets the explicit time-step
  limit, the second reveals a growing mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy.sparse is imported where it is used: it costs ~0.15 s to load
    import scipy.sparse as sp

from . import operators
from .kernels import support


@dataclass(frozen=True)
class LatticeSymbol:
    kernel: str
    h_over_dx: float
    dim: int
    neighbours: int
    max_symbol: float  # max_k S(k) * dx^2 (> 0: growing mode)
    k_at_max: tuple[float, ...]  # wavevector of the maximum, in units of 1/dx
    min_symbol: float  # min_k S(k) * dx^2 (sets the explicit time-step limit)

    @property
    def growing(self) -> bool:
        """True if some wavenumber grows (beyond round-off relative to the stencil's size)."""
        return self.max_symbol > 1e-9 * abs(self.min_symbol)

    def describe(self) -> str:
        verdict = (f"GROWING MODE: max symbol {self.max_symbol:+.3e}/dx^2 at k dx = "
                   f"{tuple(round(k, 3) for k in self.k_at_max)}" if self.growing
                   else f"diffusive (max symbol {self.max_symbol:+.1e}/dx^2)")
        return (f"{self.dim}-D {self.kernel}, h/dx = {self.h_over_dx:g}, {self.neighbours} "
                f"neighbours: {verdict}; min symbol {self.min_symbol:.4g}/dx^2")


def interior_stencil(kernel: str, h_over_dx: float, dim: int):
    """Laplacian weights (dx = 1) of an interior particle of a regular lattice, and their
    integer offsets: ``(offsets (m, dim), weights (m,))``."""
    if dim not in (1, 2, 3):
        raise ValueError(f"dim must be 1, 2 or 3, got {dim!r}")
    if not (h_over_dx > 0 and math.isfinite(h_over_dx)):
        raise ValueError(f"h_over_dx must be positive, got {h_over_dx!r}")
    reach = int(math.ceil(support(kernel) * h_over_dx))
    axis = np.arange(-reach, reach + 1, dtype=np.float64)
    grid = np.stack([g.ravel() for g in np.meshgrid(*([axis] * dim), indexing="ij")], axis=1)
    # Only the centre particle needs a full neighbourhood; others may be singular (unchecked).
    op = operators.build(grid, np.ones(len(grid)), h_over_dx, kernel, check=False)
    centre = len(grid) // 2
    indptr, idx, w = op.weights()
    sl = slice(indptr[centre], indptr[centre + 1])
    lap = w[sl, dim: 2 * dim].sum(axis=1)
    return grid[idx[sl]], lap


def lattice_symbol(kernel: str = operators.DEFAULT_KERNEL,
                   h_over_dx: float = operators.DEFAULT_H_OVER_DX, dim: int = 3,
                   samples: int = 32) -> LatticeSymbol:
    """Fourier symbol of the interior Laplacian stencil over the Brillouin zone.

    The wavevectors sampled are a grid of ``2 samples + 1`` points per axis on [-pi, pi]
    (the last axis on [0, pi]: S(-k) = S(k)), which contains the zone's corners, edge and face
    centres where the extremes of such stencils sit.
    """
    offsets, w = interior_stencil(kernel, h_over_dx, dim)
    full = np.linspace(-np.pi, np.pi, 2 * samples + 1)
    half = np.linspace(0.0, np.pi, samples + 1)
    axes = [full] * (dim - 1) + [half]
    kgrid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    best_max, best_min, kbest = -np.inf, np.inf, None
    for chunk in np.array_split(kgrid, max(1, len(kgrid) // 20000)):
        s = np.cos(chunk @ offsets.T) @ w
        i = int(np.argmax(s))
        if s[i] > best_max:
            best_max, kbest = float(s[i]), chunk[i]
        best_min = min(best_min, float(s.min()))
    return LatticeSymbol(kernel, float(h_over_dx), dim, len(w), best_max,
                         tuple(float(k) for k in kbest), best_min)


@dataclass(frozen=True)
class Spectrum:
    lambda_min: float  # most negative real part (the explicit time-step limit comes from it)
    lambda_max: float  # largest real part (after deflation of the given null vector)
    iterations: int
    converged: bool
    dominant: np.ndarray | None = None  # eigenvalues of largest magnitude (complex)

    def stable_dt(self, scheme: str = "euler", safety: float = 1.0) -> float:
        """Largest step with |R(dt lambda)| <= 1 for every known eigenvalue, R the
        amplification factor of forward Euler (1 + z) or Heun (1 + z + z^2/2). For real
        spectra both give dt = 2/|lambda_min|; complex eigenvalues (anisotropy, boundaries)
        tighten it."""
        lams = [complex(self.lambda_min)]
        if self.dominant is not None:
            lams += [complex(x) for x in self.dominant]
        best = np.inf
        for lam in lams:
            if lam.real >= 0 or abs(lam) == 0:
                continue
            best = min(best, _max_stable_step(lam, scheme))
        return safety * best


def _max_stable_step(lam: complex, scheme: str) -> float:
    if scheme == "euler":
        a = abs(lam)  # -2 Re(lam) / |lam|^2, without overflowing |lam|^2
        return -2.0 * (lam.real / a) / a
    if scheme != "heun":
        raise ValueError(f"unknown scheme {scheme!r}")

    def amp(s):
        z = s * lam
        return abs(1 + z + 0.5 * z * z)

    lo, hi = 0.0, 4.0 / abs(lam)
    # the stable set along the ray is an interval [0, s*]: bisection on its end
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if amp(mid) <= 1.0 + 1e-15:
            lo = mid
        else:
            hi = mid
    return lo


def _power(apply, v, tol, maxiter, project):
    """Power iteration; returns (signed dominant-magnitude estimate, vector, iterations,
    converged)."""
    v = project(v)
    v /= np.linalg.norm(v)
    est_old = np.inf
    for it in range(1, maxiter + 1):
        w = project(apply(v))
        rq = float(v @ w)
        nrm = float(np.linalg.norm(w))
        if nrm == 0.0:
            return 0.0, v, it, True
        v = w / nrm
        est = math.copysign(nrm, rq)
        if it > 10 and abs(est - est_old) <= tol * abs(est):
            return est, v, it, True
        est_old = est
    return est_old, v, maxiter, False


DENSE_LIMIT = 1500


def extreme_eigenvalues(A, deflate=None, tol: float = 1e-10, maxiter: int = 50000,
                        seed: int = 0, dense_limit: int = DENSE_LIMIT) -> Spectrum:
    """Most negative and most positive real parts of the eigenvalues of the square matrix
    ``A`` (sparse or dense), and its eigenvalues of largest magnitude.

    Up to ``dense_limit`` rows: all eigenvalues, densely (exact). Beyond:
    1. Arnoldi iteration (ARPACK, the Krylov form of the power iteration) for the eigenvalues
       of largest magnitude -- for a diffusion operator the most negative ones, which set the
       explicit time step (:meth:`Spectrum.stable_dt`);
    2. power iteration on the explicit-Euler propagator M = I + A/|lambda_d|, whose dominant
       |mu| = 1 + lambda_max/|lambda_d| (exact for real spectra): |mu| > 1 means a growing mode.
    ``deflate``: a right null vector of A (ones for a Laplacian with no Dirichlet or loss
    condition: its constant mode has lambda = 0) removed from the answer for lambda_max.
    """
    import scipy.sparse as sp
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    if n <= dense_limit:
        dense = A.toarray() if sp.issparse(A) else np.asarray(A, dtype=np.float64)
        ev = np.linalg.eigvals(dense)
        rest = ev
        if deflate is not None and ev.size > 1:
            rest = np.delete(ev, np.argmin(np.abs(ev)))
        return Spectrum(float(ev.real.min()), float(rest.real.max()), 0, True, ev)
    rng = np.random.default_rng(seed)
    if deflate is not None:
        u = np.asarray(deflate, dtype=np.float64)
        u = u / np.linalg.norm(u)

        def project(v):
            return v - u * (u @ v)
    else:
        def project(v):
            return v

    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    try:
        dom = eigs(sp.csr_matrix(A) if sp.issparse(A) else A, k=min(8, n - 2), which="LM",
                   tol=1e-8, v0=rng.standard_normal(n), maxiter=max(1000, n))[0]
        it1, ok1 = 0, True
    except ArpackNoConvergence as exc:  # keep what converged, else fall back to power
        dom = exc.eigenvalues
        it1, ok1 = 0, dom.size > 0
    if dom.size == 0:
        lam_d, _, it1, ok1 = _power(lambda v: A @ v, rng.standard_normal(n), tol, maxiter, project)
        dom = np.array([lam_d], dtype=complex)
    lam_min = float(dom.real.min())
    s = float(np.abs(dom).max())
    if s == 0.0:
        return Spectrum(0.0, 0.0, it1, ok1, dom)
    if dom.real.max() > 0:  # a dominant mode grows
        return Spectrum(lam_min, float(dom.real.max()), it1, ok1, dom)
    mu, _, it2, ok2 = _power(lambda v: v + (A @ v) / s, rng.standard_normal(n), tol, maxiter,
                             project)
    return Spectrum(lam_min, (abs(mu) - 1.0) * s, it1 + it2, ok1 and ok2, dom)


def operator_spectrum(op: "operators.Operator", **kw) -> Spectrum:
    """:func:`extreme_eigenvalues` of an operator's Laplacian over its live particles, with
    every constraint homogeneous (gamma = 0: adiabatic walls) and the constant mode
    deflated."""
    import scipy.sparse as sp
    alive = np.flatnonzero(op.alive)
    L = op.laplacian_matrix()[alive][:, alive]
    return extreme_eigenvalues(sp.csr_matrix(L), deflate=np.ones(alive.size), **kw)
