"""Graded resolution along z: layers with their own ``spacing``, or ``cells`` with a geometric
``grading`` (the mapped lattice of msph.numerics.geometry.DepthMap). Against closed forms (the
semi-infinite flux solution, a steady series wall, a linear lateral field), the independent 1-D
finite-volume reference of the laser slab (tests/fv1d_reference.py), the 1-D run (a 3-D column),
and the spectrum of the step (the stable time step), with the input checks."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from scipy.special import erfc

from msph import case as casemod
from msph.case import CaseError
from msph.solver import Simulation
from msph.solver.diagnostics import BlowUp
from test_layers import B, C, D, HOT, COLD, fv_probes, run_case, steady, wall

KAPPA, K, Q = 1e-6, 1.0, 1e5  # the semi-infinite-flux verification case


def ierfc(x):
    return np.exp(-x * x) / np.sqrt(np.pi) - x * erfc(x)


def semi_infinite_error(sets):
    """(particles, worst |T - closed form| over every particle at every 0.1 s of the 2 s,
    worst |energy_error|) of the semi-infinite-flux verification case with ``sets``."""
    c = casemod.load("semi-infinite-flux", sets)
    sim = Simulation(c)
    worst = ledger = 0.0
    for _ in range(int(round(c.time.end / c.time.dt))):
        sim.step(c.time.dt)
        if abs(sim.t / 0.1 - round(sim.t / 0.1)) < 1e-9:
            z = sim.points[:, -1]
            s = np.sqrt(KAPPA * sim.t)
            ref = 300.0 + 2 * Q / K * s * ierfc(z / (2 * s))
            worst = max(worst, float(np.abs(sim.T - ref).max()))
            ledger = max(ledger, abs(sim.history()["energy_error"]))
    return sim.box.size, worst, ledger


def test_semi_infinite_flux_graded_matches_the_finest_uniform_spacing():
    """A 20 mm half-space under 1e5 W/m^2 for 2 s: 80 spacings growing by a factor of 20 from
    39 um at the front (one layer, cells = 80, grading = 20) against the uniform 40 um lattice
    (501 particles). Measured: 0.055 K against 0.043 K (of a 160 K rise) with 6.2 times fewer
    particles; a uniform lattice of 81 particles (250 um) is 0.8 K off. Both ledgers close to
    round-off."""
    n_u, e_u, l_u = semi_infinite_error(["geometry.spacing=4e-5", "time.dt=4e-4"])
    n_g, e_g, l_g = semi_infinite_error(["layers=[{thickness=0.02, cells=80, grading=20.0}]",
                                         "geometry.spacing=1e-4", "time.dt=4e-4"])
    n_c, e_c, _ = semi_infinite_error(["geometry.spacing=2.5e-4", "time.dt=4e-4"])
    print(f"\nsemi-infinite flux: uniform 40 um {n_u} particles {e_u:.3f} K; graded {n_g} particles "
          f"{e_g:.3f} K; uniform 250 um {n_c} particles {e_c:.3f} K")
    assert n_u / n_g > 6
    assert e_g < 1.5 * e_u and e_g < 0.1
    assert e_c > 5 * e_g  # the same count, uniform, is far worse: the grading does the work
    assert max(l_u, l_g) < 1e-12


def test_ablating_laser_slab_graded_agrees_with_the_reference():
    """The ablating gfrp_epoxy slab of test_against_fv_reference (0.7 MW/m^2, 12 s, pyrolysis,
    gas, re-radiation, 0.77 mm of recession) with 50 um over the first 1.5 mm and 20 spacings
    growing from 57 um to 1.35 mm behind: 51 particles instead of 201, within the tolerances
    of the uniform 50 um test. Measured: surface 1.2 K (uniform 1.1), 0.5 mm 3.8 K (4.2),
    1 and 2 mm 1.6 K (1.6), mass loss 0.5 %, recession 1.2 % (1.3 %) and 0.17 spacing,
    ledger 3e-15."""
    from test_against_fv_reference import ABLATION_PROBES, ablation_errors, assert_ablation_tolerances

    dx, dt = 5e-5, 2e-3
    raw = {"name": "slab", "material": "gfrp_epoxy", "initial_temperature": 298.0,
           "geometry": {"dim": 1, "lengths": [0.01], "spacing": dx},
           "layers": [{"thickness": 1.5e-3, "spacing": dx}, {"thickness": 8.5e-3, "cells": 20, "grading": 23.47}],
           "boundary": {"front": {"type": "flux", "radiation": True}},
           "laser": {"profile": "uniform", "peak_intensity": 0.7e6},
           "ablation": {"temperature": 1400.0, "latent_heat": 1.0e6},
           "probes": ABLATION_PROBES, "time": {"dt": dt, "end": 12.0}}
    sim = Simulation(casemod.validate(raw))
    assert sim.box.size == 51
    worst = ablation_errors(sim, dt, dx)
    print(f"\ngraded slab against the FV reference, 51 particles: {worst}")
    assert_ablation_tolerances(sim, worst)


@pytest.mark.parametrize("contact", [None, 500.0])
def test_steady_graded_wall_is_series_resistances(contact):
    """A | B | C (k = 1 | 10 | 0.2) between 400 K and 300 K with three spacings (125 um, a
    grading of 4 from 100 um, 500 um): exact to round-off at every particle, the interfaces
    included (the back side of a contact), as on a uniform lattice."""
    layers = [{"thickness": 0.0025, "spacing": 1.25e-4},
              {"thickness": 0.005, "material": B, "cells": 12, "grading": 4.0},
              {"thickness": 0.0025, "material": C, "spacing": 5e-4}]
    if contact is not None:
        layers[1]["contact_conductance"] = contact
    sim = Simulation(casemod.validate(wall(41, layers, HOT, COLD)))
    assert sim.box.size == 20 + 12 + 5 + 1
    T = steady(sim)
    z = sim.points[:, -1]
    t, k = [0.0025, 0.005, 0.0025], [1.0, 10.0, 0.2]
    Rc = 0.0 if contact is None else 1 / contact
    q = 100.0 / (sum(ti / ki for ti, ki in zip(t, k)) + Rc)
    z1, z2 = 0.0025, 0.0075
    T1b = 400 - q * z1 / k[0] - q * Rc
    T2 = T1b - q * (z2 - z1) / k[1]
    ex = np.where(z < z1 - 1e-12, 400 - q * z / k[0],
                  np.where(z < z2 - 1e-12, T1b - q * (z - z1) / k[1], T2 - q * (z - z2) / k[2]))
    err = float(np.abs(T - ex).max())
    print(f"\nsteady graded wall, contact {contact}: max error {err:.2e} K of 100 K")
    assert err < 1e-9 * 100


def lateral_case(dim, layers, k_principal=(3.0, 0.5, 0.8)):
    """A 4 x (4) x 2 mm body of an anisotropic solid, x- at 400 K, x+ at 300 K, the other
    faces adiabatic, graded along z."""
    m = {"name": "aniso", "virgin": {"density": 1000.0, "cp": 1000.0, "k_principal": list(k_principal),
                                     "emissivity": 0.0}}
    m["char"] = copy.deepcopy(m["virgin"])
    lat = [0.004] * (dim - 1)
    return casemod.validate({
        "name": "lateral", "initial_temperature": 300.0, "material": m,
        "geometry": {"dim": dim, "lengths": [*lat, 0.002], "spacing": 2.5e-4},
        "layers": layers,
        "boundary": {"x_min": {"type": "temperature", "temperature": 400.0},
                     "x_max": {"type": "temperature", "temperature": 300.0}},
        "time": {"dt": 1e-3, "end": 1e-2}})


@pytest.mark.parametrize("dim", [2, 3])
def test_graded_layers_carry_a_lateral_field_exactly(dim):
    """T linear in x through graded layers (spacings 62.5 um, then growing by 6 to 500 um):
    every free particle's rate is 0 to round-off (the mapped lateral conductivity s k1 times
    the cell's height), and the heat the hot face gives, which the cold one takes, is
    k1 (400 - 300) / Lx times the face's physical area (depth 2 mm, times 4 mm in 3-D) within
    0.1 % (measured -0.09 % in 2-D, -0.06 % in 3-D: a diagonal pair across planes of different
    stretch takes the harmonic mean of s k1 along its path, a little less than the parallel
    value). Before the cap acted on the physical conductivities only (set_stretch) it read
    +6.1 % and +7.8 %: the grading looked like a conductivity contrast to it."""
    layers = [{"thickness": 0.0005, "spacing": 6.25e-5}, {"thickness": 0.0015, "cells": 6, "grading": 6.0}]
    sim = Simulation(lateral_case(dim, layers))
    x = sim.points[:, 0]
    T = 400.0 - 100.0 * x / 0.004
    r = sim.rates(T, sim.rho, np.zeros(T.size), 0.0)
    free = ~sim.boundary.dirichlet
    scale = 3.0 * 100.0 / 0.004 / 6.25e-5  # one pair's k |grad T| / dz_min, W/m^3
    assert np.abs(r.dEdt[free]).max() < 1e-9 * scale
    # the heat the hot face's particles pass to the free ones, and the cold face's take
    kp, _, halves, _ = sim.body.stage_properties(T, sim.chi, sim.rho)
    kb, halves, _ = sim._mapped_conductivities(kp, halves)
    sim.cond.set_halves(*halves)
    _, QD = sim.cond.apply(T, kb, sim.cond.row_minima(kb), sim.boundary.face_temperatures(0.0))
    area = 0.002 * (0.004 if dim == 3 else 1.0)
    q = 3.0 * 100.0 / 0.004 * area  # W into the body at x- (and out at x+)
    hot, cold = free & (x < 0.002), free & (x > 0.002)
    print(f"\nlateral field, {dim}-D graded: from the hot face {QD[hot].sum():.12g} W, to the cold "
          f"{-QD[cold].sum():.12g} W, expected {q:.12g} W; largest |dE/dt| {np.abs(r.dEdt[free]).max():.2e} W/m^3")
    assert abs(QD[hot].sum() / q - 1) < 2e-3 and abs(-QD[cold].sum() / q - 1) < 2e-3
    assert abs(QD[hot].sum() + QD[cold].sum()) < 1e-12 * q


def test_graded_stack_in_1d_and_3d_against_finite_volumes():
    """The coating of test_layers (C on D, k 0.2 | 0.6, contact 2e3 W/(m^2 K), 1e5 W/m^2 for
    2 s) graded: 62.5 um through the 1 mm coating, then 20 spacings growing by 10 from 113 um
    through D: 37 planes instead of 81, in 1-D and as a 3-D box of 5 x 5 columns (adiabatic
    sides, 250 um laterally). Against the independent FV computation (100 cells per mm): within
    0.1 % of the rise at the probes in both (measured 0.13 K in 1-D, 0.10 K in 3-D, against
    1.1 to 1.2 K for the uniform 81 planes); every 3-D column is the same (2e-13 K), and the
    3-D box differs from the 1-D wall by at most 0.11 K (0.034 % of the rise), at the
    interface: the mapped lattice is anisotropic (k' = k (s, s, 1/s)), and where k'_x jumps
    between planes the 3-D stencil's lateral weights, whose sums along z vanish only for a
    uniform k'_x, add a little to the flux along z (docs/numerics.md). Both ledgers close."""
    probes = {"front": [0.0], "coating_mid": [0.0005], "d_2mm": [0.003]}
    ref = fv_probes(probes, [(0.001, 0.2, 1.2e6), (0.009, 0.6, 1e6)], [1 / 2e3])
    rise = ref[0] - 300.0
    sims = {}
    for dim in (1, 3):
        layers = [{"thickness": 0.001, "material": C, "spacing": 6.25e-5},
                  {"thickness": 0.009, "material": D, "contact_conductance": 2e3, "cells": 20, "grading": 10.0}]
        pr = {k: [5e-4] * (dim - 1) + v for k, v in probes.items()}
        raw = wall(37, layers, {"type": "flux", "flux": 1e5}, {"type": "adiabatic"}, dt=2.0 / 320, end=2.0,
                   probes=pr, dim=dim)
        raw["geometry"] = {"dim": dim, "lengths": [*[1e-3] * (dim - 1), 0.01], "spacing": 2.5e-4}
        sims[dim] = run_case(raw)
        assert sims[dim].box.shape[-1] == 37
    err = {d: float(np.abs(s.probe_values() - ref).max()) for d, s in sims.items()}
    T3 = sims[3].T.reshape(-1, 37)
    same = float(np.abs(T3 - T3[0]).max())
    diff = float(np.abs(T3[0] - sims[1].T).max())
    print(f"\ngraded coating on D against FV: errors {err} K of a {rise:.0f} K rise; 3-D columns "
          f"equal to {same:.1e} K, 3-D - 1-D {diff:.1e} K")
    assert err[1] < 0.001 * rise and err[3] < 0.001 * rise
    assert same < 1e-12 * rise and diff < 0.001 * rise
    for s in sims.values():
        assert abs(s.stored_energy() - s.E0 - s.E_in) < 1e-12 * s.E_in


def test_graded_stable_time_step_is_the_step_that_stays_bounded():
    """The time-step check's limit for a graded 2-D body (an anisotropic solid, spacings from
    31 um to 250 um) is the step's real limit: a rough field decays at 0.97 dt_max and grows at
    1.03 dt_max (forced past the check, which refuses it with the largest stable value;
    measured: 0.045 K left of the 1 K noise at 0.97, out of the physical range by step 192 at
    1.03)."""
    layers = [{"thickness": 0.0005, "cells": 8, "grading": 4.0}, {"thickness": 0.0015, "spacing": 1.875e-4}]
    raw = lateral_case(2, layers).model_dump(exclude_none=True)
    raw["boundary"] = {}  # adiabatic: a rough field decays to its mean, or grows
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dt_max = Simulation(casemod.validate(raw), force=True).stability.dt_max
    rng = np.random.default_rng(1)
    amp = {}
    for f in (0.97, 1.03):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = Simulation(casemod.validate({**raw, "time": {"dt": f * dt_max, "end": 1.0}}), force=True)
        sim.T = 350.0 + rng.uniform(-1, 1, sim.box.size)
        try:
            for _ in range(400):
                sim.step(f * dt_max)
            amp[f] = float(np.abs(sim.T - np.mean(sim.T)).max())
        except BlowUp:  # it grew out of the physical range
            amp[f] = np.inf
    print(f"\ngraded stable step: dt_max {dt_max:.4g} s; rough field after 400 steps: {amp}")
    assert amp[0.97] < 1.0 and amp[1.03] > 10.0
    with pytest.raises(CaseError) as e:
        Simulation(casemod.validate({**raw, "time": {"dt": 1.03 * dt_max, "end": 1.0}}))
    assert "time.dt" in str(e.value) and f"{dt_max:.4g}" in str(e.value)


def test_graded_positions_probes_and_outputs_are_physical():
    """The output points and probes are at physical depths: a linear field in z reads, at a
    probe between two graded planes, its value there; the output's z are the planes."""
    layers = [{"thickness": 0.001, "spacing": 1e-4}, {"thickness": 0.004, "cells": 16, "grading": 3.0}]
    raw = wall(21, layers, HOT, COLD, probes={"a": [0.0023], "b": [0.00075]})
    raw["geometry"] = {"dim": 1, "lengths": [0.005], "spacing": 2.5e-4}
    sim = Simulation(casemod.validate(raw))
    planes = sim.depth.planes
    assert planes.size == 27 and planes[10] == 0.001 and abs(planes[-1] - 0.005) < 1e-15
    np.testing.assert_allclose(np.diff(planes)[10:] / np.diff(planes)[10], 3 ** (np.arange(16) / 15), rtol=1e-12)
    sim.T = 400.0 - 2e4 * sim.points[:, -1]
    np.testing.assert_allclose(sim.probe_values(), [400 - 2e4 * 0.0023, 400 - 2e4 * 0.00075], rtol=0, atol=1e-10)
    _, pts, fields = sim.output_fields()
    np.testing.assert_array_equal(pts[:, -1], planes)
    assert np.all(fields["layer"][:10] == 0) and np.all(fields["layer"][11:] == 1)


def test_graded_ablating_run_restarts_bitwise(tmp_path):
    """A beam drilling through graded layers (run_cases.graded_ablating_case: into the graded
    CFRP behind a contact), stopped after 60 steps and restarted: probes, history and every
    field identical to the uninterrupted run; the output's z are the physical planes, and the
    ledger closes over the whole run."""
    from run_cases import graded_ablating_case
    from test_restart import assert_same_run, quiet_run
    from msph.app.driver import Interrupted

    ref = quiet_run(graded_ablating_case(), out=tmp_path / "ref")
    d = tmp_path / "run"
    with pytest.raises(Interrupted):
        quiet_run(graded_ablating_case(), out=d, stop_after=60)
    quiet_run(graded_ablating_case(), restart=d)
    assert_same_run(ref.out_dir, d)
    h = ref.history()
    assert h["ablation_depth_centre_m"][-1] > 4 * 0.01 / 11 and np.abs(h["energy_error"]).max() < 1e-12
    z = np.unique(ref.fields().step(0)["points"][:, 2])
    dz = 0.01 / 11
    np.testing.assert_allclose(z[:7], np.arange(7) * dz / 2, rtol=0, atol=1e-15)
    assert z.size == 13 and abs(z[-1] - 0.01) < 1e-15


def test_depth_need_not_be_a_multiple_of_the_geometry_spacing_when_every_layer_has_its_own():
    """A 2.05 mm body with the geometry's z spacing of 0.1 mm: valid when every layer sets its
    own spacing (the geometry's is then only the computation's), refused naming
    geometry.spacing when a layer relies on it."""
    base = {"name": "d", "initial_temperature": 300.0, "material": copy.deepcopy(B),
            "geometry": {"dim": 1, "lengths": [0.00205], "spacing": 1e-4}, "time": {"dt": 1e-4, "end": 1e-3}}
    good = casemod.validate({**base, "layers": [{"thickness": 0.00105, "spacing": 5e-5},
                                                {"thickness": 0.001, "spacing": 1e-4}]})
    assert good.particle_counts() == [32] and Simulation(good).points[-1, -1] == pytest.approx(0.00205, abs=1e-15)
    for layers in (None, [{"thickness": 0.00105, "spacing": 5e-5}, {"thickness": 0.001}]):
        with pytest.raises(CaseError) as e:
            casemod.validate({**base, **({"layers": layers} if layers else {})})
        assert "geometry.spacing" in str(e.value) and "not a whole multiple" in str(e.value), str(e.value)


BAD = [
    ("layers=[{thickness=0.002, spacing=3e-4}, {thickness=0.018}]", "layers.0.spacing",
     "not a whole number of spacings"),
    ("layers=[{thickness=0.002, grading=2.0}, {thickness=0.018}]", "grading", "needs cells"),
    ("layers=[{thickness=0.002, spacing=1e-4, cells=4}, {thickness=0.018}]", "layers.0", "not both"),
    ("layers=[{thickness=0.002, cells=4, grading=1e4}, {thickness=0.018}]", "grading", "between 1e-3 and 1e3"),
    ("layers=[{thickness=0.002, cells=0}, {thickness=0.018}]", "layers.0.cells", ""),
    ("layers=[{thickness=0.002, layup='[0/90]', cells=4}, {thickness=0.018}]", "layers.0", "give spacing"),
    ("layers=[{thickness=0.00205, spacing=5e-5}, {thickness=0.01795}]", "layers.1.thickness",
     "whole number of the geometry's spacings"),
    ("layers=[{thickness=0.02, spacing=-1e-4}]", "layers.0.spacing", ""),
]


@pytest.mark.parametrize("text,key,what", BAD)
def test_bad_grading_is_refused_naming_the_key(text, key, what):
    with pytest.raises(CaseError) as e:
        casemod.load("semi-infinite-flux", [text])
    msg = str(e.value)
    assert key in msg and what in msg, msg


def test_a_grading_that_makes_the_stencil_grow_is_refused():
    """In 3-D a z spacing far from the lateral one makes the mapped lattice strongly
    anisotropic, k' = k (s, s, 1/s). At 10 lateral spacings (s = 10 on the lattice of the
    lateral spacing; the interior stencil's symbol grows beyond about 8.8) the assembled operator
    of a 1.1 x 1.1 x 10 mm body has a growing mode (+0.3 % of its fastest decay rate, 0.5 1/s):
    over a 100 s run the check refuses it, naming the layers (over 1 s, a factor e^0.5 on the
    round-off, it lets it run); at 5 spacings there is none. Neighbouring spacings that jump by
    more than 2 are refused before that (layers.1)."""
    m = {"name": "iso", "virgin": {"density": 1000.0, "cp": 1000.0, "k": 1.0, "emissivity": 0.0}}
    m["char"] = copy.deepcopy(m["virgin"])

    def case(h, end):
        return casemod.validate({"name": "g", "initial_temperature": 300.0, "material": m,
                                 "layers": [{"thickness": 10 * h, "spacing": h}],
                                 "geometry": {"dim": 3, "lengths": [1e-3, 1e-3, 10 * h], "spacing": 1e-4},
                                 "time": {"dt": 1e-4, "end": end}})
    with pytest.raises(CaseError) as e:
        Simulation(case(1e-3, 100.0))
    assert "layers" in str(e.value) and "growing mode" in str(e.value)
    # a single material: the message names the spacings, not only a contrast of conductivities
    assert "planes are 0.001 to 0.001 m apart against a lateral spacing of 0.0001 m" in str(e.value), str(e.value)
    Simulation(case(1e-3, 1.0))
    Simulation(case(5e-4, 100.0))
    with pytest.raises(CaseError) as e:
        casemod.load("semi-infinite-flux", ["layers=[{thickness=0.002, spacing=2.5e-5}, {thickness=0.018}]"])
    assert "layers.1" in str(e.value) and "a factor of 4" in str(e.value) and "at most a factor of 2" in str(e.value)
