"""Independent 1-D finite-volume reference solver for msph (written from PHYSICS.md only).

Nothing here imports or copies ``msph``: the only project files it reads are the material
presets (TOML data, ``src/msph/data/materials/NAME.toml``).  It is meant as a plain,
conservative, convergent reference to compare the MSPH solver against.

Model (PHYSICS.md sections 2, 3, 5, 6, 7.1; eta = 0 only)
----------------------------------------------------------
Depth z runs from the original front face (z = 0) to the back face (z = L).  In conservative
form (PHYSICS.md 7.1, "Gas")

    d(rho h)/dt = d/dz(k dT/dz) + d(mdot_g h_g)/dz + q_laser,
    mdot_g(z) = int_z^L (-drho/dt) dz'  >= 0   (gas flows toward the front; back impermeable)

with the FIAT/PATO mixing rule (3.2): tau = (rho - rho_c)/(rho_v - rho_c),
x_v = tau rho_v / rho, P = x_v P_v(T) + (1 - x_v) P_c(T) for cp, h, k, emissivity,
absorptance and extinction.  Note rho h = tau rho_v h_v(T) + (1 - tau) rho_c h_c(T) exactly.
Phase enthalpies h = h_ref + int_{T_ref}^T cp dT, evaluated exactly for a piecewise-linear cp
table (piecewise quadratic h).  Every [T, value] table is interpolated linearly and HELD
CONSTANT BEYOND ITS ENDS (the project's convention; gfrp_epoxy's tables end at 1000 K, so above
1000 K cp, k of both phases are their 1000 K values).  A gas ``h`` table is treated the same way
(constant beyond its ends); ``cp`` + ``h_ref`` gives h_g = h_ref + cp (T - T_ref).
The 1-D conductivity is the zz component: ``k`` if isotropic, else ``k_principal[2]`` (or, with
a general ``rotation`` matrix R whose columns are the principal axes, sum_a R[2][a]^2 k_a;
a ply angle about z does not change k_zz).
Kinetics (3.1): dchi_i/dt = A T^n (1 - chi_i)^m exp(-E/(R T)) for T >= T_onset,
rho = rho_v - sum_i drho_i chi_i, R = 8.314471469 J/(mol K); sigma = 5.6697e-8 W/(m^2 K^4).

Discretisation (and why)
------------------------
* Cell-centred finite volumes on a FIXED grid of faces (uniform, or any list of cell widths,
  e.g. ``graded_widths``: uniform near the front, growing by a few % per cell behind).  The
  solid never moves, so chi and rho stay attached to their cells: no remapping or advection of
  the decomposition state (a Landau-transformed grid would have to advect chi and would smear
  the sharp pyrolysis fronts).  The moving ablation front is represented continuously by a
  PARTIAL FRONT CELL [s, z_{f+1}]: its length l_f = z_{f+1} - s shrinks as s grows; when l_f
  drops below ``merge_fraction`` (0.5) of its nominal width it is merged into the next cell
  (energy, volume and each reaction's reacted mass are added: exact; the merged cell's T is
  solved from its energy), so the front cell stays between 0.5 and 1.5 nominal widths long.
* Conduction in flux form: interior face flux (T_{j-1} - T_j)/R_j with the series resistance
  R_j = l_{j-1}/(2 k_{j-1}) + l_j/(2 k_j) (harmonic mean: right for jumps in k).  The surface
  temperature T_s is a face unknown: the half cell between the surface and the front-cell
  centre has R_s = (l_f/2) (1/k_s + 1/k_f)/2 (trapezoidal rule for int dz/k, k_s = k(T_s) at
  the surface composition), and T_s satisfies the surface energy balance
      q_in(T_s) - eps sigma (T_s^4 - T_inf^4) - h_c (T_s - T_inf) - (T_s - T_f)/R_s
          - rho_f L_abl ds/dt = 0,
  so the boundary heat enters the front cell exactly (PHYSICS.md 5 and 7.1).
* Surface composition: absorptance, emissivity and k_s are mixed with the virgin fraction AT
  the surface, from tau extrapolated linearly from the first two cell centres (clipped to
  [0, 1]).  Using the front cell's average instead is only first order in dx and, at the
  charring surface (absorptance 0.85 -> 0.95 for gfrp_epoxy), was the largest error seen.
* Gas: d(mdot_g h_g)/dz as a difference of face fluxes m_j h_g,j.  The face mass m_j dt is the
  gas produced during the (stage of the) step by all cells behind face j, i.e. exactly the
  solid mass the kinetics removed (the mass ledger closes to round-off).  Face enthalpy
  ``gas_face="upwind"`` (default, as specified: the gas crossing face j comes from the deeper
  cell j and carries h_g(T_j); FIRST ORDER in dx) or ``"central"`` (h_g interpolated linearly
  between the two cell centres, h_g(T_s) at the surface; second order, monotone while the cell
  Peclet number mdot cp_g dx / k < 2).  Both converge to the same solution (tested); use
  "central" for reference values.
* Volume absorption (4): Beer-Lambert from the current front, cell by cell with the exact
  exponential of a piecewise-constant mu: the cell absorbs I_in (1 - exp(-mu_j l_j)) and passes
  I_in exp(-mu_j l_j) on; what leaves through the back face is reported as ``transmitted``
  and is not absorbed.  Surface absorption: a I0 enters the surface balance.
* Ablation (6, 10): T_s <= T_abl.  While the surface sits at T_abl with a positive balance the
  front recedes by the Stefan condition rho_f L_abl ds/dt = q_net(T_abl) - (T_abl - T_f)/R_s;
  the removed material (front-cell composition) carries h(T_abl) + L_abl per kg out of the
  body ("energy_removed").  The complementarity (T_s <= T_abl, ds/dt >= 0, one of them
  active) is resolved in every implicit stage (active-set switch).  latent_heat = 0 is
  allowed: then ds/dt is whatever keeps T_s = T_abl (an index-2 constraint: the run then uses
  backward Euler, see below).
* Time: an ESDIRK method in the conserved variable E_j = l_j rho_j h_j.  Default TR-BDF2
  (trapezoidal stage to t + 0.586 dt, BDF2 stage to t + dt; L-stable, second order, positive
  weights); ``scheme="euler"``: backward Euler (first order).  In each stage
      E_j = E_j^n + dt sum_k a_k F_j(stage k) + [gas face differences] - [ablation]
  where F is conduction + absorbed laser.  The kinetics are integrated EXACTLY from chi^n with
  the closed forms of PHYSICS.md 10 at a constant rate equal to the same quadrature of K(T)
  over the stage points (backward Euler: K(T^{n+1}), "exact at fixed T"); chi stays in [0, 1]
  and the gas produced is >= 0 for any dt.  The gas energy of a stage is the produced mass
  times the same quadrature of h_g (second order).  All couplings (conduction, k(T), cp(T),
  radiation, kinetics, gas, Beer-Lambert, ablation) are solved together by Newton's method with
  the face gas fluxes and the intensities as extra unknowns (so the Jacobian is banded) and a
  finite-difference, column-coloured banded Jacobian (reused while it converges fast),
  iterated until every update is below 1e-6 K (T), 1e-7 relative (gas flux), 1e-9 (others).
  Measured time errors on the gfrp_epoxy ablation case: 0.008 K at dt = 8 ms, 0.002 K at 4 ms.
* Energy ledger.  Every term is a difference of face fluxes and every boundary term is booked
  with the values the update used, with the same stage weights; so sum_j (E_j - E_j^0) equals
  in - lost - gas - removed to the Newton tolerance: energy_error is ~1e-11 whatever dx and dt.
  It does NOT measure accuracy (space and time errors are measured separately, by the tests
  and make_fv1d_reference.py).

Resolved ambiguities
--------------------
* "h_g upwind": the cell's own T for its front face (the gas comes from deeper).  The gas that
  leaves through the surface carries h_g(T_f) (upwind) or h_g(T_s) (central); energy_gas is
  exactly what the update used.
* Absorptance and emissivity: mixed with the surface composition (above), evaluated at T_s.
  Absorptance in "volume" mode: the fraction a I0 enters the body, then Beer-Lambert.
* Gas produced by the front cell during a step in which it is partly ablated is produced by
  its whole start-of-step volume; the ablated sliver leaves at the end-of-step density.  Hence
  ``pyrolysis_mass_loss`` includes gas from material later removed, and
  initial mass = current mass + pyrolysis_mass_loss + removed_mass exactly.
* A prescribed ``flux`` (W/m^2, number or callable of t) is an inward surface flux added to the
  absorbed laser; ``energy_in`` = absorbed laser + flux.  ``energy_lost`` = re-radiation +
  convection.  Time-dependent inputs are evaluated at the stage times (the right limit at the
  start of a step, the left limit at its end: a pulse edge on a step boundary is exact).
* At t = 0 the recorded T_surface is T0; the first step starts from the quasi-steady surface
  balance (T_s jumps when a laser is on at t = 0; the surface has no heat capacity).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs

R_GAS = 8.314471469      # J/(mol K), the project's value (PATO)
SIGMA = 5.6697e-8        # W/(m^2 K^4), the project's value (PATO)

REPO = Path(__file__).resolve().parents[1]
TRACE = None             # set to a list to record the Newton iterations (debugging)


def load_preset(name: str) -> dict:
    """Parse ``src/msph/data/materials/NAME.toml`` (relative to the repository root)."""
    path = REPO / "src" / "msph" / "data" / "materials" / f"{name}.toml"
    with open(path, "rb") as fh:
        return tomllib.load(fh)


# ----------------------------------------------------------------------------- properties
class Prop:
    """A property: a constant or a [[T, value], ...] table, interpolated linearly and HELD
    CONSTANT beyond its ends.  ``antiderivative`` is exact (piecewise quadratic inside, linear
    beyond the ends), so phase enthalpies are exact integrals of the cp tables."""

    def __init__(self, spec):
        if isinstance(spec, (int, float)):
            self.const = float(spec)
            return
        arr = np.asarray(spec, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
            raise ValueError(f"property table must be [[T, value], ...], got {spec!r}")
        if np.any(np.diff(arr[:, 0]) <= 0):
            raise ValueError("property table temperatures must increase strictly")
        self.const = None
        self.x, self.y = arr[:, 0].copy(), arr[:, 1].copy()
        # the constant extension as two extra, very long segments: one searchsorted then covers
        # every T, inside and beyond the table
        big = 1e9
        xe = np.concatenate([[self.x[0] - big], self.x, [self.x[-1] + big]])
        ye = np.concatenate([[self.y[0]], self.y, [self.y[-1]]])
        self.xe, self.ye = xe, ye
        self.se = np.diff(ye) / np.diff(xe)
        Fe = np.concatenate([[0.0], np.cumsum(0.5 * (ye[1:] + ye[:-1]) * np.diff(xe))])
        self.Fe = Fe - Fe[1]                      # F(x[0]) = 0

    def __call__(self, T):
        if self.const is not None:
            return self.const                     # a scalar: broadcasts wherever it is used
        return np.interp(T, self.x, self.y)

    def antiderivative(self, T):
        """F(T) with F' = this property, F(x0) = 0 (constant: F = c T)."""
        if self.const is not None:
            return self.const * np.asarray(T, dtype=float)
        T = np.asarray(T, dtype=float)
        i = np.searchsorted(self.xe, T, side="right") - 1
        i = np.minimum(np.maximum(i, 0), len(self.xe) - 2)
        d = T - self.xe[i]
        return self.Fe[i] + d * (self.ye[i] + 0.5 * self.se[i] * d)


def _kzz(phase: dict, mat: dict) -> Prop:
    if "k" in phase and "k_principal" in phase:
        raise ValueError("give k or k_principal, not both")
    if "k" in phase:
        return Prop(phase["k"])
    kp = phase["k_principal"]
    rot = mat.get("rotation")
    if rot is None:                       # ply angle rotates about z: k_zz = k3
        return Prop(kp[2])
    w = np.asarray(rot, dtype=float)[2] ** 2          # K = R diag(k) R^T, K_zz = sum R_za^2 k_a
    if any(not isinstance(v, (int, float)) for v in kp):
        raise NotImplementedError("tabulated k_principal with a general rotation")
    return Prop(float(np.dot(w, kp)))


class Material:
    """The preset dict turned into callables.  eta must be 0."""

    def __init__(self, d: dict):
        if float(d.get("eta", 0.0)) != 0.0:
            raise ValueError("this reference solver implements eta = 0 only")
        self.T_ref = float(d.get("T_ref", 298.0))
        v, c = d["virgin"], d["char"]
        self.rho_v, self.rho_c = float(v["density"]), float(c["density"])
        self.cp_v, self.cp_c = Prop(v["cp"]), Prop(c["cp"])
        self.href_v, self.href_c = float(v.get("h_ref", 0.0)), float(c.get("h_ref", 0.0))
        self.k_v, self.k_c = _kzz(v, d), _kzz(c, d)
        self.eps_v, self.eps_c = Prop(v.get("emissivity", 0.9)), Prop(c.get("emissivity", 0.9))
        self.abs_v = Prop(v["absorptance"]) if "absorptance" in v else None
        self.abs_c = Prop(c["absorptance"]) if "absorptance" in c else None
        self.mu_v = Prop(v["extinction"]) if "extinction" in v else None
        self.mu_c = Prop(c["extinction"]) if "extinction" in c else None
        rx = d.get("reactions", [])
        self.nr = len(rx)
        self.drho = np.array([float(r["drho"]) for r in rx])
        self.A = np.array([float(r["A"]) for r in rx])
        self.E = np.array([float(r["E"]) for r in rx])
        self.m = np.array([float(r.get("m", 1.0)) for r in rx])
        self.n = np.array([float(r.get("n", 0.0)) for r in rx])
        self.T_on = np.array([float(r.get("T_onset", 0.0)) for r in rx])
        dr = self.rho_v - self.rho_c
        if self.nr and abs(self.drho.sum() - dr) > 1e-9 * self.rho_v:
            raise ValueError(f"sum of drho {self.drho.sum()} != rho_v - rho_c = {dr}")
        if not self.nr and dr != 0:
            raise ValueError("rho_v != rho_c but no reactions")
        g = d.get("gas", {"cp": 1000.0})
        if "h" in g:
            self.hg_tab = Prop(g["h"])
            self.cp_g = self.href_g = None
        else:
            self.hg_tab = None
            self.cp_g, self.href_g = float(g.get("cp", 1000.0)), float(g.get("h_ref", 0.0))
        self.F_ref_v = float(self.cp_v.antiderivative(self.T_ref))
        self.F_ref_c = float(self.cp_c.antiderivative(self.T_ref))

    # phase enthalpies h = h_ref + int_{T_ref}^T cp dT
    def h_v(self, T):
        return self.href_v + self.cp_v.antiderivative(T) - self.F_ref_v

    def h_c(self, T):
        return self.href_c + self.cp_c.antiderivative(T) - self.F_ref_c

    def h_g(self, T):
        if self.hg_tab is not None:
            return self.hg_tab(T)
        return self.href_g + self.cp_g * (np.asarray(T, dtype=float) - self.T_ref)

    def tau(self, rho):
        dr = self.rho_v - self.rho_c
        return np.ones_like(rho) if dr == 0 else (rho - self.rho_c) / dr

    def xv(self, tau, rho):
        return tau * self.rho_v / rho

    def rhoh(self, T, tau):
        """rho h = x_v rho h_v + (1 - x_v) rho h_c = tau rho_v h_v + (1 - tau) rho_c h_c."""
        return tau * self.rho_v * self.h_v(T) + (1.0 - tau) * self.rho_c * self.h_c(T)

    def rhocp(self, T, tau):
        return tau * self.rho_v * self.cp_v(T) + (1.0 - tau) * self.rho_c * self.cp_c(T)

    @staticmethod
    def mix(xv, Pv, Pc, T):
        return xv * Pv(T) + (1.0 - xv) * Pc(T)

    def rate_constant(self, T):
        """K_i(T) = A T^n exp(-E/RT) for T >= T_onset (shape (nr, ncells))."""
        T = np.atleast_1d(np.asarray(T, dtype=float))
        K = self.A[:, None] * T[None, :] ** self.n[:, None] * np.exp(-self.E[:, None] / (R_GAS * T[None, :]))
        return np.where(T[None, :] >= self.T_on[:, None], K, 0.0)


def isothermal_W(W0, Kt, m):
    """Exact W = 1 - chi after a time t at constant K (PHYSICS.md 10), Kt = K t:
    W^(1-m) = W0^(1-m) - (1-m) K t for m != 1 (W = 0 once the right side reaches 0),
    W = W0 exp(-K t) for m = 1.  Written as W = W0 (1 + (m-1) K t W0^(m-1))^(-1/(m-1)) with
    log1p, accurate for small K t.  m a scalar; W0, Kt arrays (broadcast)."""
    W0 = np.asarray(W0, dtype=float)
    Kt = np.asarray(Kt, dtype=float)
    m = float(m)
    if m == 1.0:
        return W0 * np.exp(-Kt)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        pos = W0 > 0.0
        x = (m - 1.0) * Kt * np.where(pos, W0, 1.0) ** (m - 1.0)
        done = x <= -1.0                        # m < 1: finished within the step
        W = W0 * np.exp(-np.log1p(np.where(done, 0.0, x)) / (m - 1.0))
        W = np.where(done | ~pos, 0.0, W)
    return np.minimum(np.maximum(W, 0.0), 1.0)


# ----------------------------------------------------------------------------- results
@dataclass
class Result:
    time: np.ndarray
    T_surface: np.ndarray
    T_at_depth: np.ndarray
    depths: np.ndarray
    recession: np.ndarray
    recession_rate: np.ndarray
    pyrolysis_mass_loss: np.ndarray
    removed_mass: np.ndarray
    surface_gas_flux: np.ndarray
    absorbed_laser: np.ndarray
    transmitted: np.ndarray
    energy_in: np.ndarray
    energy_lost: np.ndarray
    energy_gas: np.ndarray
    energy_removed: np.ndarray
    energy_stored: np.ndarray
    energy_error: np.ndarray
    mass_error: np.ndarray
    ablating: np.ndarray
    info: dict = field(default_factory=dict)
    profile: dict = field(default_factory=dict)     # final state: z centres, T, tau


def graded_widths(L, dx, fine_depth, growth=1.05):
    """Cell widths: uniform dx down to ``fine_depth`` (rounded up to whole cells), then growing by ``growth`` per cell to
    the back face (the last cell absorbs the remainder).  Keep the ablation front and the
    thermal layer inside the uniform part."""
    nf = int(math.ceil(fine_depth / dx - 1e-9))
    if nf < 1 or nf * dx > L:
        raise ValueError("need 0 < fine_depth <= L")
    w = [dx] * nf
    z = nf * dx
    h = dx
    while z < L - 1e-12 * L:
        h *= growth
        if z + h * (1 + growth) > L:          # the rest in one or two cells
            rest = L - z
            w.extend([rest] if rest <= h * growth else [rest / 2, rest / 2])
            break
        w.append(h)
        z += h
    w = np.array(w)
    w[-1] += L - w.sum()
    return w


def _as_fn(x):
    return x if callable(x) else (lambda t, _x=float(x): _x)


# ----------------------------------------------------------------------------- time schemes
# ESDIRK tableaux: list of implicit stages (c_j, weights of the earlier stage points, a_jj); the
# stage points are t^n (index 0, the start of the step) and then each implicit stage.
_G = 2.0 - math.sqrt(2.0)
SCHEMES = {
    # backward Euler: one implicit stage, nothing explicit
    "euler": [(1.0, [0.0], 1.0)],
    # TR-BDF2 (Bank et al. 1985) in its ESDIRK form: trapezoidal stage to t + gamma dt, then the
    # BDF2 stage to t + dt; L-stable, second order, both implicit stages share a_jj = gamma/2,
    # all weights positive (so chi and s stay monotone).
    "trbdf2": [(_G, [_G / 2], _G / 2),
               (1.0, [math.sqrt(2.0) / 4, math.sqrt(2.0) / 4], _G / 2)],
}


# ----------------------------------------------------------------------------- solver
class FV1D:
    """State and step of the 1-D reference (see the module docstring)."""

    def __init__(self, material, *, L, dx, T0, I0=0.0, absorption="surface", radiation=True,
                 T_inf=None, h_conv=0.0, flux=0.0, ablation=None, gas_face="upwind",
                 scheme="trbdf2", merge_fraction=0.5, newton_tol=1e-6, max_newton=60):
        self.mat = material if isinstance(material, Material) else Material(material)
        mat = self.mat
        if np.ndim(dx) == 0:
            N = int(round(L / dx))
            if N < 2 or abs(N * dx - L) > 1e-9 * L:
                raise ValueError("L must be a whole multiple of dx (or pass the cell widths)")
            widths = np.full(N, L / N)
        else:
            widths = np.asarray(dx, dtype=float)
            if abs(widths.sum() - L) > 1e-9 * L or np.any(widths <= 0):
                raise ValueError("cell widths must be positive and add up to L")
        self.dz = widths
        self.N = len(widths)
        self.zf = np.concatenate([[0.0], np.cumsum(widths)])
        self.zf[-1] = L
        self.L = float(L)
        if absorption not in ("surface", "volume"):
            raise ValueError("absorption must be 'surface' or 'volume'")
        self.volume = absorption == "volume"
        self.I0 = _as_fn(I0)
        self.laser_on = callable(I0) or float(I0) != 0.0
        if self.laser_on and (mat.abs_v is None or mat.abs_c is None):
            raise ValueError("a laser needs virgin and char absorptance")
        if self.volume and (mat.mu_v is None or mat.mu_c is None):
            raise ValueError("volume absorption needs virgin and char extinction")
        self.radiation = bool(radiation)
        self.T_inf = float(T0 if T_inf is None else T_inf)
        self.h_conv = float(h_conv)
        self.flux = _as_fn(flux)
        if ablation is not None:
            self.T_abl = float(ablation["temperature"])
            self.L_abl = float(ablation.get("latent_heat", 0.0))
            if self.L_abl < 0:
                raise ValueError("latent_heat must be >= 0")
        else:
            self.T_abl = None
            self.L_abl = 0.0
        if self.T_abl is not None:               # energy densities of virgin / char at T_abl
            self.rhoh_abl_v = mat.rho_v * float(mat.h_v(self.T_abl))
            self.rhoh_abl_c = mat.rho_c * float(mat.h_c(self.T_abl))
        if gas_face not in ("upwind", "central"):
            raise ValueError("gas_face must be 'upwind' or 'central'")
        self.central = gas_face == "central"
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {sorted(SCHEMES)}")
        if self.T_abl is not None and self.L_abl == 0.0 and scheme != "euler":
            # with L_abl = 0 the recession rate is an index-2 algebraic variable (it keeps
            # T_s = T_abl through the front cell's geometry); the trapezoidal stage of TR-BDF2 is
            # not stable for it (v alternates in sign), backward Euler is.
            scheme = "euler"
        self.scheme = scheme
        self.stages = SCHEMES[scheme]
        self.merge_fraction = float(merge_fraction)
        self.newton_tol = float(newton_tol)
        self.max_newton = int(max_newton)
        self.nb = 3 if self.volume else 2
        # state
        N = self.N
        self.T = np.full(N, float(T0))
        self.chi = np.zeros((mat.nr, N))
        self.f = 0                   # first (front) active cell
        self.s = 0.0                 # front position
        self.Ts = float(T0)
        self.v = 0.0                 # recession rate at the current time
        self.mode = "free"
        self.m = np.zeros(N)
        self.J = np.zeros(N)
        self.prev_X = None           # each stage's solution in the previous step (predictor)
        self.dX_last = None
        rho0 = np.full(N, mat.rho_v)
        self.E = self.dz * mat.rhoh(self.T, mat.tau(rho0))
        self.E0 = float(self.E.sum())
        self.M0 = float((self.dz * rho0).sum())
        self.acc = dict(absorbed=0.0, transmitted=0.0, e_in=0.0, lost=0.0, gas=0.0, removed=0.0,
                        latent=0.0, removed_mass=0.0, pyro=0.0)
        self.inst = None             # instantaneous fluxes at the current time (TR-BDF2)
        self.lu = None               # chord Newton: factorised Jacobian and what it was built for
        self.last_iters = 0
        self.refresh_after = 3       # rebuild the Jacobian when the last stage needed more iterations
        self.last_ds = 0.0
        self.last_m0 = 0.0
        self.stats = dict(steps=0, newton=0, jacobians=0, switches=0, merges=0, substeps=0)
        self._colour_cache = {}

    # ------------------------------------------------------------ cell-local quantities
    def rho(self, chi):
        if not self.mat.nr:
            return np.full(chi.shape[1], self.mat.rho_v)
        return self.mat.rho_v - (self.mat.drho[:, None] * chi).sum(axis=0)

    def _local(self, T, chi_old, Kexp, dta):
        """Cell-local fields at temperature T.  The kinetics are integrated exactly from chi_old
        with the constant-rate closed form, using int K dt ~= Kexp + dta K(T)."""
        mat = self.mat
        nr = mat.nr
        K = np.empty((nr, T.shape[-1]))
        chi = np.empty((nr, T.shape[-1]))
        rho = np.full(T.shape, mat.rho_v)
        if nr:
            invRT = -1.0 / (R_GAS * T)
            for i in range(nr):
                Ki = mat.A[i] * np.exp(mat.E[i] * invRT)
                if mat.n[i] != 0.0:
                    Ki *= T ** mat.n[i]
                Ki[T < mat.T_on[i]] = 0.0
                K[i] = Ki
                chi[i] = 1.0 - isothermal_W(1.0 - chi_old[i], Kexp[i] + dta * Ki, mat.m[i])
                rho -= mat.drho[i] * chi[i]
        tau = mat.tau(rho)
        xv = mat.xv(tau, rho)
        out = dict(rho=rho, tau=tau, xv=xv, rhoh=mat.rhoh(T, tau), k=mat.mix(xv, mat.k_v, mat.k_c, T),
                   hg=mat.h_g(T))
        if self.volume:
            out["mu"] = mat.mix(xv, mat.mu_v, mat.mu_c, T)
        return out, chi, K

    def _xv_surface(self, tau, ell):
        """Virgin mass fraction AT the surface: tau extrapolated linearly from the first two cell
        centres to the face (clipped to [0, 1]), so that the surface absorptance, emissivity and
        the half-cell conductivity see the surface composition to second order (the front
        cell's average would be a first-order approximation of it).  Batched (B, n)."""
        mat = self.mat
        if tau.shape[1] > 1:
            t0, t1 = tau[:, 0], tau[:, 1]
            ts = t0 + (t0 - t1) * ell[:, 0] / (ell[:, 0] + ell[:, 1])
            ts = np.minimum(np.maximum(ts, 0.0), 1.0)
        else:
            ts = tau[:, 0]
        return ts * mat.rho_v / (mat.rho_c + ts * (mat.rho_v - mat.rho_c))

    def _surface(self, Ts, xv0, t_I0, flux):
        """Surface terms at T_s (arrays): absorptance, inward q_in, losses."""
        mat = self.mat
        a = (xv0 * mat.abs_v(Ts) + (1 - xv0) * mat.abs_c(Ts)) if self.laser_on else 0.0 * Ts
        a = a + 0.0 * Ts
        q_in = flux + (0.0 * a if self.volume else a * t_I0)
        q_loss = self.h_conv * (Ts - self.T_inf)
        if self.radiation:
            eps = xv0 * mat.eps_v(Ts) + (1 - xv0) * mat.eps_c(Ts)
            q_loss = q_loss + eps * SIGMA * (Ts ** 4 - self.T_inf ** 4)
        return a, q_in, q_loss

    def _conduction(self, T, Ts, k, xv0, ell):
        """Heat flux in +z through the front face of every active cell (batched (B, n))."""
        mat = self.mat
        k_s = xv0 * mat.k_v(Ts) + (1 - xv0) * mat.k_c(Ts)
        R_s = 0.25 * ell[:, 0] * (1.0 / k_s + 1.0 / k[:, 0])
        Fc = np.empty(T.shape)
        Fc[:, 0] = (Ts - T[:, 0]) / R_s
        Fc[:, 1:] = (T[:, :-1] - T[:, 1:]) / (0.5 * ell[:, :-1] / k[:, :-1] + 0.5 * ell[:, 1:] / k[:, 1:])
        return Fc

    def _gas_faces(self, Ts, hg, ell):
        """h_g at the front face of every active cell (upwind or central), batched."""
        if not self.central:
            return hg
        hgf = np.empty(hg.shape)
        hgf[:, 0] = self.mat.h_g(Ts)
        hgf[:, 1:] = (hg[:, :-1] * ell[:, 1:] + hg[:, 1:] * ell[:, :-1]) / (ell[:, :-1] + ell[:, 1:])
        return hgf

    # ------------------------------------------------------------ stage residual
    def _residual(self, X, pr, ctx, keep=False):
        """Residual of one implicit stage, batched: X (B, nX), local fields (B, n) or (n,).
        Unknowns: X[0] = T_s (free) or the recession rate v (ablating); then per active cell
        c: T_c, m_c (gas mass through its front face during the stage / dt), and with volume
        absorption J_c (intensity leaving its back face).  Rows: surface balance (W/m^2), then
        per cell: energy (W/m^2), gas mass (kg/(m^2 s)), beam (W/m^2)."""
        mat, nb, dt, a = self.mat, self.nb, ctx["dt"], ctx["a"]
        T = X[:, 1::nb]
        m = X[:, 2::nb]
        B, n = T.shape
        shp = (B, n)
        if ctx["mode"] == "free":
            Ts, v = X[:, 0], np.zeros(B)
        else:
            Ts, v = np.full(B, self.T_abl), X[:, 0]
        ds = ctx["vexp"] + dt * a * v
        ell = np.tile(ctx["dz"], (B, 1))
        ell[:, 0] = ctx["ell0_old"] - ds
        if pr["rho"].ndim == 1:
            pr = {key: val[None, :] for key, val in pr.items()}
        rho, tau, xv, k, hg, rhoh = (pr[key] for key in ("rho", "tau", "xv", "k", "hg", "rhoh"))
        xv0 = self._xv_surface(tau, ell)
        Fc = self._conduction(T, Ts, k, xv0, ell)
        av, q_in, q_loss = self._surface(Ts, xv0, ctx["I0"], ctx["flux"])
        Fnet = Fc.copy()
        Fnet[:, :-1] -= Fc[:, 1:]
        Jb = None
        if self.volume:
            Jb = X[:, 3::nb]
            Jf = np.empty(shp)
            Jf[:, 0] = av * ctx["I0"]
            Jf[:, 1:] = Jb[:, :-1]
            Fnet += Jf - Jb
        hgf = self._gas_faces(Ts, hg, ell)
        hbar = (ctx["hexp"] + a * hgf) / ctx["c"]
        Gt = m * dt * hbar                         # gas enthalpy through each front face (J/m^2)
        E = ell * rhoh
        rE = E - ctx["E_old"] - ctx["Fexp"] - dt * a * Fnet + Gt
        rE[:, :-1] -= Gt[:, 1:]
        rhoh_abl = (tau[:, 0] * self.rhoh_abl_v + (1.0 - tau[:, 0]) * self.rhoh_abl_c) if self.T_abl is not None \
            else np.zeros(B)
        rE[:, 0] += rhoh_abl * ds
        P = ctx["ell_old"] * (ctx["rho_old"] - rho)      # gas mass produced during the stage
        rm = m - P / dt
        rm[:, :-1] -= m[:, 1:]
        out = np.empty(X.shape)
        out[:, 0] = q_in - q_loss - Fc[:, 0] - rho[:, 0] * self.L_abl * v
        out[:, 1::nb] = rE / dt
        out[:, 2::nb] = rm
        if self.volume:
            out[:, 3::nb] = Jb - Jf * np.exp(-pr["mu"] * ell)
        if keep:
            lat = rho[0, 0] * self.L_abl * v[0] if ctx["mode"] == "ablate" else 0.0
            ctx["sol"] = dict(Ts=float(Ts[0]), v=float(v[0]), ds=float(ds[0]), E=E[0].copy(), P=P[0].copy(),
                              rho0=float(rho[0, 0]), rhoh_abl=float(rhoh_abl[0]), m0=float(m[0, 0]),
                              gas=float(Gt[0, 0]),
                              inst=dict(I0=ctx["I0"], flux=ctx["flux"],
                                        Fnet=Fnet[0].copy(), hgf=np.array(hgf[0], copy=True), v=float(v[0]),
                                        q_in=float(q_in[0]), q_loss=float(np.atleast_1d(q_loss)[0]), lat=float(lat),
                                        absorbed=float(av[0] * ctx["I0"] - (Jb[0, -1] if self.volume else 0.0)),
                                        transmitted=float(Jb[0, -1]) if self.volume else 0.0))
        return out

    # ------------------------------------------------------------ Newton for one stage
    def _jacobian(self, X, pr, ctx, scale, cache):
        nX, nb, w, lo, up = cache["nX"], self.nb, cache["w"], cache["lo"], cache["up"]
        jj, grp = cache["jj"], cache["grp"]
        prp, _, _ = self._local(X[1::nb] + scale[1::nb], ctx["chi_old"], ctx["Kexp"], ctx["dt"] * ctx["a"])
        prm = {key: np.where(cache["mask"], prp[key], val) for key, val in pr.items()}
        Xp = np.tile(X, (w, 1))
        Xp[grp, jj] += scale
        diff = self._residual(Xp, prm, ctx) - self._residual(X[None, :], pr, ctx)[0]
        ab = np.zeros((2 * lo + up + 1, nX))
        for o in range(-up, lo + 1):
            c = jj[max(0, -o):nX - max(0, o)]
            ab[lo + up + o, c] = diff[grp[c], c + o] / scale[c]
        lu, piv, info = dgbtrf(ab, lo, up)
        if info != 0:
            raise np.linalg.LinAlgError("singular stage Jacobian")
        self.stats["jacobians"] += 1
        return lu, piv

    def _solve_stage(self, ctx, X, mode):
        ctx["mode"] = mode
        nb = self.nb
        n = len(ctx["dz"])
        nX = 1 + nb * n
        lo = up = nb + 1
        w = lo + up + 1
        key = (n, mode, ctx["dt"] * ctx["a"])
        cache = self._colour_cache.get(n)
        if cache is None:                         # column colouring of the banded Jacobian
            jj = np.arange(nX)
            grp = jj % w
            is_T = (jj >= 1) & ((jj - 1) % nb == 0)
            mask = np.zeros((w, n), bool)
            mask[grp[is_T], (jj[is_T] - 1) // nb] = True
            cache = self._colour_cache[n] = dict(nX=nX, w=w, lo=lo, up=up, jj=jj, grp=grp, mask=mask)
        scale = np.empty(nX)
        scale[1::nb] = 1e-5 * np.maximum(1.0, np.abs(X[1::nb]) / 100.0)
        scale[2::nb] = 1e-7
        if self.volume:
            scale[3::nb] = 1.0
        scale[0] = 1e-5 * max(1.0, abs(X[0]) / 100.0) if mode == "free" else 1e-9
        # convergence: every update below its tolerance (T in K; the others relative)
        tolv = np.empty(nX)
        tolv[1::nb] = self.newton_tol
        tolv[2::nb] = 1e-12 + 1e-7 * np.abs(X[2::nb]).max()
        if self.volume:
            tolv[3::nb] = 1e-9 * max(ctx["I0"], 1.0)
        # v: relative 1e-9, or a change of ds by 1e-10 of the front cell, whichever is larger
        tolv[0] = self.newton_tol if mode == "free" else \
            max(1e-9 * abs(X[0]), 1e-10 * ctx["ell0_old"] / (ctx["dt"] * ctx["a"]))
        fresh = False
        if self.lu is None or self.lu[0] != key or self.last_iters > self.refresh_after:
            self.lu = (key,) + self._jacobian(X, self._local_ctx(X, ctx)[0], ctx, scale, cache)
            fresh = True
        prev = np.inf
        for it in range(self.max_newton):
            pr = self._local_ctx(X, ctx)[0]
            r = self._residual(X[None, :], pr, ctx)[0]
            dX, info = dgbtrs(self.lu[1], lo, up, r, self.lu[2])
            big = np.abs(dX[1::nb]).max()
            if big > 200.0:                       # damp wild iterates
                dX *= 200.0 / big
            X = X - dX
            self.stats["newton"] += 1
            err = np.max(np.abs(dX) / tolv)
            if TRACE is not None:
                TRACE.append((self.stats["steps"], it, float(err), fresh, int(np.argmax(np.abs(dX) / tolv))))
            if not np.isfinite(err):
                return None
            # converged when every update is below its tolerance (the remaining error is then
            # ~ the chord rate times that, and energy_error ~1e-11)
            if err < 1.0:
                self.last_iters = it + 1
                pr, chi, K = self._local_ctx(X, ctx)
                self._residual(X[None, :], pr, ctx, keep=True)
                sol = ctx["sol"]
                sol.update(X=X, chi=chi, K=K)
                return sol
            if err > 0.2 * prev and not fresh:    # slow chord iteration: refresh the Jacobian
                self.lu = (key,) + self._jacobian(X, self._local_ctx(X, ctx)[0], ctx, scale, cache)
                fresh = True
            prev = err
        return None

    def _local_ctx(self, X, ctx):
        return self._local(X[1::self.nb], ctx["chi_old"], ctx["Kexp"], ctx["dt"] * ctx["a"])

    # ------------------------------------------------------------ instantaneous state (t^n)
    def _instant(self, t):
        """Fluxes at the current state and time t: the surface balance is solved for T_s (and
        the recession rate when ablating with L_abl > 0).  Used as the explicit stage point."""
        f, mat = self.f, self.mat
        T = self.T[f:][None, :]
        pr, _, K = self._local(self.T[f:], self.chi[:, f:], np.zeros((mat.nr, self.N - f)), 0.0)
        ell = self.dz[f:].copy()[None, :]
        ell[0, 0] = self.zf[f + 1] - self.s
        k = pr["k"][None, :]
        xv0 = self._xv_surface(pr["tau"][None, :], ell)
        I0 = float(self.I0(t)) if self.laser_on else 0.0
        flux = float(self.flux(t))

        def bal(Ts):
            Tsa = np.array([Ts])
            a, q_in, q_loss = self._surface(Tsa, xv0, I0, flux)
            Fc0 = self._conduction(T[:, :2], Tsa, k[:, :2], xv0, ell[:, :2])[0, 0] if T.shape[1] > 1 else \
                self._conduction(T, Tsa, k, xv0, ell)[0, 0]
            return float(q_in[0] if np.ndim(q_in) else q_in) - float(np.atleast_1d(q_loss)[0]) - Fc0

        Ts = min(self.Ts, self.T_abl) if self.T_abl is not None else self.Ts
        for _ in range(100):
            g = bal(Ts)
            dg = (bal(Ts + 1e-4) - g) / 1e-4
            step = g / dg
            Ts -= max(-200.0, min(200.0, step))
            if abs(step) < 1e-10:
                break
        mode, v, lat = "free", 0.0, 0.0
        if self.T_abl is not None and Ts > self.T_abl:
            mode, Ts = "ablate", self.T_abl
            rem = bal(Ts)
            rho0 = float(pr["rho"][0])
            if self.L_abl > 0:
                v = rem / (rho0 * self.L_abl)
            else:
                v = max(self.v, 0.0)
            lat = rem
        Tsa = np.array([Ts])
        a, q_in, q_loss = self._surface(Tsa, xv0, I0, flux)
        Fc = self._conduction(T, Tsa, k, xv0, ell)
        Fnet = Fc.copy()
        Fnet[:, :-1] -= Fc[:, 1:]
        absorbed = float(a[0]) * I0
        trans = 0.0
        if self.volume:
            att = np.exp(-pr["mu"] * ell[0])
            Jf = absorbed * np.concatenate([[1.0], np.cumprod(att)[:-1]])
            Jb = Jf * att
            Fnet[0] += Jf - Jb
            trans = float(Jb[-1])
            absorbed -= trans
        hgf = self._gas_faces(Tsa, pr["hg"][None, :], ell)[0]
        self.Ts, self.v, self.mode = Ts, v, mode
        return dict(Fnet=Fnet[0], hgf=np.array(hgf, copy=True), K=K, v=v, q_in=float(np.atleast_1d(q_in)[0]),
                    q_loss=float(np.atleast_1d(q_loss)[0]), lat=lat, absorbed=absorbed, transmitted=trans,
                    I0=I0, flux=flux)

    # ------------------------------------------------------------ one time step
    def step(self, t_new, dt, depth=0):
        t_old = t_new - dt
        f, mat = self.f, self.mat
        n = self.N - f
        need0 = any(wk != 0.0 for (_, wts, _) in self.stages for wk in wts[:1])
        # time-dependent inputs: the start point takes the right limit, the end point the left
        # limit, so a pulse that switches on or off at a step boundary is integrated exactly
        # (the surface balance is solved again at t^n+ when the input jumps there)
        eps_t = 1e-9 * dt
        if need0 and self.inst is not None:
            I0n = float(self.I0(t_old + eps_t)) if self.laser_on else 0.0
            if I0n != self.inst["I0"] or float(self.flux(t_old + eps_t)) != self.inst["flux"]:
                self.inst = None
        if need0 and self.inst is None:
            self.inst = self._instant(t_old + eps_t)
        insts = [self.inst]
        ell0_old = self.zf[f + 1] - self.s
        ell_old = self.dz[f:].copy()
        ell_old[0] = ell0_old
        base = dict(dt=dt, dz=self.dz[f:].copy(), ell0_old=ell0_old, ell_old=ell_old, E_old=self.E[f:].copy(),
                    rho_old=self.rho(self.chi[:, f:]), chi_old=self.chi[:, f:].copy())
        nb = self.nb
        sols = []
        mode = self.mode if self.T_abl is not None else "free"
        failed = False
        for j, (cj, wts, a) in enumerate(self.stages):
            ctx = dict(base)
            ts = t_new - eps_t if cj == 1.0 else t_old + cj * dt      # end point: left limit
            ctx.update(a=a, c=cj, I0=float(self.I0(ts)) if self.laser_on else 0.0, flux=float(self.flux(ts)))
            Fexp = np.zeros(n)
            hexp = np.zeros(n)
            Kexp = np.zeros((mat.nr, n))
            vexp = 0.0
            for wk, ins in zip(wts, insts):
                if wk == 0.0:
                    continue
                Fexp += dt * wk * ins["Fnet"]
                hexp += wk * ins["hgf"]
                Kexp += dt * wk * ins["K"]
                vexp += dt * wk * ins["v"]
            ctx.update(Fexp=Fexp, hexp=hexp, Kexp=Kexp, vexp=vexp)
            # initial guess: this stage of the previous step, shifted by the last step's change
            # of the solution (same cells and mode), else the current state
            prevX = self.prev_X[j] if self.prev_X is not None else None
            usable = prevX is not None and len(prevX[0]) == 1 + nb * n
            if usable:
                mode = prevX[1] if self.T_abl is not None else "free"
            sol = None
            for attempt in range(6):
                if usable and attempt == 0 and prevX[1] == mode:
                    X = prevX[0].copy()
                    if self.dX_last is not None and len(self.dX_last) == len(X):
                        X += self.dX_last
                else:
                    X = np.empty(1 + nb * n)
                    if j > 0:
                        X[1::nb] = self.T[f:] + (sols[-1]["X"][1::nb] - self.T[f:]) * cj / self.stages[j - 1][0]
                    else:
                        X[1::nb] = self.T[f:]
                    X[2::nb] = self.m[f:] * cj
                    if self.volume:
                        X[3::nb] = self.J[f:]
                    if mode == "free":
                        X[0] = min(self.Ts, self.T_abl) if self.T_abl is not None else self.Ts
                    else:
                        X[0] = max(self.v, 0.0)
                sol = self._solve_stage(ctx, X, mode)
                if sol is None:
                    break
                if mode == "free" and self.T_abl is not None and sol["Ts"] > self.T_abl + 1e-9:
                    mode = "ablate"
                elif mode == "ablate" and sol["v"] < 0.0:
                    mode = "free"
                else:
                    break
                self.stats["switches"] += 1
            else:
                sol = None
            if sol is None or sol["ds"] >= ell0_old or sol["ds"] < -1e-15:
                failed = True
                break
            sol["mode"] = mode
            sol["inst"]["K"] = sol["K"]
            sols.append(sol)
            insts.append(sol["inst"])
        if failed:
            if depth > 12:
                raise RuntimeError(f"step failed at t = {t_new}")
            self.stats["substeps"] += 1
            self.lu = None
            self.prev_X = self.dX_last = None
            self.step(t_new - dt / 2, dt / 2, depth + 1)
            self.step(t_new, dt / 2, depth + 1)
            return
        X_old = self.prev_X[-1][0] if self.prev_X is not None else None
        self.prev_X = [(sol["X"], sol["mode"]) for sol in sols]
        newX = sols[-1]["X"]
        self.dX_last = newX - X_old if X_old is not None and len(X_old) == len(newX) else None
        self._commit(sols[-1], insts, dt)

    def _commit(self, sol, insts, dt):
        f, nb = self.f, self.nb
        X = sol["X"]
        Tn = X[1::nb]
        self.T[f:] = Tn
        self.m[f:] = X[2::nb]
        if self.volume:
            self.J[f:] = X[3::nb]
        self.chi[:, f:] = sol["chi"]
        self.E[f:] = sol["E"]
        self.s += sol["ds"]
        self.Ts, self.v, self.mode = sol["Ts"], sol["v"], sol["mode"]
        self.last_ds, self.last_m0 = sol["ds"], sol["m0"]
        # ledger: the final stage's quadrature of every boundary term
        _, wts, a = self.stages[-1]
        acc = self.acc
        for key, name in (("absorbed", "absorbed"), ("transmitted", "transmitted"), ("q_loss", "lost"),
                          ("lat", "latent")):
            acc[name] += dt * (sum(wk * ins[key] for wk, ins in zip(wts, insts) if wk != 0.0) + a * insts[-1][key])
        acc["e_in"] += dt * (sum(wk * (ins["q_in"] + (ins["absorbed"] if self.volume else 0.0))
                                 for wk, ins in zip(wts, insts) if wk != 0.0)
                             + a * (insts[-1]["q_in"] + (insts[-1]["absorbed"] if self.volume else 0.0)))
        acc["gas"] += sol["gas"]
        lat_step = dt * (sum(wk * ins["lat"] for wk, ins in zip(wts, insts) if wk != 0.0) + a * insts[-1]["lat"])
        acc["removed"] += sol["rhoh_abl"] * sol["ds"] + lat_step
        acc["removed_mass"] += sol["rho0"] * sol["ds"]
        acc["pyro"] += float(sol["P"].sum())
        self.inst = insts[-1]
        self.stats["steps"] += 1
        if self._merge():
            self.inst = None
            self.lu = None
            self.prev_X = None
            self.dX_last = None

    def _merge(self):
        f = self.f
        ell0 = self.zf[f + 1] - self.s
        if ell0 >= self.merge_fraction * self.dz[f]:
            return False
        if f == self.N - 1:
            raise RuntimeError("burn-through: the last cell is being ablated")
        mat = self.mat
        l1 = self.dz[f + 1]
        Etot = self.E[f] + self.E[f + 1]
        chi = (ell0 * self.chi[:, f] + l1 * self.chi[:, f + 1]) / (ell0 + l1)
        self.chi[:, f + 1] = chi
        rho = mat.rho_v - float((mat.drho * chi).sum()) if mat.nr else mat.rho_v
        tau = float(mat.tau(np.array([rho]))[0])
        target = Etot / (ell0 + l1)
        T = (ell0 * self.T[f] + l1 * self.T[f + 1]) / (ell0 + l1)
        for _ in range(100):                      # invert rho h(T) = target (monotone in T)
            dT = (float(mat.rhoh(T, tau)) - target) / float(mat.rhocp(T, tau))
            T -= dT
            if abs(dT) < 1e-12 * max(1.0, abs(T)):
                break
        self.T[f + 1] = T
        self.E[f + 1] = Etot
        self.m[f + 1] = self.m[f]
        self.E[f] = 0.0
        self.T[f] = np.nan
        self.chi[:, f] = np.nan
        self.f = f + 1
        self.stats["merges"] += 1
        return True

    # ------------------------------------------------------------ outputs
    def centres(self):
        f = self.f
        zc = 0.5 * (self.zf[f:-1] + self.zf[f + 1:])
        zc[0] = 0.5 * (self.s + self.zf[f + 1])
        return zc

    def sample(self, depths):
        """T at depths below the original face: linear between T_s at s, the cell centres and
        the back face (adiabatic: the last centre value); NaN where already ablated."""
        z = np.concatenate([[self.s], self.centres(), [self.L]])
        vals = np.concatenate([[self.Ts], self.T[self.f:], [self.T[-1]]])
        out = np.interp(depths, z, vals)
        return np.where(np.asarray(depths) < self.s, np.nan, out)

    def ledger(self):
        a = self.acc
        stored = float(self.E[self.f:].sum()) - self.E0
        e_in, lost, gas, rem = a["e_in"], a["lost"], a["gas"], a["removed"]
        denom = max(abs(e_in), abs(stored) + abs(rem), abs(lost) + abs(gas))
        err = 0.0 if denom == 0 else (stored + rem - (e_in - lost - gas)) / denom
        ell = self.dz[self.f:].copy()
        ell[0] = self.zf[self.f + 1] - self.s
        mass = float((ell * self.rho(self.chi[:, self.f:])).sum())
        merr = (mass + a["pyro"] + a["removed_mass"] - self.M0) / self.M0
        return stored, err, merr


def run(material, *, L, dx, dt, t_end, T0, I0=0.0, absorption="surface", radiation=True, T_inf=None,
        h_conv=0.0, flux=0.0, ablation=None, depths=(), out_every=None, gas_face="upwind",
        scheme="trbdf2", merge_fraction=0.5, newton_tol=1e-6):
    """Run the 1-D reference (see the module docstring).  ``material``: a preset dict (or Material).

    ``dx``: uniform cell width (L a whole multiple of it) or an array of cell widths.
    ``I0``: incident intensity (W/m^2), a number or a callable of t.  ``flux``: prescribed inward
    surface flux, number or callable.  ``ablation``: None or {"temperature", "latent_heat"}.
    ``scheme``: "trbdf2" (default, second order) or "euler" (backward Euler, first order).
    Outputs at t = 0 and every ``out_every`` seconds (a multiple of dt; default every step).
    """
    sim = FV1D(material, L=L, dx=dx, T0=T0, I0=I0, absorption=absorption, radiation=radiation,
               T_inf=T_inf, h_conv=h_conv, flux=flux, ablation=ablation, gas_face=gas_face,
               scheme=scheme, merge_fraction=merge_fraction, newton_tol=newton_tol)
    nsteps = int(round(t_end / dt))
    if nsteps < 1 or abs(nsteps * dt - t_end) > 1e-9 * max(t_end, dt):
        raise ValueError("t_end must be a whole multiple of dt")
    every = 1 if out_every is None else int(round(out_every / dt))
    if every < 1 or abs(every * dt - (out_every or dt)) > 1e-9 * dt:
        raise ValueError("out_every must be a whole multiple of dt")
    depths = np.atleast_1d(np.asarray(depths, dtype=float))
    rows = []

    def record(t):
        stored, err, merr = sim.ledger()
        a = sim.acc
        rows.append((t, sim.Ts, sim.sample(depths), sim.s, sim.last_ds / dt if t > 0 else 0.0,
                     a["pyro"], a["removed_mass"], sim.last_m0, a["absorbed"], a["transmitted"], a["e_in"],
                     a["lost"], a["gas"], a["removed"], stored, err, merr, sim.mode == "ablate"))

    record(0.0)
    for i in range(1, nsteps + 1):
        t = i * dt
        sim.step(t, dt)
        if i % every == 0 or i == nsteps:
            record(t)
    cols = list(zip(*rows))
    arr = lambda k: np.array(cols[k], dtype=float)  # noqa: E731
    prof = dict(z=sim.centres(), T=sim.T[sim.f:].copy(), tau=sim.mat.tau(sim.rho(sim.chi[:, sim.f:])), s=sim.s)
    return Result(time=arr(0), T_surface=arr(1), T_at_depth=np.array(cols[2]).reshape(len(rows), len(depths)),
                  depths=depths, recession=arr(3), recession_rate=arr(4), pyrolysis_mass_loss=arr(5),
                  removed_mass=arr(6), surface_gas_flux=arr(7), absorbed_laser=arr(8), transmitted=arr(9),
                  energy_in=arr(10), energy_lost=arr(11), energy_gas=arr(12), energy_removed=arr(13),
                  energy_stored=arr(14), energy_error=arr(15), mass_error=arr(16),
                  ablating=np.array(cols[17], dtype=bool), info=dict(sim.stats, scheme=sim.scheme, cells=sim.N),
                  profile=prof)
