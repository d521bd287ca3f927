"""Verification of the thermal-pyrolysis solver against PHYSICS.md §10 and independent
references."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import erfc

from msph import case as casemod
from msph.solver import BlowUp, Simulation

from solver_cases import base_case, pyrolysing_material


def simulate(raw, steps=None, force=False):
    case = casemod.validate(raw)
    sim = Simulation(case, force=force)
    n = steps if steps is not None else int(round(case.time.end / case.time.dt))
    for k in range(n):
        sim.step(case.time.dt)
        sim.t = (k + 1) * case.time.dt
    return sim


def ierfc(x):
    return np.exp(-x * x) / np.sqrt(np.pi) - x * erfc(x)


def test_semi_infinite_flux_converges():
    """Absorbed flux q0 into a half-space (a column much deeper than sqrt(kappa t))."""
    k, rho, c, q0, t_end = 1.0, 1000.0, 1000.0, 1.0e5, 2.0
    kappa = k / (rho * c)
    errs = []
    for dx in (4e-4, 2e-4, 1e-4):
        raw = base_case(lengths=[0.02], spacing=dx, dt=0.2 * dx * dx / kappa, end=t_end,
                        front={"type": "flux", "flux": q0})
        sim = simulate(raw)
        z = sim.box.points[:, 0]
        exact = 300 + 2 * q0 / k * np.sqrt(kappa * t_end) * ierfc(z / (2 * np.sqrt(kappa * t_end)))
        errs.append(np.abs(sim.T - exact).max())
    dT = 2 * q0 / k * np.sqrt(kappa * t_end / np.pi)
    print(f"\nsemi-infinite flux: surface rise {dT:.2f} K, max errors {np.round(errs, 4).tolist()} K")
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.8), orders  # second order in space
    assert errs[2] < 2e-3 * dT  # 0.15 % at 30 particles per diffusion length


def slab_exact(z, t, L, k, rho, c, q0, terms=400):
    kappa = k / (rho * c)
    x = L - z
    n = np.arange(1, terms + 1)[:, None]
    s = ((-1.0) ** n / n**2 * np.exp(-kappa * n**2 * np.pi**2 * t / L**2) * np.cos(n * np.pi * x / L)).sum(0)
    return q0 * t / (rho * c * L) + q0 * L / k * ((3 * x**2 - L**2) / (6 * L**2) - 2 / np.pi**2 * s)


@pytest.mark.parametrize("scheme", ["euler", "heun"])
def test_slab_insulated_back_converges(scheme):
    k, rho, c, q0, L, t_end = 1.0, 1000.0, 1000.0, 1.0e5, 0.01, 10.0
    kappa = k / (rho * c)
    errs = []
    for dx in (1e-3, 5e-4, 2.5e-4):
        raw = base_case(lengths=[L], spacing=dx, dt=0.2 * dx * dx / kappa, end=t_end,
                        front={"type": "flux", "flux": q0}, back={"type": "adiabatic"})
        raw["time"]["scheme"] = scheme
        sim = simulate(raw)
        exact = 300 + slab_exact(sim.box.points[:, 0], t_end, L, k, rho, c, q0)
        errs.append(np.abs(sim.T - exact).max())
    rise = slab_exact(np.array([0.0]), t_end, L, k, rho, c, q0)[0]
    print(f"\nslab ({scheme}): surface rise {rise:.1f} K, errors {np.round(errs, 4).tolist()} K")
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.8), orders  # second order in space
    assert errs[2] < 2.5e-3 * rise  # 41 particles: 0.2 % of the surface rise


@pytest.mark.parametrize("m, n", [(1.0, 0.0), (3.0, 0.0), (0.5, 1.0)])
def test_isothermal_kinetics_exact_for_any_dt(m, n):
    """Uniform T and h_g = hbar (no heat): chi follows W^(1-m) = 1 - (1-m) K t exactly."""
    T = 700.0
    mat = pyrolysing_material(heat=0.0)
    mat["reactions"] = [{"drho": 300.0, "A": 50.0, "E": 2.0e4, "m": m, "n": n, "T_onset": 400.0}]
    raw = base_case(lengths=[0.01], spacing=1e-3, dt=0.25, end=5.0, T0=T, material=mat)
    sim = simulate(raw)
    K = 50.0 * T**n * np.exp(-2.0e4 / (8.314471469 * T))
    t = 5.0
    W = np.exp(-K * t) if m == 1 else np.maximum(1 - (1 - m) * K * t, 0) ** (1 / (1 - m))
    np.testing.assert_allclose(1 - sim.chi[0], W, rtol=1e-10)
    np.testing.assert_allclose(sim.T, T, rtol=1e-12)  # no heat released or absorbed
    assert np.all((sim.chi >= 0) & (sim.chi <= 1))


def test_kinetics_stay_bounded_with_huge_steps():
    from msph.physics.material import Reaction

    r = Reaction(drho=1.0, A=1e12, E=1e5, m=3.0, T_onset=300)
    chi = np.array([0.0, 0.5, 0.999999])
    for T in (350.0, 1000.0, 3000.0):
        out = r.advance(chi, np.full(3, T), 1e3)
        assert np.all((out >= chi) & (out <= 1.0))


def test_kinetics_temperature_exponent_and_onset():
    """m = 1 with T^n: W = exp(-A T^n exp(-E/RT) dt) exactly; no reaction below T_onset;
    the rate constant of the core equals the documented formula."""
    from msph.physics.material import R_GAS, Reaction

    r = Reaction(drho=1.0, A=2.0e-2, E=4.0e4, m=1.0, n=1.5, T_onset=500.0)
    T = np.array([450.0, 500.0, 800.0, 1300.0])
    chi = np.array([0.1, 0.2, 0.0, 0.6])
    dt = 0.37
    k = np.where(T >= 500.0, 2.0e-2 * T**1.5 * np.exp(-4.0e4 / (R_GAS * T)), 0.0)
    np.testing.assert_allclose(r.rate_constant(T), k, rtol=1e-14)
    np.testing.assert_allclose(1 - r.advance(chi, T, dt), (1 - chi) * np.exp(-k * dt), rtol=1e-13, atol=1e-15)
    assert r.advance(chi, T, dt)[0] == chi[0]


def test_kinetics_under_heating_ramp_match_ode_solver():
    """chi under a linear heating ramp vs a tight-tolerance ODE integration: first order in
    dt (the step uses T at its start)."""
    from msph.physics.material import Reaction

    r = Reaction(drho=1.0, A=1.0e8, E=1.2e5, m=2.0, T_onset=400.0)
    T = lambda t: 300.0 + 50.0 * t  # noqa: E731
    ref = solve_ivp(lambda t, c: r.rate_constant(T(t)) * (1 - c) ** 2, (0, 12), [0.0],
                    rtol=1e-11, atol=1e-13).y[0, -1]
    errs = []
    for dt in (0.04, 0.02, 0.01):
        chi = np.zeros(1)
        for i in range(int(round(12 / dt))):
            chi = r.advance(chi, np.array([T(i * dt)]), dt)
        errs.append(abs(chi[0] - ref))
    order = np.log2(errs[0] / errs[1]), np.log2(errs[1] / errs[2])
    assert 0.8 < order[0] < 1.2 and 0.8 < order[1] < 1.2
    assert errs[-1] < 0.02 * ref


def energy_balance_run(dx, scheme="heun"):
    kappa = 0.5 / (1200 * 1200)
    raw = base_case(lengths=[0.01], spacing=dx, dt=0.2 * dx * dx / kappa, end=20.0,
                    material=pyrolysing_material(), T0=300.0,
                    front={"type": "flux", "flux": 3.0e5, "h_conv": 20.0, "radiation": True})
    raw["time"]["scheme"] = scheme
    sim = simulate(raw)
    return sim, sim.history()


def test_energy_balance_with_pyrolysis_falls_with_resolution():
    errors = []
    for dx in (2e-4, 1e-4, 5e-5):
        sim, row = energy_balance_run(dx)
        assert sim.mass_loss() > 0.2 * 300 * 0.01 * 0.05  # pyrolysis happened
        assert row["energy_lost_J"] > 0 and row["energy_gas_J"] != 0  # both are booked
        errors.append(abs(row["energy_error"]))
    print(f"\nenergy balance relative errors (51, 101, 201 particles): {errors}")
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] <= 1e-3


@pytest.mark.parametrize("dim", [2, 3])
def test_laterally_uniform_problem_matches_1d(dim):
    """A front flux with pyrolysis on a 1-D column and on 2-D/3-D bodies with adiabatic sides:
    every column's depth profile agrees with the 1-D one to within the discretisation error,
    which falls with resolution (side columns use one-sided stencils, so agreement is not
    exact)."""
    diffs, rdiffs = [], []
    for dx in (2e-4, 1e-4):
        kw = dict(spacing=dx, dt=0.2 * dx * dx / (0.5 / (1200 * 1200)), end=5.0,
                  material=pyrolysing_material(A=1.2e7, E=8e4), front={"type": "flux", "flux": 1.0e5})
        one = simulate(base_case(dim=1, lengths=[0.004], **kw))
        multi = simulate(base_case(dim=dim, lengths=[8 * dx] * (dim - 1) + [0.004], **kw))
        # particles are ordered with depth fastest: each row below is one column
        diffs.append(np.abs(multi.T.reshape(-1, one.box.size) - one.T).max())
        rdiffs.append(np.abs(multi.rho.reshape(-1, one.box.size) - one.rho).max())
        rise = one.T.max() - 300
        assert one.mass_loss() > 0.03  # kg/m^2: pyrolysis is part of the test
    print(f"\n{dim}-D vs 1-D: max T differences {np.round(diffs, 3).tolist()} K of {rise:.0f} K, "
          f"rho {np.round(rdiffs, 3).tolist()} kg/m^3")
    assert diffs[0] / diffs[1] > 1.8 and diffs[1] < 3e-3 * rise
    assert rdiffs[0] / rdiffs[1] > 1.8 and rdiffs[1] < 1e-2 * 300


def gaussian_sim(angle, T_field=None, n=25, end=0.4):
    L = 0.012
    mat = {"ply_angle_deg": angle,
           "virgin": {"density": 1000.0, "cp": 1000.0, "k_principal": [3.0, 1.0, 1.0]},
           "char": {"density": 1000.0, "cp": 1000.0, "k_principal": [3.0, 1.0, 1.0]}}
    dx = L / (n - 1)
    raw = base_case(dim=3, lengths=[L, L, 2 * dx], spacing=dx, dt=0.15 * dx * dx / 3e-6, end=end,
                    material=mat)
    case = casemod.validate(raw)
    sim = Simulation(case)
    x = sim.box.points - np.r_[L / 2, L / 2, 0]
    s0 = 1.2e-3
    sim.T = 300 + 100 * np.exp(-(x[:, 0] ** 2 + x[:, 1] ** 2) / (2 * s0**2)) if T_field is None else T_field(x)
    steps = int(round(end / case.time.dt))
    for _ in range(steps):
        sim.step(case.time.dt)
    return sim, x, s0, steps * case.time.dt


def test_rotated_ply_gives_rotated_field():
    """Ply angle 90 deg with the initial field rotated by 90 deg = the 0 deg field rotated."""
    off = np.array([1.5e-3, -0.7e-3])

    def field(x):
        return 300 + 100 * np.exp(-((x[:, 0] - off[0]) ** 2 + 2 * (x[:, 1] - off[1]) ** 2) / (2 * 1.1e-3**2))

    def rotated(x):  # field(R^-1 x), R = rotation by +90 deg about z
        return field(np.stack([x[:, 1], -x[:, 0], x[:, 2]], axis=1))

    a, x, _, _ = gaussian_sim(0.0, field, n=21, end=0.2)
    b, _, _, _ = gaussian_sim(90.0, rotated, n=21, end=0.2)
    # particle p of b sits at R x_p; its value must equal a's value at x_p
    key = lambda pts: np.round(pts / 1e-6).astype(np.int64)  # noqa: E731
    target = {tuple(k): i for i, k in enumerate(key(x))}
    Rx = np.stack([-x[:, 1], x[:, 0], x[:, 2]], axis=1)
    idx = np.array([target[tuple(k)] for k in key(Rx)])
    np.testing.assert_allclose(b.T[idx], a.T, atol=1e-9 * 100)
    assert np.abs(a.T - b.T).max() > 1.0  # the anisotropy does matter


def test_anisotropic_gaussian_spreads_like_the_analytic_solution():
    """Off-axis principal directions (30 deg): a Gaussian in an infinite orthotropic medium
    stays Gaussian with covariance S0 + 2 kappa t (kappa = K/(rho c), rotated). The error
    (largest at the peak) falls at second order."""
    angle = 30.0
    a = np.deg2rad(angle)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    kap = R @ np.diag([3e-6, 1e-6]) @ R.T
    errs = []
    for n in (25, 41):
        sim, x, s0, t = gaussian_sim(angle, n=n, end=0.25)
        S = s0**2 * np.eye(2) + 2 * kap * t
        xy = x[:, :2]
        exact = 300 + 100 * s0**2 / np.sqrt(np.linalg.det(S)) * np.exp(
            -0.5 * np.einsum("na,ab,nb->n", xy, np.linalg.inv(S), xy))
        errs.append(np.abs(sim.T - exact).max())
        peak = exact.max() - 300
    print(f"\nanisotropic Gaussian: errors {np.round(errs, 3).tolist()} K of a {peak:.1f} K peak")
    assert errs[1] < errs[0] / 2.2  # dx ratio 1.6: second order gives 2.6
    assert errs[1] < 0.012 * peak
    # the principal axes are tilted: the computed bump's covariance has the analytic tilt sign
    w = sim.T - 300
    cov = np.einsum("n,na,nb->ab", w, xy, xy) / w.sum()
    assert cov[0, 1] > 0.5 * (S[0, 1])


WALLS = {
    "adiabatic": {},
    "front temperature": {"front": {"type": "temperature", "temperature": 500.0}},
    "convection": {"front": {"type": "flux", "flux": 1e4, "h_conv": 5e3},
                   "sides": {"type": "flux", "h_conv": 2e3, "T_inf": 350.0}},
    "radiation": {"front": {"type": "flux", "flux": 1e5, "radiation": True},
                  "back": {"type": "temperature", "temperature": 300.0}},
    "mixed": {"front": {"type": "temperature", "temperature": [[0, 300], [1, 600]]},
              "back": {"type": "flux", "h_conv": 1e3}, "sides": {"type": "adiabatic"}},
}


def wall_case(dim, walls, anisotropic=False, dt=1e-3):
    mat = None
    if anisotropic:
        ph = {"density": 1000.0, "cp": 1000.0, "k_principal": [3.0, 1.0, 0.5], "emissivity": 0.9}
        mat = {"ply_angle_deg": 35.0, "virgin": dict(ph), "char": dict(ph)}
    n = 9 if dim == 2 else 6
    return base_case(dim=dim, lengths=[0.01] * dim, spacing=0.01 / (n - 1), dt=dt, end=10 * dt,
                     material=mat, **WALLS[walls])


@pytest.mark.parametrize("dim, walls, anisotropic",
                         [(d, w, False) for d in (2, 3) for w in WALLS] +
                         [(3, w, True) for w in WALLS])  # ply rotation about z acts in x-y: 3-D
def test_assembled_operator_has_no_growing_mode_and_sets_dt(dim, walls, anisotropic):
    sim = Simulation(casemod.validate(wall_case(dim, walls, anisotropic)))
    A = sim.stability_matrix.toarray()
    ev = np.linalg.eigvals(A)
    lam_min = ev.real.min()
    assert ev.real.max() <= 1e-9 * abs(lam_min), ev.real.max()
    # forward Euler: |1 + dt lambda| <= 1 for every eigenvalue
    neg = ev[ev.real < -1e-12 * abs(lam_min)]
    assert sim.stability.dt_max == pytest.approx(np.min(-2 * neg.real / np.abs(neg) ** 2), rel=1e-6)


@pytest.mark.parametrize("walls", ["convection", "mixed"])
def test_stability_matrix_is_the_solver_operator(walls):
    """For constant properties and linear losses the solver's dT/dt is affine in T with
    exactly the matrix used for the time-step limit."""
    sim = Simulation(casemod.validate(wall_case(3, walls, anisotropic=True)))
    r = np.random.default_rng(1)
    keep = ~sim.boundary.dirichlet
    T1, T2 = 300 + r.uniform(0, 50, sim.box.size), 300 + r.uniform(0, 50, sim.box.size)
    T1[~keep] = T2[~keep] = 400.0
    z = np.zeros(sim.box.size)
    d1, _ = sim.rates(T1, sim.rho, z, 0.5)
    d2, _ = sim.rates(T2, sim.rho, z, 0.5)
    np.testing.assert_allclose((d1 - d2)[keep], sim.stability_matrix @ (T1 - T2)[keep],
                               rtol=1e-9, atol=1e-9 * np.abs(d1).max())


def test_dt_just_above_limit_is_refused_and_really_unstable():
    raw = wall_case(3, "convection")
    dt_max = Simulation(casemod.validate(raw)).stability.dt_max
    raw["time"]["dt"] = 1.01 * dt_max
    raw["time"]["end"] = 400 * dt_max
    with pytest.raises(casemod.CaseError, match=r"time.dt: .* is unstable.*use time.dt <="):
        Simulation(casemod.validate(raw))
    # forced: it does blow up, and the blow-up is caught with a clear message
    raw["time"]["dt"] = 1.3 * dt_max
    with pytest.raises(BlowUp, match=r"numerical blow-up at step \d+ .* particle \d+ at"):
        simulate(raw, steps=400, force=True)
    # just below the limit it stays bounded
    raw["time"]["dt"] = 0.97 * dt_max
    sim = simulate(raw, steps=400)
    assert np.all((sim.T > 299) & (sim.T < 400))


def test_conductivity_gradients_only_where_they_can_differ_from_zero():
    """The gradients of the conductivity basis (x_v) and of h_g are computed only at rows
    near decomposed particles or with a gas flow (Simulation._gradient_rows). Checked against
    the full pass: away from those rows the full gradients are 0 to round-off; at them they
    are not (the test is not empty); and the run agrees with one computing them everywhere to
    round-off, while the rows are a small part of the body."""
    case = casemod.load("gfrp-laser-small")
    runs = []
    for everywhere in (False, True):
        sim = Simulation(case)
        if everywhere:
            sim._gradient_rows = lambda rho, mdot: None
        for _ in range(400):  # 0.8 s: the heated spot decomposes, gas flows
            sim.step(case.time.dt)
        runs.append(sim)
    sim, ref = runs
    rows = sim._gradient_rows(sim.rho, sim._mdot)
    live = np.flatnonzero(sim.alive)
    assert 0 < rows.size < 0.2 * live.size
    assert np.isin(np.flatnonzero(sim._mdot != 0), rows).all()
    m = sim.material
    xv = m.virgin_fraction(sim.rho)
    h_g = m.stage_properties(sim.T, sim.rho)[3]
    _, G = sim.op.derivatives_and_gradients(sim.T, sim.grad_op, np.column_stack([xv, h_g]))
    dx = sim.box.spacing[0]
    off = np.setdiff1d(live, rows)
    assert np.abs(G[off, 0]).max() <= 1e-10 / dx  # grad x_v: 0 where the density is uniform
    assert np.abs(G[rows, 0]).max() > 0.1 / dx  # ... and not where it decomposes
    assert np.abs(sim.T - ref.T)[live].max() <= 1e-9
    np.testing.assert_allclose(sim.rho, ref.rho, rtol=0, atol=1e-9)


def test_mixed_second_derivatives_only_where_used_change_nothing():
    """Without cross terms in K (gfrp_epoxy, plies unrotated) the mixed second derivatives
    of T are computed only at the probes: the run, its probes and the stored derivatives
    there are bit for bit those of a run computing them everywhere."""
    case = casemod.load("gfrp-laser-small")
    runs = []
    for everywhere in (False, True):
        sim = Simulation(case)
        if everywhere:
            sim._cross = None
        for _ in range(150):
            sim.step(case.time.dt)
        runs.append(sim)
    sim, ref = runs
    assert sim._cross is not None and sim._cross.sum() == np.unique(sim.probe_ids).size
    np.testing.assert_array_equal(sim.T, ref.T)
    np.testing.assert_array_equal(sim.probe_values(), ref.probe_values())
    p = sim.probe_ids
    np.testing.assert_array_equal(sim.D[p], ref.D[p])
    assert not sim.D[~sim._cross, 6:].any() and ref.D[:, 6:].any()
