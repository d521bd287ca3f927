"""Growing-mode checks (PHYSICS.md §7): the lattice symbol table, power iteration vs dense
eigenvalues, and the flux-boundary boxes."""

import numpy as np
import pytest

from msph.numerics import geometry, operators, stability

# PHYSICS.md §7, measured before this code existed: (kernel, dim, h/dx) -> (neighbours, max
# symbol * dx^2 or None for "ok"). Reproduced here by an independent implementation.
TABLE = {
    ("cubic_spline", 3, 1.0): (27, None), ("cubic_spline", 3, 1.1): (33, None),
    ("cubic_spline", 3, 1.2): (57, None), ("cubic_spline", 3, 1.25): (81, None),
    ("cubic_spline", 3, 1.3): (81, 4e-2), ("cubic_spline", 3, 1.4): (81, 2e-1),
    ("cubic_spline", 3, 1.5): (93, 1e-1), ("cubic_spline", 3, 2.0): (251, 7e-3),
    ("cubic_spline", 2, 1.3): (21, None), ("cubic_spline", 2, 1.4): (21, 3e-2),
    ("cubic_spline", 2, 1.5): (25, 5e-3), ("cubic_spline", 2, 2.0): (45, 1e-2),
    ("wendland_c2", 3, 1.2): (57, None), ("wendland_c2", 3, 1.3): (81, None),
    ("wendland_c2", 3, 1.5): (93, None), ("wendland_c2", 3, 2.0): (251, None),
    ("wendland_c2", 2, 1.5): (25, None), ("wendland_c2", 2, 2.0): (45, None),
    ("quintic_spline", 3, 1.0): (93, None), ("quintic_spline", 3, 1.1): (147, 2e-6),
    ("quintic_spline", 3, 1.2): (179, 1e-3), ("quintic_spline", 3, 1.5): (389, 5e-3),
}


@pytest.mark.parametrize("key", list(TABLE), ids=lambda k: f"{k[0]}-{k[1]}d-{k[2]}")
def test_lattice_symbol_reproduces_physics_table(key):
    kernel, dim, hdx = key
    neighbours, bad = TABLE[key]
    s = stability.lattice_symbol(kernel, hdx, dim, samples=16)
    assert s.neighbours == neighbours
    if bad is None:
        assert not s.growing, s.describe()
    else:
        assert s.growing, s.describe()
        # the table gives one significant digit
        assert bad / 2 < s.max_symbol < bad * 2, s.describe()


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_default_kernel_is_diffusive_in_every_dimension(dim):
    s = stability.lattice_symbol(dim=dim)
    assert s.kernel == operators.DEFAULT_KERNEL and s.h_over_dx == operators.DEFAULT_H_OVER_DX
    print("\n" + s.describe())
    assert s.max_symbol <= 1e-12 * abs(s.min_symbol)
    assert s.min_symbol < 0


def test_known_bad_choice_is_reported():
    s = stability.lattice_symbol("cubic_spline", 1.4, 3)
    assert s.growing
    assert "GROWING MODE" in s.describe()


def test_symbol_equals_eigenvalues_of_periodic_lattice():
    """Independent check of the symbol: on a periodic lattice the stencil's circulant matrix
    has eigenvalues S(2 pi m / n), computed here densely."""
    offsets, w = stability.interior_stencil("cubic_spline", 1.2, 2)
    n = 12
    A = np.zeros((n * n, n * n))
    for i in range(n):
        for j in range(n):
            row = i * n + j
            for (di, dj), wk in zip(offsets.astype(int), w):
                A[row, ((i + di) % n) * n + (j + dj) % n] += wk
    ev = np.linalg.eigvals(A)
    k = 2 * np.pi * np.arange(n) / n
    kk = np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)
    symbol = np.cos(kk @ offsets.T) @ w
    np.testing.assert_allclose(np.sort(ev.real), np.sort(symbol), atol=1e-12)


def dense_extremes(op):
    L = op.laplacian_matrix().toarray()
    ev = np.linalg.eigvals(L)
    ev = ev[np.argsort(-ev.real)]
    # the constant mode (lambda = 0) is deflated by operator_spectrum
    zero = np.argmin(np.abs(ev))
    rest = np.delete(ev, zero)
    return ev.real.min(), rest.real.max()


@pytest.mark.parametrize("kernel, hdx, growing", [
    ("cubic_spline", 1.2, False), ("cubic_spline", 1.25, False),
    ("wendland_c2", 1.3, False), ("wendland_c2", 1.5, False),
    ("cubic_spline", 1.4, True),
])
@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_flux_boundary_boxes(kernel, hdx, growing, jitter):
    """3-D boxes with the flux condition built into the boundary particles' Taylor systems
    (all walls adiabatic): no eigenvalue with positive real part at the recommended
    kernels/h/dx, interior jittered by ±0.2 dx; a growing mode at cubic h/dx = 1.4. The power
    iteration agrees with dense eigenvalues."""
    b = geometry.box([1, 1, 1], counts=7, jitter=jitter, seed=3, jitter_faces=False)
    dx = b.spacing[0]
    op = operators.build(b.points, b.volumes, hdx * dx, kernel, constraints=b.constraints())
    lam_min, lam_max = dense_extremes(op)
    s = stability.operator_spectrum(op, dense_limit=0)  # the iterative path, checked densely
    assert s.lambda_min == pytest.approx(lam_min, rel=1e-6)
    assert s.lambda_max == pytest.approx(lam_max, rel=1e-3, abs=1e-6 * abs(lam_min))
    if growing:
        assert lam_max > 1e-2 / dx**2
    else:
        assert lam_max < 0
        # PHYSICS.md §7 quotes kappa dt/dx^2 limits of about 0.6-0.8 on such boxes
        c = s.stable_dt() / dx**2
        print(f"\n{kernel} h/dx={hdx} jitter={jitter}: kappa dt/dx^2 <= {c:.3f}")
        assert 0.5 < c < 1.5


def test_extreme_eigenvalues_of_known_matrix():
    """Power iteration on a matrix with a known spectrum (1-D Neumann Laplacian)."""
    n = 50
    A = np.diag(-2.0 * np.ones(n)) + np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)
    A[0, 0] = A[-1, -1] = -1.0
    exact = -2 + 2 * np.cos(np.pi * np.arange(n) / n)
    s = stability.extreme_eigenvalues(A, deflate=np.ones(n), tol=1e-13, maxiter=200000, dense_limit=0)
    assert s.lambda_min == pytest.approx(exact.min(), rel=1e-6)
    assert s.lambda_max == pytest.approx(exact[1], rel=1e-3)
    # a matrix with a growing mode
    B = A + np.diag(np.r_[0.5, np.zeros(n - 1)])
    s = stability.extreme_eigenvalues(B, dense_limit=0)
    assert s.lambda_max == pytest.approx(np.linalg.eigvals(B).real.max(), rel=1e-6)
