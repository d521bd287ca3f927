"""MSPH operators (PHYSICS.md §7, eqs. 4-14): exactness, convergence, determinism, local
rebuild, checks of the Taylor systems, input validation."""

import numpy as np
import pytest

import msph
from msph.numerics import geometry, operators

COUNTS = {1: 21, 2: 11, 3: 7}


def quadratic(dim, seed):
    """Random quadratic f = c + g.x + x.A.x/2 with its exact gradient and Hessian."""
    r = np.random.default_rng(seed)
    A = r.normal(size=(dim, dim))
    A = A + A.T
    g = r.normal(size=dim)
    c = r.normal()

    def f(x):
        return c + x @ g + 0.5 * np.einsum("ia,ab,ib->i", x, A, x)

    def grad(x):
        return g + x @ A

    H = np.array([A[a, b] for a, b in operators.hessian_pairs(dim)])
    return f, grad, H


def gamma_of(cons, grad_exact, n, dim):
    """Constraint values m_k . grad f at the constrained particles (normalised m_k)."""
    gamma = np.zeros((n, dim))
    for k, i in enumerate(cons.ids):
        for c in range(cons.counts[k]):
            m = cons.directions[k, c] / np.linalg.norm(cons.directions[k, c])
            gamma[i, c] = m @ grad_exact[i]
    return gamma


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("jitter", [0.0, 0.2])
@pytest.mark.parametrize("kernel, hdx", [("cubic_spline", 1.2), ("wendland_c2", 1.3),
                                         ("quintic_spline", 1.0)])
@pytest.mark.parametrize("constrained", [False, True])
def test_polynomials_exact_at_every_particle(dim, jitter, kernel, hdx, constrained):
    b = geometry.box(np.full(dim, 0.02), counts=COUNTS[dim], jitter=jitter, seed=7)
    cons = b.constraints() if constrained else None
    op = operators.build(b.points, b.volumes, hdx * b.spacing[0], kernel, constraints=cons)
    x = b.points
    # work in the box's own units so that "relative" means relative to the field's scale
    xs = x / 0.02
    for degree in (0, 1, 2):
        f, grad, H = quadratic(dim, seed=degree)
        if degree == 0:
            fx, gx, Hx = np.full(len(x), 2.5), np.zeros_like(x), np.zeros_like(H)
        elif degree == 1:
            fx = f(xs) - 0.5 * np.einsum("ia,ia->i", xs, (grad(xs) - grad(0 * xs)))
            gx, Hx = np.tile(grad(0 * xs[:1]), (len(x), 1)), np.zeros_like(H)
        else:
            fx, gx, Hx = f(xs), grad(xs), H
        # chain rule back to metres
        gx_m, Hx_m = gx / 0.02, Hx / 0.02**2
        gamma = gamma_of(cons, gx_m, len(x), dim) if constrained else None
        D = op.derivatives(fx, gamma)
        scale_g = max(np.abs(gx_m).max(), 1 / 0.02)
        scale_h = max(np.abs(Hx_m).max(), 1 / 0.02**2)
        assert np.abs(D[:, :dim] - gx_m).max() <= 1e-9 * scale_g
        assert np.abs(D[:, dim:] - Hx_m).max() <= 1e-9 * scale_h
        lap = op.laplacian(fx, gamma)
        assert np.abs(lap - Hx_m[:dim].sum()).max() <= 1e-9 * scale_h


def test_constraint_along_oblique_direction():
    """A derivative given along a direction that is not a coordinate axis (surfaces exposed
    by ablation, or a conormal K n) is honoured exactly."""
    b = geometry.box([1, 1, 1], counts=7, jitter=0.2, seed=2)
    r = np.random.default_rng(4)
    ids = np.flatnonzero(b.on_face("z-"))
    dirs = np.zeros((ids.size, 3, 3))
    dirs[:, 0] = r.normal(size=(ids.size, 3))
    dirs[:, 1] = r.normal(size=(ids.size, 3))
    cons = operators.Constraints.from_arrays(ids, np.full(ids.size, 2), dirs, b.size, 3)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0], constraints=cons)
    f, grad, H = quadratic(3, seed=9)
    g = grad(b.points)
    D = op.derivatives(f(b.points), gamma_of(cons, g, b.size, 3))
    assert np.abs(D[:, :3] - g).max() < 1e-9 * np.abs(g).max()
    assert np.abs(D[:, 3:] - H).max() < 1e-9 * np.abs(H).max()


def laplacian_errors(dim, kernel, hdx, counts):
    """Max interior error of the Laplacian of a smooth non-polynomial field."""
    k = np.array([1.3, -0.7, 0.9][:dim]) * np.pi
    errs, dxs = [], []
    for n in counts:
        b = geometry.box(np.ones(dim), counts=n)
        dx = b.spacing[0]
        op = operators.build(b.points, b.volumes, hdx * dx, kernel)
        f = np.sin(b.points @ k + 0.3)
        exact = -(k @ k) * f
        inner = np.all((b.points >= 0.3 - 1e-12) & (b.points <= 0.7 + 1e-12), axis=1)
        errs.append(np.abs(op.laplacian(f) - exact)[inner].max())
        dxs.append(dx)
    return np.array(dxs), np.array(errs)


@pytest.mark.parametrize("dim, counts", [(1, [11, 21, 41, 81]), (2, [11, 21, 41]),
                                         (3, [11, 21, 31])])
@pytest.mark.parametrize("kernel, hdx", [("cubic_spline", 1.2), ("wendland_c2", 1.3)])
def test_laplacian_converges_second_order_on_lattice(dim, counts, kernel, hdx):
    dxs, errs = laplacian_errors(dim, kernel, hdx, counts)
    orders = np.log(errs[:-1] / errs[1:]) / np.log(dxs[:-1] / dxs[1:])
    print(f"\n{dim}-D {kernel} h/dx={hdx}: dx {dxs.round(4).tolist()} errors "
          f"{[f'{e:.3e}' for e in errs]} orders {orders.round(3).tolist()}")
    assert np.all(orders >= 1.8), orders


def test_bitwise_independent_of_thread_count():
    b = geometry.box([1, 1, 1], counts=14, jitter=0.2, seed=5)
    cons = b.constraints(["z-", "x+"])
    f = np.cos(3 * b.points).sum(axis=1)
    gamma = np.random.default_rng(0).normal(size=(b.size, 3))
    out = []
    try:
        for nt in (1, 2):
            msph.set_num_threads(nt)
            op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0], constraints=cons)
            op.remove(np.arange(0, b.size, 17))
            indptr, idx, w = op.weights()
            out.append((indptr, idx, w, op.constraint_weights(), op.derivatives(f, gamma),
                        op.laplacian(f, gamma)))
    finally:
        msph.set_num_threads(2)
    for a, c in zip(*out):
        assert np.array_equal(a, c, equal_nan=True)


@pytest.mark.parametrize("dim", [2, 3])
def test_remove_equals_full_rebuild(dim):
    b = geometry.box(np.ones(dim), counts=12 if dim == 3 else 20, jitter=0.15, seed=1)
    h = 1.2 * b.spacing[0]
    cons = b.constraints()
    op = operators.build(b.points, b.volumes, h, constraints=cons)
    before = {i: set(op.neighbours(i)) for i in range(b.size)}
    # a crater: the particles near the centre of the front face
    centre = np.r_[np.full(dim - 1, 0.5), 0.0]
    removed = np.flatnonzero(np.linalg.norm(b.points - centre, axis=1) < 0.3)
    affected = op.remove(removed)
    keep = np.setdiff1d(np.arange(b.size), removed)
    # exactly the particles whose neighbour set changed were rebuilt
    changed = [i for i in keep if before[i] & set(removed)]
    np.testing.assert_array_equal(affected, changed)
    # a full rebuild on the remaining particles (same constraints) gives the same operator
    remap = -np.ones(b.size, dtype=int)
    remap[keep] = np.arange(keep.size)
    sel = np.isin(cons.ids, keep)
    cons2 = operators.Constraints.from_arrays(remap[cons.ids[sel]], cons.counts[sel],
                                              cons.directions[sel], keep.size, dim)
    ref = operators.build(b.points[keep], b.volumes[keep], h, constraints=cons2)
    i1, j1, w1 = op.weights()
    i2, j2, w2 = ref.weights()
    np.testing.assert_array_equal(np.diff(i1)[keep], np.diff(i2))
    np.testing.assert_array_equal(remap[j1], j2)
    np.testing.assert_array_equal(w1, w2)
    np.testing.assert_array_equal(op.constraint_weights()[keep], ref.constraint_weights())
    f = np.exp(b.points.sum(axis=1))
    got = op.laplacian(f)
    np.testing.assert_array_equal(got[keep], ref.laplacian(f[keep]))
    assert np.isnan(got[removed]).all()
    assert (op.neighbour_counts[removed] == 0).all() and not op.alive[removed].any()


def test_set_constraints_reassembles_only_those():
    b = geometry.box([1, 1, 1], counts=8)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0])
    before = op.weights()[2].copy()
    c = b.constraints(["z-"])
    op.set_constraints(c)
    ref = operators.build(b.points, b.volumes, 1.2 * b.spacing[0], constraints=c)
    np.testing.assert_array_equal(op.weights()[2], ref.weights()[2])
    indptr = op.weights()[0]
    untouched = np.setdiff1d(np.arange(b.size), c.ids)
    rows = np.concatenate([np.arange(indptr[i], indptr[i + 1]) for i in untouched])
    np.testing.assert_array_equal(op.weights()[2][rows], before[rows])


def test_singular_systems_are_reported_with_particle_and_remedy():
    b = geometry.box([0.01, 0.01, 0.01], counts=6)
    with pytest.raises(operators.OperatorError) as exc:
        operators.build(b.points, b.volumes, 1.0 * b.spacing[0])  # cubic, h/dx = 1: singular
    msg = str(exc.value)
    assert "particle 0 at [0. 0. 0.]" in msg
    assert "Remedy" in msg and "h/dx" in msg
    assert exc.value.particles.size > 0
    # the same cloud is fine at the default h/dx
    operators.build(b.points, b.volumes, operators.DEFAULT_H_OVER_DX * b.spacing[0])


def test_ill_conditioning_reported():
    b = geometry.box([1.0, 1.0], counts=8)
    with pytest.raises(operators.OperatorError, match="ill-conditioned"):
        operators.build(b.points, b.volumes, 1.2 * b.spacing[0], cond_limit=10.0)


def test_isolated_particle_after_removal_is_reported():
    b = geometry.box([1.0], counts=10)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0])
    with pytest.raises(operators.OperatorError, match="too few neighbours"):
        op.remove([1, 2, 3])  # particle 0 keeps only itself


@pytest.mark.parametrize("kwargs, match", [
    (dict(points=[[0.0, np.nan]] * 10, volumes=np.ones(10), h=1.0), "non-finite"),
    (dict(points=np.zeros((10, 2)), volumes=np.ones(10), h=0.0), "h: smoothing length"),
    (dict(points=np.zeros((10, 2)), volumes=np.ones(10), h=-1.0), "h: smoothing length"),
    (dict(points=np.zeros((10, 2)), volumes=np.ones(10), h=np.nan), "h: smoothing length"),
    (dict(points=np.zeros((10, 2)), volumes=np.ones(9), h=1.0), r"volumes: expected shape \(10,\)"),
    (dict(points=np.zeros((10, 2)), volumes=-np.ones(10), h=1.0), "volumes: must be positive"),
    (dict(points=np.zeros((3, 3)), volumes=np.ones(3), h=1.0), "too few"),
    (dict(points=np.zeros((10, 4)), volumes=np.ones(10), h=1.0), "shape"),
    (dict(points=np.zeros((10, 2)), volumes=np.ones(10), h=1.0, kernel="gauss"), "unknown kernel"),
])
def test_bad_input_raises_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        operators.build(**kwargs)


def test_bad_field_and_ids():
    b = geometry.box([1.0, 1.0], counts=6)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0])
    with pytest.raises(ValueError, match="expected shape"):
        op.laplacian(np.ones(5))
    with pytest.raises(ValueError, match="out of range"):
        op.remove([b.size])
    with pytest.raises(ValueError, match="gamma"):
        op.gradient(np.ones(b.size), gamma=np.ones(3))


def test_gradient_only_operator_equals_full_gradient():
    b = geometry.box([1, 1, 1], counts=8, jitter=0.2, seed=11)
    h = 1.2 * b.spacing[0]
    full = operators.build(b.points, b.volumes, h)
    grad = operators.build(b.points, b.volumes, h, gradient_only=True)
    f = np.exp(b.points @ [0.3, -1.0, 0.5])
    np.testing.assert_array_equal(grad.gradient(f), full.gradient(f))
    assert grad.storage_bytes < 0.6 * full.storage_bytes
    with pytest.raises(ValueError, match="gradient weights only"):
        grad.laplacian(f)


def test_set_volumes_equals_full_rebuild():
    b = geometry.box([1, 1, 1], counts=9, jitter=0.1, seed=4)
    h = 1.2 * b.spacing[0]
    op = operators.build(b.points, b.volumes, h)
    ids = np.array([40, 41, 100])
    vols = b.volumes.copy()
    vols[ids] *= 0.5
    affected = op.set_volumes(ids, vols[ids])
    ref = operators.build(b.points, vols, h)
    np.testing.assert_array_equal(op.weights()[2], ref.weights()[2])
    assert set(affected) == set(np.concatenate([op.neighbours(i) for i in ids]))
    with pytest.raises(ValueError, match="positive"):
        op.set_volumes([1], [0.0])


@pytest.mark.parametrize("dim,m", [(3, 1), (3, 2), (3, 4), (3, 5), (2, 3), (1, 2)])
def test_gradients_of_many_fields_equal_single_gradients_bitwise(dim, m, rng):
    """gradients(F): one pass for m fields (compile-time kernels for the common 3-D sizes, a
    generic one otherwise), each column bit-identical to gradient(F[:, c]); removed rows NaN."""
    b = geometry.box([1.0] * dim, counts=[9] * dim, jitter=0.2, seed=3)
    for gradient_only in (False, True):
        op = operators.build(b.points, b.volumes, 1.2 * b.spacing.max(), gradient_only=gradient_only)
        gone = [0, 7] if dim > 1 else [0]
        op.remove(gone)
        F = rng.standard_normal((b.size, m))
        G = op.gradients(F)
        assert G.shape == (m, b.size, dim)
        for c in range(m):
            np.testing.assert_array_equal(G[c], op.gradient(F[:, c]))
        assert np.isnan(G[:, gone]).all()
    with pytest.raises(ValueError, match="1 <= m <= 8"):
        op.gradients(np.zeros((b.size, 9)))


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_lattice_stencils_share_weights_and_change_only_round_off(dim):
    """With lattice_spacing every particle whose neighbourhood sits on the lattice -- boundary
    particles too, their constraint directions part of the key -- uses one stencil per
    distinct neighbourhood (few: interior + the layers near the faces, whose volumes, supports
    and constraints differ). Against per-particle weights: the same to round-off (with and
    without gamma), quadratics still exact."""
    n = {1: 30, 2: 16, 3: 12}[dim]
    b = geometry.box(np.ones(dim), counts=n)
    h = 1.2 * b.spacing[0]
    cons = b.constraints()
    own = operators.build(b.points, b.volumes, h, constraints=cons)
    st = operators.build(b.points, b.volumes, h, constraints=cons, lattice_spacing=b.spacing)
    assert own.stencil_count == 0 and own.stencil_of.size == 0
    on = st.stencil_of >= 0
    assert on.all()
    assert st.stencil_count <= 7**dim  # 3 layers per side (support 2.4 dx) + interior
    f = np.exp(b.points @ np.linspace(0.3, 0.9, dim))
    a, c = own.derivatives(f), st.derivatives(f)
    assert np.abs(a - c).max() <= 1e-10 * np.abs(a).max()
    gamma = np.random.default_rng(1).normal(size=(b.size, dim))
    a, c = own.derivatives(f, gamma), st.derivatives(f, gamma)
    assert np.abs(a - c).max() <= 1e-10 * np.abs(a).max()
    np.testing.assert_allclose(st.constraint_weights(), own.constraint_weights(), rtol=0,
                               atol=1e-10 * np.abs(own.constraint_weights()).max())
    q = (b.points**2).sum(axis=1)
    inner = np.ones(b.size, bool)
    inner[cons.ids] = False
    np.testing.assert_allclose(st.laplacian(q)[inner], 2.0 * dim, rtol=1e-10)  # (no gamma given)
    # the stencil weights are what the row stores: the matrix export agrees with apply
    L = st.laplacian_matrix()
    np.testing.assert_allclose(L @ f, st.laplacian(f), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("gradient_only", [False, True])
def test_symmetric_stencils_are_exactly_odd_even_and_summed_in_pairs(gradient_only):
    """Interior stencils are point-symmetric: their gradient weights are made exactly odd and
    their Hessian weights exactly even under o -> -o, and apply() sums each mirror pair once.
    Checked against the stored CSR weights applied as a plain sum (numpy, per row), and the
    derivatives of a cubic against its exact ones."""
    b = geometry.box(np.ones(3), counts=10)
    h = 1.2 * b.spacing[0]
    op = operators.build(b.points, b.volumes, h, constraints=b.constraints(), lattice_spacing=b.spacing,
                         gradient_only=gradient_only)
    indptr, idx, w = op.weights()
    centre = np.argmin(np.linalg.norm(b.points - 0.5, axis=1))
    row = slice(indptr[centre], indptr[centre + 1])
    off = np.rint((b.points[idx[row]] - b.points[centre]) / b.spacing).astype(int)
    mirror = {tuple(o): k for k, o in enumerate(off)}
    wr = w[row]
    d = 3
    for k, o in enumerate(off):
        m = mirror[tuple(-o)]
        np.testing.assert_array_equal(wr[m, :d], -wr[k, :d])  # exactly odd
        np.testing.assert_array_equal(wr[m, d:], wr[k, d:])   # exactly even
    f = np.sin(b.points @ [1.1, 0.7, 0.4]) + b.points[:, 0] ** 3
    D = op.derivatives(f)
    plain = np.stack([np.add.reduceat(w[:, q] * f[idx], indptr[:-1]) for q in range(w.shape[1])], axis=1)
    np.testing.assert_allclose(D, plain, rtol=0, atol=1e-12 * np.abs(plain).max())
    x = b.points
    g = np.stack([np.cos(x @ [1.1, 0.7, 0.4]) * c for c in (1.1, 0.7, 0.4)], axis=1)
    g[:, 0] += 3 * x[:, 0] ** 2
    inner = np.all((x > 3 * b.spacing) & (x < 1 - 3 * b.spacing), axis=1)
    assert np.abs(D[inner, :d] - g[inner]).max() < 0.05 * np.abs(g).max()  # O(dx^2), dx = 0.1
    G = op.gradients(np.c_[f, 2 * f])
    np.testing.assert_allclose(G[0], D[:, :d], rtol=0, atol=1e-12 * np.abs(plain).max())
    np.testing.assert_allclose(G[1], 2 * D[:, :d], rtol=0, atol=1e-12 * np.abs(plain).max())


def test_lattice_stencils_after_removal_equal_a_full_rebuild():
    """Stencil choice depends only on a particle's own neighbourhood: a local update after a
    removal equals a full rebuild on the remaining particles bit for bit."""
    b = geometry.box(np.ones(3), counts=12)
    h = 1.2 * b.spacing[0]
    op = operators.build(b.points, b.volumes, h, lattice_spacing=b.spacing)
    removed = np.flatnonzero(np.linalg.norm(b.points - [0.5, 0.5, 0.0], axis=1) < 0.3)
    op.remove(removed)
    ref = operators.build(b.points, b.volumes, h, removed=removed, lattice_spacing=b.spacing)
    np.testing.assert_array_equal(op.stencil_of >= 0, ref.stencil_of >= 0)  # ids: order found
    f = np.exp(b.points.sum(axis=1))
    np.testing.assert_array_equal(op.derivatives(f), ref.derivatives(f))
    np.testing.assert_array_equal(op.gradients(np.c_[f, f**2]), ref.gradients(np.c_[f, f**2]))


def test_jittered_cloud_gets_no_stencils():
    b = geometry.box(np.ones(3), counts=8, jitter=0.2, seed=2)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0], lattice_spacing=b.spacing)
    assert op.stencil_count == 0 and (op.stencil_of < 0).all()


@pytest.mark.parametrize("m", [1, 2, 3])
def test_fused_derivatives_and_gradients_equal_the_separate_passes_bit_for_bit(m):
    """One pass for derivatives(f) and a gradient-only operator's gradients of m fields: the
    same bits as the two calls (interior pairs, boundary rows, constraint rows), also after a
    removal; with rows that differ (another h) it falls back to the two calls."""
    b = geometry.box(np.ones(3), counts=9)
    h = 1.2 * b.spacing[0]
    cons = b.constraints()
    op = operators.build(b.points, b.volumes, h, constraints=cons, lattice_spacing=b.spacing)
    g = operators.build(b.points, b.volumes, h, gradient_only=True, lattice_spacing=b.spacing)
    rng = np.random.default_rng(m)
    f = np.exp(b.points @ [0.4, -0.2, 0.9]) + rng.normal(scale=1e-3, size=b.size)
    F = rng.normal(size=(b.size, m))
    for step in range(2):
        D, G = op.derivatives_and_gradients(f, g, F)
        np.testing.assert_array_equal(D, op.derivatives(f))
        np.testing.assert_array_equal(G, g.gradient_rows(F))
        assert op._same_rows[2]
        gone = np.flatnonzero(np.linalg.norm(b.points - [0.5, 0.5, 0.0], axis=1) < 0.25)
        op.remove(gone)
        g.remove(gone)
    other = operators.build(b.points, b.volumes, 1.3 * b.spacing[0], gradient_only=True)
    D, G = op.derivatives_and_gradients(f, other, F)
    assert not op._same_rows[2]
    np.testing.assert_array_equal(G, other.gradient_rows(F))


def test_neighbourhood_is_every_row_that_lists_the_particles():
    """neighbourhood(ids): the live rows whose neighbour list holds one of ids, found through
    the symmetric relation -- checked against a scan of every row; removed rows drop out."""
    b = geometry.box(np.ones(3), counts=8)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0], constraints=b.constraints(),
                         lattice_spacing=b.spacing)
    ids = np.array([0, 77, 300, 511])

    def scan():
        return np.array([i for i in range(b.size) if op.alive[i] and np.isin(op.neighbours(i), ids).any()])

    np.testing.assert_array_equal(op.neighbourhood(ids), scan())
    op.remove(np.array([1, 78]))
    np.testing.assert_array_equal(op.neighbourhood(ids), scan())
    assert 1 not in op.neighbourhood(ids) and 0 in op.neighbourhood(ids)


def test_gradients_on_listed_rows_are_the_full_ones_bit_for_bit():
    """derivatives_and_gradients(..., rows): the same bits as the full pass at the rows, 0 at
    the others; the derivatives of f untouched."""
    b = geometry.box(np.ones(3), counts=9)
    h = 1.2 * b.spacing[0]
    op = operators.build(b.points, b.volumes, h, constraints=b.constraints(), lattice_spacing=b.spacing)
    g = operators.build(b.points, b.volumes, h, gradient_only=True, lattice_spacing=b.spacing)
    rng = np.random.default_rng(3)
    f = rng.normal(size=b.size)
    F = rng.normal(size=(b.size, 2))
    D, G = op.derivatives_and_gradients(f, g, F)
    rows = np.sort(rng.choice(b.size, 100, replace=False))
    D2, G2 = op.derivatives_and_gradients(f, g, F, rows)
    np.testing.assert_array_equal(D2, D)
    np.testing.assert_array_equal(G2[rows], G[rows])
    others = np.setdiff1d(np.arange(b.size), rows)
    assert not G2[others].any()
    assert not op.derivatives_and_gradients(f, g, F, np.zeros(0, dtype=int))[1].any()


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_derivatives_without_cross_terms_are_the_full_ones_bit_for_bit(dim):
    """derivatives(f, gamma, cross): on the listed rows every component, elsewhere the gradient
    and the Hessian's diagonal, bit for bit as without ``cross``, and 0 for the mixed terms
    (1-D has none: all rows complete); also after a removal."""
    b = geometry.box(np.ones(dim), counts=[9, 8, 7][:dim])
    op = operators.build(b.points, b.volumes, 1.2 * float(b.spacing.max()), constraints=b.constraints(),
                         lattice_spacing=b.spacing)
    rng = np.random.default_rng(dim)
    f = np.exp(b.points @ rng.normal(size=dim)) + rng.normal(scale=1e-3, size=b.size)
    gamma = rng.normal(size=(b.size, dim))
    cross = rng.random(b.size) < 0.2
    for _ in range(2):
        full = op.derivatives(f, gamma)
        part = op.derivatives(f, gamma, cross=cross)
        live = op.alive
        np.testing.assert_array_equal(part[cross], full[cross])
        np.testing.assert_array_equal(part[~cross, : 2 * dim], full[~cross, : 2 * dim])
        if dim > 1:
            assert not part[live & ~cross, 2 * dim:].any()
        op.remove(np.flatnonzero(np.linalg.norm(b.points - 0.5, axis=1) < 0.2))
