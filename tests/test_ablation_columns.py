"""Ablation next to the body's side faces (issue 18).

Ablation removes particles column by column (the height-field model of PHYSICS.md §9 as built
in ``physics/ablation.py``): the front of a column is the plane through its first live node,
it absorbs the beam on its projected cell face, ``a I A``, whatever its position on the face,
and conduction folds at the front plane, at the crater walls between columns and at the box
faces (``cpp/conduction.cpp``, ``LatticeConduction::walk``). These tests check that

* a laterally uniform column in 3-D (square and 3 x 7) and in 2-D reproduces the 1-D slab --
  probes, recession, pyrolysis mass loss, absorbed laser, energy ledger -- after ablation
  starts as well as before it (the side faces neither cut the beam nor make energy);
* a quarter domain (beam centre on the corner, two symmetry planes) equals the full domain,
  quadrant for quadrant, crater included;
* a crater that grows into a side face closes the energy ledger as a crater in the middle of
  the face does.
"""
import numpy as np
import pytest

from msph import case as casemod
from msph.solver import Simulation

DX = 1e-4      # m: 101 particles through the 10 mm slab
DT = 2e-3      # s
END = 7.0      # s: ablation starts near 3.5 s, about 0.3 mm is gone at 7 s
EVERY = 100    # steps between the samples compared


def slab(lateral):
    """The slab of issue 18: 10 mm gfrp_epoxy, uniform beam 0.7 MW/m^2, re-radiation,
    pyrolysis, ablation at 1400 K with 1 MJ/kg; ``lateral``: nodes per lateral axis minus
    one (empty: the 1-D slab); adiabatic side faces, probes on the axis."""
    dim = len(lateral) + 1
    lengths = [n * DX for n in lateral] + [0.01]
    axis = [L / 2 for L in lengths[:-1]]
    raw = {"name": "column", "material": "gfrp_epoxy", "initial_temperature": 298.0,
           "geometry": {"dim": dim, "lengths": lengths, "spacing": DX},
           "boundary": {"front": {"type": "flux", "radiation": True}},
           "laser": {"profile": "uniform", "peak_intensity": 0.7e6},
           "ablation": {"temperature": 1400.0, "latent_heat": 1.0e6},
           "probes": {"d05": axis + [5e-4], "d1": axis + [1e-3], "d2": axis + [2e-3]},
           "time": {"dt": DT, "end": END}}
    return Simulation(casemod.validate(raw))


def history(sim, area):
    """Samples every EVERY steps: t, three probes, recession (centre and largest), mass loss
    and absorbed laser per m^2 of front face, energy_error; and the absorbed power densities
    of the front particles at the end."""
    rows = []
    n = int(round(END / DT))
    for k in range(1, n + 1):
        sim.step(DT)
        if k % EVERY == 0:
            h = sim.history()
            rows.append([sim.t, *sim.probe_values(), h["ablation_depth_centre_m"], h["ablation_depth_m"],
                         h["mass_loss_kg"] / area, h["absorbed_laser_J"] / area, h["energy_error"]])
    q = sim._q_laser[sim.columns.front]
    return np.array(rows), q


@pytest.fixture(scope="module")
def columns():
    out = {}
    for name, lateral in (("1-D", []), ("2-D 3", [2]), ("3-D 3x3", [2, 2]), ("3-D 3x7", [2, 6])):
        sim = slab(lateral)
        area = float(np.prod(sim.box.lengths[:-1])) if lateral else 1.0
        out[name] = history(sim, area)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["2-D 3", "3-D 3x3", "3-D 3x7"])
def test_uniform_column_reproduces_the_1d_slab(columns, name):
    ref, _ = columns["1-D"]
    r, q = columns[name]
    t = r[:, 0]
    assert np.all(ref[:, 4][t > 6.0] > 2 * DX)  # ablation is well under way at the end
    started = ref[:, 4] > 0
    # probes: the 2-D/3-D stencils differ from the 1-D one by O(dx^2); after ablation starts
    # the difference must not grow beyond what it is before (at 100 um: 15 K at 0.5 mm,
    # near the pyrolysis front, before; 9.5 K after)
    d = np.nanmax(np.abs(r[:, 1:4] - ref[:, 1:4]), axis=1)
    print(f"\n{name}: |probe - 1-D| before ablation {d[~started].max():.2f} K, after {d[started].max():.2f} K")
    assert d[started].max() <= d[~started].max() + 0.5
    # every column front absorbs a I A (was 1/sqrt(2), 1/sqrt(3) of it at edges and corners)
    assert q.max() == pytest.approx(q.min(), rel=1e-12)
    assert q.max() == pytest.approx(0.95 * 0.7e6 / (DX / 2), rel=1e-12)  # a I / (half-cell depth)
    # integrals per m^2 of front face over the whole run
    # absorbed laser: the absorptivity follows the front's state, whose history differs a
    # little in the first second (150 J/m^2 at 100 um, 1e-4 of the total; then it stays)
    assert np.abs(r[:, 7] - ref[:, 7]).max() <= 2e-4 * ref[-1, 7]
    np.testing.assert_allclose(r[:, 4], r[:, 5], rtol=1e-12)           # a flat front
    np.testing.assert_allclose(r[:, 4], ref[:, 4], rtol=0, atol=0.02 * DX)  # recession
    # pyrolysis mass loss: each particle layer gives up (rho_v - rho_c) dx = 0.046 kg/m^2 as
    # the reaction front crosses it, so a small shift in the front's timing shows as a
    # fraction of a layer; within 0.15 layer (a front 15 um apart) over the whole run (0.08
    # measured, at 0.6 s), and 0.5 % at the end
    assert np.abs(r[:, 6] - ref[:, 6]).max() <= 0.15 * 459.0 * DX
    assert r[-1, 6] == pytest.approx(ref[-1, 6], rel=5e-3)
    assert np.abs(r[:, 8]).max() <= 1e-12                              # ledger, worst over the run


@pytest.mark.slow
def test_column_results_do_not_depend_on_its_lateral_counts(columns):
    a, qa = columns["3-D 3x3"]
    b, qb = columns["3-D 3x7"]
    np.testing.assert_allclose(b[:, 1:8], a[:, 1:8], rtol=1e-9, atol=1e-9)


def quarter_case(n, L, centre, end):
    raw = {"name": "q", "material": "gfrp_epoxy", "initial_temperature": 298.0,
           "geometry": {"dim": 3, "lengths": [L, L, 2.5e-3], "counts": [n, n, 11]},
           "boundary": {"front": {"type": "flux", "radiation": True}},
           "laser": {"profile": "gaussian", "radius": 1.0e-3, "power": 12.0, "centre": centre},
           "ablation": {"temperature": 1400.0, "latent_heat": 1.0e6},
           "time": {"dt": 2e-3, "end": end}}
    return casemod.validate(raw)


def test_quarter_domain_equals_the_full_domain():
    """Beam centre on the corner of a quarter domain (two adiabatic faces = symmetry planes):
    the quarter equals the full domain's quadrant to round-off, crater included."""
    h = 2.5e-4
    full = Simulation(quarter_case(17, 16 * h, [8 * h, 8 * h], 0.8))
    quart = Simulation(quarter_case(9, 8 * h, [0.0, 0.0], 0.8))
    for k in range(400):
        full.step(2e-3)
        quart.step(2e-3)
    full.t = quart.t = 0.8
    af = full.alive.reshape(17, 17, 11)
    aq = quart.alive.reshape(9, 9, 11)
    assert (~aq).sum() >= 15  # a crater several columns wide and deep
    np.testing.assert_array_equal(af[8:, 8:], aq)
    # the full crater is the quadrant mirrored: the full run is symmetric too
    np.testing.assert_array_equal(af, af[::-1])
    np.testing.assert_array_equal(af, af.transpose(1, 0, 2))
    Tf = full.T.reshape(17, 17, 11)[8:, 8:]
    Tq = quart.T.reshape(9, 9, 11)
    assert np.abs(np.where(aq, Tq - Tf, 0.0)).max() <= 1e-9 * Tq[aq].max()
    hf, hq = full.history(), quart.history()
    for key in ("absorbed_laser_J", "removed_mass_kg", "mass_loss_kg"):
        assert hq[key] == pytest.approx(hf[key] / 4, rel=1e-11)
    assert hq["ablation_depth_m"] == pytest.approx(hf["ablation_depth_m"], rel=1e-12)
    assert abs(hq["energy_error"]) <= 1e-12 and abs(hf["energy_error"]) <= 1e-12


@pytest.mark.parametrize("centre", [[2.0e-3, 2.0e-3], [0.3e-3, 2.0e-3], [0.3e-3, 0.3e-3]],
                         ids=["middle", "edge", "corner"])
def test_crater_at_a_side_face_closes_the_ledger(centre):
    """A crater grown into a side face (and into two, at a corner) keeps energy_error at
    round-off over the whole run, as one in the middle of the face does."""
    sim = Simulation(quarter_case(17, 4e-3, centre, 0.8))
    worst = 0.0
    for k in range(400):
        sim.step(2e-3)
        if (k + 1) % 20 == 0:
            worst = max(worst, abs(sim.history()["energy_error"]))
    gone = ~sim.alive.reshape(17, 17, 11)
    assert gone.sum() >= 15
    if centre[0] < 1e-3:
        assert gone[0].any()  # the crater reached the side face x = 0
    print(f"\ncrater centred at {centre}: {gone.sum()} removed, worst |energy_error| {worst:.1e}")
    assert worst <= 1e-12


def test_column_members_follow_the_removals():
    """The history's fronts read the live particles of the centre column, front first
    (Columns.column_members, kept from row to row): after a removal (set_alive) they are the
    live ones left, and crossing_depth interpolates between them -- checked against the
    members and the depth written out by hand."""
    from msph.physics.columns import Columns

    dx = 1e-3
    x, y, z = np.meshgrid(np.arange(3) * dx, np.arange(2) * dx, np.arange(6) * dx, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)[::-1].copy()  # not in column order
    cols = Columns(pts, dx)
    c = int(cols.column_of[np.flatnonzero((pts[:, 0] == dx) & (pts[:, 1] == 0.0))[0]])
    mine = np.flatnonzero(cols.column_of == c)
    front_first = mine[np.argsort(pts[mine, 2])]
    o, zc = cols.column_members(c)
    assert np.array_equal(o, front_first) and np.array_equal(zc, pts[front_first, 2])
    tau = np.array([0.0, 0.0, 0.2, 0.6, 1.0, 1.0])  # along the column, front first: char to virgin
    assert cols.crossing_depth(tau, c, 0.5, 0.0, 9.0) == pytest.approx(2 * dx + (0.5 - 0.2) / (0.6 - 0.2) * dx)
    alive = np.ones(len(pts), dtype=bool)
    alive[front_first[:2]] = False  # the column's first two particles ablated
    cols.set_alive(alive)
    o, zc = cols.column_members(c)
    assert np.array_equal(o, front_first[2:]) and np.array_equal(zc, pts[front_first[2:], 2])
    assert cols.crossing_depth(tau[2:], c, 0.5, 0.0, 9.0) == pytest.approx(2.75 * dx)
    assert cols.crossing_depth(tau[2:], c, 0.1, 0.0, 9.0) == pytest.approx(2 * dx)  # the front reaches it
    alive[front_first] = False  # the whole column gone
    cols.set_alive(alive)
    assert cols.column_members(c)[0].size == 0
    assert cols.crossing_depth(np.zeros(0), c, 0.5, 0.0, 9.0) == 9.0
