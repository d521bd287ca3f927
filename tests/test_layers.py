"""Layered bodies (``[[layers]]``, msph.physics.layers): series resistances, contact
conductance, a transient two-layer wall against an independent finite-volume computation and
the contact of two half-spaces against its closed form, the 3-D stack against the 1-D one,
layup symmetries, and the input checks."""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np
import pytest
from scipy.special import erfc

from msph import case as casemod
from msph.solver import Simulation

import laminate_fv_reference as fv3d
from operator_checks import on_two_threads, rows_one_at_a_time
from run_cases import ablating_case, differences


def solid(name, rho, cp, k, eps=0.0, k_principal=None):
    ph = {"density": rho, "cp": cp, "emissivity": eps}
    if k_principal is not None:
        ph["k_principal"] = k_principal
    else:
        ph["k"] = k
    return {"name": name, "virgin": dict(ph), "char": dict(ph)}


A = solid("A", 1000.0, 1000.0, 1.0)
B = solid("B", 2000.0, 500.0, 10.0)
C = solid("C", 1500.0, 800.0, 0.2)


def wall(n, layers, front, back, T0=300.0, dt=1e-3, end=1e-2, dim=1, probes=None):
    """A case dict: a wall of depth 0.01 m, ``n`` particles through it (3-D: 5 x 5 columns at
    the same spacing)."""
    L = 0.01
    lateral = [4 * L / (n - 1)] * (dim - 1)
    geo = {"dim": dim, "lengths": [*lateral, L], "counts": [*(5 for _ in lateral), n]}
    raw = {"name": "wall", "initial_temperature": T0, "geometry": geo, "material": copy.deepcopy(A),
           "layers": copy.deepcopy(layers), "boundary": {"front": front, "back": back},
           "time": {"dt": dt, "end": end}}
    if probes:
        raw["probes"] = probes
    return raw


def steady(sim):
    """The steady state of the real solver's rates (affine in T for constant properties):
    Newton with the Jacobian by columns."""
    T0 = sim.T.copy()
    z = np.zeros(T0.size)
    free = np.flatnonzero(~sim.boundary.dirichlet)
    r0 = sim.rates(T0, sim.rho, z, 0.0).dEdt
    J = np.empty((free.size, free.size))
    for c, i in enumerate(free):
        T = T0.copy()
        T[i] += 1.0
        J[:, c] = (sim.rates(T, sim.rho, z, 0.0).dEdt - r0)[free]
    T = T0.copy()
    T[free] -= np.linalg.solve(J, r0[free])
    return T


HOT = {"type": "temperature", "temperature": 400.0}
COLD = {"type": "temperature", "temperature": 300.0}


@pytest.mark.parametrize("contact", [None, 500.0, 5000.0])
def test_steady_three_layer_wall_is_series_resistances(contact):
    """T(z) of a steady wall A | B | C between 400 K and 300 K: the series resistances
    sum t_i / k_i + 1 / h_c, exact (round-off) at every particle; the particle on an interface
    carries the temperature of the back side of the contact (with perfect contact, the
    interface temperature). Before the path means went by half cells (a blended interface
    cell) it read 384.23 K here where the interface is at 383.87 K."""
    layers = [{"thickness": 0.0025}, {"thickness": 0.005, "material": B},
              {"thickness": 0.0025, "material": C}]
    if contact is not None:
        layers[1]["contact_conductance"] = contact
        layers[2]["contact_conductance"] = 2 * contact
    c = casemod.validate(wall(41, layers, HOT, COLD))
    sim = Simulation(c)
    T = steady(sim)
    z = sim.box.points[:, -1]
    t = [0.0025, 0.005, 0.0025]
    k = [1.0, 10.0, 0.2]
    Rc = [0.0, 0.0] if contact is None else [1 / contact, 1 / (2 * contact)]
    q = 100.0 / (sum(ti / ki for ti, ki in zip(t, k)) + sum(Rc))
    # the exact profile, left and right limits at the interfaces
    z1, z2 = 0.0025, 0.0075
    T1a = 400 - q * z1 / k[0]
    T1b = T1a - q * Rc[0]
    T2a = T1b - q * (z2 - z1) / k[1]
    T2b = T2a - q * Rc[1]
    ex = np.where(z < z1, 400 - q * z / k[0], np.where(z < z2, T1b - q * (z - z1) / k[1], T2b - q * (z - z2) / k[2]))
    off = sim.body.part >= 0
    err = np.abs(T - ex)[off].max()
    print(f"\nsteady wall, contact {contact}: max error off the interfaces {err:.2e} K of 100 K; "
          f"interfaces {T[~off].round(3).tolist()} between {[round(T1a, 3), round(T1b, 3)]}, "
          f"{[round(T2a, 3), round(T2b, 3)]}")
    assert err < 1e-9 * 100
    i1, i2 = np.flatnonzero(~off)
    assert abs(T[i1] - T1b) < 1e-9 * 100 and abs(T[i2] - T2b) < 1e-9 * 100


def contact_closed_form(z, t, z0, k1, c1, T1, k2, c2, T2):
    """Two half-spaces (k, rho c, T) brought into perfect contact at z0 at t = 0."""
    e1, e2 = math.sqrt(k1 * c1), math.sqrt(k2 * c2)
    Ti = (e1 * T1 + e2 * T2) / (e1 + e2)
    s = z - z0
    return np.where(s < 0, T1 + (Ti - T1) * erfc(-s / (2 * np.sqrt(k1 / c1 * t))),
                    T2 + (Ti - T2) * erfc(s / (2 * np.sqrt(k2 / c2 * t)))), Ti


def run_case(raw, steps=None):
    c = casemod.validate(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(c)
    n = steps if steps is not None else int(round(c.time.end / c.time.dt))
    for _ in range(n):
        sim.step(c.time.dt)
    return sim


def test_contact_of_two_half_spaces_closed_form():
    """A at 500 K against B at 300 K (layer initial temperatures): the closed form for two
    half-spaces while the heat has not reached the ends (0.05 s: erfc of the distance to an
    end over the diffusion length < 1e-6). The error falls at second order off the interface
    and on it (the interface particle against the contact temperature T_i; with a blended
    interface cell it was first order, 10.7 -> 5.4 K)."""
    errs, on = [], []
    for n in (81, 161):
        layers = [{"thickness": 0.005, "initial_temperature": 500.0},
                  {"thickness": 0.005, "material": B, "initial_temperature": 300.0}]
        dz = 0.01 / (n - 1)
        dt = 0.2 * 1e6 * dz**2 / 10.0
        end = 0.05
        raw = wall(n, layers, {"type": "adiabatic"}, {"type": "adiabatic"}, dt=end / round(end / dt), end=end)
        sim = run_case(raw)
        z = sim.box.points[:, -1]
        ex, Ti = contact_closed_form(z, sim.t, 0.005, 1.0, 1e6, 500.0, 10.0, 1e6, 300.0)
        off = sim.body.part >= 0
        errs.append(np.abs(sim.T - ex)[off].max())
        on.append(abs(sim.T[~off][0] - Ti))
        # energy: what A lost B gained (the stored energy is conserved to round-off)
        assert abs(sim.stored_energy() - sim.E0) < 1e-12 * abs(sim.E0)
    print(f"\ncontact of two half-spaces: interface {Ti:.2f} K, max errors off it "
          f"{np.round(errs, 3).tolist()} K, on it {np.round(on, 3).tolist()} K (81, 161 particles)")
    assert errs[1] < 0.35 * errs[0]  # second order: 0.25
    assert errs[1] < 0.005 * 200
    assert on[1] < 0.35 * on[0] and on[1] < 0.001 * 200


def fv_two_layer(t_end, q, layers, Rc, T0, cells_per_mm=100, dt=1e-4):
    """An independent 1-D finite-volume computation: cells of equal width, each interface at a
    cell face (its conductance the series of the two half cells and the contact resistance),
    a flux q into the front, the back adiabatic, Crank-Nicolson in time (banded solves).
    ``layers``: [(thickness, k, rho c), ...], ``Rc``: contact resistance per interface.
    Returns (cell centres, T)."""
    from scipy.linalg import solve_banded

    counts = [int(round(t * 1000 * cells_per_mm)) for t, _, _ in layers]
    w = np.concatenate([np.full(n, t / n) for n, (t, _, _) in zip(counts, layers)])
    k = np.concatenate([np.full(n, kk) for n, (_, kk, _) in zip(counts, layers)])
    c = np.concatenate([np.full(n, cc) for n, (_, _, cc) in zip(counts, layers)])
    x = np.cumsum(w) - 0.5 * w
    G = 1.0 / (0.5 * w[:-1] / k[:-1] + 0.5 * w[1:] / k[1:])  # face conductances, W/(m^2 K)
    for f, r in zip(np.cumsum(counts)[:-1] - 1, Rc):
        G[f] = 1.0 / (1.0 / G[f] + r)
    # C dT/dt = -A T + b: A tridiagonal (the face conductances), b the front flux
    C = c * w
    diag = np.r_[G, 0.0] + np.r_[0.0, G]
    steps = int(round(t_end / dt))
    ab = np.zeros((3, w.size))  # C/dt + A/2
    ab[0, 1:] = -0.5 * G
    ab[1] = C / dt + 0.5 * diag
    ab[2, :-1] = -0.5 * G
    b = np.zeros(w.size)
    b[0] = q
    T = np.full(w.size, float(T0))
    for _ in range(steps):
        AT = diag * T - np.r_[G * T[1:], 0.0] - np.r_[0.0, G * T[:-1]]
        T = solve_banded((1, 1), ab, C / dt * T - 0.5 * AT + b)
    return x, T


def fv_probes(probes, layers, Rc, t_end=2.0, q=1e5, T0=300.0):
    """The FV computation at the probes' depths (the front face: the first two cells
    extrapolated to z = 0)."""
    x, Tfv = fv_two_layer(t_end, q, layers, Rc, T0)
    ref = np.interp([p[-1] for p in probes.values()], x, Tfv)
    ref[[p[-1] == 0.0 for p in probes.values()]] = Tfv[0] - (Tfv[1] - Tfv[0]) * x[0] / (x[1] - x[0])
    return ref


def coating_on_b(n, probes, dim=1):
    """The coating C (1 mm) on B behind a contact conductance of 2e3 W/(m^2 K), 1e5 W/m^2 into
    the front for 2 s, n planes (dt 0.2 of B's explicit scale); in 2-D/3-D the probes 2
    spacings off the lateral faces."""
    layers = [{"thickness": 0.001, "material": C},
              {"thickness": 0.009, "material": B, "contact_conductance": 2e3}]
    dz = 0.01 / (n - 1)
    dt = 0.2 * 1.2e6 * dz**2 / 10.0
    pr = {k: [2 * dz] * (dim - 1) + v for k, v in probes.items()}
    return run_case(wall(n, layers, {"type": "flux", "flux": 1e5}, {"type": "adiabatic"},
                         dt=2.0 / round(2.0 / dt), end=2.0, probes=pr, dim=dim))


def test_transient_two_layer_wall_with_contact_against_finite_volumes():
    """A flux of 1e5 W/m^2 into a coating C (1 mm) on B, contact conductance 2e3 W/(m^2 K),
    for 2 s: msph's probes against the independent FV computation (100 cells per mm), at
    41 and 81 particles: the error falls with the spacing, below 1 % of the rise at 81."""
    probes = {"front": [0.0], "coating_mid": [0.0005], "b_2mm": [0.003], "b_5mm": [0.006]}
    ref = fv_probes(probes, [(0.001, 0.2, 1.2e6), (0.009, 10.0, 1e6)], [1 / 2e3])
    errs = []
    for n in (41, 81):
        sim = coating_on_b(n, probes)
        got = sim.probe_values()
        errs.append(np.abs(got - ref).max())
        # the ledger: what came in through the front is what is stored
        assert abs(sim.stored_energy() - sim.E0 - sim.E_in) < 1e-10 * sim.E_in
    rise = ref[0] - 300.0
    print(f"\ntwo-layer wall with contact: probes {np.round(ref, 2).tolist()} K (FV); msph errors "
          f"{np.round(errs, 3).tolist()} K of a {rise:.0f} K rise")
    assert errs[1] < 0.6 * errs[0]
    assert errs[1] < 0.01 * rise


D = solid("D", 1000.0, 1000.0, 0.6)


def test_3d_stack_reduces_to_the_1d_stack():
    """A coating C on D (k 0.2 | 0.6, contact 2e3 W/(m^2 K)) under 1e5 W/m^2 for 2 s, as a 1-D
    wall, a 2-D strip (5 columns) and a 3-D box (5 x 5 columns, adiabatic sides): every column is the same
    (round-off), and both converge to the independent FV computation, within 1 % of the
    rise at 81 particles through the depth.

    The sharper contrast C on B (0.2 | 10) is
    test_sharp_contrast_in_3d_converges_as_in_1d."""
    probes = {"front": [0.0], "coating_mid": [0.0005], "d_2mm": [0.003]}
    ref = fv_probes(probes, [(0.001, 0.2, 1.2e6), (0.009, 0.6, 1e6)], [1 / 2e3])
    rise = ref[0] - 300.0
    errs = {}
    for dim in (1, 2, 3):
        for n in (41, 81):
            layers = [{"thickness": 0.001, "material": C},
                      {"thickness": 0.009, "material": D, "contact_conductance": 2e3}]
            dz = 0.01 / (n - 1)
            dt = 0.3 * 1.2e6 * dz**2 / 0.6
            pr = {k: [2 * dz] * (dim - 1) + v for k, v in probes.items()}
            raw = wall(n, layers, {"type": "flux", "flux": 1e5}, {"type": "adiabatic"},
                       dt=2.0 / round(2.0 / dt), end=2.0, probes=pr, dim=dim)
            sim = run_case(raw)
            errs[dim, n] = np.abs(sim.probe_values() - ref).max()
            if dim > 1:  # every column the same
                T = sim.T.reshape(-1, n)
                assert np.abs(T - T[0]).max() < 1e-12 * rise
    print(f"\ncoating on D, 1-D, 2-D and 3-D against FV: errors "
          f"{ {k: round(float(v), 3) for k, v in errs.items()} } K of a {rise:.0f} K rise")
    for dim in (1, 2, 3):
        assert errs[dim, 81] < 0.6 * errs[dim, 41]
        assert errs[dim, 81] < 0.01 * rise


def test_sharp_contrast_in_3d_converges_as_in_1d():
    """The coating C on B (k 0.2 | 10, a factor 50, with h_c = 2e3) in 3-D against the FV
    computation: second order as in 1-D. (With a blended interface cell, before the path
    means went by half cells, the 3-D error fell at first order here: 12.1 -> 6.1 K mid-coating.)"""
    probes = {"front": [0.0], "coating_mid": [0.0005], "b_2mm": [0.003]}
    ref = fv_probes(probes, [(0.001, 0.2, 1.2e6), (0.009, 10.0, 1e6)], [1 / 2e3])
    errs = []
    for n in (41, 81):
        sim = coating_on_b(n, probes, dim=3)
        errs.append(np.abs(sim.probe_values() - ref).max())
    rise = ref[0] - 300.0
    print(f"\ncoating on B in 3-D against FV: errors {np.round(errs, 3).tolist()} K of a {rise:.0f} K rise")
    assert errs[1] < 0.35 * errs[0] and errs[1] < 0.01 * rise


ANISO = solid("ply", 1600.0, 900.0, None, k_principal=[6.0, 0.6, 0.5])


def plate(layup_angles, power=2.0, both_faces=False, sym_layup=None):
    raw = {"name": "plate", "initial_temperature": 300.0,
           "geometry": {"dim": 3, "lengths": [0.003, 0.003, 0.002], "counts": [13, 13, 9]},
           "material": copy.deepcopy(ANISO),
           "boundary": {"front": {"type": "flux", "flux": 2e5}},
           "time": {"dt": 2e-3, "end": 0.02}}
    if both_faces:
        raw["boundary"]["back"] = {"type": "flux", "flux": 2e5}
    if sym_layup is not None:
        raw["layers"] = [{"thickness": 0.002, "layup": sym_layup}]
    else:
        raw["layers"] = [{"thickness": 0.002 / len(layup_angles), "ply_angle_deg": a} for a in layup_angles]
    return raw


def test_layup_expands_and_rotating_every_ply_rotates_the_field():
    """[0/90] against [90/0] under a flux patch off the centre line: the second field is the
    first with x and y swapped (round-off); '[0/90]s' expands to four plies."""
    assert casemod.parse_layup("[0/90]s") == [0, 90, 90, 0]
    assert casemod.parse_layup("[+-45/0]2") == [45, -45, 0, 45, -45, 0]
    assert casemod.parse_layup("[0/±45]s") == [0, 45, -45, -45, 45, 0]
    c = casemod.validate(plate(None, sym_layup="[0/90]s"))
    assert [p.material.ply_angle_deg for p in c.layer_stack()] == [0, 90, 90, 0]
    assert [p.thickness for p in c.layer_stack()] == [0.0005] * 4

    def field(angles):
        raw = plate(angles)
        # a beam off the diagonal, mirrored with the plies: the load of the swapped case
        return raw

    raw_a = field([0, 90, 90, 0])
    raw_b = field([90, 0, 0, 90])
    for raw, centre in ((raw_a, [0.001, 0.002]), (raw_b, [0.002, 0.001])):
        raw["time"]["end"] = 0.4  # the heat reaches the second ply (0.5 mm deep after ~0.7 s)
        raw["laser"] = {"profile": "gaussian", "radius": 0.001, "power": 2.0, "centre": centre}
        for ph in ("virgin", "char"):
            raw["material"][ph]["absorptance"] = 0.9
    a, b = run_case(raw_a), run_case(raw_b)
    Ta, Tb = a.T.reshape(13, 13, 9), b.T.reshape(13, 13, 9)
    dev = np.abs(Ta - Tb.transpose(1, 0, 2)).max()
    print(f"\n[0/90]s against [90/0]s with the load mirrored: largest difference {dev:.2e} K "
          f"(rise {Ta.max() - 300:.1f} K)")
    assert Ta.max() - 300.0 > 1.0
    assert dev < 1e-9 * (Ta.max() - 300.0)
    # the plies matter: the same load on a unidirectional plate differs (once the heat is in
    # the second ply; at 0.02 s, in the first ply alone, they differed by 0.02 K of 92 K --
    # before the cap left the plies' in-plane conductivities alone, by more than 0.1 K)
    raw_u = copy.deepcopy(raw_a)
    raw_u["layers"] = [{"thickness": 0.002}]
    du = np.abs(run_case(raw_u).T - a.T).max()
    print(f"[0/90]s against a unidirectional plate: largest difference {du:.3g} K")
    assert du > 1e-2 * (Ta.max() - 300.0)


def test_rotating_every_turned_ply_rotates_the_field():
    """A quasi-isotropic [0/45/90/-45] plate under a centred beam against [90/135/180/225]
    (every ply turned by 90 degrees): the second field is the first turned by 90 degrees about
    the beam axis, to round-off. The 45-degree plies have an in-plane off-diagonal K'_12 in
    the first ply's frame (Body.mixed)."""
    fields = []
    for angles in ([0, 45, 90, -45], [90, 135, 180, 225]):
        raw = plate(angles)
        raw["time"]["end"] = 0.4
        raw["laser"] = {"profile": "gaussian", "radius": 0.001, "power": 2.0, "centre": [0.0015, 0.0015]}
        for ph in ("virgin", "char"):
            raw["material"][ph]["absorptance"] = 0.9
        sim = run_case(raw)
        assert sim.body.mixed
        fields.append(sim.T.reshape(13, 13, 9))
    Ta, Tb = fields
    rise = Ta.max() - 300.0
    dev = np.abs(np.rot90(Ta, 1, axes=(0, 1)) - Tb).max()
    skew = np.abs(Ta - Ta.transpose(1, 0, 2)).max()  # the 0-degree front ply spreads along x
    print(f"\n[0/45/90/-45] against every ply turned by 90 degrees: largest difference from the "
          f"turned field {dev:.2e} K (rise {rise:.1f} K; asymmetry about x = y {skew:.3f} K)")
    assert rise > 1.0 and skew > 1e-3 * rise
    assert dev < 1e-9 * rise


def test_face_shares_read_the_turned_tensor():
    """The heat of a face slot goes to its particles in shares that read the diagonal of K on
    the body's axes (Boundary.deposit): a tensor given in a frame turned by 10 degrees as
    K'_aa and K'_12 (a ply turned by another 20 degrees) gives the shares of the same tensor
    given by its principal values in its own frame (30 degrees), to round-off. (On a face
    across z only the trace K_xx + K_yy enters, which K'_12 leaves alone; the test heats a
    face across x: leaving K'_12 out moves the shares there by 3.3e-4 of the largest.)"""
    raw = plate([0])
    raw["boundary"] = {"x_min": {"type": "flux", "flux": 1e5}}
    sim = Simulation(casemod.validate(raw))
    b = sim.boundary
    n = sim.box.size
    k = np.array([10.0, 1.0, 0.8])
    turn = lambda deg: np.array([[math.cos(math.radians(deg)), -math.sin(math.radians(deg)), 0.0],  # noqa: E731
                                 [math.sin(math.radians(deg)), math.cos(math.radians(deg)), 0.0], [0.0, 0.0, 1.0]])
    M = turn(20.0)
    Kf = M @ np.diag(k) @ M.T
    net = np.linspace(1.0, 2.0, b.slots["particle"].size)
    ref = b.deposit(net, np.tile(k, (n, 1)), turn(30.0), n)
    got = b.deposit(net, np.tile(np.diag(Kf), (n, 1)), turn(10.0), n, np.full(n, Kf[0, 1]))
    plain = b.deposit(net, np.tile(np.diag(Kf), (n, 1)), turn(10.0), n)  # K'_12 left out
    assert np.abs(got - ref).max() < 1e-12 * np.abs(ref).max()
    assert np.abs(plain - ref).max() > 1e-4 * np.abs(ref).max()  # measured 3.3e-4 of it
    assert abs(got.sum() - net.sum()) < 1e-12 * net.sum()


def test_symmetric_quasi_isotropic_layup_gives_a_symmetric_field():
    """[0/45/90/-45]s (2 planes per ply) with a hot spot off the centre through the whole
    depth and both faces heated equally: the field is symmetric about the mid-plane to
    round-off, and turned (the spot spreads along the 45-degree plies' fibres differently in
    the two halves of each ply pair, but the same in mirror plies)."""
    raw = plate(None, both_faces=True, sym_layup="[0/45/90/-45]s")
    raw["geometry"]["counts"] = [13, 13, 17]
    raw["time"]["end"] = 0.1
    c = casemod.validate(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(c)
    assert sim.body.mixed
    x, y = sim.points[:, 0], sim.points[:, 1]
    sim.T = 300.0 + 50.0 * np.exp(-((x - 0.0012) ** 2 + (y - 0.0017) ** 2) / (2 * 0.0006 ** 2))
    for _ in range(int(round(c.time.end / c.time.dt))):
        sim.step(c.time.dt)
    T = sim.T.reshape(13, 13, 17)
    dev = np.abs(T - T[:, :, ::-1]).max()
    print(f"\n[0/45/90/-45]s, both faces heated, an off-centre hot spot: largest asymmetry about the "
          f"mid-plane {dev:.2e} K (rise {T.max() - 300:.1f} K)")
    assert np.abs(T[:, :, 2] - T[:, :, 6]).max() > 0.1  # the plies differ
    assert dev < 1e-9 * (T.max() - 300.0)


def _turned_plate(plies, dx=1.25e-4, L=0.004, t_end=0.05, sigma=5e-4):
    """A hot spot (100 K, sigma 0.5 mm, through the whole depth) in the middle of an adiabatic
    plate of carbon/epoxy-like plies (k = 10, 1, 0.8; rho cp = 1.5e6) [(planes, angle), ...]:
    (msph's T at t_end on its lattice, the FV reference's on a lattice twice as fine, taken
    at msph's nodes)."""
    m = solid("cf", 1500.0, 1000.0, None, k_principal=[10.0, 1.0, 0.8])
    raw = {"name": "turned", "initial_temperature": 300.0, "material": m,
           "geometry": {"dim": 3, "lengths": [L, L, sum(c for c, _ in plies) * dx], "spacing": dx},
           "layers": [{"thickness": c * dx, "ply_angle_deg": a} for c, a in plies],
           "time": {"dt": t_end / 100, "end": t_end}}
    spot = lambda x, y: 300.0 + 100.0 * np.exp(-((x - L / 2) ** 2 + (y - L / 2) ** 2) / (2 * sigma ** 2))
    c = casemod.validate(raw)
    sim = Simulation(c)
    assert sim.body.mixed and c.time.dt < 0.35 * sim.stability.dt_max
    sim.T = spot(sim.points[:, 0], sim.points[:, 1])
    for _ in range(100):
        sim.step(c.time.dt)
    n = int(round(L / dx))
    g = np.arange(2 * n + 1) * dx / 2
    nz = 2 * sum(cc for cc, _ in plies) + 1
    T0 = np.broadcast_to(spot(*np.meshgrid(g, g, indexing="ij"))[:, :, None], (g.size, g.size, nz))
    ref = fv3d.solve((g.size, g.size, nz), dx / 2, [(2 * cc, (10.0, 1.0, 0.8), a) for cc, a in plies],
                     1.5e6, T0, t_end)
    return sim.T.reshape(sim.box.shape), ref[::2, ::2, ::2]


@pytest.mark.parametrize("plies, plane", [([(4, 45), (4, 0)], 0), ([(2, 0), (2, 45), (2, 90), (2, -45)], -1)])
def test_turned_plies_against_finite_volumes(plies, plane):
    """Plies at 45 degrees to each other (an in-plane off-diagonal K'_12 in the first ply's
    frame: the 45-degree plies spread heat along a diagonal), a hot spot through the depth,
    against an independent vertex-centred finite-volume solver with the full tensor per ply
    (tests/laminate_fv_reference.py) on a lattice twice as fine. Measured: largest difference
    0.64 K ([45/0]) and 0.90 K (quasi-isotropic) of a 46 K peak; the skew of the spot -- T at
    (+0.25, +0.25) mm from its centre less T at (+0.25, -0.25) mm, on the face whose ply is at 45
    degrees -- 5.33 K against 5.13 K and -4.53 K against -4.31 K. Halving msph's spacing gave
    0.33 and 0.38 K against the same reference (second order) and skews of 5.23 and -4.44 K."""
    T, ref = _turned_plate(plies)
    c, o = T.shape[0] // 2, 2
    skew = lambda F: F[c + o, c + o, plane] - F[c + o, c - o, plane]
    dev = np.abs(T - ref).max()
    print(f"\n{plies}: largest difference from the FV reference {dev:.3f} K (peak rise "
          f"{ref.max() - 300:.2f} K); skew {skew(T):.3f} K against {skew(ref):.3f} K")
    assert abs(skew(ref)) > 4.0  # the turned plies matter: 0 without K'_12
    assert dev < 1.2
    assert abs(skew(T) / skew(ref) - 1) < 0.08


def test_a_symmetry_plane_with_turned_plies_is_warned_about():
    """A beam on the corner of a plate (the way to model a quarter) whose plies are turned
    against its faces: the faces are not symmetry planes for them (a +45 ply mirrors into a
    -45 one), so msph warns, naming the ply; not for cross plies, a centred beam, or a beam
    scanning along the middle."""
    def warned(angles, centre=(0.0, 0.0), path=None):
        raw = plate(angles)
        raw["laser"] = {"profile": "gaussian", "radius": 0.001, "power": 2.0, "centre": list(centre)}
        if path is not None:
            del raw["laser"]["centre"]
            raw["laser"]["path"] = path
        for ph in ("virgin", "char"):
            raw["material"][ph]["absorptance"] = 0.9
        return casemod.symmetry_plane_warnings(casemod.validate(raw))

    w = warned([0, 45, 90, -45])
    assert len(w) == 1 and w[0].startswith("laser: the beam stays on the face x_min (a symmetry plane?), but "
                                           "layers.1 has its fibres at 45 degrees to it")
    assert warned([0, 90, 90, 0]) == [] and warned([0, 45], centre=(0.0015, 0.0015)) == []
    one = casemod.symmetry_plane_warnings(casemod.load("cfrp-scan", ["material.ply_angle_deg=30"]))
    assert len(one) == 1 and "face y_min (a symmetry plane?), but the material has its fibres at 30" in one[0]
    assert casemod.symmetry_plane_warnings(casemod.load("cfrp-scan", [])) == []
    assert len(warned([30], path=[[0.0, 0.001, 0.003], [1.0, 0.002, 0.003]])) == 1  # along y_max
    assert warned([30], path=[[0.0, 0.001, 0.001], [1.0, 0.002, 0.003]]) == []


def test_symmetric_layup_symmetric_load_gives_a_symmetric_field():
    """[0/90]s heated equally on both faces: the field is symmetric about the mid-plane."""
    s = run_case(plate(None, both_faces=True, sym_layup="[0/90]s"))
    T = s.T.reshape(13, 13, 9)
    dev = np.abs(T - T[:, :, ::-1]).max()
    print(f"\n[0/90]s, both faces heated: largest asymmetry {dev:.2e} K (rise {T.max() - 300:.1f} K)")
    assert dev < 1e-9 * (T.max() - 300.0)


def _problems(raw):
    with pytest.raises(casemod.CaseError) as e:
        casemod.validate(raw)
    return "\n".join(e.value.problems)


def test_bad_layers_name_the_key():
    base = wall(41, [{"thickness": 0.004}, {"thickness": 0.006, "material": B}], HOT, COLD)
    r = copy.deepcopy(base)
    r["layers"][1]["thickness"] = 0.005
    assert "layers: the thicknesses add up to 0.009 m, but the body is 0.01 m deep" in _problems(r)
    r = copy.deepcopy(base)
    r["layers"] = [{"thickness": 0.0041}, {"thickness": 0.0059}]
    p = _problems(r)
    assert "layers.0.thickness: the interface behind it lies at z = 0.0041 m, not on a particle plane" in p
    assert "0.00025 m" in p
    r = copy.deepcopy(base)
    r["layers"][0]["contact_conductance"] = 100.0
    assert "layers.0.contact_conductance: the first layer has no interface in front" in _problems(r)
    r = copy.deepcopy(base)
    r["layers"][1]["contact_conductance"] = -1.0
    assert "layers.1.contact_conductance" in _problems(r)
    r = copy.deepcopy(base)
    r["layers"][1]["colour"] = "red"
    assert "layers.1.colour" in _problems(r)
    r = copy.deepcopy(base)
    r["layers"][1]["material"] = "no_such_preset"
    assert "layers.1.material.preset: unknown material 'no_such_preset'" in _problems(r)
    r = copy.deepcopy(base)
    r["layers"] = []
    assert "layers: an empty list" in _problems(r)
    p = plate([0, 45])
    p["layers"][1]["material"] = copy.deepcopy(ANISO)
    p["layers"][1]["material"]["rotation"] = [[1, 0, 0], [0, 0, 1], [0, 1, 0]]
    del p["layers"][1]["ply_angle_deg"]
    assert "layers.1.material.rotation: in a layered body the principal axes may turn only about z" in _problems(p)
    casemod.validate(plate([0, 45, 30, -60]))  # plies at any angles
    p = plate(None, sym_layup="[0/90")
    assert "layers.0.layup: '[0/90' is not a layup such as '[0/90]s'" in _problems(p)
    p = plate(None, sym_layup="[0/x]s")
    assert "'x' in '[0/x]s' is not an angle" in _problems(p)
    p = plate(None, sym_layup="[0/90]s")
    p["layers"][0]["ply_angle_deg"] = 0.0
    assert "give layup or ply_angle_deg, not both" in _problems(p)
    # an in-plane isotropic ply may sit at any angle
    ok = plate([0, 45])
    ok["layers"][1]["material"] = copy.deepcopy(C)
    casemod.validate(ok)


def test_layer_field_and_preset_layers(tmp_path):
    """A preset as a layer's material (with an override), the ``layer`` output field."""
    from msph.app import driver

    raw = wall(21, [{"thickness": 0.002, "material": {"preset": "gfrp_epoxy", "name": "coat"}},
                    {"thickness": 0.008}], {"type": "flux", "flux": 1e4}, {"type": "adiabatic"},
               dt=1e-2, end=0.05)
    c = casemod.validate(raw)
    assert c.layer_stack()[0].material.name == "coat"
    assert c.layer_stack()[0].material.virgin.density == 1948.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        driver.run(c, out=tmp_path / "run", progress="off", log=lambda m: None)
    f = driver.open_run(tmp_path / "run").fields()
    layer = f.step(len(f) - 1)["layer"]
    assert layer.tolist() == [0] * 5 + [1] * 16


def test_the_coated_cfrp_case_closes_its_ledger_and_spreads_along_the_fibres():
    """The built-in coated-cfrp at twice its spacing for 0.6 s: the energy ledger closes to
    round-off with pyrolysis in the coating, the quarter plate absorbs a P / 4 with a between
    the glass ply's virgin and char absorptance, and in the first carbon ply (fibres along x)
    the heat reaches further along x than along y; in the second (90 degrees) the other way:
    further along y than along x."""
    import msph

    case = msph.load_case("coated-cfrp", ["geometry.spacing=2.5e-4", "time.end=0.6"])
    sim = Simulation(case)
    dt = case.time.dt
    worst = 0.0
    for k in range(int(round(0.6 / dt))):
        sim.step(dt)
        if k % 25 == 24:
            worst = max(worst, abs(sim.history()["energy_error"]))
    assert worst < 1e-13
    P = case.laser.power / 4 * 0.6
    assert 0.85 * P * (1 - 1e-12) <= sim.E_laser <= 0.95 * P
    assert sim.mass_loss() > 0
    # z index 2 is inside ply 1 (0.5 mm), 4 inside ply 2 (1.0 mm); 1.5 mm off the axis
    rise = sim.T.reshape(17, 17, 10) - 298.0
    ud = Simulation(msph.load_case("coated-cfrp", ["geometry.spacing=2.5e-4", "time.end=0.6",
                                                   "layers.1.layup=[0/0]s"]))
    for _ in range(int(round(0.6 / dt))):
        ud.step(dt)
    rise_ud = ud.T.reshape(17, 17, 10) - 298.0
    ratio = rise[0, 6, 4] / rise[6, 0, 4]  # y over x in ply 2
    ratio_ud = rise_ud[0, 6, 4] / rise_ud[6, 0, 4]
    print(f"\ncoated-cfrp (coarse, 0.6 s): worst energy error {worst:.1e}; 1.5 mm off the axis in "
          f"ply 1: x {rise[6, 0, 2]:.1f} K, y {rise[0, 6, 2]:.1f} K; in ply 2, y/x = {ratio:.3f} "
          f"([0/90]s) against {ratio_ud:.3f} (all plies at 0)")
    assert rise[6, 0, 2] > 1.1 * rise[0, 6, 2]  # ply 1: along its fibres
    # ply 2 carries heat along its fibres, y (measured 1.08 against 0.46; when the cap read the
    # plies' in-plane contrast as roughness, 0.95 against 0.63)
    assert ratio > 1.0 and ratio > 2 * ratio_ud


def test_set_reaches_into_layers():
    """--set with an entry index: ``layers.1.layup=[0/0]s``; a wrong index names the range."""
    c = casemod.load("coated-cfrp", ["layers.1.layup=[0/0]s", "layers.0.material.virgin.emissivity=0.5"])
    assert c.layers[1].layup == "[0/0]s" and c.layers[0].material.virgin.emissivity == 0.5
    with pytest.raises(casemod.CaseError) as e:
        casemod.load("coated-cfrp", ["layers.2.thickness=1e-3"])
    assert e.value.problems == ["--set layers.2.thickness: layers has 2 entries (0 to 1), not '2'"]
    with pytest.raises(casemod.CaseError) as e:
        casemod.load("coated-cfrp", ["geometry.lengths.0=1"])
    assert "geometry.lengths is [0.004, 0.004, 0.00225], not a table" in e.value.problems[0]


def test_a_layers_beyond_tables_stop_is_honoured(tmp_path):
    """A layer whose material has ``beyond_tables = 'stop'`` stops the run when a temperature
    leaves the tables, naming the layer."""
    from msph import driver
    from msph.solver import BlowUp

    coat = solid("coat", 1000.0, [[250.0, 1000.0], [350.0, 1100.0]], 1.0)
    coat["beyond_tables"] = "stop"
    raw = wall(21, [{"thickness": 0.002, "material": coat}, {"thickness": 0.008}],
               {"type": "flux", "flux": 1e6}, {"type": "adiabatic"}, dt=1e-2, end=1.0)
    with pytest.raises(BlowUp) as e:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            driver.run(casemod.validate(raw), out=tmp_path / "run", progress="off", log=lambda m: None)
    assert "the temperature went above 350 K" in str(e.value)
    assert "layers.0: its material's beyond_tables = 'stop'" in str(e.value)


def test_layered_ablating_run_stops_and_restarts_bitwise(tmp_path):
    """A CFRP coating on a [0/90] GFRP layup with a contact conductance, ablating through the
    coating: stopped after 60 steps and restarted from its checkpoint, the run is identical to
    the uninterrupted one (the reactions of every layer are in the checkpoint)."""
    import filecmp

    import msph
    from msph import driver

    dz = 0.01 / 11
    raw = ablating_case("time.end=0.3").model_dump(exclude_none=True)
    raw["layers"] = [{"thickness": 3 * dz, "material": {"preset": "cfrp_epoxy"}},
                     {"thickness": 8 * dz, "layup": "[0/90]", "contact_conductance": 2e3}]
    case = casemod.validate(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = msph.run(case, out=tmp_path / "ref", progress="off", log=lambda m: None)
        with pytest.raises(driver.Interrupted):
            msph.run(case, out=tmp_path / "run", progress="off", stop_after=60, log=lambda m: None)
        msph.run(case, restart=tmp_path / "run", progress="off", log=lambda m: None)
    assert ref.history()["removed_mass_kg"][-1] > 0
    assert not differences(tmp_path / "ref", tmp_path / "run")
    assert filecmp.cmp(tmp_path / "ref" / "history.csv", tmp_path / "run" / "history.csv", shallow=False)


@pytest.mark.parametrize("graded", [False, True])
def test_beer_lambert_through_layers_is_the_cell_integral(graded):
    """Volume absorption through two layers of extinction 2e3 and 1e4 1/m: the power each
    particle absorbs equals a I0 (exp(-tau(z_lo)) - exp(-tau(z_hi))) over its cell, tau the
    optical depth through the layers, to round-off -- the particle on the interface included
    (its mean extinction over its two half cells is the exact optical depth of its cell); also
    on graded planes (100 um, then 20 spacings growing by 4 from 183 um), whose cells reach
    halfway to their neighbours."""
    opt = lambda m, mu: {**copy.deepcopy(m), "virgin": {**m["virgin"], "absorptance": 0.8, "extinction": mu},  # noqa: E731
                         "char": {**m["char"], "absorptance": 0.8, "extinction": mu}}
    layers = [{"thickness": 0.002, "material": opt(A, 2e3)}, {"thickness": 0.008, "material": opt(B, 1e4)}]
    if graded:
        layers[0]["spacing"] = 1e-4
        layers[1].update(cells=20, grading=4.0)
    raw = wall(41, layers, {"type": "flux"}, {"type": "adiabatic"}, dt=1e-3, end=1e-3)
    raw["material"] = opt(A, 2e3)
    raw["laser"] = {"profile": "uniform", "peak_intensity": 1e6, "absorption": "volume"}
    sim = run_case(raw, steps=1)
    ids, pts, fields = sim.output_fields()
    z = pts[:, -1]
    assert z.size == 41 and (np.diff(z).max() / np.diff(z).min() > 5) == graded
    mid = 0.5 * (z[1:] + z[:-1])
    lo, hi = np.r_[0.0, mid], np.r_[mid, 0.01]
    tau = lambda x: np.where(x <= 0.002, 2e3 * x, 2e3 * 0.002 + 1e4 * (x - 0.002))  # noqa: E731
    expect = 0.8 * 1e6 * (np.exp(-tau(lo)) - np.exp(-tau(hi)))  # W/m^2 per cell
    got = fields["q_laser"] * sim.vol
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-9 * expect.max())


def test_a_probe_on_an_interface_with_contact_is_warned_about():
    """msph check (and msph run) warn when a probe sits on an interface plane with a contact
    conductance (it reads the back side of the jump); with perfect contact or off the plane,
    no warning."""
    c = casemod.load("coated-cfrp", ["probes.at_iface=[0.0, 0.0, 0.00025]", "layers.1.contact_conductance=5e3"])
    w = casemod.probe_interface_warnings(c)
    assert len(w) == 1 and w[0].startswith("probes.at_iface: at z = 0.00025 m, on the interface in "
                                           "front of layers.1 (ply 1 of layup '[0/90]s') "
                                           "(contact_conductance = 5000 W/(m^2 K)): the probe reads")
    assert casemod.probe_interface_warnings(casemod.load("coated-cfrp", ["probes.at_iface=[0.0, 0.0, 0.00025]"])) == []
    assert casemod.probe_interface_warnings(casemod.load("coated-cfrp", ["layers.1.contact_conductance=5e3"])) == []


def small_stack(plies, dx=1e-4, n=7, end=1e-3, contact=None):
    """A 3-D stack of n x n columns: ``plies`` [(cells, k_principal, ply angle), ...] at the
    spacing dx, adiabatic all round (``contact``: {ply index: h_c})."""
    layers = []
    for i, (cells, kp, ang) in enumerate(plies):
        lay = {"thickness": cells * dx, "material": solid(f"m{i}", 1000.0, 1000.0, None, k_principal=list(kp)),
               "ply_angle_deg": ang}
        if contact and i in contact:
            lay["contact_conductance"] = contact[i]
        layers.append(lay)
    depth = sum(c for c, _, _ in plies) * dx
    return {"name": "stack", "initial_temperature": 300.0, "material": copy.deepcopy(A),
            "geometry": {"dim": 3, "lengths": [(n - 1) * dx, (n - 1) * dx, depth], "spacing": dx},
            "layers": layers, "time": {"dt": 1e-9, "end": end}}


def largest_eigenvalue(sim):
    """max and min eigenvalue of M^-1/2 L M^-1/2 (dense), L the assembled operator at T0."""
    T = np.full(sim.box.size, 300.0)
    kp, _, halves, mixed = sim.body.stage_properties(T, sim.chi, sim.rho)
    sim.cond.set_halves(*halves)
    if mixed is not None:
        sim.cond.set_mixed(*mixed)
    L = sim.cond.matrix(kp).toarray()
    s = 1.0 / np.sqrt(sim.vol * 1e6)
    ev = np.linalg.eigvalsh(0.5 * (L + L.T) * s[:, None] * s[None, :])
    return ev.max(), ev.min()


STACKS = {
    "cfrp [0/90]2s, 3 planes per ply": [(3, (10, 1, 0.8), 0), (3, (10, 1, 0.8), 90)] * 2,
    "1-plane plies, in-plane contrast 100": [(1, (100, 1, 1), 0), (1, (100, 1, 1), 90)] * 6,
    "thin ply of k 100 in k 1": [(5, (1, 1, 1), 0), (1, (100, 100, 100), 0), (6, (1, 1, 1), 0)],
    "thin ply of k 0.01 in k 1": [(5, (1, 1, 1), 0), (1, (0.01, 0.01, 0.01), 0), (6, (1, 1, 1), 0)],
    "coating 0.2 on 10": [(3, (0.2, 0.2, 0.2), 0), (9, (10, 10, 10), 0)],
    "k_z 50 behind a contact": [(4, (1, 1, 50), 0), (2, (50, 50, 50), 0)],
    "quasi-isotropic cfrp, 1 plane per ply": [(1, (10, 1, 0.8), a) for a in (0, 45, 90, -45)] * 3,
    "[0/45/90/-45], in-plane contrast 100, 2 planes per ply": [(2, (100, 1, 1), a) for a in (0, 45, 90, -45)] * 2,
    "[0/30/60/90/120/150] cfrp": [(2, (10, 1, 0.8), a) for a in (0, 30, 60, 90, 120, 150)],
    "[0/15] contrast 50, k_z 0.1, 1 plane per ply": [(1, (50, 1, 0.1), a) for a in (0, 15)] * 5,
    "turned plies behind a contact": [(3, (10, 1, 0.8), 0), (2, (10, 1, 0.8), 45), (3, (10, 1, 5), -30)],
}


@pytest.mark.parametrize("name", list(STACKS))
def test_no_growing_mode_in_layered_stacks(name):
    """The conduction operator of layered stacks -- thin plies of contrasts up to 100 in any
    component, 1-plane cross plies, a contact conductance behind a ply of k_z = 50, plies
    turned by 15 to 60 degrees (K'_12) -- has no growing mode (dense eigenvalues): the cap
    leaves the layers' in-plane conductivities alone but still acts on k_z at a jump and at a
    contact plane (without that, the k_z-50 stack grew at 0.31 of its fastest decay rate)."""
    sim = Simulation(casemod.validate(small_stack(STACKS[name], contact={1: 1e3} if "contact" in name else None)))
    hi, lo = largest_eigenvalue(sim)
    print(f"\n{name}: largest eigenvalue / |most negative| {hi / abs(lo):.1e}")
    assert hi <= 1e-12 * abs(lo)


@pytest.mark.parametrize("graded", [False, True])
def test_turned_plies_time_step_without_the_assembled_operator(monkeypatch, graded):
    """Beyond 200,000 rows the time step of a layered body cannot come from the assembled
    operator. With turned plies each ply's own tensor counts in the symbols (a 45-degree ply
    of k = 10, 1 has K'_11 = K'_22 = 5.5 but conducts 10 along its fibres), but the rows whose
    folds are not mirror symmetric (plies turned against a face) are stiffer than the symbols
    say (a [45/-45] stack on an in-plane isotropic ply: 2033 against 1718 1/s), so such a body
    takes the rigorous bound (here 8012 against the assembled operator's 2343 1/s): never
    below the assembled operator's rate. The same with the last ply graded (the segments'
    symbols, K'_12 with the lateral stretch)."""
    from msph.solver.timestep import TimeStepCheck

    raw = small_stack([(3, (10, 1, 1), 45), (3, (10, 1, 1), -45), (3, (10, 1, 1), 0)], n=9)
    if graded:
        lay = raw["layers"][2]
        lay["cells"], lay["grading"] = 3, 1.5
    rate = Simulation(casemod.validate(raw)).stability.rate
    monkeypatch.setattr(TimeStepCheck, "_structure_spectrum", lambda self, ext, limit=200_000: None)
    sim = Simulation(casemod.validate(raw))
    print(f"\nturned plies: fastest decay rate {sim.stability.rate:.5g} 1/s without the assembled operator "
          f"({sim.stability.source.split(' (')[0]}), {rate:.5g} 1/s from the assembled operator")
    assert sim.body.mixed and rate <= sim.stability.rate <= 4.0 * rate
    assert sim.stability.source.startswith("the rigorous bound")


def test_a_stack_with_a_growing_mode_is_refused():
    """A ply of k 50, one plane thick, between one of k 0.02 and a contact conductance: the
    operator has a growing mode (dense eigenvalues: +0.7 % of the fastest decay rate) and the
    time-step check refuses the case, naming layers, whatever time.dt; with --force it runs
    with a warning."""
    raw = small_stack([(3, (0.02, 0.02, 0.02), 0), (1, (50, 50, 50), 0), (6, (1, 1, 1), 0), (4, (1, 1, 3), 0)],
                      contact={2: 1e3}, end=1.0)
    c = casemod.validate(raw)
    with pytest.raises(casemod.CaseError) as e:
        Simulation(c)
    assert "layers" in str(e.value) and "growing mode" in str(e.value)
    with pytest.warns(UserWarning, match="growing mode"):
        sim = Simulation(c, force=True)
    hi, lo = largest_eigenvalue(sim)
    assert hi > 1e-3 * abs(lo)


# case, overrides, and the rows (uniform 0, 1, 2) the body has as it is: some of each kind
BLOCK_CASES = {
    "graded, a contact": ("coated-cfrp", ["layers.1.contact_conductance=5e3", "layers.0.spacing=6.25e-5"], (1, 1000, 0)),
    "turned plies": ("coated-cfrp", ["layers.1.layup=[0/45/90/-45]s"], (1000, 0, 0)),
    "thick turned plies": ("coated-cfrp", ["layers.1.layup='[45/-45]'"], (1000, 1000, 1000)),
    "one material at 30 degrees": ("cfrp-scan", ["material.ply_angle_deg=30"], (0, 0, 1000)),
}


@pytest.mark.parametrize("name", list(BLOCK_CASES))
def test_layered_and_turned_blocks_equal_the_rows_one_by_one(name):
    """Vectorised blocks in layered, graded and turned bodies give bitwise what the same rows
    give one at a time (tests/operator_checks.py), on 1 and 2 threads: coated-cfrp (a glass
    coating on CFRP) with a contact conductance behind the coating and the coating on a finer
    spacing (21 graded planes), coated-cfrp as a quasi-isotropic [0/45/90/-45]s laminate and
    with two 1 mm plies at +-45 degrees (rows inside them: interior blocks with K'_12), and
    cfrp-scan's single material turned by 30 degrees (the operator's frame is then its own: no
    K'_12, but pairs with two views at the faces); each with k (and K'_12) as the bodies have
    them -- flat rows inside the plies, interior blocks -- and varied from cell
    to cell in both halves of every cell (general blocks: path means by half cells where a
    path meets a split cell, the contact plane, the cap's graded factors, K'_12's path mean,
    the two views of pairs whose folds differ)."""
    case, sets, as_is = BLOCK_CASES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(casemod.load(case, sets), force=True)
    T0 = sim.T.copy()
    kp0, _, halves0, mixed0 = sim.body.stage_properties(T0, sim.chi, sim.rho)
    if sim.depth is not None:
        kp0, halves0, mixed0 = sim._mapped_conductivities(kp0, halves0, mixed0)
    rng = np.random.default_rng(7)
    T = T0 + 30.0 * rng.random(T0.shape)
    Tface = sim.boundary.face_temperatures(0.0)
    assert sim.box.shape[-1] % 2 == 1  # (the premise of rows_one_at_a_time)
    assert (halves0 is not None) == (case == "coated-cfrp") and (mixed0 is not None) == ("turned plies" in name)
    if name == "graded, a contact":
        assert sim.depth is not None and (halves0[2] > 0).any() and sim.cond.averaged.any()
    vary = lambda a: a * (1.0 + 0.05 * rng.random(a.shape))  # noqa: E731
    for varied in (False, True):
        kp = vary(kp0) if varied else kp0
        if halves0 is not None:
            k_lo, split, Rc = halves0
            sim.cond.set_halves(vary(k_lo) if varied else k_lo, split, Rc)
        if mixed0 is not None:
            sim.cond.set_mixed(*(tuple(vary(m) for m in mixed0) if varied else mixed0))
        bounds = sim.cond.row_minima(kp)
        uni = bounds[1]
        # (flat rows of a layered body stay row by row: their paths may cross split cells
        # whose halves agree, where the row's own k is the mean)
        counts = np.bincount(uni, minlength=3)
        assert (counts[0] == uni.size) if varied else all(counts[u] >= as_is[u] for u in range(3)), counts
        Q, QD = sim.cond.apply(T, kp, bounds, Tface)
        alone, alone_d = rows_one_at_a_time(sim.cond, T, kp, bounds, Tface)
        assert np.array_equal(Q, alone) and np.array_equal(QD, alone_d)
        assert np.array_equal(Q, on_two_threads(lambda: sim.cond.apply(T, kp, bounds, Tface)[0]))


@pytest.mark.parametrize("layup", ["[0/90]s", "[0/90]2s"])
def test_laminate_carries_an_in_plane_field(layup):
    """T linear in x through a [0/90] carbon/epoxy-like laminate (k = 10, 1, 0.8; 4 and 2
    planes per ply): every free particle's rate is 0 to round-off, and the
    hot face gives sum_plies k_x t (400 - 300) / Lx within 0.3 % (measured -0.06 % and -0.17 %:
    a diagonal pair across plies takes the harmonic mean of k_x). When the cap read the plies'
    in-plane contrast as a rough field it was +15 % and +21 %."""
    m = solid("cf", 1000.0, 1000.0, None, k_principal=[10.0, 1.0, 0.8])
    raw = {"name": "lam", "initial_temperature": 300.0, "material": m,
           "geometry": {"dim": 3, "lengths": [0.004, 0.004, 0.002], "spacing": 1.25e-4},
           "layers": [{"thickness": 0.002, "layup": layup}],
           "boundary": {"x_min": {"type": "temperature", "temperature": 400.0},
                        "x_max": {"type": "temperature", "temperature": 300.0}},
           "time": {"dt": 1e-4, "end": 1e-3}}
    sim = Simulation(casemod.validate(raw))
    x = sim.points[:, 0]
    T = 400.0 - 100.0 * x / 0.004
    free = ~sim.boundary.dirichlet
    r = sim.rates(T, sim.rho, np.zeros(T.size), 0.0)
    assert np.abs(r.dEdt[free]).max() < 1e-9 * 10.0 * 100 / 0.004 / 1.25e-4
    kp, _, halves, _ = sim.body.stage_properties(T, sim.chi, sim.rho)
    sim.cond.set_halves(*halves)
    _, QD = sim.cond.apply(T, kp, sim.cond.row_minima(kp), sim.boundary.face_temperatures(0.0))
    kx_t = sum((10.0 if abs(p.material.ply_angle_deg) < 1 else 1.0) * p.thickness for p in sim.case.layer_stack())
    q = kx_t * 100.0 / 0.004 * 0.004
    got = QD[free & (x < 0.002)].sum()
    print(f"\n{layup}: in-plane heat {got / q - 1:+.2%} of sum k_x t")
    assert abs(got / q - 1) < 3e-3
