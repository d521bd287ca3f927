"""The per-particle and per-column loops of the C++ core (cpp/physics_terms.cpp) against
independent numpy formulations of the same equations (PHYSICS.md eq. 1, §3.2, §4, §7.1)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msph.numerics import geometry
from msph import load_case
from msph.physics import energy, material
from msph.physics.boundary import Boundary
from msph.physics.columns import Columns

from operator_checks import on_threads

RNG = np.random.default_rng(11)


@pytest.mark.parametrize("name", ["gfrp-laser", "tacot-tc1", "cfrp-scan"])
@pytest.mark.parametrize("dim", [3, 2])
def test_stage_properties_equal_the_mixture_rules(name, dim):
    """The one-pass stage properties against the mixture rules written out in numpy: x_v from
    tau, cp and k_i mixed by mass fraction from numpy.interp of the tables, K = R diag(k) R^T on
    the body's axes (conductivity_tensor), h_g; also with a rotated material and temperatures
    beyond the tables. Virgin particles: x_v = 1 exactly, the virgin tables alone. (TACOT: k
    the same on all three axes; CFRP: on the second and third, which the core computes once.)"""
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


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("sets", [(0, 1, 2, 3, 4, 5, 6, 7, 8), (0, 0, 0, 0, 0, 0, 0, 0, 1),
                                  (0, 0, 1, 1, 1, 0, 0, 0, 2)])
def test_stage_mixture_of_tables_on_shared_and_own_nodes(threads, sets):
    """The core's stage asks mixture_properties for k and h_g alone (full=False: x_v and cp are
    not read), and it then searches the segments of the tables it reads only, one search per
    set of nodes (tables on the same nodes share it). The nine tables (cp_v, cp_c, k_v1..3,
    k_c1..3, h_g) on the sets of nodes ``sets`` names: each on its own; TACOT's (all but h_g
    on the nodes of cp_v, which is not read); and k_v on nodes of its own, k_c on cp's.
    Temperatures in runs that walk across segments, some virgin particles: k and h_g bitwise
    those of the full call, and the mixture of numpy.interp's values; on 1 and 2 threads
    (6,000 particles)."""
    import msph
    from msph import _core

    rng = np.random.default_rng(7)
    own = [np.sort(rng.uniform(250.0, 2500.0, m)) for m in (5, 4, 6, 3, 7, 5, 4, 6, 8)]
    nodes = [own[q] for q in sets]
    values = [rng.uniform(0.1, 2000.0, len(x)) for x in nodes]
    n = 6000
    T = np.repeat(rng.uniform(200.0, 2700.0, n // 20), 20) + np.tile(np.linspace(0.0, 300.0, 20), n // 20)
    rho_v, rho_c = 1900.0, 1400.0
    rho = rng.uniform(rho_c, rho_v, n)
    rho[::3] = rho_v
    rho[600:640] = rho_v  # (groups of four virgin lanes: the char tables left out)
    before = msph.get_max_threads()
    msph.set_num_threads(threads)
    try:
        full = _core.mixture_properties(T, rho, rho_v, rho_c, nodes, values)
        part = _core.mixture_properties(T, rho, rho_v, rho_c, nodes, values, full=False)
    finally:
        msph.set_num_threads(before)
    assert part[0] is None and part[1] is None
    np.testing.assert_array_equal(part[2], full[2])
    np.testing.assert_array_equal(part[3], full[3])
    xv = np.where(rho == rho_v, 1.0, (rho - rho_c) / (rho_v - rho_c) * rho_v / rho)
    ip = lambda q: np.interp(T, nodes[q], values[q])  # noqa: E731
    kref = np.stack([xv * ip(2 + a) + (1.0 - xv) * ip(5 + a) for a in range(3)], axis=1)
    np.testing.assert_allclose(part[2], kref, rtol=1e-12)
    np.testing.assert_allclose(part[3], ip(8), rtol=1e-12)
    # four particles at a time (a vector lane each) against each particle alone, bit for bit:
    # temperatures beyond the nodes, a NaN, and a table held at -0 (which 0 + v would make +0)
    values[8][0] = -0.0
    T[:40] = np.linspace(100.0, 3000.0, 40)
    T[7] = np.nan
    T[30:34] = 150.0
    for is_full in (True, False):
        got = _core.mixture_properties(T, rho, rho_v, rho_c, nodes, values, full=is_full)
        for i in [*range(300), *range(596, 644)]:
            one = _core.mixture_properties(T[i:i + 1], rho[i:i + 1], rho_v, rho_c, nodes, values, full=is_full)
            for g, o in zip(got, one):
                if g is not None:
                    assert g[i:i + 1].tobytes() == o.tobytes(), (is_full, i)
        assert np.signbit(got[3][30:34]).all()


@pytest.mark.parametrize("name", ["gfrp-laser", "tacot-tc1", "semi-infinite-flux"])
def test_energy_density_and_its_inverse(name):
    """E = rho h(T, rho) (the mixture rule, material.enthalpy) and T back from E by the core's
    Newton (any start, temperatures beyond the tables included): exact to round-off. Tabulated
    cp (GFRP, TACOT) and constant cp with rho_v = rho_c (semi-infinite-flux)."""
    m = material.from_spec(load_case(name).material)
    n = 2000
    T = RNG.uniform(250.0, 3500.0, n)
    rho = RNG.uniform(m.char.density, m.virgin.density, n)
    rho[:300] = m.virgin.density
    rho[300:400] = m.char.density
    rho[400:700:3] = m.virgin.density  # groups of four with virgin and other lanes
    E = energy.energy_density(m, T, rho)
    np.testing.assert_allclose(E, rho * m.enthalpy(T, rho), rtol=1e-13, atol=1e-9)
    for start in (300.0, 1000.0, 3000.0):
        Tg = np.full(n, start)
        it = energy.temperature(m, E, rho, Tg)
        np.testing.assert_allclose(Tg, T, rtol=1e-12)
        assert it <= 12
        # the core takes four particles at a time (their first evaluation as one vector, the
        # lanes it does not finish solved one by one after the next groups): bitwise what each
        # particle alone gets (groups of four virgin lanes leave the char table out)
        for i in range(700):
            one = np.array([start])
            energy.temperature(m, E[i:i + 1], rho[i:i + 1], one)
            assert one[0] == Tg[i], (start, i)
    # cp piecewise linear: between nodes h is a quadratic whose root the core takes from the
    # first evaluation. Temperatures inside a piece of both phases' cp, started nearby in the
    # same piece: one evaluation each, and T to a few ulps (the iterations' fixed point).
    tables = [t.T for t in (m.virgin.cp, m.char.cp) if not t.is_constant]
    nodes = np.unique(np.concatenate(tables)) if tables else np.array([250.0, 3500.0])
    j = RNG.integers(0, len(nodes) - 1, n)
    Tin = nodes[j] + RNG.uniform(0.2, 0.8, n) * (nodes[j + 1] - nodes[j])
    Ein = energy.energy_density(m, Tin, rho)
    Tg = Tin + 1e-3 * (nodes[j + 1] - nodes[j]) * RNG.uniform(-0.1, 0.1, n)
    T0 = Tg.copy()
    assert energy.temperature(m, Ein, rho, Tg) == 1
    np.testing.assert_allclose(Tg, Tin, rtol=4e-15)
    for i in range(700):
        one = T0[i:i + 1].copy()
        energy.temperature(m, Ein[i:i + 1], rho[i:i + 1], one)
        assert one[0] == Tg[i], i
    skip = np.zeros(n, dtype=bool)
    skip[::7] = True
    Tg = np.full(n, 500.0)
    energy.temperature(m, E, rho, Tg, skip)
    assert np.all(Tg[skip] == 500.0)


def columns_case(seed=5, counts=(4, 3, 9)):
    b = geometry.box([1e-3, 1.2e-3, 2e-3], counts=counts)
    cols = Columns(b.points, b.spacing[:-1])
    alive = np.ones(b.size, bool)
    z = b.points[:, -1]
    alive[(cols.column_of % 3 == 1) & (z < 0.5e-3)] = False  # ablated fronts
    alive[cols.column_of == 5] = False  # a column gone
    cols.set_alive(alive)
    return b, cols, alive, np.random.default_rng(seed)


@pytest.mark.parametrize("central", [True, False])
@pytest.mark.parametrize("counts", [(4, 3, 9), (22, 19, 17)])
def test_gas_flux_face_enthalpy_and_conservation(central, counts):
    """Per column (an independent loop from the back): the gas made below each face crosses
    it with the mean h_g of the two particles beside the face (central, the default) or that
    of the particle below (upwind); each particle gains (flux in) h_face(below) - (flux out)
    h_face(above); what leaves the front is what the column made, with the front's own h_g;
    and the particles' energy changes plus what leaves add up to zero. A body large enough for
    two threads (whole columns on each, split anywhere in its entries) gives the same bits on
    two threads as on one."""
    b, cols, alive, rng = columns_case(counts=counts)
    V = b.volumes * alive
    A = np.full(b.size, 0.37e-6)
    rdot = np.where(alive, -rng.uniform(0.0, 50.0, b.size), 0.0)
    hg = rng.uniform(1e5, 3e6, b.size)
    Qg, mdot, out = on_threads(1, lambda: cols.gas_flux(rdot, V, A, hg, central=central))
    if b.size > 4096:  # (kParallelMin: fewer entries run on one thread)
        assert not cols._last[cols._o.size // 2 - 1]  # (two threads' even split: inside a column)
        two = on_threads(2, lambda: cols.gas_flux(rdot, V, A, hg, central=central))
        assert all(np.array_equal(x, y) for x, y in zip((Qg, mdot, out), two))
    z = b.points[:, -1]
    for k, c in enumerate(np.unique(cols.column_of[cols.front])):
        ids = np.flatnonzero((cols.column_of == c) & alive)
        ids = ids[np.argsort(z[ids])]
        # h_face[pos]: the face between ids[pos - 1] and ids[pos]; h_face[0] the surface
        h_face = [hg[ids[0]]] + [0.5 * (hg[ids[q - 1]] + hg[ids[q]]) if central else hg[ids[q]]
                                  for q in range(1, ids.size)]
        F_below = 0.0
        for pos in range(ids.size - 1, -1, -1):
            p = ids[pos]
            F_above = F_below - rdot[p] * V[p]
            gain = (F_below * h_face[pos + 1] if pos + 1 < ids.size else 0.0) - F_above * h_face[pos]
            assert Qg[p] == pytest.approx(gain, rel=1e-12, abs=1e-12 * abs(F_above * hg[p]))
            assert mdot[p] == pytest.approx(F_above / A[p], rel=1e-12)
            F_below = F_above
        assert out[k] == pytest.approx(-np.sum(rdot[ids] * V[ids]) * hg[ids[0]], rel=1e-12)
    assert abs(Qg.sum() + out.sum()) <= 1e-12 * np.abs(out).sum()
    assert np.all(Qg[~alive] == 0)


def test_beer_lambert_cells_absorb_what_the_beam_loses():
    """Each column: the power absorbed by the cells from the front down is A I0 (1 - exp(-sum
    mu V/A)) in total, cell by cell A I (1 - exp(-mu V/A)) (an independent loop), and what is
    left at the back is I0 exp(-sum mu V/A)."""
    b, cols, alive, rng = columns_case(6)
    V = b.volumes * alive
    A = b.volumes / np.where(b.on_face("z-") | b.on_face("z+"), 0.5, 1.0) / b.spacing[-1]
    mu = rng.uniform(100.0, 5000.0, b.size)
    I0 = rng.uniform(1e5, 1e6, cols.front.size)
    q, passed = cols.beer_lambert(mu, V, A, I0)
    z = b.points[:, -1]
    for k, c in enumerate(cols.column_of[cols.front]):
        ids = np.flatnonzero((cols.column_of == c) & alive)
        ids = ids[np.argsort(z[ids])]
        I = I0[k]
        for p in ids:
            tr = np.exp(-mu[p] * V[p] / A[p])
            assert q[p] * V[p] == pytest.approx(A[p] * I * (1 - tr), rel=1e-12)
            I *= tr
        assert passed[k] == pytest.approx(I, rel=1e-12)
        tau = np.sum(mu[ids] * V[ids] / A[ids])
        assert np.sum(q[ids] * V[ids]) == pytest.approx(A[ids[0]] * I0[k] * (1 - np.exp(-tau)), rel=1e-12)


def test_face_heat_is_deposited_in_full_with_the_stencil_fractions():
    """A flux face's slots pass all their heat to their particles (the last live one takes
    the rest: exact), in the fractions of msph.numerics.conduction.face_fractions, weighted by K_bb/K_aa
    of the slot's particle."""
    from msph import case as casemod
    from msph.numerics import conduction

    b = geometry.box([2e-3, 2e-3, 3e-3], counts=(5, 5, 7))
    st = conduction.interior_stencil("cubic_spline", 1.2, b.spacing)
    fr = [conduction.face_fractions(st, a) for a in range(3)]
    faces = {f: casemod.FaceBC(type="flux", h_conv=10.0) for f in b.faces}
    bd = Boundary(b, faces, 300.0, fr)
    alive = np.ones(b.size, bool)
    bd.set_geometry(alive, b.on_face("z-"), b.volumes)
    s = bd.slots
    net = RNG.uniform(-1.0, 2.0, s["particle"].size)
    kp = RNG.uniform(0.2, 3.0, (b.size, 3))
    Rd = np.eye(3)
    Q = bd.deposit(net, kp, Rd, b.size)
    assert Q.sum() == pytest.approx(net.sum(), rel=1e-14)
    # one slot alone: its targets get F_m net
    one = np.zeros_like(net)
    i = int(np.flatnonzero((s["face"] == 4) & (s["particle"] == np.ravel_multi_index((2, 2, 0), b.shape)))[0])
    one[i] = 1.0
    Q = bd.deposit(one, kp, Rd, b.size)
    p = s["particle"][i]
    F = fr[2][:, 2] + (kp[p, 0] / kp[p, 2]) * fr[2][:, 0] + (kp[p, 1] / kp[p, 2]) * fr[2][:, 1]
    np.testing.assert_allclose(Q[[p, p + 1]], [F[0], 1.0 - F[0]], rtol=1e-14)
    assert abs(F.sum() - 1.0) < 1e-14
    assert Q.sum() == 1.0 and np.count_nonzero(Q) == 2


@pytest.mark.parametrize("name", ["gfrp-laser", "tacot-tc1"])
@pytest.mark.parametrize("threads", [1, 2])
def test_runs_of_equal_inputs_get_each_particle_its_own_result(name, threads):
    """mixture_properties and T from E copy the previous particle's result when its inputs
    are the same bit for bit (the cold bulk of a body). Every particle of sequences made of
    runs, neighbours differing in one input only (T, rho, E or the start temperature), must
    get exactly what a call for that particle alone gives; on 2 threads too (more than 4,096
    particles: the threads' shares start inside runs)."""
    import msph

    m = material.from_spec(load_case(name).material)
    rv, rc = m.virgin.density, m.char.density
    # the start temperature alone changes T from E's answer in its last bits: two starts (one
    # a piece away) whose solves differ, so that a copy that ignored the start would be seen
    T_true = np.linspace(450.0, 1450.0, 41)
    rho1 = np.full(41, 0.5 * (rv + rc))
    E1 = energy.energy_density(m, T_true, rho1)
    near, far = T_true + 1e-3, T_true + 300.0
    solve = lambda E, r, T0: (lambda T: (energy.temperature(m, E, r, T), T)[1])(np.array(T0, float))  # noqa: E731
    differ = np.flatnonzero(solve(E1, rho1, near) != solve(E1, rho1, far))
    assert len(differ) > 0
    j = differ[0]
    T, rho, E, T0 = [], [], [], []
    for run, (t, r, e, t0) in enumerate([(T_true[j], rho1[j], E1[j], near[j]),   # a run
                                         (T_true[j], rho1[j], E1[j], far[j]),    # the start only
                                         (T_true[j], rv, E1[j], near[j]),        # rho only
                                         (T_true[j] + 1e-9, rv, E1[j] * (1 + 1e-12), near[j]),  # T (properties), E (T from E)
                                         (T_true[j], rho1[j], E1[j], near[j])]):
        k = 1500 + 7 * run  # long runs, so that both threads' shares start inside one
        T += [t] * k; rho += [r] * k; E += [e] * k; T0 += [t0] * k
    T, rho, E, T0 = map(np.array, (T, rho, E, T0))
    T[1::613] = 300.0  # and single particles breaking the runs
    E[5::701] *= 1.0 + 1e-9
    before = msph.get_max_threads()
    msph.set_num_threads(threads)
    try:
        got = m.stage_properties(T, rho)
        Tg = T0.copy()
        energy.temperature(m, E, rho, Tg)
    finally:
        msph.set_num_threads(before)
    one = [m.stage_properties(T[i:i + 1], rho[i:i + 1]) for i in range(len(T))]
    for q in range(4):
        ref = np.concatenate([o[q] for o in one])
        np.testing.assert_array_equal(got[q], ref)
    ref = np.concatenate([solve(E[i:i + 1], rho[i:i + 1], T0[i:i + 1]) for i in range(len(T))])
    np.testing.assert_array_equal(Tg, ref)
