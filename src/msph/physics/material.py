"""Material model of a decomposing composite (PHYSICS.md §3).

Two phases, virgin and char, each with density, cp(T), an enthalpy reference h(T_ref)
(formation enthalpy included), principal conductivities k1, k2, k3 (T), emissivity (T) and
(for the laser) absorptance and extinction coefficient. The partly decomposed state is
described by the advancements chi_i of parallel Arrhenius reactions; the mixture follows the
FIAT/PATO rule (§3.2):

    rho = rho_v - sum_i drho_i chi_i                         (§3.1)
    tau = (rho - rho_c) / (rho_v - rho_c),  x_v = tau rho_v / rho
    P(T, rho) = x_v P_v(T) + (1 - x_v) P_c(T)                (cp, h, k, emissivity, ...)

Enthalpies: ``h_phase(T) = h_ref + ∫_{T_ref}^{T} cp_phase dT'``, exactly consistent with the
cp used in the energy equation (the TACOT h tables agree with this to table precision).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import _core
from .properties import Property

#: the axes of a 1-, 2- or 3-D body within the material frame's x, y, z
BODY_AXES = {1: [2], 2: [0, 2], 3: [0, 1, 2]}
R_GAS = 8.314471469  # J/(mol K), value used by PATO
SIGMA_SB = 5.6697e-8  # W/(m^2 K^4), value used by PATO
P_AMBIENT = 101325.0  # Pa


@dataclass
class Phase:
    density: float  # kg/m^3
    cp: Property  # J/(kg K)
    h_ref: float  # J/kg at the material's T_ref
    k: tuple[Property, Property, Property]  # principal conductivities W/(m K): k1, k2 (in plane), k3 (through)
    emissivity: Property
    absorptance: Property | None = None
    extinction: Property | None = None  # 1/m


@dataclass
class Reaction:
    """d chi/dt = A T^n (1 - chi)^m exp(-E/(R T)) for T >= T_onset (§3.1)."""

    drho: float  # kg/m^3 lost at completion
    A: float  # 1/s (times K^-n)
    E: float  # J/mol
    m: float = 1.0
    n: float = 0.0
    T_onset: float = 0.0  # K

    def rate_constant(self, T):
        T = np.asarray(T, dtype=np.float64)
        with np.errstate(over="ignore", divide="ignore"):
            K = self.A * np.exp(-self.E / (R_GAS * T))
            if self.n != 0.0:
                K = K * np.power(T, self.n)
        return np.where(T >= self.T_onset, K, 0.0)

    def advance(self, chi, T, dt):
        """Exact update of chi over dt at constant T (stays in [0, 1] for any dt), by the C++
        core's advance_reaction: with K = rate_constant(T) dt and W = 1 - chi,
        m = 1: W' = W exp(-K); m > 1: W'^(m-1) = W^(m-1) / (1 + (m-1) K W^(m-1));
        m < 1: W'^(1-m) = max(W^(1-m) - (1-m) K, 0); chi' = clip(1 - W', chi, 1)."""
        chi = np.ascontiguousarray(chi, dtype=np.float64)
        T = np.asarray(T, dtype=np.float64)
        if T.shape != chi.shape:
            T = np.broadcast_to(T, chi.shape)
        T = np.ascontiguousarray(T)
        return _core.advance_reaction(chi.ravel(), T.ravel(), float(dt), self.A, self.E, self.m, self.n,
                                      self.T_onset, R_GAS).reshape(chi.shape)


@dataclass
class Material:
    name: str
    virgin: Phase
    char: Phase
    reactions: list[Reaction]
    gas_h: Property  # J/kg vs T
    T_ref: float = 298.0
    eta: float = 0.0
    gas_molar_mass: Property | None = None  # kg/mol, needed only if eta != 0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # principal axes (columns)

    def __post_init__(self):
        total = sum(r.drho for r in self.reactions)
        if self.reactions and not np.isclose(total, self.virgin.density - self.char.density,
                                             rtol=1e-6):
            raise ValueError(
                f"material.reactions: the drho values add up to {total:g} kg/m3 but "
                f"virgin - char density = {self.virgin.density - self.char.density:g} kg/m3")

    @property
    def isotropic(self) -> bool:
        """True if k1 = k2 = k3 in both phases (then the rotation does not matter)."""
        return all(p.k[0] is p.k[1] is p.k[2] for p in (self.virgin, self.char))

    def table_range(self) -> tuple[float, float]:
        """The temperature range (K) inside every tabulated property of both phases (constants
        have no range); beyond it the tables are held at their end values."""
        lo, hi = -np.inf, np.inf
        for p in (self.virgin, self.char):
            props = [p.cp, p.emissivity, *p.k, p.absorptance, p.extinction]
            for prop in props:
                if prop is not None and not prop.is_constant:
                    a, b = prop.range
                    lo, hi = max(lo, a), min(hi, b)
        return lo, hi

    # -- mixture -------------------------------------------------------------------------------
    def density(self, chi: np.ndarray) -> np.ndarray:
        """rho = rho_v - sum_i drho_i chi_i; chi has shape (n_reactions, N)."""
        rho = np.full(chi.shape[1], self.virgin.density)
        for r, c in zip(self.reactions, chi):
            rho = rho - r.drho * c
        return rho

    def tau(self, rho):
        """(rho - rho_c)/(rho_v - rho_c): 1 virgin, 0 char."""
        dv = self.virgin.density - self.char.density
        return np.ones_like(rho) if dv == 0 else (rho - self.char.density) / dv

    def virgin_fraction(self, rho):
        """x_v = tau rho_v / rho (virgin mass fraction)."""
        return self.tau(rho) * self.virgin.density / rho

    def mix(self, pv, pc, xv):
        return xv * pv + (1.0 - xv) * pc

    def mixed(self, pv: Property, pc: Property, T, xv):
        """mix of two phase properties at T; constants enter as scalars (no arrays built)."""
        return self.mix(pv.v if pv.is_constant else pv(T), pc.v if pc.is_constant else pc(T), xv)

    def cp(self, T, rho):
        return self.mixed(self.virgin.cp, self.char.cp, T, self.virgin_fraction(rho))

    def phase_enthalpy(self, phase: Phase, T):
        return phase.h_ref + phase.cp.integral(T, self.T_ref)

    def enthalpy(self, T, rho):
        """Specific enthalpy of the solid mixture, J/kg."""
        return self.mix(self.phase_enthalpy(self.virgin, T), self.phase_enthalpy(self.char, T),
                        self.virgin_fraction(rho))

    def k_principal(self, T, rho):
        """(N, 3) principal conductivities."""
        xv = self.virgin_fraction(rho)
        out = np.empty((np.shape(T)[0], 3))
        for i, (kv, kc) in enumerate(zip(self.virgin.k, self.char.k)):
            out[:, i] = self.mixed(kv, kc, T, xv)
        return out

    def stage_properties(self, T, rho):
        """(x_v, cp, k principal (N, 3), h_g) in one pass (C++ mixture_properties): the same
        mixture rules as :meth:`virgin_fraction`, :meth:`cp`, :meth:`k_principal` and
        ``gas_h``, for the energy equation's stage (the conduction operator reads the principal
        k, :mod:`msph.numerics.conduction`)."""
        tabs = [p.core_table() for p in (self.virgin.cp, self.char.cp, *self.virgin.k, *self.char.k,
                                         self.gas_h)]
        return _core.mixture_properties(np.ascontiguousarray(T, dtype=np.float64),
                                        np.ascontiguousarray(rho, dtype=np.float64),
                                        float(self.virgin.density), float(self.char.density),
                                        [t[0] for t in tabs], [t[1] for t in tabs])

    def emissivity(self, T, rho):
        return self.mix(self.virgin.emissivity(T), self.char.emissivity(T), self.virgin_fraction(rho))

    def hbar(self, T, h_g=None):
        """h-bar of eq. (1): [rho_v h_v - (rho_c h_c + eta rho_g h_g)/(1+eta)] /
        [rho_v - (rho_c + eta rho_g)/(1+eta)]; eta = 0 gives (rho_v h_v - rho_c h_c)/(rho_v - rho_c).
        ``h_g``: gas_h(T) if already computed."""
        rv, rc = self.virgin.density, self.char.density
        hv, hc = self.phase_enthalpy(self.virgin, T), self.phase_enthalpy(self.char, T)
        if self.eta == 0.0:
            return (rv * hv - rc * hc) / (rv - rc)
        rg = P_AMBIENT * self.gas_molar_mass(T) / (R_GAS * np.asarray(T))
        e = self.eta
        hg = self.gas_h(T) if h_g is None else h_g
        return (rv * hv - (rc * hc + e * rg * hg) / (1 + e)) / (rv - (rc + e * rg) / (1 + e))

    def advance(self, chi, T, dt):
        """Exact kinetics update of every reaction over dt at temperature T."""
        out = np.empty_like(chi)
        for i, r in enumerate(self.reactions):
            out[i] = r.advance(chi[i], T, dt)
        return out

    def body_rotation(self, dim: int) -> np.ndarray:
        """(d, 3) the rows of the rotation R for the body's axes (1-D: z; 2-D: x, z)."""
        return np.ascontiguousarray(self.rotation[BODY_AXES[dim]], dtype=np.float64)

    def conductivity_tensor(self, kp: np.ndarray, dim: int) -> np.ndarray:
        """(N, d, d) K = R diag(k1, k2, k3) R^T restricted to the body's axes (§3.4):
        K_ab = sum_i R_ai R_bi k_i (C++ core)."""
        kp = np.ascontiguousarray(kp, dtype=np.float64)
        return _core.conductivity_tensor(self.body_rotation(dim), kp).reshape(kp.shape[0], dim, dim)


def _cos_sin_deg(angle: float) -> tuple[float, float]:
    """cos and sin of an angle in degrees, exact (0, +-1) at multiples of 90 deg: a 90 deg ply
    then has its principal axes exactly along the body's, so its folds at the faces are
    mirror symmetric as for 0 deg (cos(pi/2) = 6e-17 would make every face pair take the larger
    of two views that differ by round-off, see docs/numerics.md)."""
    q = float(angle) / 90.0
    if q == round(q):
        return [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][int(round(q)) % 4]
    a = np.deg2rad(angle)
    return float(np.cos(a)), float(np.sin(a))


def from_spec(spec) -> Material:
    """Material from a validated :class:`msph.case.MaterialSpec`."""

    def phase(p, which):
        if p.k is not None:
            k = Property(p.k, f"material.{which}.k")
            ks = (k, k, k)
        else:
            ks = tuple(Property(v, f"material.{which}.k_principal[{i}]") for i, v in enumerate(p.k_principal))
        opt = {name: None if getattr(p, name) is None else Property(getattr(p, name), f"material.{which}.{name}")
               for name in ("absorptance", "extinction")}
        return Phase(density=p.density, cp=Property(p.cp, f"material.{which}.cp"), h_ref=p.h_ref,
                     k=ks, emissivity=Property(p.emissivity, f"material.{which}.emissivity"), **opt)

    g = spec.gas
    if g.h is not None:
        gas_h = Property(g.h, "material.gas.h")
    else:  # constant cp: h_g = h_ref + cp (T - T_ref), a linear table spanning any temperature
        lo, hi = 1.0, 1.0e5
        gas_h = Property([[lo, g.h_ref + g.cp * (lo - spec.T_ref)], [hi, g.h_ref + g.cp * (hi - spec.T_ref)]],
                         "material.gas.cp")
    if spec.rotation is not None:
        R = np.asarray(spec.rotation, dtype=float)
    else:
        c, s = _cos_sin_deg(spec.ply_angle_deg)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Material(
        name=spec.name, virgin=phase(spec.virgin, "virgin"), char=phase(spec.char, "char"),
        reactions=[Reaction(r.drho, r.A, r.E, r.m, r.n, r.T_onset) for r in spec.reactions],
        gas_h=gas_h, T_ref=spec.T_ref, eta=spec.eta,
        gas_molar_mass=None if g.molar_mass is None else Property(g.molar_mass, "material.gas.molar_mass"),
        rotation=R)
