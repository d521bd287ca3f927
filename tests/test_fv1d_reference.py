"""Verification of the independent 1-D finite-volume reference (tests/fv1d_reference.py)
against the closed forms of PHYSICS.md section 10, and its conservation and self-convergence.

Every tolerance is justified next to it.  The reference solver never imports msph.
"""
import math
import time

import numpy as np
import pytest
from scipy.special import erfc, erfcx

import fv1d_reference as fv


def const_material(k=1.0, rho=1000.0, cp=1000.0, eps=0.0, absorptance=1.0, extinction=None, reactions=(),
                   rho_c=None, gas=None):
    """A constant-property material dict in the preset layout."""
    v = {"density": rho, "cp": cp, "k": k, "emissivity": eps, "absorptance": absorptance}
    c = dict(v, density=rho if rho_c is None else rho_c)
    if extinction is not None:
        v["extinction"] = c["extinction"] = extinction
    mat = {"T_ref": 298.0, "eta": 0.0, "virgin": v, "char": c, "reactions": list(reactions)}
    if gas is not None:
        mat["gas"] = gas
    return mat


def ierfc(x):
    return np.exp(-x * x) / math.sqrt(math.pi) - x * erfc(x)


def order(errors):
    e = np.asarray(errors, dtype=float)
    return np.log2(e[:-1] / e[1:])


# ------------------------------------------------------------------ 1. semi-infinite body
def test_semi_infinite_surface_flux_second_order():
    """dT = (2 q0/k) sqrt(kappa t) ierfc(z / (2 sqrt(kappa t))).  k = 1, rho c = 1e6,
    q0 = 1e5 W/m^2, t = 2 s (surface rise 160 K).  L = 20 mm is 14 diffusion lengths, so the
    finite slab differs from the half-space by far less than 1e-10 K."""
    mat = const_material()
    q0, kap, t = 1e5, 1e-6, 2.0
    depths = np.array([0.0, 0.5e-3, 1e-3, 2e-3])
    exact = 300.0 + 2 * q0 * math.sqrt(kap * t) * ierfc(depths / (2 * math.sqrt(kap * t)))
    errs = []
    for dx in (4e-4, 2e-4, 1e-4):
        r = fv.run(mat, L=0.02, dx=dx, dt=0.01, t_end=t, T0=300.0, I0=q0, radiation=False, depths=depths)
        e = np.abs(r.T_at_depth[-1] - exact)
        assert abs(r.T_surface[-1] - r.T_at_depth[-1, 0]) < 1e-12
        errs.append(e.max())
        assert np.abs(r.energy_error).max() < 1e-12      # conservative: round-off only
    print("semi-infinite: max error (K) for dx = 0.4, 0.2, 0.1 mm:", errs, "orders", order(errs))
    # measured 0.80, 0.20, 0.050 K: the scheme is second order in dx (time error < 1e-4 K here)
    assert errs[-1] < 0.06
    assert np.all(order(errs) > 1.9)


def test_time_order_euler_and_trbdf2():
    """Same problem at dx = 0.2 mm, dt halved: backward Euler converges at first order, TR-BDF2 at
    second order (differences of successive runs; the spatial error cancels)."""
    mat = const_material()
    out = {}
    for scheme in ("euler", "trbdf2"):
        Ts = []
        for dt in (0.1, 0.05, 0.025, 0.0125):
            r = fv.run(mat, L=0.02, dx=2e-4, dt=dt, t_end=2.0, T0=300.0, I0=1e5, radiation=False,
                       scheme=scheme)
            Ts.append(r.T_surface[-1])
        d = np.abs(np.diff(Ts))
        out[scheme] = order(d)
        print(scheme, "successive differences (K):", d, "orders", order(d))
    assert np.all(np.abs(out["euler"] - 1.0) < 0.15)
    assert np.all(out["trbdf2"] > 1.8)


def test_pulse_superposition():
    """A callable I0(t): a 1 s pulse of 1e5 W/m^2 (absorptance 1) on the half-space of the test
    above, 2 s; exact: f(z, t) - f(z, t - 1) with f the constant-flux solution.  The start of a
    step takes the right limit of I0 and its end the left limit, so the absorbed energy is
    exactly q0 * 1 s, and the error is the spatial one (measured max over the outputs 0.229 K at
    dx = 0.1 mm, 0.057 K at 0.05 mm: second order; dt = 10 ms or 5 ms makes no difference)."""
    q0, kap = 1e5, 1e-6
    depths = np.array([0.0, 5e-4])

    def f(z, t):
        tt = np.maximum(t, 1e-300)
        return np.where(t > 0, 2 * q0 * np.sqrt(kap * tt) * ierfc(z / (2 * np.sqrt(kap * tt))), 0.0)

    errs = []
    for dx in (1e-4, 5e-5):
        r = fv.run(const_material(), L=0.02, dx=dx, dt=0.01, t_end=2.0, T0=300.0,
                   I0=lambda t: q0 if t <= 1.0 else 0.0, radiation=False, depths=depths, out_every=0.1)
        exact = 300.0 + f(depths[None, :], r.time[:, None]) - f(depths[None, :], r.time[:, None] - 1.0)
        errs.append(np.abs(r.T_at_depth - exact).max())
        assert abs(r.absorbed_laser[-1] - q0) < 1e-9 * q0
    print("pulse: max errors (K)", errs)
    assert errs[1] < 0.08 and errs[1] < 0.3 * errs[0]


@pytest.mark.slow
def test_time_order_gfrp_nonlinear():
    """TR-BDF2 stays second order with everything nonlinear on: gfrp_epoxy under 1.5915 MW/m^2
    (tables, radiation, pyrolysis and transpiration), ablation at 1400 K from ~0.35 s on, 1.2 s,
    dx = 50 um.  Successive differences for dt = 16, 8, 4 ms (max over outputs every 0.08 s of
    T_s and T at 0.5 mm): measured 0.59, 0.14 K (ratio 4.2).  (A probe within a cell or two of
    the receding front shows an extra ~0.1-0.3 K at this dx: the front cell is merged into the
    next one at a time that moves with dt, a spatial effect that shrinks with dx.)"""
    mat = fv.load_preset("gfrp_epoxy")
    res = []
    for dt in (0.016, 0.008, 0.004):
        r = fv.run(mat, L=0.01, dx=fv.graded_widths(0.01, 5e-5, 2e-3, 1.05), dt=dt, t_end=1.2, T0=298.0,
                   I0=1.5915e6, radiation=True, ablation={"temperature": 1400.0, "latent_heat": 1.0e6},
                   depths=[5e-4], out_every=0.08, gas_face="central")
        res.append(np.concatenate([r.T_surface, r.T_at_depth[:, 0]]))
    d = [np.nanmax(np.abs(a - b)) for a, b in zip(res[:-1], res[1:])]
    print("gfrp TR-BDF2 successive differences (K):", d, "ratio", d[0] / d[1])
    assert d[1] < 0.35 * d[0]
    assert d[1] < 0.2


def test_volume_absorption_beer_lambert():
    """Beer-Lambert source I_a mu exp(-mu z) on an insulated half-space, surface (PHYSICS.md 10):
    dT_s = 2 I_a/k sqrt(kappa t/pi) - I_a/(mu k) + I_a/(mu k) exp(mu^2 kappa t) erfc(mu sqrt(kappa t)).
    mu = 2000 /m (absorption depth 0.5 mm), I_a = 1e5 W/m^2 (absorptance 0.8 of 1.25e5), t = 2 s."""
    mu, kap, t, Ia = 2000.0, 1e-6, 2.0, 1e5
    mat = const_material(absorptance=0.8, extinction=mu)
    x = mu * math.sqrt(kap * t)
    exact = 300.0 + 2 * Ia * math.sqrt(kap * t / math.pi) - Ia / mu + Ia / mu * erfcx(x)
    errs = []
    for dx in (2e-4, 1e-4, 5e-5):
        r = fv.run(mat, L=0.02, dx=dx, dt=0.01, t_end=t, T0=300.0, I0=1.25e5, absorption="volume",
                   radiation=False)
        errs.append(abs(r.T_surface[-1] - exact))
        # the beam is absorbed in full well before the back face (exp(-40))
        assert abs(r.absorbed_laser[-1] - Ia * t) < 1e-9 * Ia * t
        assert np.abs(r.energy_error).max() < 1e-12
    print("Beer-Lambert surface error (K):", errs, "orders", order(errs))
    # measured 0.59, 0.149, 0.037 K (of a 96 K rise) for dx = 200, 100, 50 um: second order
    assert errs[-1] < 0.05
    assert np.all(order(errs) > 1.8)


# ------------------------------------------------------------------ 2. insulated slab
def test_slab_insulated_back_series():
    """Slab L = 10 mm, q0 into z = 0, back insulated, x = L - z (PHYSICS.md 10):
    dT = q0 t/(rho c L) + q0 L/k [(3x^2 - L^2)/(6 L^2)
         - 2/pi^2 sum_n (-1)^n/n^2 exp(-kappa n^2 pi^2 t/L^2) cos(n pi x/L)].
    k = 1, rho c = 1e6, q0 = 1e5, t = 10 s (surface rise ~ 400 K, back face ~ 110 K)."""
    mat = const_material()
    q0, kap, Lz, t = 1e5, 1e-6, 0.01, 10.0
    depths = np.array([0.0, 2.5e-3, 5e-3, 0.01])
    xx = Lz - depths
    nn = np.arange(1, 400)[:, None]
    series = ((-1.0) ** nn / nn ** 2 * np.exp(-kap * nn ** 2 * math.pi ** 2 * t / Lz ** 2)
              * np.cos(nn * math.pi * xx[None, :] / Lz)).sum(axis=0)
    exact = 300.0 + q0 * t / (1e6 * Lz) + q0 * Lz * ((3 * xx ** 2 - Lz ** 2) / (6 * Lz ** 2) - 2 / math.pi ** 2 * series)
    errs = []
    for dx in (1e-3, 5e-4, 2.5e-4):
        r = fv.run(mat, L=Lz, dx=dx, dt=0.02, t_end=t, T0=300.0, I0=q0, radiation=False, depths=depths)
        errs.append(np.abs(r.T_at_depth[-1] - exact).max())
        # stored energy = q0 t exactly (adiabatic back, no losses): conservation
        assert abs(r.energy_stored[-1] - q0 * t) < 1e-10 * q0 * t
    print("slab: max error (K) for dx = 1, 0.5, 0.25 mm:", errs, "orders", order(errs))
    # measured 2.24, 0.56, 0.14 K (of a 400 K rise): second order.  (The back-face value is read
    # from the last cell centre, second order at an adiabatic face: T'' dx^2 / 8.)
    assert errs[-1] < 0.2
    assert np.all(order(errs) > 1.8)


# ------------------------------------------------------------------ 3. isothermal kinetics
@pytest.mark.parametrize("m", [0.5, 1.0, 3.0])
def test_isothermal_kinetics_closed_form(m):
    """W^(1-m) = W0^(1-m) - (1-m) K t, W = W0 exp(-K t) (m = 1): the update is exact for any
    dt, so 1 step, 10 steps and 1000 steps agree to round-off, and match the closed form."""
    K, t = 0.7, 3.0
    W0 = np.array([1.0, 0.6, 0.05])
    if m == 1.0:
        exact = W0 * np.exp(-K * t)
    else:
        exact = np.maximum(W0 ** (1 - m) - (1 - m) * K * t, 0.0) ** (1 / (1 - m))
    for nsteps in (1, 10, 1000):
        W = W0.copy()
        for _ in range(nsteps):
            W = fv.isothermal_W(W, np.full(3, K * t / nsteps), m)
        np.testing.assert_allclose(W, exact, rtol=1e-10, atol=1e-14)
    # W stays in [0, 1] for any K t (m < 1 finishes in finite time)
    W = fv.isothermal_W(np.array([1.0, 0.3, 0.0]), np.array([1e3, 1e-3, 1.0]), m)
    assert np.all((W >= 0) & (W <= 1)) and W[2] == 0.0


def test_isothermal_kinetics_through_the_solver():
    """A body with no heat of decomposition (h_v = h_c = h_g at every T: same cp, same h_ref) and
    no boundary heat stays exactly isothermal while it pyrolyses; the gas produced must equal
    sum_i drho_i L chi_i(t) with the closed form chi_i = 1 - W_i (two reactions, m = 1 and 3,
    one with n = 1)."""
    T0, Lz = 700.0, 1e-3
    rx = [dict(drho=100.0, A=50.0, E=2.0e4, m=1.0, n=0.0, T_onset=300.0),
          dict(drho=50.0, A=0.02, E=1.0e4, m=3.0, n=1.0, T_onset=300.0)]
    mat = const_material(rho=1000.0, rho_c=850.0, reactions=rx, gas={"cp": 1000.0, "h_ref": 0.0}, absorptance=0.5)
    mat["virgin"]["h_ref"] = mat["char"]["h_ref"] = 0.0
    r = fv.run(mat, L=Lz, dx=1e-4, dt=0.05, t_end=2.0, T0=T0, radiation=False, depths=[0.0, 5e-4, 1e-3])
    t = r.time
    K1 = 50.0 * math.exp(-2.0e4 / (fv.R_GAS * T0))
    K2 = 0.02 * T0 * math.exp(-1.0e4 / (fv.R_GAS * T0))
    chi1 = 1 - np.exp(-K1 * t)
    chi2 = 1 - (1 + 2 * K2 * t) ** (-0.5)
    exact = Lz * (100.0 * chi1 + 50.0 * chi2)
    np.testing.assert_allclose(r.pyrolysis_mass_loss, exact, rtol=1e-10, atol=1e-14)
    assert np.abs(r.T_at_depth - T0).max() < 1e-8
    assert np.abs(r.mass_error).max() < 1e-13


@pytest.mark.parametrize("gas_face", ["upwind", "central"])
def test_heat_of_decomposition_closed_form(gas_face):
    """The h-bar term of eq. (1) with the mixing rule, in closed form: an adiabatic body with one
    cp for virgin, char and gas has h_g - h-bar = Q (a constant: h_ref,g - (rho_v h_ref,v -
    rho_c h_ref,c)/(rho_v - rho_c)), so rho cp dT/dt = Q drho/dt gives, whatever the kinetics,
        T = T0 + (Q/cp) ln(rho / rho_v).
    Q = +3e5 J/kg (endothermic), rho 1000 -> 700, T0 = 800 K, 20 s (T falls by ~82 K; the
    reaction slows as it cools).  TR-BDF2: measured max error 2.4e-3 K at dt = 0.5 s, 5.9e-4 K at
    0.25 s (second order); a sign error in h-bar would be ~160 K off."""
    rx = [dict(drho=300.0, A=10.0, E=3.0e4, m=1.0, n=0.0, T_onset=300.0)]
    mat = const_material(rho=1000.0, rho_c=700.0, reactions=rx, gas={"cp": 1000.0, "h_ref": 3.0e5}, absorptance=0.5)
    r = fv.run(mat, L=1e-3, dx=1e-4, dt=0.25, t_end=20.0, T0=800.0, radiation=False, depths=[0.0, 5e-4, 1e-3],
               out_every=1.0, gas_face=gas_face)
    rho = 1000.0 - r.pyrolysis_mass_loss / 1e-3
    exact = 800.0 + 300.0 * np.log(rho / 1000.0)
    assert exact[-1] < 725.0                               # the test is not vacuous
    assert np.abs(r.T_at_depth - exact[:, None]).max() < 2e-3
    assert np.abs(r.energy_error).max() < 1e-9


# ------------------------------------------------------------------ 4. quasi-steady ablation
@pytest.mark.slow
@pytest.mark.parametrize("latent", [1.0e6, 0.0])
def test_quasi_steady_ablation_speed(latent):
    """Constant properties, no pyrolysis, no radiation, long slab: the recession rate tends to
    v = q_abs / (rho [c (T_abl - T0) + L_abl]) and the profile ahead of the front to
    T0 + (T_abl - T0) exp(-v (z - s)/kappa).  Lengths in units of kappa/v, times in kappa/v^2:
    12 time units on a 20-unit slab.  L_abl = 1 MJ/kg: TR-BDF2, dx = 1/16, dt = 0.05.
    L_abl = 0 (the surface is removed as soon as it reaches T_abl): the solver uses backward
    Euler (see FV1D), dx = 1/12, dt = 0.01."""
    rho, c, k = 1000.0, 1000.0, 1.0
    q, T0, Tab = 1.0e7, 300.0, 1000.0
    kap = k / (rho * c)
    v = q / (rho * (c * (Tab - T0) + latent))
    ls, ts = kap / v, kap / v ** 2
    nd, ndt = (16, 0.05) if latent > 0 else (12, 0.01)
    dx, dt = ls / nd, ndt * ts
    nsteps = int(round(12 / ndt))
    mat = const_material(k=k, rho=rho, cp=c)
    r = fv.run(mat, L=20 * nd * dx, dx=dx, dt=dt, t_end=nsteps * dt, T0=T0, I0=q, radiation=False,
               ablation={"temperature": Tab, "latent_heat": latent}, out_every=dt * int(round(1 / ndt)))
    rate = np.diff(r.recession) / np.diff(r.time)
    print(f"L_abl = {latent:g}: v_exact = {v:.6e} m/s; rate/v - 1 per unit time:", rate / v - 1, r.info)
    # The approach to the steady state: rate/v - 1 = -2e-4 (L_abl = 1 MJ/kg) and -3.9e-4
    # (L_abl = 0) after 12 units, measured.  In the steady state conservation makes the mean rate
    # exact whatever dx and dt, so this checks the ablation bookkeeping and the approach.
    assert abs(rate[-1] / v - 1.0) < 6e-4
    assert np.all(r.T_surface[r.ablating] <= Tab + 1e-9)
    # steady profile ahead of the front.  L_abl = 1 MJ/kg: second order in dx (measured 0.32 K at
    # dx = 1/16, 0.18 K at 1/20, 0.047 K at 1/40, of a 700 K difference).  L_abl = 0: backward
    # Euler's first-order time error dominates (measured 2.3 K at dt = 0.02, 1.1 K at 0.01).
    prof = r.profile
    xi = prof["z"] - prof["s"]
    sel = xi < 5 * ls
    Tss = T0 + (Tab - T0) * np.exp(-xi[sel] / ls)
    err = np.abs(prof["T"][sel] - Tss).max()
    print("profile error (K):", err)
    assert err < (0.6 if latent > 0 else 2.0)
    assert np.abs(r.energy_error).max() < 1e-10


# ------------------------------------------------------------------ 5. energy ledger
@pytest.mark.parametrize("absorption", ["surface", "volume"])
def test_energy_ledger_closes_gfrp(absorption):
    """gfrp_epoxy: laser 1.5915 MW/m^2 (absorptance from the preset), re-radiation and
    convection to 298 K, pyrolysis with gas transpiration, ablation at 1400 K with 1 MJ/kg,
    2 s.  Every term is a difference of face fluxes and every boundary term is booked with the
    values the update used, so the ledger closes to the Newton tolerance: |energy_error| < 1e-9 at
    every output (measured ~1e-11).  The mass ledger (initial = current + gas + removed) closes
    to round-off."""
    mat = fv.load_preset("gfrp_epoxy")
    r = fv.run(mat, L=0.01, dx=5e-5, dt=4e-3, t_end=2.0, T0=298.0, I0=1.5915e6, absorption=absorption,
               radiation=True, T_inf=298.0, h_conv=10.0, ablation={"temperature": 1400.0, "latent_heat": 1.0e6},
               out_every=0.1, depths=[1e-3])
    print(absorption, "max |energy_error|", np.abs(r.energy_error).max(), "recession (mm)", r.recession[-1] * 1e3,
          "ledger (J/m^2): in", r.energy_in[-1], "lost", r.energy_lost[-1], "gas", r.energy_gas[-1],
          "removed", r.energy_removed[-1], "stored", r.energy_stored[-1])
    assert r.ablating[-1] and r.recession[-1] > 1e-4      # every term is active
    assert r.energy_gas[-1] > 0 and r.energy_lost[-1] > 0 and r.pyrolysis_mass_loss[-1] > 0
    assert np.abs(r.energy_error).max() < 1e-9
    assert np.abs(r.mass_error).max() < 1e-12
    assert np.all(r.T_surface <= 1400.0 + 1e-9)


def test_energy_ledger_closes_tacot_flux():
    """TACOT (three m = 3 reactions, tabulated cp, k and gas enthalpy, formation enthalpies of
    -8.57e5 J/kg in the virgin phase and ~-7e6 J/kg in the gas, so h_g - h-bar changes sign):
    a prescribed 300 kW/m^2 surface flux with re-radiation, 10 mm, 5 s.  The ledger closes to
    the Newton tolerance (|energy_error| < 1e-9), the mass ledger to round-off, and the
    advancements stay in [0, 1] (density between char and virgin)."""
    mat = fv.load_preset("tacot")
    r = fv.run(mat, L=0.01, dx=fv.graded_widths(0.01, 5e-5, 4e-3, 1.05), dt=0.02, t_end=5.0, T0=298.0,
               flux=3.0e5, radiation=True, out_every=0.5, depths=[1e-3, 4e-3], gas_face="central")
    print("tacot: Ts", r.T_surface[-1], "T(1, 4 mm)", r.T_at_depth[-1], "mass loss", r.pyrolysis_mass_loss[-1],
          "max |energy_error|", np.abs(r.energy_error).max())
    assert r.T_surface[-1] > 1100.0 and r.pyrolysis_mass_loss[-1] > 0.03
    assert np.abs(r.energy_error).max() < 1e-9
    assert np.abs(r.mass_error).max() < 1e-12
    tau = r.profile["tau"]
    assert np.all((tau >= -1e-12) & (tau <= 1 + 1e-12))


def test_refuses_eta():
    mat = fv.load_preset("gfrp_epoxy")
    mat["eta"] = 0.5
    with pytest.raises(ValueError):
        fv.run(mat, L=0.01, dx=1e-3, dt=0.1, t_end=0.1, T0=298.0)


def test_table_enthalpy_exact_and_clamped():
    """h = h_ref + int cp dT for the gfrp cp table, against a fine trapezoidal quadrature, across
    the table's end (2000 K; cp held at its end value beyond)."""
    mat = fv.Material(fv.load_preset("gfrp_epoxy"))
    T = np.array([250.0, 298.0, 450.0, 600.0, 999.0, 1000.0, 1400.0, 2000.0, 2400.0])
    for hfun, cp in ((mat.h_v, mat.cp_v), (mat.h_c, mat.cp_c)):
        for Ti, hi in zip(T, hfun(T)):
            grid = np.linspace(298.0, Ti, 200001)
            vals = cp(grid)
            quad = np.sum(0.5 * (vals[1:] + vals[:-1]) * np.diff(grid))
            assert abs(hi - quad) < 1e-6 * max(1.0, abs(quad))
    assert mat.cp_v(2400.0) == 1480.0 and mat.cp_c(2400.0) == 1360.0


# ------------------------------------------------------------------ 6. self-convergence
GFRP_CASE = dict(L=0.01, T0=298.0, I0=0.7e6, radiation=True, T_inf=298.0,
                 ablation={"temperature": 1400.0, "latent_heat": 1.0e6}, depths=[5e-4, 1e-3, 2e-3])


def _differences(a, b):
    return dict(Ts=np.abs(a.T_surface - b.T_surface).max(),
                Tz=np.nanmax(np.abs(a.T_at_depth - b.T_at_depth)),
                s_um=1e6 * np.abs(a.recession - b.recession).max(),
                mp=np.abs(a.pyrolysis_mass_loss - b.pyrolysis_mass_loss).max())


@pytest.mark.slow
@pytest.mark.parametrize("gas_face", ["central", "upwind"])
def test_self_convergence_gfrp_laser_ablation(gas_face):
    """The lead's case shortened to 3.2 s (ablation starts near 2.3 s): gfrp_epoxy, 10 mm,
    I0 = 0.7 MW/m^2, re-radiation, pyrolysis, ablation at 1400 K (1 MJ/kg); uniform cells of
    dx = 50, 25, 12.5 um down to 3 mm, then growing by 5 % per cell; dt = 8 ms (time error
    < 0.01 K: see test_time_order and make_fv1d_reference.py).  Max differences over the outputs
    (every 0.2 s) must shrink.  Measured, central faces: Ts 11.7 -> 0.65 K, T(z) 1.76 -> 0.53 K,
    recession 0.19 -> 0.075 um, mass loss 8.7e-4 -> 3.3e-4 kg/m^2 (ratios 0.05-0.39: second order
    from 25 um on; at 50 um and coarser the surface temperature is noisy, +-10 K, because the
    charring front crosses cells that are thicker than the decomposition zone and the
    absorptance changes 0.85 -> 0.95 with it).  Upwind faces: ratios 0.29-0.47 (first order),
    finest Ts 2.6 K, T(z) 2.3 K.  Both converge to one limit: make_fv1d_reference.py shows the
    Richardson-extrapolated upwind values within ~0.05 K of the central ones."""
    mat = fv.load_preset("gfrp_epoxy")
    t0 = time.time()
    runs = [fv.run(mat, dx=fv.graded_widths(0.01, dx, 3e-3, 1.05), dt=8e-3, t_end=3.2, out_every=0.2,
                   gas_face=gas_face, **GFRP_CASE) for dx in (5e-5, 2.5e-5, 1.25e-5)]
    d = [_differences(a, b) for a, b in zip(runs[:-1], runs[1:])]
    print(f"\n{gas_face} ({time.time() - t0:.1f} s): max |dx=50 - 25 um| {d[0]}\n  max |25 - 12.5 um| {d[1]}")
    assert runs[-1].ablating[-1]
    ratio, bound = (0.45, 1.0) if gas_face == "central" else (0.6, 3.5)
    for key in d[0]:
        assert d[1][key] < ratio * d[0][key], key
    assert d[1]["Ts"] < bound and d[1]["Tz"] < bound
    for r in runs:
        assert np.abs(r.energy_error).max() < 1e-9
        assert np.abs(r.mass_error).max() < 1e-12
