"""The flux-form conduction operator (msph.numerics.conduction, cpp/conduction.cpp; PHYSICS.md §7.1):
conservation, symmetry, MSPH accuracy, the folds at faces, jumps, stability, local updates."""

import itertools

import numpy as np
import pytest
from scipy.special import erfc

from msph.numerics import conduction as C
from msph.numerics import geometry, operators

from operator_checks import on_two_threads, rows_one_at_a_time

AXES = {1: [2], 2: [0, 2], 3: [0, 1, 2]}


def lattice_op(shape, dx, kernel="cubic_spline", h=1.2, face_odd=None, Rd=None, fronts=None, cap=C.CAP,
               mixed=False):
    dim = len(shape)
    dx = np.broadcast_to(np.asarray(dx, dtype=float), (dim,)).copy()
    st = C.interior_stencil(kernel, h, dx)
    Rd = np.eye(3)[AXES[dim]] if Rd is None else Rd
    op = C.Conduction(shape, [0] * dim, shape, dx, st, Rd, face_odd if face_odd is not None else [0] * (2 * dim), cap,
                      mixed=mixed)
    idx = np.array(list(itertools.product(*[range(n) for n in shape])))
    ncols = int(np.prod(shape[:-1])) if dim > 1 else 1
    fronts = np.zeros(ncols, dtype=np.int32) if fronts is None else np.asarray(fronts, dtype=np.int32)
    fz = fronts[np.ravel_multi_index(tuple(idx[:, :-1].T), shape[:-1])] if dim > 1 else np.zeros(len(idx), int)
    half = (idx == 0) | (idx == np.array(shape) - 1)
    half[:, -1] |= idx[:, -1] == fz
    V = np.prod(dx) * np.prod(np.where(half, 0.5, 1.0), axis=1)
    V = np.where(idx[:, -1] < fz, 0.0, V)
    dirichlet = np.zeros(len(idx), dtype=np.uint8)
    if face_odd is not None:
        for f, odd in enumerate(face_odd):
            if odd:
                a, side = f // 2, f % 2
                dirichlet |= (idx[:, a] == (0 if side == 0 else shape[a] - 1)).astype(np.uint8)
    op.set_geometry(fronts, dirichlet, V)
    op.build()
    return op, st, idx, idx * dx, V, dx


def kfield(n, k):
    return np.tile(np.asarray(k, dtype=float), (n, 1))


def random_temperatures(shape, seed):
    """A lattice operator of ``shape`` (spacing 1 mm) with random temperatures (300-350 K):
    (rng, op, idx, n, T, Tface (zeros), an orthotropic uniform k field)."""
    rng = np.random.default_rng(seed)
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3)
    n = len(V)
    return rng, op, idx, n, 300.0 + 50.0 * rng.random(n), np.zeros(2 * len(shape)), kfield(n, [0.9, 0.6, 0.35])




def ablated_body(dim, shape, seed):
    """A lattice operator of ``shape`` (spacing 1 mm; in 3-D with ablated columns) with random
    temperatures (300-350 K) and an orthotropic k halved in the front fifth (a jump: flat rows
    near it whose partners' minima let the cap act): (op, idx, n, rng, T, k, depth)."""
    fronts = np.r_[[0] * 200, [2] * 6, [1] * 100] if dim == 3 else None
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts)
    n = len(V)
    rng = np.random.default_rng(seed)
    T = 300.0 + 50.0 * rng.random(n)
    k = kfield(n, [0.9, 0.6, 0.35])
    depth = idx[:, -1]
    k[depth < shape[-1] // 5] *= 0.5
    return op, idx, n, rng, T, k, depth


@pytest.mark.parametrize("dim, shape, dx", [(1, (12,), 1e-3), (2, (9, 10), [1e-3, 0.8e-3]),
                                            (3, (7, 8, 9), [0.5e-3, 0.7e-3, 0.4e-3])])
def test_symmetric_conservative_and_quadratics_exact_with_face_fractions(dim, shape, dx):
    """Constant anisotropic K (principal axes along the box): the assembled matrix is
    symmetric, its rows sum to zero (the exchanges conserve heat), and with the boundary heat
    of every face deposited with face_fractions every row gives V K : Hess T exactly for a
    quadratic field -- faces, edges and corners included."""
    op, st, idx, x, V, dx = lattice_op(shape, dx)
    n = len(V)
    k = np.array([1.0, 2.0, 0.5])
    L = op.matrix(kfield(n, k)).toarray()
    assert np.abs(L - L.T).max() <= 1e-14 * np.abs(L).max()
    assert np.abs(L.sum(axis=1)).max() <= 1e-13 * np.abs(L).max()
    assert not op.averaged.any()  # a box: every fold is a mirror, no pair needs averaging
    kb = k[AXES[dim]]
    rng = np.random.default_rng(1)
    H = np.diag(rng.uniform(0.5, 2.0, dim))  # no mixed terms: what adiabatic-compatible faces allow
    g = rng.normal(size=dim)
    T = x @ g + 0.5 * np.einsum("na,ab,nb->n", x, H, x)
    rhs = L @ T
    grad = g + x @ H
    for a in range(dim):
        f = C.face_fractions(st, a)
        assert abs(f[:, a].sum() - 1.0) < 1e-15
        assert all(abs(f[:, b].sum()) < 1e-15 for b in range(dim) if b != a)
        for side in (0, 1):
            on = np.flatnonzero(idx[:, a] == (0 if side == 0 else shape[a] - 1))
            q = kb[a] * grad[on, a] * (-1.0 if side == 0 else 1.0)  # (K grad T).n_out
            A = V[on] / (0.5 * dx[a])
            F = f[:, a] + sum(kb[b] / kb[a] * f[:, b] for b in range(dim) if b != a)
            for m in range(f.shape[0]):
                tgt = idx[on].copy()
                tgt[:, a] += (1 if side == 0 else -1) * m
                np.add.at(rhs, np.ravel_multi_index(tuple(tgt.T), shape), F[m] * q * A)
    exact = np.sum(np.diag(H) * kb)
    assert np.abs(rhs / V - exact).max() <= 1e-10 * exact


@pytest.mark.parametrize("dim", [2, 3])
def test_interior_rows_are_the_msph_operator(dim):
    """With constant K the interior rows are exactly MSPH's V K : Hess T (the operator of
    msph.numerics.operators on the same lattice), here with a ply rotated about z (cross terms)."""
    shape = (11,) * dim
    dx = 1e-3
    ang = np.deg2rad(30.0)
    R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1.0]])
    Rd = R[AXES[dim]]
    op, st, idx, x, V, _ = lattice_op(shape, dx, Rd=Rd)
    kp = np.array([3.0, 1.0, 0.5])
    K = Rd @ np.diag(kp) @ Rd.T
    box = geometry.box([dx * (n - 1) for n in shape], counts=list(shape))
    mop = operators.build(box.points, box.volumes, 1.2 * dx, lattice_spacing=[dx] * dim)
    rng = np.random.default_rng(2)
    T = rng.normal(size=len(V))
    D = mop.derivatives(T)
    pairs = operators.hessian_pairs(dim)
    KH = sum((1.0 if a == b else 2.0) * K[a, b] * D[:, dim + p] for p, (a, b) in enumerate(pairs))
    Q = op.matrix(kfield(len(V), kp)) @ T
    # rows whose whole support is interior (MSPH rows nearer the faces see their half volumes)
    inner = np.all((idx >= 3) & (idx <= np.array(shape) - 4), axis=1)
    assert np.abs(Q[inner] / V[inner] - KH[inner]).max() <= 1e-9 * np.abs(KH[inner]).max()


def test_stencil_has_the_lattice_symmetry_exactly():
    st = C.interior_stencil("cubic_spline", 1.2, [1e-3, 1e-3, 1e-3])
    index = {tuple(o): k for k, o in enumerate(st.offsets)}
    for k, o in enumerate(st.offsets):
        for M in C._symmetries(3, st.spacing):
            Mi = np.rint(M).astype(int)
            assert np.array_equal(st.W[index[tuple(Mi @ o)]], M @ st.W[k] @ M.T)


def test_steady_layered_wall_is_exact_in_1d():
    """Series resistances: a wall of layers of different k between a flux q and a prescribed
    temperature is piecewise linear with a continuous flux; the path-harmonic pair
    conductances reproduce it to round-off (long pairs across an interface included), the
    endpoint harmonic mean would not (first order)."""
    n, dx, q, Tb = 41, 2.5e-4, 1e4, 300.0
    op, st, idx, x, V, _ = lattice_op((n,), dx, face_odd=[0, 1])
    z = x[:, 0]
    k = np.where(z < 0.0031, 0.2, np.where(z < 0.0061, 2.0, 0.5))
    L = op.matrix(np.repeat(k[:, None], 3, axis=1)).toarray()
    f = C.face_fractions(st, 0)
    b = np.zeros(n)
    b[: f.shape[0]] += f[:, 0] * q  # the flux into the front face, area 1
    rows = np.arange(n - 1)  # the last particle is held at Tb
    Tface = np.array([0.0, Tb])
    # L T + couplings (2 G Tb terms, on the diagonal of matrix() with zero face temperature)
    Q_of = lambda T: op.apply(T, np.repeat(k[:, None], 3, axis=1), op.row_minima(np.repeat(k[:, None], 3, axis=1)), Tface)[0]
    A = np.zeros((n - 1, n - 1))
    base = Q_of(np.r_[np.zeros(n - 1), Tb])
    for j in range(n - 1):
        e = np.zeros(n)
        e[j] = 1.0
        A[:, j] = (Q_of(np.r_[e[:-1], Tb]) - base)[rows]
    T = np.linalg.solve(A, -(base[rows] + b[rows]))
    # exact: node-centred cells, each particle's cell of its own k; between nodes i and i + 1
    # the resistance dx/2k_i + dx/2k_{i+1}
    R = np.zeros(n)
    for i in range(n - 2, -1, -1):
        R[i] = R[i + 1] + 0.5 * dx / k[i] + 0.5 * dx / k[i + 1]
    exact = Tb + q * R
    assert np.abs(T - exact[:-1]).max() <= 1e-9 * (exact.max() - Tb)


def contact_exact(z, t, z0, k1, c1, T1, k2, c2, T2):
    e1, e2 = np.sqrt(k1 * c1), np.sqrt(k2 * c2)
    Ti = (e1 * T1 + e2 * T2) / (e1 + e2)
    a1, a2 = k1 / c1, k2 / c2
    s = z - z0
    return np.where(s < 0, T1 + (Ti - T1) * erfc(-s / (2 * np.sqrt(a1 * t))),
                    T2 + (Ti - T2) * erfc(s / (2 * np.sqrt(a2 * t)))), Ti


def run_contact(shape, dx, axis, mat1, mat2, t_end, frac=0.5):
    """Two half-spaces (materials 1 below the interface plane, 2 above, along ``axis``) at
    T1 and T2 brought into contact, explicit Euler on the flux-form operator."""
    op, st, idx, x, V, dx = lattice_op(shape, dx)
    n = len(V)
    z = x[:, axis]
    z0 = 0.5 * (np.floor(frac * (shape[axis] - 1)) + np.floor(frac * (shape[axis] - 1)) + 1) * dx[axis]
    one = z < z0
    k = np.where(one[:, None], mat1[0], mat2[0]) * np.ones((n, 3))
    rc = np.where(one, mat1[1], mat2[1])
    T = np.where(one, mat1[2], mat2[2]).astype(float)
    L = op.matrix(k)
    lam = float(np.max(np.abs(L).sum(axis=1).A1 / (V * rc)))
    dt = 0.5 / lam
    steps = int(np.ceil(t_end / dt))
    dt = t_end / steps
    E0 = np.sum(V * rc * T)
    for _ in range(steps):
        T = T + dt * (L @ T) / (V * rc)
    return T, z, z0, k, rc, np.sum(V * rc * T) - E0


@pytest.mark.parametrize("dim, axis", [(1, 0), (2, 1), (2, 0), (3, 2), (3, 0)])
def test_contact_of_two_half_spaces(dim, axis):
    """Closed form: the interface temperature is constant, (e1 T1 + e2 T2)/(e1 + e2) with
    e = sqrt(k rho c), both sides are erfc profiles. Interface across (axis = z) and along
    the lattice's other axes; body long enough to be semi-infinite over the run; energy
    conserved to round-off."""
    n_axis = 81 if dim < 3 else 41
    dx = 2.5e-4 if dim < 3 else 5e-4
    shape = [5] * dim
    shape[axis] = n_axis
    mat1, mat2 = (0.2, 1.2e6, 500.0), (2.0, 2.0e6, 300.0)  # k, rho c, T0
    t_end = 2.0 if dim < 3 else 4.0
    T, z, z0, k, rc, dE = run_contact(tuple(shape), dx, axis, mat1, mat2, t_end)
    exact, Ti = contact_exact(z, t_end, z0, mat1[0], mat1[1], mat1[2], mat2[0], mat2[1], mat2[2])
    err = np.abs(T - exact).max()
    print(f"\ncontact {dim}-D axis {axis}: interface {Ti:.2f} K, max error {err:.3f} K of 200 K")
    assert abs(dE) <= 1e-10 * np.sum(rc) * 200 * dx**dim
    # a 10x jump in k: second order (test_contact_converges); 1-D/2-D on 81 particles across,
    # 3-D on 41 (1-D measured: 7.8, 2.1, 0.51 K on 41, 81, 161)
    assert err < (0.015 if n_axis == 81 else 0.04) * 200


def test_contact_converges():
    errs = []
    for n, dx in ((41, 5e-4), (81, 2.5e-4), (161, 1.25e-4)):
        T, z, z0, *_ = run_contact((n,), dx, 0, (0.2, 1.2e6, 500.0), (2.0, 2.0e6, 300.0), 2.0)
        exact, _ = contact_exact(z, 2.0, z0, 0.2, 1.2e6, 500.0, 2.0, 2.0e6, 300.0)
        errs.append(np.abs(T - exact).max())
    print(f"\ncontact errors {np.round(errs, 4).tolist()} K")
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.8) and errs[2] < 0.6


def layered_3d(kind, contrast, shape=(8, 8, 8), seed=3):
    rng = np.random.default_rng(seed)
    n = int(np.prod(shape))
    idx = np.array(list(itertools.product(*[range(s) for s in shape])))
    if kind == "random":
        return np.repeat(rng.choice([1.0, contrast], size=(n, 1)), 3, axis=1)
    if kind == "layer":
        return np.where(idx[:, 2:3] == 3, contrast, 1.0) * np.ones((n, 3))
    if kind == "thin-low":
        return np.where(idx[:, 2:3] == 3, 1.0 / contrast, 1.0) * np.ones((n, 3))
    if kind == "diagonal":
        return np.where((idx.sum(axis=1) < 10)[:, None], contrast, 1.0) * np.ones((n, 3))
    return np.exp(rng.uniform(0, np.log(contrast), size=(n, 3)))  # lognormal, anisotropic


def max_eigs(op, V, k):
    L = op.matrix(k).toarray()
    s = 1 / np.sqrt(V)
    ev = np.linalg.eigvalsh(0.5 * (L + L.T) * s[:, None] * s[None, :])
    return ev.max(), ev.min()


@pytest.mark.parametrize("kind", ["random", "layer", "thin-low", "diagonal", "lognormal"])
def test_no_growing_mode_for_rough_conductivity_fields(kind):
    """MSPH weights are not all positive. With the cap no growing mode appears for rough,
    layered or random conductivity fields (contrasts 2 to 100); without it (cap = inf) the
    same fields have modes growing as fast as the field diffuses."""
    shape = (8, 8, 8)
    op, st, idx, x, V, dx = lattice_op(shape, 1.0)
    raw, _, _, _, _, _ = lattice_op(shape, 1.0, cap=1e300)
    worst_capped, worst_raw = -np.inf, -np.inf
    for contrast in (2.0, 10.0, 100.0):
        k = layered_3d(kind, contrast, shape)
        hi, lo = max_eigs(op, V, k)
        worst_capped = max(worst_capped, hi / abs(lo))
        hi, lo = max_eigs(raw, V, k)
        worst_raw = max(worst_raw, hi / abs(lo))
    print(f"\n{kind}: largest eigenvalue / |most negative| with the cap {worst_capped:.2e}, without {worst_raw:.2e}")
    assert worst_capped <= 1e-12
    if kind in ("random", "layer", "diagonal", "lognormal"):
        assert worst_raw > 1e-3  # the cap is what makes the difference


def test_gershgorin_bound_holds():
    """The time-step check's bound: |lambda| <= 2 sum_j G+_ij / V_i with the largest k
    (positive_rate) for any field below that k."""
    shape = (7, 7, 7)
    op, st, idx, x, V, dx = lattice_op(shape, 1.0)
    kmax = np.array([10.0, 10.0, 10.0])
    bound = 2 * op.positive_rate(kmax).max()
    for kind in ("random", "layer", "lognormal"):
        k = np.minimum(layered_3d(kind, 10.0, shape), 10.0)
        _, lo = max_eigs(op, V, k)
        assert abs(lo) <= bound
    _, lo = max_eigs(op, V, np.full((len(V), 3), 10.0))
    print(f"\nbound {bound:.3f}, uniform field {abs(lo):.3f} (ratio {bound / abs(lo):.2f})")


@pytest.mark.parametrize("mixed", [False, True])
def test_local_update_equals_full_build(mixed):
    """After fronts move (a crater), re-assembling the rows near the changed columns gives
    the same operator as a full build, bit for bit (also with an off-diagonal K_xy that
    varies from cell to cell: turned plies)."""
    shape = (9, 9, 10)
    rng = np.random.default_rng(4)
    fronts = np.zeros(81, dtype=np.int32)
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts, mixed=mixed)
    k = np.exp(rng.normal(0, 0.3, size=(len(V), 3)))
    k12 = 0.4 * np.sqrt(k[:, 0] * k[:, 1]) * rng.uniform(-1, 1, size=len(V))
    if mixed:
        op.set_mixed(k12)
    for step in range(4):
        cols = rng.choice(81, size=3, replace=False)
        fronts[cols] += rng.integers(1, 3, size=3)
        ref, _, idx, _, V, _ = lattice_op(shape, 1e-3, fronts=fronts, mixed=mixed)
        if mixed:
            ref.set_mixed(k12)
        op.set_geometry(fronts, np.zeros(len(V), dtype=np.uint8), V)
        op.update(cols.astype(np.int32))
        A, B = op.matrix(k).toarray(), ref.matrix(k).toarray()
        assert np.array_equal(A, B)
        assert np.array_equal(op.assembled, ref.assembled)
    assert op.averaged.any()  # a crater: some pairs are averaged
    L = op.matrix(k).toarray()
    assert np.abs(L - L.T).max() <= 1e-15 * np.abs(L).max()
    assert np.abs(L.sum(axis=1)).max() <= 1e-13 * np.abs(L).max()
    hi, lo = max_eigs(op, np.where(V > 0, V, 1.0), k)
    assert hi <= 1e-12 * abs(lo)


@pytest.mark.parametrize("dim, shape", [(2, (11, 12)), (3, (13, 11, 12))])
def test_incremental_row_minima_equal_a_full_computation(dim, shape):
    """row_minima recomputes only the rows near cells whose k or liveness changed since its
    last call; after local patches, scattered single cells, a global change, NaN and removals
    (fronts moved) its results equal those of a fresh operator (a full computation), exactly."""
    rng = np.random.default_rng(11)
    ncols = int(np.prod(shape[:-1]))
    fronts = np.zeros(ncols, dtype=np.int32)
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts)
    n = len(V)
    # a rough field: contrasts within a support near 1 + CAP, so that the flags depend on
    # every cell of the boxes (a region cut too small changes them)
    k = kfield(n, [0.9, 0.6, 0.35]) * np.exp(rng.normal(0.0, 0.08, size=(n, 1)))
    k[(rng.random(n) < 0.5) | (idx[:, 0] >= shape[0] // 2)] = [0.9, 0.6, 0.35]  # half of it smooth
    for step in range(12):
        kind = step % 6
        if kind == 0:  # a local patch of char
            c = rng.integers(0, shape, size=dim)
            near = np.all(np.abs(idx - c) <= 1, axis=1)
            k[near] = [0.6, 0.4, 0.2]
        elif kind == 1:  # scattered single cells, slightly changed
            for i in rng.choice(n, size=3, replace=False):
                k[i] *= 1.0 + 0.05 * rng.random()
        elif kind == 2:
            pass  # nothing changed
        elif kind == 3:  # everything changes
            k = k * 1.01
        elif kind == 4:  # removals: fronts move
            cols = rng.choice(ncols, size=2, replace=False)
            fronts[cols] += 1
            _, _, _, _, V, _ = lattice_op(shape, 1e-3, fronts=fronts)
            op.set_geometry(fronts, np.zeros(n, dtype=np.uint8), V)
            op.update(cols.astype(np.int32))
        else:  # a NaN (compared as changed every time) and back
            k[rng.integers(n)] = np.nan if step < 8 else 0.5
        kmin, uni = op.row_minima(k)
        ref = lattice_op(shape, 1e-3, fronts=fronts)[0]
        rkmin, runi = ref.row_minima(k)
        assert np.array_equal(kmin, rkmin, equal_nan=True), step
        assert np.array_equal(uni, runi), step
    assert (uni == 2).any() and (uni < 2).any()
    # the farthest dependence: a cell c changes; the row w at 2r from it reads (for its flag)
    # a low cell L at 2r beyond it, 4r from c
    r = int(st.reach[0])
    op = lattice_op(shape, 1e-3)[0]
    k = kfield(n, [1.0, 1.0, 1.0])
    centre = np.array(shape) // 2
    at = lambda dxi: int(np.flatnonzero(np.all(idx == centre + np.r_[dxi, [0] * (dim - 1)], axis=1))[0])  # noqa: E731
    k[at(-2 * r)] = 0.5  # L
    w = at(0)
    assert op.row_minima(k)[1][w] == 1  # its own box is uniform, the cap could act (L)
    k[at(2 * r)] = 0.99  # c
    kmin, uni = op.row_minima(k)
    rkmin, runi = lattice_op(shape, 1e-3)[0].row_minima(k)
    assert uni[w] == 1 and np.array_equal(uni, runi) and np.array_equal(kmin, rkmin, equal_nan=True)


def _minima_by_definition(k, shape, reach, live, cap, axes=(True, True, True)):
    """kmin and uniform of row_minima from their definition, cell by cell: per row the box
    of the stencil's reach around it (cut at the body's edges), its live cells; kmin the
    smallest k of each principal axis there; uniform 1 where every live cell of the box has
    the row's k, 2 where moreover (1 + cap) x the smallest k over the box of twice the reach
    is at least the row's k, else 0 -- comparing the principal axes ``axes`` only (the
    others' kmin: NaN)."""
    d = len(shape)
    axes = np.asarray(axes, dtype=bool)
    K = np.where(live[:, None], k, np.inf).reshape(*shape, 3)
    Khi = np.where(live[:, None], k, -np.inf).reshape(*shape, 3)
    kmin, uni = np.empty_like(k), np.zeros(len(k), dtype=np.uint8)
    for i, x in enumerate(itertools.product(*[range(m) for m in shape])):
        box = lambda r: tuple(slice(max(0, x[a] - r[a]), min(shape[a], x[a] + r[a] + 1)) for a in range(d))  # noqa: E731
        lo = K[box(reach)].reshape(-1, 3).min(axis=0)
        hi = Khi[box(reach)].reshape(-1, 3).max(axis=0)
        lo2 = K[box(2 * reach)].reshape(-1, 3).min(axis=0)
        kmin[i] = np.where(axes, lo, np.nan)
        same = np.all(((lo == k[i]) & (hi == k[i]))[axes])
        uni[i] = (2 if np.all(((1.0 + cap) * lo2 >= k[i])[axes]) else 1) if same else 0
    return kmin, uni


@pytest.mark.parametrize("dim, shape", [(1, (30,)), (2, (20, 12)), (3, (20, 8, 12))])
def test_row_minima_against_their_definition(dim, shape):
    """row_minima (the sliding minima and maxima over the boxes, incremental) against
    _minima_by_definition on rough fields with uniform patches, a field that changes in
    places, and (2-D, 3-D) removed cells above moved fronts. 1-D and 2-D bodies compare only
    the principal axes along the body (the others' weights are zero: read_axes), here a
    field whose other axes vary where the body's do not."""
    rng = np.random.default_rng(3 + dim)
    ncols = int(np.prod(shape[:-1])) if dim > 1 else 1
    fronts = np.zeros(ncols, dtype=np.int32)
    if dim > 1:
        fronts[rng.choice(ncols, size=3, replace=False)] = [1, 2, 3]
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts)
    n = len(V)
    live = V > 0
    k = kfield(n, [0.9, 0.6, 0.35]) * np.exp(rng.normal(0.0, 0.08, size=(n, 1)))
    k[(rng.random(n) < 0.5) | (idx[:, 0] >= shape[0] // 2)] = [0.9, 0.6, 0.35]
    k[idx[:, -1] < 2, 1] *= 0.5  # one axis alone differs near the front
    axes = op.read_axes
    assert axes == {1: (False, False, True), 2: (True, False, True), 3: (True, True, True)}[dim]
    across = ~np.asarray(axes)
    k[:, across] *= 1.0 + 0.2 * rng.random((n, across.sum()))  # axes across the body: never read
    # a low plane in the smooth half: rows between the reach and twice the reach from it are
    # uniform but their partners' minima let the cap act (1)
    k[idx[:, 0] == shape[0] - 1] *= 0.5
    for step in range(3):
        kmin, uni = op.row_minima(k)
        rkmin, runi = _minima_by_definition(k, shape, np.asarray(st.reach), live, C.CAP, axes)
        assert np.array_equal(kmin, rkmin, equal_nan=True), step
        assert np.array_equal(uni, runi), step
        if step == 0:
            assert (uni == 0).any() and (uni == 1).any() and (uni == 2).any()
        k = k.copy()
        k[rng.choice(n, size=2, replace=False)] *= 1.1


@pytest.mark.parametrize("dim, shape", [(2, (71, 61)), (3, (17, 15, 19))])
def test_row_minima_on_two_threads_against_their_definition(dim, shape):
    """Bodies of more than 4,096 cells, where row_minima's passes run on the threads, each
    thread a contiguous range of cells that begins or ends inside a line (a run along the last
    axis): on two threads against _minima_by_definition, in full, then after changes at both
    ends of one line (one run, its first and last changed cells far apart), across the split
    between the threads' ranges, and nowhere."""
    rng = np.random.default_rng(11 + dim)
    fronts = np.zeros(int(np.prod(shape[:-1])), dtype=np.int32)
    fronts[rng.choice(len(fronts), size=4, replace=False)] = [1, 2, 3, 5]
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts)
    n = len(V)
    assert n > 4096 and (n // 2) % shape[-1] != 0
    live = V > 0
    k = kfield(n, [0.9, 0.6, 0.35])
    rough = (rng.random(n) < 0.3) & (idx[:, 0] < shape[0] // 2)  # rough half, smooth half
    k[rough] *= np.exp(rng.normal(0.0, 0.08, size=(rough.sum(), 1)))
    k[idx[:, 0] == shape[0] - 1] *= 0.5  # a low plane: the cap may act near it (uniform 1)
    line = np.flatnonzero(np.all(idx[:, :-1] == np.asarray(shape[:-1]) // 3, axis=1))
    assert len(line) == shape[-1]
    changes = [[], line[[0, -1]], [n // 2 - 1, n // 2], []]
    axes = op.read_axes
    for step, cells in enumerate(changes):
        k = k.copy()
        k[cells] *= 1.3
        kmin, uni = on_two_threads(lambda: op.row_minima(k))
        rkmin, runi = _minima_by_definition(k, shape, np.asarray(st.reach), live, C.CAP, axes)
        assert np.array_equal(kmin, rkmin, equal_nan=True), step
        assert np.array_equal(uni, runi), step
        if step == 0:
            assert (uni == 0).any() and (uni == 1).any() and (uni == 2).any() and (~live).any()


def _turn(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


def test_the_off_diagonal_component_is_the_turned_tensor():
    """Plies turned by other than quarter turns (use_mixed): a tensor K = R diag(k) R^T given
    in the lattice's frame as (K_xx, K_yy, K_zz) and K_xy gives the same operator as its
    principal frame R on every row whose pairs have one view (the interior; rows near the faces
    take the larger of two views per component, which depends on the frame), to round-off;
    sums of Q vanish (conservative) with views too; the assembled matrix (general path) equals
    apply (three-plus-one weighted sums); the symbol with k12 is the principal one."""
    shape = (11, 11, 9)
    k = np.array([10.0, 1.0, 0.5])
    R = _turn(30.0)
    K = R @ np.diag(k) @ R.T
    op_p, st, idx, x, V, dx = lattice_op(shape, 1e-3, Rd=R)
    op_m = lattice_op(shape, 1e-3, mixed=True)[0]
    n = len(V)
    kp, km, k12 = kfield(n, k), kfield(n, np.diag(K)), np.full(n, K[0, 1])
    c = x.mean(axis=0)
    T = 300.0 + 50.0 * np.exp(-((x - c) ** 2).sum(axis=1) / (2 * 2e-3 ** 2))
    Tf = np.zeros(6)
    Qp, _ = op_p.apply(T, kp, op_p.row_minima(kp), Tf)
    op_m.set_mixed(k12)
    bounds = op_m.row_minima(km)
    assert (bounds[1] == 2).all()
    Qm, _ = op_m.apply(T, km, bounds, Tf)
    one_view = ~op_p.averaged
    scale = np.abs(Qp).max()
    assert one_view.sum() > 100 and op_m.averaged.sum() == op_p.averaged.sum()
    assert np.abs(Qp - Qm)[one_view].max() < 1e-13 * scale
    assert abs(Qm.sum()) < 1e-13 * scale and abs(Qp.sum()) < 1e-13 * scale
    L = op_m.matrix(km).toarray()
    assert np.abs(L @ T - Qm).max() < 1e-12 * scale
    assert np.abs(L - L.T).max() < 1e-12 * np.abs(L).max()
    for sign in (1.0, -1.0):
        a = C.symbol_max(st, sign * k, R)
        b = C.symbol_max(st, sign * np.diag(K), np.eye(3), k12=sign * K[0, 1])
        assert abs(a - b) <= 1e-12 * abs(C.symbol_max(st, -k, R))
    # the rigorous bound with |K_xy| <= sqrt(K_xx K_yy)
    kb = np.append(np.diag(K), np.sqrt(K[0, 0] * K[1, 1]))
    _, lo = max_eigs(op_m, V, km)
    assert abs(lo) <= 2 * op_m.positive_rate(kb).max()


def test_off_diagonal_path_means_and_row_bounds():
    """K_xy enters the row bounds: a change of K_xy alone (a +45 beside a -45 ply: the same
    diagonal) makes exactly the rows that reach it non-uniform (their path means are then
    computed), incrementally as a fresh operator does; the pairs stay symmetric, a field
    linear in y gives 0 in every row away from the change, and there is no growing mode."""
    shape = (9, 9, 10)
    op, st, idx, x, V, dx = lattice_op(shape, 1.0, mixed=True)
    n = len(V)
    km = kfield(n, [5.5, 5.5, 0.8])
    k12 = np.where(idx[:, 2] < 5, 4.5, -4.5)
    op.set_mixed(np.full(n, 4.5))
    assert (op.row_minima(km)[1] == 2).all()
    op.set_mixed(k12)
    kmin, uni = op.row_minima(km)
    ref = lattice_op(shape, 1.0, mixed=True)[0]
    ref.set_mixed(k12)
    assert np.array_equal(uni, ref.row_minima(km)[1]) and np.array_equal(kmin, ref.row_minima(km)[0], equal_nan=True)
    r = int(st.reach[2])
    near = np.abs(idx[:, 2] - 4.5) < r + 0.5
    assert (uni[near] == 0).all() and (uni[~near] == 2).all()
    L = op.matrix(km).toarray()
    assert np.abs(L - L.T).max() < 1e-12 * np.abs(L).max()
    # a field linear in y: rows away from the change see only their own K_xy and carry
    # Q_i = V K : Hess T = 0; the exchanges across the change are bounded by the two plies'
    T = idx[:, 1].astype(float)
    Q = L @ T
    assert np.abs(Q[~near & ~op.averaged]).max() < 1e-12
    hi, lo = max_eigs(op, V, km)
    assert hi <= 1e-12 * abs(lo)


@pytest.mark.parametrize("dim, shape", [(1, (40,)), (3, (13, 11, 13))])
def test_apply_after_other_conductivities_equals_a_fresh_operator(dim, shape):
    """apply keeps the general blocks' a-major copies of k, 1/k and kmin between calls and
    rewrites them only where k (or kmin) changed bitwise. After a sequence of fields --
    a heated region that varies from cell to cell (general blocks) next to a jump, single
    cells changed, nothing changed, neighbours changed (the minima, not the row's k), everything
    changed, a NaN and back, a uniform field (no general blocks), the first one again, and
    minima small enough for the cap to act everywhere -- its exchanges equal, bitwise, those of
    a fresh operator taking every row alone (no blocks, no copies: rows_one_at_a_time)."""
    rng, op, idx, n, T, Tface, base = random_temperatures(shape, 3)
    depth = idx[:, -1]
    low, hot = depth < shape[-1] // 4, depth >= shape[-1] // 4
    k = base.copy()
    k[low] *= 0.5  # a jump next to the heated region
    k[hot] *= 1.0 + 0.3 * rng.random((hot.sum(), 3))
    f1 = k.copy()
    f1[rng.choice(np.flatnonzero(hot), 3, replace=False)] *= 1.05
    f2 = f1.copy()
    f2[hot & (idx.sum(axis=1) % 2 == 0)] *= 0.2  # every other heated cell: its neighbours' minima
    g = f2 * 1.01
    g[rng.integers(n)] = np.nan
    fields = [(k, None), (f1, None), (f1.copy(), None), (f2, None), (f2 * 1.01, None), (g, None),
              (base, None), (k, None), (k, 0.05)]
    for step, (field, shrink) in enumerate(fields):
        bounds = op.row_minima(field)
        if shrink is not None:  # the same k, smaller minima (the cap acts on every negative weight)
            bounds = (bounds[0] * shrink, bounds[1])
        Q, QD = op.apply(T, field, bounds, Tface)
        Qr, QDr = rows_one_at_a_time(lattice_op(shape, 1e-3)[0], T, field, bounds, Tface)
        assert np.array_equal(Q, Qr, equal_nan=True) and np.array_equal(QD, QDr, equal_nan=True), step
        if step == 0:
            assert (bounds[1] < 2).sum() > n // 4  # the varying field takes general rows
    if dim == 3:  # (in 1-D no weight is negative: the minima never act)
        assert not np.array_equal(Q, op.apply(T, k, op.row_minima(k), Tface)[0])


@pytest.mark.parametrize("dim, shape", [(1, (60,)), (2, (23, 21)), (3, (18, 17, 19))])
def test_path_means_around_a_patch_that_moves(dim, shape):
    """apply computes 1/k and the general blocks' copies by axis only in the bounding box of
    the rows that read them (uniform < 2) grown by the reach. A heated patch (k differing from
    cell to cell) that moves from call to call -- a corner, the far corner, the middle, a face,
    two patches at once, none -- leaves stale entries outside each box: the exchanges still
    equal, bitwise, those of a fresh operator taking every row alone, on 1 and 2 threads."""
    rng, op, idx, n, T, Tface, base = random_temperatures(shape, 29)
    shp = np.array(shape)
    w = np.maximum(shp // 4, 3)

    def patch(*corners):
        k = base.copy()
        for c in corners:
            lo = np.minimum(np.asarray(c), shp - w)
            inside = np.all((idx >= lo) & (idx < lo + w), axis=1)
            k[inside] *= 1.0 + 0.3 * rng.random((inside.sum(), 3))
        return k

    fields = [patch([0] * dim), patch(shp - w), patch(shp // 2 - w // 2), patch([0] * (dim - 1) + [shp[-1] // 2]),
              patch([0] * dim, shp - w), base, patch(shp // 3)]
    for step, field in enumerate(fields):
        bounds = op.row_minima(field)
        Q, QD = op.apply(T, field, bounds, Tface)
        Qr, QDr = rows_one_at_a_time(lattice_op(shape, 1e-3)[0], T, field, bounds, Tface)
        assert np.array_equal(Q, Qr) and np.array_equal(QD, QDr), step
        assert np.array_equal(Q, on_two_threads(lambda: op.apply(T, field, bounds, Tface)[0])), step
        if field is not base:  # rows that read path means, and rows that do not
            assert (bounds[1] < 2).any() and (bounds[1] == 2).any()


def test_blocked_interior_rows_equal_the_general_rows_and_threads_agree():
    """apply does runs of interior rows (uniform k over their reach) in vectorised blocks; the
    result agrees with the general row path (path means, per-term conductances: the same sums
    in another order) to round-off, and is bitwise the same on 1 and 2 threads."""
    shape = (18, 17, 19)  # > 4096 rows: the OpenMP loop runs in parallel
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=np.r_[[0] * 300, [2] * 6])
    n = len(V)
    rng = np.random.default_rng(5)
    T = 300.0 + 50.0 * rng.random(n)
    k = kfield(n, [0.9, 0.6, 0.35])
    k[idx[:, 0] < 4] *= 0.7  # a region that is not uniform
    kmin, uni = op.row_minima(k)
    assert (uni == 2).mean() > 0.5 and (uni < 2).any()
    Tface = np.zeros(6)
    Q1 = op.apply(T, k, (kmin, uni), Tface)[0]
    general = op.apply(T, k, (kmin, np.zeros_like(uni)), Tface)[0]
    scale = np.abs(op.matrix(k).toarray()).sum(axis=1) * 50.0
    assert np.abs(Q1 - general).max() <= 1e-12 * scale.max()
    assert np.array_equal(Q1, on_two_threads(lambda: op.apply(T, k, (kmin, uni), Tface)[0]))


@pytest.mark.parametrize("dim, shape", [(1, (40,)), (3, (18, 17, 19))])
def test_blocks_equal_the_rows_one_by_one_and_threads_agree(dim, shape):
    """apply does rows in vectorised blocks of eight (or four): consecutive rows of a column
    that share a term list, or else rows at the same depth in the next columns (near a face
    across z); interior blocks where a row's reach has its own k (uniform 2: three sums) and
    general blocks where it does not (a k that differs from cell to cell, as a heated
    temperature-dependent k gives: path means of eight rows at once). Every row keeps the
    operations and their order of the row-by-row path, so the results are bitwise the same:
    compared with the same operator applied to every other row only (set_active breaks every
    block, so each row is done alone), with flat (uniform 1), varying (0) and interior (2)
    rows, ablated columns and a cap that acts, and with k uniform; and bitwise the same on 1
    and 2 threads."""
    op, idx, n, rng, T, k, depth = ablated_body(dim, shape, 11)
    hot = depth >= 2 * shape[-1] // 3
    k[hot] *= 1.0 + 0.3 * rng.random((hot.sum(), 3))  # heated: k differs from cell to cell
    Tface = np.zeros(2 * dim)
    for field in (k, kfield(n, [0.9, 0.6, 0.35])):
        kmin, uni = op.row_minima(field)
        if field is k:
            assert (uni == 0).sum() > n // 3 and (uni == 1).any() and (uni == 2).any()
        else:
            assert (uni == 2).all()
        Q, QD = op.apply(T, field, (kmin, uni), Tface)
        alone, alone_d = rows_one_at_a_time(op, T, field, (kmin, uni), Tface)
        assert np.array_equal(Q, alone) and np.array_equal(QD, alone_d)
        # and the rows agree with the assembled matrix (another order of the same sums)
        L = op.matrix(field, kmin)
        scale = np.abs(L).sum(axis=1).A1 * 50.0
        assert np.abs(L @ T - Q).max() <= 1e-12 * scale.max()
        assert np.array_equal(Q, on_two_threads(lambda: op.apply(T, field, (kmin, uni), Tface)[0]))


@pytest.mark.parametrize("dim, shape", [(1, (40,)), (2, (15, 21)), (3, (18, 17, 19))])
def test_rows_alone_equal_the_matrix_conductances_summed_in_term_order(dim, shape):
    """A row done alone (no block: the crater's rows, each with its own term list) takes its
    three principal axes as the lanes of one vector (row_sums); the assembled matrix takes
    them one at a time (components, term_conductance). Its entries come in term order, so
    Q_i = sum_t G_it (T_j - T_i) from +0 in that order is the row's exchange computed the
    plain way: bitwise Q of the rows alone that read path means or caps -- with varying
    (uniform 0) and flat (1) rows, ablated columns (their own term lists, and pairs with two
    views) and a cap that acts; the interior rows (2: three weighted sums) to round-off."""
    op, idx, n, rng, T, k, depth = ablated_body(dim, shape, 23)
    hot = depth >= shape[-1] // 2
    # k varying along the paths on one axis only: the other lanes keep k_0, which is not the
    # harmonic mean of equal values for these k (1 / (1 / k) != k, also for k / 2; 2-D and 3-D)
    one_axis = kfield(n, [0.90045, 0.71592, 0.357805])
    for kv in (one_axis[0], one_axis[0] / 2):
        assert np.all(1.0 / (1.0 / kv) != kv)
    one_axis[depth < shape[-1] // 5] *= 0.5
    one_axis[hot, AXES[dim][0]] *= 1.0 + 0.3 * rng.random(hot.sum())
    k[hot] *= 1.0 + 0.3 * rng.random((hot.sum(), 3))
    for field in (k, one_axis):
        kmin, uni = op.row_minima(field)
        assert (uni == 0).sum() > n // 4 and (uni == 1).any() and (uni == 2).any()
        Q, QD = rows_one_at_a_time(op, T, field, (kmin, uni), np.zeros(2 * dim))
        assert not QD.any()  # (no prescribed temperatures)
        r, c, v = op._core.matrix(field, kmin)
        ref = np.zeros(n)
        for row, col, g in zip(r.tolist(), c.tolist(), v.tolist()):
            if row != col:  # (the diagonal comes last in each row)
                ref[row] += g * (T[col] - T[row])
        # (a row whose reach has its own k, uniform 2, takes three weighted sums instead)
        path = uni < 2
        assert np.array_equal(Q[path], ref[path])
        assert np.abs(Q - ref).max() <= 1e-12 * np.abs(T).max() * np.abs(v).max() * 50.0
    if dim == 3:
        assert op.averaged.any() and (~op.assembled).any()  # two views; removed rows


@pytest.mark.parametrize("dim, shape", [(2, (23, 21)), (3, (18, 17, 19))])
def test_general_blocks_in_the_transposed_window_equal_the_rows_one_by_one(dim, shape):
    """Where the last call did more general blocks across columns than along them (k varying
    near a face across z, whose term lists change with depth: a laser's face), apply reads
    copies of k, 1/k, kmin and T in the transposed window, where rows across columns are
    consecutive (blocks along columns then read them strided). The same operations in the same
    order: Q and Q_D bitwise those of the first call (the plain copies), of a fresh operator
    taking every row alone, and of 2 threads -- for a heated layer at the back face, then a
    patch elsewhere (another box: the copies' stale entries outside it are not read), then the
    layer again. A window too narrow for the transposed offsets (at most 4 reaches across)
    never takes them and agrees too."""
    fronts = np.r_[[0] * 200, [2] * 6, [1] * 100] if dim == 3 else None
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts)
    fresh = lattice_op(shape, 1e-3, fronts=fronts)[0]
    n = len(V)
    rng = np.random.default_rng(41)
    T = 300.0 + 50.0 * rng.random(n)
    Tface = np.zeros(2 * dim)
    base = kfield(n, [0.9, 0.6, 0.35])
    depth = idx[:, -1]
    layer, patch = base.copy(), base.copy()
    hot = depth >= shape[-1] - 3
    layer[hot] *= 1.0 + 0.3 * rng.random((hot.sum(), 3))
    inside = np.all((idx >= np.array(shape) // 3) & (idx < np.array(shape) // 3 + 5), axis=1)
    patch[inside] *= 1.0 + 0.3 * rng.random((inside.sum(), 3))
    assert op.general_blocks == (0, 0, False)
    for field in (layer, patch, layer):
        bounds = op.row_minima(field)
        Q1, QD1 = op.apply(T, field, bounds, Tface)
        first = op.general_blocks
        Q2, QD2 = op.apply(T, field, bounds, Tface)
        along, across, transposed = op.general_blocks
        assert (along, across) == first[:2]
        assert transposed == (across > along)
        if field is layer:
            assert transposed and across > 0 and (along > 0) == (dim == 3)  # (3-D: ablated columns)
        alone, alone_d = rows_one_at_a_time(fresh, T, field, bounds, Tface)
        for q, qd in ((Q1, QD1), (Q2, QD2)):
            assert np.array_equal(q, alone) and np.array_equal(qd, alone_d)
        two = on_two_threads(lambda: op.apply(T, field, bounds, Tface)[0])
        assert np.array_equal(two, alone) and op.general_blocks[2] == transposed
    narrow = shape[:-2] + (8, shape[-1])  # 8 = 4 reaches along the second last axis
    assert st.reach[dim - 2] == 2
    op, st, idx, x, V, dx = lattice_op(narrow, 1e-3)
    n = len(V)
    T = 300.0 + 50.0 * rng.random(n)
    k = kfield(n, [0.9, 0.6, 0.35])
    hot = idx[:, -1] >= narrow[-1] - 3
    k[hot] *= 1.0 + 0.3 * rng.random((hot.sum(), 3))
    bounds = op.row_minima(k)
    Q1 = op.apply(T, k, bounds, Tface)[0]
    Q2 = op.apply(T, k, bounds, Tface)[0]
    along, across, transposed = op.general_blocks
    assert across > along and not transposed
    assert np.array_equal(Q1, Q2) and np.array_equal(Q2, rows_one_at_a_time(op, T, k, bounds, Tface)[0])


@pytest.mark.parametrize("dim, shape", [(1, (40,)), (2, (15, 21)), (3, (18, 17, 19))])
def test_cold_bulk_blocks_give_exact_zeros(dim, shape):
    """Interior blocks whose reach holds one temperature bit for bit -- that of the window's
    last cell: the cold bulk the heat has not reached -- skip their sums and give Q = +0,
    Q_D = 0, which is what the sums give. Checked bit for bit, the sign of zero included,
    against the rows one by one (no blocks: every sum computed), next to a heated region and
    around one cell a nanokelvin warmer deep in the cold bulk (rows whose reach holds it are
    not cold: an exchange of 1e-9 K is not zero), with ablated columns and k heated from cell
    to cell; on 1 and 2 threads. The rows that must have been skipped (their whole reach box
    at T_c, from scipy's minimum filter) are most of the body."""
    from scipy.ndimage import minimum_filter

    fronts = np.r_[[0] * 200, [2] * 6, [1] * 100] if dim == 3 else None
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, fronts=fronts)
    n = len(V)
    rng = np.random.default_rng(23)
    Tc = 300.0
    depth = idx[:, -1]
    T = np.full(n, Tc)
    hot = depth < shape[-1] // 4
    T[hot] = Tc + 50.0 * rng.random(hot.sum())
    centre = np.ravel_multi_index(tuple((np.array(shape) * np.r_[[0.5] * (dim - 1), 0.7]).astype(int)), shape)
    T[centre] = Tc + 1e-9
    k = kfield(n, [0.9, 0.6, 0.35])
    k[hot] *= 1.0 + 0.3 * rng.random((hot.sum(), 3))
    kmin, uni = op.row_minima(k)
    Tface = np.zeros(2 * dim)
    Q, QD = op.apply(T, k, (kmin, uni), Tface)
    alone, alone_d = rows_one_at_a_time(op, T, k, (kmin, uni), Tface)
    bits = lambda a: a.view(np.int64)  # noqa: E731
    assert np.array_equal(bits(Q), bits(alone)) and np.array_equal(bits(QD), bits(alone_d))
    r = np.asarray(st.reach)
    cold = minimum_filter((T == Tc).reshape(shape), size=tuple(2 * r + 1), mode="nearest").ravel()
    assert cold.sum() > n // 3 and not cold[centre] and np.all(bits(Q[cold]) == 0)
    assert np.array_equal(bits(Q), bits(on_two_threads(lambda: op.apply(T, k, (kmin, uni), Tface)[0])))


def test_prescribed_temperature_face_is_an_odd_fold():
    """A linear field with T = T_b on a prescribed-temperature face: every row next to it
    (its exchanges with the face value and the face's particles included) gives 0 -- the odd
    fold T(-s) = 2 T_b - T(s) is exact for linear fields; the face's heat is in Q_D."""
    shape = (6, 7, 12)
    Tb = 400.0
    op, st, idx, x, V, dx = lattice_op(shape, 1e-3, face_odd=[0, 0, 0, 0, 1, 0])
    n = len(V)
    k = np.array([1.5, 1.5, 0.7])
    T = Tb + 2.0e4 * x[:, 2]
    Q, QD = op.apply(T, kfield(n, k), op.row_minima(kfield(n, k)), np.array([0, 0, 0, 0, Tb, 0.0]))
    rows = np.flatnonzero((idx[:, 2] > 0) & (idx[:, 2] < shape[2] - 3))  # away from the back face
    scale = np.abs(QD).max()
    assert np.abs(Q[rows]).max() <= 1e-12 * scale
    assert np.all(QD[idx[:, 2] > 3] == 0.0) and np.all(QD[idx[:, 2] == 1] < 0)  # heat goes to the face


def test_prescribed_temperature_converges_second_order():
    """A half-space whose surface is brought to T_s: T = T_s + (T_0 - T_s) erf(z / 2 sqrt(kappa t))
    (closed form). The odd fold leaves the row next to the face an O(1) truncation error
    for curved fields, which the solution feels at second order (measured)."""
    from scipy.special import erf

    k, rc, Ts, T0, t_end = 1.0, 1.0e6, 600.0, 300.0, 2.0
    kappa = k / rc
    errs = []
    for dx in (4e-4, 2e-4, 1e-4):
        n = int(round(0.02 / dx)) + 1
        op, st, idx, x, V, _ = lattice_op((n,), dx, face_odd=[1, 0])
        kk = np.full((n, 3), k)
        b = op.row_minima(kk)
        Tf = np.array([Ts, 0.0])
        dt = 0.2 * dx * dx / kappa
        steps = int(round(t_end / dt))
        T = np.full(n, T0)
        T[0] = Ts
        for _ in range(steps):
            T = T + dt * op.apply(T, kk, b, Tf)[0] / (V * rc)
            T[0] = Ts
        exact = Ts + (T0 - Ts) * erf(x[:, 0] / (2 * np.sqrt(kappa * t_end)))
        errs.append(np.abs(T - exact).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"\nprescribed surface temperature: errors {np.round(errs, 4).tolist()} K, orders {np.round(orders, 2).tolist()}")
    assert np.all(orders > 1.7) and errs[-1] < 2e-3 * (Ts - T0)


def test_face_fractions_second_order_all_in_the_face_particle_first_order():
    """The semi-infinite flux solution in 1-D with the boundary heat deposited by
    face_fractions (second order) and all of it in the face particle (first order)."""
    k, rc, q0, t_end = 1.0, 1.0e6, 1.0e5, 2.0
    kappa = k / rc
    res = {}
    for mode in ("fractions", "face particle"):
        errs = []
        for dx in (4e-4, 2e-4, 1e-4):
            n = int(round(0.02 / dx)) + 1
            op, st, idx, x, V, _ = lattice_op((n,), dx)
            L = op.matrix(np.full((n, 3), k))
            f = C.face_fractions(st, 0)[:, 0] if mode == "fractions" else np.array([1.0])
            src = np.zeros(n)
            src[: f.size] = f * q0
            dt = 0.2 * dx * dx / kappa
            steps = int(round(t_end / dt))
            T = np.full(n, 300.0)
            for _ in range(steps):
                T = T + dt * (L @ T + src) / (V * rc)
            zz = x[:, 0]
            s = 2 * np.sqrt(kappa * t_end)
            exact = 300 + 2 * q0 / k * np.sqrt(kappa * t_end) * (np.exp(-(zz / s) ** 2) / np.sqrt(np.pi) - zz / s * erfc(zz / s))
            errs.append(np.abs(T - exact).max())
        res[mode] = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
        print(f"\n{mode}: errors {np.round(errs, 4).tolist()} K, orders {np.round(res[mode], 2).tolist()}")
    assert np.all(res["fractions"] > 1.8)
    assert np.all(res["face particle"] < 1.2)
