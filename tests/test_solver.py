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


@pytest.mark.parametrize("m, n", [(1.0, 0.0), (2.0, 0.0), (3.0, 0.0), (2.5, 0.0), (0.5, 1.0)])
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


LEDGER_CASES = {
    # name: (dim, front, extra case keys)
    "1-D flux, convection, radiation, pyrolysis": (1, {"type": "flux", "flux": 3.0e5, "h_conv": 20.0,
                                                      "radiation": True}, {}),
    "2-D laser (surface), radiation, pyrolysis": (2, {"type": "flux", "radiation": True},
                                                  {"laser": {"profile": "gaussian", "radius": 1.5e-3,
                                                             "peak_intensity": 2.0e6}}),
    "3-D laser (volume), convection, pyrolysis": (3, {"type": "flux", "h_conv": 50.0},
                                                  {"laser": {"profile": "gaussian", "radius": 1.5e-3,
                                                             "power": 8.0, "absorption": "volume"}}),
    "3-D rotated plies, surface laser, radiation": (3, {"type": "flux", "radiation": True},
                                                    {"laser": {"profile": "top_hat", "radius": 1.5e-3,
                                                               "power": 8.0}, "rotated": True}),
    "1-D prescribed temperature": (1, {"type": "temperature", "temperature": [[0, 300], [0.5, 900], [9, 900]]}, {}),
}


@pytest.mark.parametrize("scheme", ["euler", "heun"])
@pytest.mark.parametrize("name", list(LEDGER_CASES))
def test_energy_ledger_closes_at_every_output(name, scheme):
    """Conservative conduction (PHYSICS.md §7.1): with pyrolysis, gas transpiration,
    radiation, convection, surface and volume laser absorption, rotated plies and
    prescribed temperatures, the energy ledger closes to round-off at every output time --
    every heat flow is booked where it crosses the surface and the state is the energy
    density itself -- at any resolution (two spacings)."""
    dim, front, extra = LEDGER_CASES[name]
    extra = dict(extra)
    rotated = extra.pop("rotated", False)
    for dx in ((2e-4, 1e-4) if dim == 1 else (5e-4,)):
        mat = pyrolysing_material(A=1.2e7, E=8e4)
        for ph in ("virgin", "char"):
            mat[ph]["absorptance"] = 0.8
            mat[ph]["extinction"] = 4.0e3
            if rotated:
                mat[ph]["k_principal"] = [1.5, 0.5, 0.3]
                del mat[ph]["k"]
        if rotated:
            mat["ply_angle_deg"] = 30.0
        L = [4e-3] * (dim - 1) + [4e-3]
        raw = base_case(dim=dim, lengths=L, spacing=dx, dt=0.1 * dx * dx / (0.5 / (1200 * 1200)), end=2.0,
                        material=mat, front=front, **extra)
        raw["time"]["scheme"] = scheme
        case = casemod.validate(raw)
        sim = Simulation(case)
        n = int(round(case.time.end / case.time.dt))
        worst = 0.0
        for k in range(n):
            sim.step(case.time.dt)
            if (k + 1) % max(1, n // 20) == 0:
                h = sim.history()
                worst = max(worst, abs(h["energy_error"]))
        h = sim.history()
        assert sim.mass_loss() > 0  # pyrolysis happened
        assert h["energy_in_J"] > 0 and (h["energy_lost_J"] != 0 or "temperature" in name)
        print(f"\n{name} ({scheme}, dx {dx}): worst |energy_error| {worst:.2e}, "
              f"in {h['energy_in_J']:.4g} J, gas {h['energy_gas_J']:.4g} J")
        assert worst <= 1e-11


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


def linearised_step_matrix(sim):
    """d(dE/dt)/dT / (rho cp) of the solver's stage for constant properties, by finite
    differences of Simulation.rates (dense; small cases)."""
    n = sim.box.size
    keep = np.flatnonzero(~sim.boundary.dirichlet & sim.alive)
    T0 = sim.T.copy()
    z = np.zeros(n)
    base = sim.rates(T0, sim.rho, z, 0.5).dEdt
    cp = sim.material.cp(T0, sim.rho)
    J = np.zeros((keep.size, keep.size))
    eps = 1e-3
    for c, i in enumerate(keep):
        T = T0.copy()
        T[i] += eps
        J[:, c] = (sim.rates(T, sim.rho, z, 0.5).dEdt - base)[keep] / eps
    return J / (sim.rho[keep] * cp[keep])[:, None]


@pytest.mark.parametrize("dim, walls, anisotropic",
                         [(d, w, False) for d in (2, 3) for w in WALLS] +
                         [(3, w, True) for w in WALLS])  # ply rotation about z acts in x-y: 3-D
def test_no_growing_mode_and_the_time_step_bound_holds(dim, walls, anisotropic):
    """The solver's linearised stage (conduction, faces, losses) has no eigenvalue with a
    positive real part, and the time-step check's bound covers its fastest one."""
    sim = Simulation(casemod.validate(wall_case(dim, walls, anisotropic)))
    ev = np.linalg.eigvals(linearised_step_matrix(sim))
    fastest = np.abs(ev).max()
    assert ev.real.max() <= 1e-7 * fastest, ev.real.max()
    assert fastest <= sim.stability.rate * (1 + 1e-9)
    print(f"\n{dim}-D {walls}{' anisotropic' if anisotropic else ''}: fastest rate {fastest:.4g} 1/s, "
          f"bound {sim.stability.rate:.4g} 1/s")


def test_dt_just_above_limit_is_refused_and_really_unstable():
    raw = wall_case(3, "convection")
    dt_max = Simulation(casemod.validate(raw)).stability.dt_max
    raw["time"]["dt"] = 1.01 * dt_max
    raw["time"]["end"] = 400 * dt_max
    with pytest.raises(casemod.CaseError, match=r"time.dt: .* is unstable.*use time.dt <="):
        Simulation(casemod.validate(raw))
    # forced far beyond it: it does blow up, and the blow-up is caught with a clear message
    # naming the cause (the bound is rigorous, so a forced step must be well above it to fail)
    raw["time"]["dt"] = 8 * dt_max
    with pytest.raises(BlowUp, match=r"numerical blow-up at step \d+ .* particle \d+ at .*is above the stable limit"):
        simulate(raw, steps=400, force=True)
    # just below the limit it stays bounded
    raw["time"]["dt"] = 0.97 * dt_max
    sim = simulate(raw, steps=400)
    assert np.all((sim.T > 299) & (sim.T < 400))


def test_the_step_owns_the_clock():
    """After k steps of dt the clock reads k dt exactly (no drift from summing dt: 0.1 added
    ten times is 0.9999999999999999), a given end time is taken as it is, and after a step of
    another length the clock sums (it is off the k dt grid)."""
    raw = base_case(lengths=[0.01], spacing=1e-3, dt=0.1, end=2.0)
    sim = Simulation(casemod.validate(raw))
    t = 0.0
    for k in range(1, 11):
        sim.step(0.1)
        t += 0.1
        assert sim.t == k * 0.1 and sim.step_index == k
    assert t != sim.t  # what summing would have given
    sim.step(0.05, t_new=1.05)
    assert sim.t == 1.05 and sim.step_index == 11
    sim.step(0.1)
    assert sim.t == 1.05 + 0.1
