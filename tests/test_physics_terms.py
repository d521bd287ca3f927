"""The per-particle terms of the energy equation computed by the C++ core (cpp/physics_terms.cpp)
against independent numpy formulations of the same equations (PHYSICS.md eq. 1, §3.4, §5)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msph import geometry, load_case, operators
from msph.physics import energy, material
from msph.physics.boundary import Boundary

RNG = np.random.default_rng(11)


def _conductivities(n, d):
    """R (d, 3): rows of a rotation for the body's axes, k (n, 3) > 0, and K = R diag(k) R^T
    (n, d, d) written out."""
    R = Rotation.from_euler("zyx", RNG.uniform(-np.pi, np.pi, 3)).as_matrix()[[0, 1, 2][:d] if d == 3 else
                                                                               [0, 2] if d == 2 else [2]]
    k = RNG.uniform(0.1, 5.0, (n, 3))
    return R, k, np.einsum("ai,bi,ni->nab", R, R, k)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_conduction_is_K_double_dot_hessian_plus_divK_dot_grad(d):
    n = 200
    R, kp, K = _conductivities(n, d)
    D = RNG.normal(size=(n, d + d * (d + 1) // 2))
    divK = RNG.normal(size=(n, d))
    H = np.zeros((n, d, d))  # the full Hessian from eq. (12)'s order
    for p, (a, b) in enumerate(operators.hessian_pairs(d)):
        H[:, a, b] = H[:, b, a] = D[:, d + p]
    ref = np.einsum("nab,nab->n", K, H) + np.einsum("na,na->n", divK, D[:, :d])
    np.testing.assert_allclose(energy.conduction(R, kp, D, divK), ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())


@pytest.mark.parametrize("axes", [[0, 1, 2], [0, 2], [2]])
def test_divergence_of_K_from_basis_gradients(axes):
    """div K for K = R diag(k) R^T with grad k_i = C grad F: against the divergence of the
    assembled tensor field, sum_b d K_ab / d x_b = sum_i R_ai R_bi d k_i / d x_b."""
    n, d = 100, len(axes)
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    for nb in (1, 2, 3):
        C = RNG.normal(size=(3, nb))
        G = RNG.normal(size=(n, nb + 1, d))  # basis gradients, then an unrelated field
        gk = np.einsum("ib,nbc->nic", C, G[:, :nb])  # (n, 3, d) gradients of k_i
        Rd = R[axes]
        ref = np.einsum("ai,bi,nib->na", Rd, Rd, gk)
        np.testing.assert_allclose(energy.divergence_of_K(R, C, G, axes), ref, rtol=1e-12, atol=1e-12)


def test_k_gradient_basis_reproduces_the_gradients_of_the_conductivities():
    """Constant phase conductivities (gfrp_epoxy): one basis field, the virgin fraction; the
    MSPH gradients of k_i equal C grad x_v to round-off (the operator is linear and exact on
    constants). Tabulated conductivities (TACOT): the k_i themselves, C = I (or one, isotropic)."""
    b = geometry.box(np.full(3, 0.01), counts=10)
    op = operators.build(b.points, b.volumes, 1.2 * b.spacing[0], gradient_only=True, lattice_spacing=b.spacing)
    for name in ("gfrp-laser", "tacot-tc1"):
        try:
            m = material.from_spec(load_case(name).material)
        except Exception as e:  # pragma: no cover - the case list is part of the package
            raise AssertionError(f"case {name}: {e}")
        x = b.points
        T = 400.0 + 8e4 * x[:, 2] + 3e4 * x[:, 0]
        rho = m.char.density + (m.virgin.density - m.char.density) * (0.5 + 40.0 * x[:, 1])
        kp = m.k_principal(T, rho)
        F, C = m.k_gradient_basis(kp, rho)
        direct = op.gradients(kp)  # (3, N, d)
        via = np.einsum("ib,bnc->inc", C, op.gradients(F))
        scale = np.abs(direct).max()
        assert scale > 0
        np.testing.assert_allclose(via, direct, rtol=0, atol=1e-11 * scale)
        if all(k.is_constant for k in (*m.virgin.k, *m.char.k)):
            assert F.shape[1] == 1


@pytest.mark.parametrize("c", [1, 2, 3])
def test_collocation_solves_the_flux_conditions(c):
    """gamma from the c x c system, against numpy.linalg.solve, and afterwards the flux
    conditions hold: (K grad T) . n_k = q_k with grad T from the completed D."""
    n, d, nc, m = 50, 3, 9, 30
    bd = Boundary.__new__(Boundary)  # only the slot geometry is needed here
    bd.dim = d
    bd.counts = np.zeros(n, dtype=np.int8)
    bd.dirs = np.zeros((n, d, d))
    ids = np.sort(RNG.choice(n, m, replace=False)).astype(np.int64)
    bd.counts[ids] = c
    for i in ids:
        Q, _ = np.linalg.qr(RNG.normal(size=(d, d)))
        bd.dirs[i] = Q.T  # orthonormal outward normals, row k
    R, kp, K = _conductivities(n, d)
    CW = RNG.normal(size=(n, d, nc))
    D0 = RNG.normal(size=(n, nc))
    q = RNG.normal(size=(m, d)) * 1e3
    D = D0.copy()
    gamma = bd.collocate(D, CW, R, kp, q, ids)
    for r, i in enumerate(ids):
        nK = bd.dirs[i, :c] @ K[i]
        M = nK @ CW[i, :c, :d].T
        g = np.linalg.solve(M, q[r, :c] - nK @ D0[i, :d])
        np.testing.assert_allclose(gamma[r, :c], g, rtol=1e-9, atol=1e-9 * np.abs(g).max())
        assert (gamma[r, c:] == 0).all()
        np.testing.assert_allclose(D[i], D0[i] + gamma[r, :c] @ CW[i, :c], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(nK @ D[i, :d], q[r, :c], rtol=1e-9, atol=1e-9 * np.abs(q).max())
    untouched = np.setdiff1d(np.arange(n), ids)
    np.testing.assert_array_equal(D[untouched], D0[untouched])
    # cross: the mixed second derivatives completed only on those rows (D0 leaves them 0 elsewhere)
    cross = RNG.random(n) < 0.5
    D0c = D0.copy()
    D0c[~cross, 2 * d:] = 0.0
    Dc = D0c.copy()
    bd.collocate(Dc, CW, R, kp, q, ids, cross)
    np.testing.assert_array_equal(Dc[cross], D[cross])
    np.testing.assert_array_equal(Dc[~cross, : 2 * d], D[~cross, : 2 * d])
    assert not Dc[~cross, 2 * d:].any()
    with pytest.raises(ValueError, match="constraints"):
        bd.collocate(D, CW, R, kp, q[:1], np.array([untouched[0]]))


@pytest.mark.parametrize("name", ["gfrp-laser", "tacot-tc1"])
@pytest.mark.parametrize("dim", [3, 2])
def test_stage_properties_equal_the_mixture_rules(name, dim):
    """The one-pass stage properties against the mixture rules written out in numpy: x_v from
    tau, cp and k_i mixed by mass fraction from numpy.interp of the tables, K = R diag(k) R^T on
    the body's axes (conductivity_tensor), h_g; also with a rotated material and temperatures
    beyond the tables. Virgin particles: x_v = 1 exactly, the virgin tables alone."""
    m = material.from_spec(load_case(name).material)
    m.rotation = Rotation.from_euler("zyx", [0.4, 0.2, -0.9]).as_matrix()
    n = 500
    T = RNG.uniform(200.0, 4000.0, n)
    rho = RNG.uniform(m.char.density, m.virgin.density, n)
    virgin = RNG.random(n) < 0.3
    rho[virgin] = m.virgin.density

    def interp(p, x):
        return np.full(x.shape, p.v) if p.is_constant else np.interp(x, p.T, p.v)

    dv = m.virgin.density - m.char.density
    xv = ((rho - m.char.density) / dv if dv else np.ones(n)) * m.virgin.density / rho
    mix = lambda pv, pc: xv * interp(pv, T) + (1 - xv) * interp(pc, T)  # noqa: E731
    kp = np.stack([mix(a, b) for a, b in zip(m.virgin.k, m.char.k)], axis=1)
    axes = {3: [0, 1, 2], 2: [0, 2]}[dim]
    Rd = m.rotation[axes]
    K = np.einsum("ai,bi,ni->nab", Rd, Rd, kp)
    np.testing.assert_allclose(m.conductivity_tensor(kp, dim), K, rtol=1e-13, atol=1e-13 * np.abs(K).max())
    got = m.stage_properties(T, rho)
    for g, ref in zip(got, (xv, mix(m.virgin.cp, m.char.cp), kp, interp(m.gas_h, T))):
        np.testing.assert_allclose(g, ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_array_equal(got[0][virgin], 1.0)
    np.testing.assert_array_equal(got[1][virgin], interp(m.virgin.cp, T[virgin]))


@pytest.mark.parametrize("eta", [0.0, 0.7])
@pytest.mark.parametrize("laser", [False, True])
def test_energy_rate_equals_the_terms_of_eq_1(eta, laser):
    """q = cond + (h_g - hbar) drho/dt + mdot dh_g/dz (+ q_laser), dT/dt = q/(rho cp), held
    particles 0: against Material.hbar (numpy) and the terms written out; eta > 0 uses the gas
    density from the molar mass table."""
    m = material.from_spec(load_case("tacot-tc1").material)
    m.eta = eta
    if m.gas_molar_mass is None:
        from msph.physics.properties import Property
        m.gas_molar_mass = Property([[300.0, 0.02], [2000.0, 0.015]])
    n = 400
    T = RNG.uniform(250.0, 3500.0, n)
    rho = RNG.uniform(m.char.density, m.virgin.density, n)
    cp = m.cp(T, rho)
    hg = m.gas_h(T)
    cond, rdot, mdot = RNG.normal(size=(3, n)) * [[1e6], [-5.0], [0.1]]
    rdot[RNG.random(n) < 0.3] = 0.0  # not reacting, no gas: terms skipped, still 0
    mdot[RNG.random(n) < 0.3] = 0.0
    G = RNG.normal(size=(n, 2, 3)) * 1e5
    q_vol = RNG.uniform(0, 1e7, n) if laser else None
    hold = RNG.random(n) < 0.1
    q, dTdt = energy.rate(m, cond, T, rho, cp, hg, rdot, mdot, G, 5, q_vol, hold)
    ref = cond + (hg - m.hbar(T, hg)) * rdot + mdot * G[:, 1, 2] + (q_vol if laser else 0.0)
    np.testing.assert_allclose(q, ref, rtol=1e-11, atol=1e-9 * np.abs(ref).max())
    np.testing.assert_allclose(dTdt, np.where(hold, 0.0, ref / (rho * cp)), rtol=1e-11,
                               atol=1e-9 * np.abs(ref / (rho * cp)).max())
    m.reactions = []  # no reactions: conduction (+ laser) only
    q, _ = energy.rate(m, cond, T, rho, cp, hg, rdot, mdot, G, 5, q_vol, hold)
    np.testing.assert_array_equal(q, cond + (q_vol if laser else 0.0))


def test_slot_fluxes_on_exchanging_rows_equal_the_flux_conditions_everywhere():
    """q_net per slot against the face conditions written out for every constrained particle:
    flux + radiation on the front, convection on the back, adiabatic sides (0 without being
    computed), and an absorbed flux reaching an adiabatic row too; the power terms of
    energy_terms sum to the same totals as over every slot."""
    from solver_cases import base_case
    from msph import case as casemod
    from msph.solver import Simulation
    raw = base_case(dim=3, lengths=[0.004, 0.004, 0.004], spacing=5e-4, T0=350.0,
                    front={"type": "flux", "flux": [[0.0, 1e4], [1.0, 3e4]], "radiation": True},
                    back={"type": "flux", "h_conv": 25.0, "T_inf": 290.0})
    sim = Simulation(casemod.validate(raw))
    bd, ids = sim.boundary, sim.cons_ids
    T = RNG.uniform(300.0, 900.0, sim.box.size)
    eps = RNG.uniform(0.5, 0.9, sim.box.size)
    extra = np.zeros((ids.size, 3))
    hit = RNG.choice(ids.size, 20, replace=False)
    extra[hit, 0] = RNG.uniform(1e3, 1e5, hit.size)
    for ex in (None, extra):
        q_net, exchange = bd.slot_fluxes(0.5, T, eps, ids, ex)
        ref_in = np.zeros((ids.size, 3))
        ref_loss = np.zeros((ids.size, 3))
        for r, i in enumerate(ids):
            for k in range(bd.counts[i]):
                face = bd.face_list[bd.slot_face[i, k]]
                if face == "z-":
                    ref_in[r, k] = 2e4
                    ref_loss[r, k] = eps[i] * 5.6697e-8 * (T[i] ** 4 - 350.0**4)  # PATO's sigma
                elif face == "z+":
                    ref_loss[r, k] = 25.0 * (T[i] - 290.0)
                if ex is not None:
                    ref_in[r, k] += ex[r, k]
        np.testing.assert_allclose(q_net, ref_in - ref_loss, rtol=1e-12, atol=1e-9)
        rows, e_in, e_loss = bd.energy_terms(exchange)
        assert rows.size < ids.size  # the adiabatic sides are left out
        a = bd.area[ids]
        np.testing.assert_allclose(e_in.sum(), (ref_in * a).sum(), rtol=1e-12)
        np.testing.assert_allclose(e_loss.sum(), (ref_loss * a).sum(), rtol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_collocation_skips_only_rows_whose_gamma_is_zero(angle):
    """collocation_rows leaves out the adiabatic rows whose slot normals are principal axes of
    K (gamma = 0 exactly there): the completed D equals the one collocated on every row to
    round-off. With plies rotated about z the lateral normals are oblique and stay in."""
    from solver_cases import base_case
    from msph import case as casemod
    from msph.solver import Simulation
    mat = {"ply_angle_deg": angle,
           "virgin": {"density": 1000.0, "cp": 1000.0, "k_principal": [3.0, 1.0, 0.5]},
           "char": {"density": 1000.0, "cp": 1000.0, "k_principal": [3.0, 1.0, 0.5]}}
    raw = base_case(dim=3, lengths=[0.004] * 3, spacing=5e-4, material=mat,
                    front={"type": "flux", "flux": 1e5, "radiation": True})
    sim = Simulation(casemod.validate(raw))
    bd, ids, m = sim.boundary, sim.cons_ids, sim.material
    x = sim.box.points
    T = 300 + 2e4 * x[:, 2] ** 2 + 1e3 * np.sin(900 * x[:, 0]) + 5e3 * x[:, 1]
    kp = m.stage_properties(T, sim.rho)[2]
    R = m.body_rotation(3)
    q_net, exchange = bd.slot_fluxes(0.0, T, np.full(T.size, 0.8), ids)
    D0 = sim.op.derivatives(T)
    full, part = D0.copy(), D0.copy()
    bd.collocate(full, sim.CW, R, kp, q_net, ids)
    c = bd.collocation_rows(ids, R, exchange[0])
    bd.collocate(part, sim.CW, R, kp, q_net[c], ids[c])
    assert c.size < ids.size  # rows are skipped
    for q in range(full.shape[1]):
        np.testing.assert_allclose(part[:, q], full[:, q], rtol=0, atol=1e-12 * np.abs(full[:, q]).max())
    lateral = np.isin(ids, np.flatnonzero(sim.box.on_face("x-") | sim.box.on_face("y+")))
    front = np.isin(np.arange(ids.size), exchange[0])
    assert front.any() and np.isin(np.flatnonzero(front), c).all()
    if angle == 0.0:
        np.testing.assert_array_equal(c, exchange[0])  # every normal is a principal axis
    else:
        assert np.isin(np.flatnonzero(lateral), c).all()


def test_cross_terms_of_K_only_with_rotated_principal_axes():
    """K = R diag(k) R^T has off-diagonal terms on the body's axes unless its rows there have
    disjoint supports: plies rotated about z mix x and y (3-D) but not x and z (2-D)."""
    m = material.from_spec(load_case("gfrp-laser").material)
    assert not m.k_has_cross_terms(3) and not m.k_has_cross_terms(2)
    m.rotation = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    assert m.k_has_cross_terms(3) and not m.k_has_cross_terms(2)
    K = m.conductivity_tensor(np.array([[3.0, 1.0, 0.5]]), 3)[0]
    assert K[0, 1] != 0 and K[0, 2] == 0 and K[1, 2] == 0
