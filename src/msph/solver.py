"""The thermal-pyrolysis solver: PHYSICS.md §2-§8 on a particle lattice, in conservative form.

The state of every particle is its energy density E = rho h (J/m^3), its temperature T
(recovered from E), the advancements chi of the reactions and, at ablation fronts, the
energy account e_abl. Per step (forward Euler; Heun averages two such stages):

  1. kinetics: chi^{n+1} exact over dt at T^n (§3.1), drho/dt = (rho^{n+1} - rho^n)/dt
  2. properties at (T^n, rho^n) (§3.2): principal conductivities, h_g, emissivity
  3. rates of E (:meth:`Simulation.rates`), each a flux between two places of the body or
     across its surface (§7.1): conduction exchanges (msph.conduction), the heat of the flux
     faces and the laser (msph.physics.boundary, laser), the gas enthalpy along the columns
  4. E^{n+1} = E^n + dt dE/dt; T^{n+1} from E^{n+1} = rho^{n+1} h(T^{n+1}, rho^{n+1});
     prescribed-temperature particles take T_b(t^{n+1}); ablation fronts stay at T_abl and
     bank the rest
  5. ablation (§6): fronts that meet the criterion are held, fronts that have paid leave.

Every heat flow is booked where it crosses the body's surface, so the energy ledger
(:meth:`Simulation.history_row`) closes to round-off: it checks the bookkeeping, not the
accuracy, which the verification tests measure against analytic and independent solutions.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from time import perf_counter as _clock

import numpy as np

from . import conduction, geometry, parallel
from .case import Case, CaseError
from .kernels import support
from .physics import ablation, energy, laser
from .physics.boundary import Boundary
from .physics.columns import Columns
from .physics.material import BODY_AXES, SIGMA_SB, from_spec

HISTORY_COLUMNS = [
    "time", "T_max", "mass_loss_kg", "char_front_m", "virgin_front_m", "gas_flux_front",
    "ablation_depth_m", "ablation_depth_centre_m", "removed_mass_kg", "absorbed_laser_J",
    "energy_in_J", "energy_lost_J", "energy_gas_J", "energy_removed_J", "energy_stored_J",
    "energy_error",
]


class BlowUp(RuntimeError):
    """The solution left the physical range (NaN/Inf, T <= 0 or absurdly high)."""


@dataclass
class StabilityReport:
    dt_max: float  # largest stable explicit step for uniform properties (the refusal limit), s
    dt_any: float  # largest step the rigorous bound allows for any conductivity field, s
    rate: float  # fastest decay rate for uniform properties at the worst state, 1/s
    rate_bound: float  # rigorous bound on it for any conductivity field up to k_max, 1/s
    k_max: tuple[float, float, float]  # principal conductivities assumed, W/(m K)
    rho_cp_min: float  # J/(m^3 K)
    T_hot: float  # hottest temperature assumed (properties, linearised surface losses), K
    h_lin: float  # largest linearised surface loss coefficient, W/(m^2 K)
    scheme: str

    def describe(self) -> str:
        ks = ", ".join(f"{k:.3g}" for k in self.k_max)
        loss = f", surface losses linearised at {self.h_lin:.3g} W/(m^2 K)" if self.h_lin > 0 else ""
        return (f"stable dt <= {self.dt_max:.4g} s (fastest decay rate {self.rate:.4g} 1/s: the "
                f"conduction stencil's Fourier symbol with k = ({ks}) W/(m K) and rho cp >= "
                f"{self.rho_cp_min:.4g} J/(m^3 K) up to {self.T_hot:.0f} K{loss}); for any "
                f"conductivity field, however rough, dt <= {self.dt_any:.4g} s (Gershgorin bound)")


@dataclass
class Rates:
    """One stage: dE/dt per particle and the powers crossing the surface (W; per m or m^2 in
    2-D/1-D), this rank's share."""

    dEdt: np.ndarray
    heat_in: float  # prescribed fluxes + absorbed laser (surface and volume)
    heat_lost: float  # convection + re-radiation
    gas: float  # enthalpy carried out through the fronts by the gas (+ the eta source)
    laser: float  # absorbed laser
    dirichlet: float  # exchanged with prescribed-temperature particles and faces


class Simulation:
    """A case set up on particles: state, the conduction operator, faces, columns, probes."""

    def __init__(self, case: Case, force: bool = False, rebuild: str = "local",
                 comm: parallel.Comm | None = None):
        """``rebuild``: after ablation, re-assemble the conduction rows near the columns
        whose front moved (``local``, the default) or the whole operator (``full``);
        ``every-step`` is the paper's algorithm, the reference of the benchmark: the stencil
        (an MSPH system) and every row rebuilt at every stage of every step.

        ``comm``: the communication of an MPI run (:class:`msph.parallel.MPIComm`); this rank
        then holds its window of the box (:attr:`part`; ``box`` is the window, ``gid`` the
        global ids of its particles, ``owned`` those it computes). Serial: the whole box,
        through the same code (results are bitwise identical for any number of ranks)."""
        if rebuild not in ("local", "full", "every-step"):
            raise ValueError(f"rebuild must be 'local', 'full' or 'every-step', got {rebuild!r}")
        self.timers: dict[str, float] = {}  # wall seconds per phase of the step
        self.case = case
        self.rebuild = rebuild
        self.comm = comm if comm is not None else parallel.Comm()
        g = case.geometry
        self.dim = d = g.dim
        lat = geometry.lattice(g.lengths, counts=g.counts, spacing=g.spacing)
        self.lattice = lat
        self.n_global = lat.size
        self.h = g.h_over_dx * float(np.max(lat.spacing))
        try:
            self.stencil = conduction.interior_stencil(g.kernel, g.h_over_dx, lat.spacing)
        except ValueError as exc:
            raise CaseError([f"geometry.h_over_dx: {g.h_over_dx:g} with geometry.kernel = {g.kernel!r}: {exc}; "
                             f"use cubic_spline with h/dx 1.1-1.25 (default 1.2) or wendland_c2 with "
                             f"1.2-1.5"], case.name) from None
        # ghost columns: the stencil's reach twice (a partner's terms and its support minima
        # are then computed here too), as a radius for the decomposition
        ghost_radius = float(np.max((2 * self.stencil.reach) * lat.spacing))
        try:
            self.decomposition = parallel.Decomposition(lat.shape, lat.spacing, ghost_radius, self.comm.size)
        except parallel.DecompositionError as exc:
            raise CaseError([f"geometry.counts: {exc}"], case.name) from None
        self.part = self.decomposition.part(self.comm.rank)
        self.box = b = geometry.box_part(lat, self.part.ranges)
        self.gid = self.part.ids
        self.owned = self.part.owned
        n = b.size
        self.material = m = from_spec(case.material)
        self.Rd = m.body_rotation(d)
        self.fractions = [conduction.face_fractions(self.stencil, a) for a in range(d)]
        beam = case.laser is not None and case.laser.absorption == "surface"
        self.boundary = Boundary(b, case.face_conditions(), case.initial_temperature, self.fractions, beam)
        self.columns = Columns(b.points, b.spacing[:-1])
        self.axes = BODY_AXES[d]
        # lateral area of each particle's column (its cell's cross section)
        on_z = (b.face_mask & (b.face_bit("z-") | b.face_bit("z+"))) != 0
        self.lateral_area = b.volumes / np.where(on_z, 0.5, 1.0) / b.spacing[-1]
        self._zidx = np.arange(n) % b.shape[-1]
        self._wcol = np.arange(n) // b.shape[-1]  # window column of each particle
        # the window's columns among the global ones (lateral C order)
        lat_shape = lat.shape[:-1]
        if d > 1:
            lo = [r[0] for r in self.part.ranges[:-1]]
            wl = b.shape[:-1]
            grids = np.meshgrid(*[np.arange(lo[a], lo[a] + wl[a]) for a in range(d - 1)], indexing="ij")
            self._gcol_of_wcol = np.ravel_multi_index(tuple(x.ravel() for x in grids), lat_shape)
        else:
            self._gcol_of_wcol = np.zeros(1, dtype=np.int64)
        self.fronts = np.zeros(int(np.prod(lat_shape)) if d > 1 else 1, dtype=np.int32)  # global
        self.alive = np.ones(n, dtype=bool)
        self.vol = self._volumes()
        self.laser = laser.Laser(case.laser, b) if case.laser is not None else None
        # the centre column is under the beam when it switches on (a moving beam's start)
        centre = self.laser.centre if self.laser is not None else b.origin[:-1] + 0.5 * b.lengths[:-1]
        if d > 1:  # centre column: the front node nearest the beam centre (first of equals)
            axes = np.meshgrid(*[lat.axis(k) for k in range(d - 1)], indexing="ij")
            dl = np.stack([x.ravel() for x in axes], axis=1) - centre
            lat_idx = np.unravel_index(int(np.argmin((dl**2).sum(axis=1))), lat_shape)
            cg = int(np.ravel_multi_index((*lat_idx, 0), lat.shape))
        else:
            cg = 0
        self.centre_owner = int(self.decomposition.rank_of([cg])[0])
        cl = self.part.local_of([cg], lat.shape)
        self.centre_column = int(self.columns.column_of[cl[0]]) if self.centre_owner == self.comm.rank else -1
        self._n_owned_columns = np.unique(self.columns.column_of[self.owned]).size
        self.z_front0 = float(b.origin[-1])
        self._build_geometry(full=True)
        # state
        self.chi = np.zeros((len(m.reactions), n))
        T0 = np.full(n, case.initial_temperature)
        self.boundary.dirichlet_values(0.0, T0)
        self.T = T0  # and E = rho h(T)
        self.e_abl = np.zeros(n)  # energy received by an ablation front beyond T_abl, J/m^3
        self.front_clamped = np.zeros(n, dtype=bool)  # ablation fronts held at T_abl
        self.t = 0.0
        self.step_index = 0
        self.E_in = self.E_lost = self.E_gas = self.E_laser = self.E_removed = 0.0
        self.M_removed = self.M_removed_pyro = 0.0
        self._mdot = np.zeros(n)  # gas mass flux through each particle's front-side face
        self._q_laser = np.zeros(n)  # absorbed laser power density, W/m^3 (output only)
        self.removal_log: list[np.ndarray] = []  # every removal batch, in order (restart replay)
        self.worst_error = (0.0, 0.0)  # (largest |energy_error| of the history rows, its time)
        self.stability = self.check_time_step(force)
        self.E0 = self.stored_energy()
        self._probe_setup()
        self.last_history = None

    # -- geometry -------------------------------------------------------------------------------
    def _front_index(self) -> np.ndarray:
        """z index of the front (first live node) of each window column (nz: empty)."""
        nz = self.box.shape[-1]
        return self.fronts[self._gcol_of_wcol]

    def _volumes(self) -> np.ndarray:
        """Cell volumes of the window's particles: the box's trapezoidal weights with the z
        half taken from the column's front (a front keeps the half of its cell below its
        plane), a removed particle 0."""
        b = self.box
        V = b.volumes.copy()
        z = self._zidx
        nz = b.shape[-1]
        f = self._front_index()[self._wcol]
        inner = (z > 0) & (z < nz - 1)  # full in z in the box
        V = np.where((z == f) & inner, 0.5 * V, V)
        return np.where(z < f, 0.0, V)

    def _build_geometry(self, full: bool, columns=None):
        """The conduction operator, the flux faces' slots and the columns for the current
        fronts (``columns``: the global columns whose front moved, for a local update)."""
        b = self.box
        f = self._front_index()[self._wcol]
        is_front = self._zidx == f
        if full:
            self.cond = conduction.Conduction(self.lattice.shape, [r[0] for r in self.part.ranges], b.shape,
                                              b.spacing, self.stencil, self.Rd, self.boundary.face_odd)
            self.cond.set_active(self.owned)
        self.cond.set_geometry(self.fronts, self.boundary.dirichlet, self.vol)
        if full or columns is None:
            self.cond.build()
        else:
            self.cond.update(columns)
        self.boundary.set_geometry(self.alive, is_front, self.vol)
        self.columns.set_alive(self.alive)

    def _tick(self, phase: str, t0: float) -> float:
        """Add the time since t0 to ``phase`` in :attr:`timers`; returns now."""
        now = _clock()
        self.timers[phase] = self.timers.get(phase, 0.0) + now - t0
        return now

    def _exchange(self, arrays) -> None:
        """Halo exchange (MPI): the ghosts of ``arrays`` take their owners' values."""
        if self.comm.size > 1:
            t0 = _clock()
            self.comm.exchange(self.part, arrays)
            self._tick("halo exchange", t0)

    # -- properties and diagnostics ------------------------------------------------------------
    @property
    def chi(self) -> np.ndarray:
        """(n_reactions, N) advancement of each reaction (read-only: the state is rebound,
        never changed in place, so that :attr:`rho` can be kept)."""
        return self._chi

    @chi.setter
    def chi(self, value) -> None:
        self._rebind_chi(value)

    def _rebind_chi(self, chi, rho=None) -> None:
        self._chi = np.asarray(chi, dtype=np.float64)
        self._chi.flags.writeable = False
        self._rho = rho
        if rho is not None:
            rho.flags.writeable = False

    @property
    def T(self) -> np.ndarray:
        """Temperature of every particle, K (set it to start from another field: the energy
        density E follows)."""
        return self._T

    @T.setter
    def T(self, value) -> None:
        self._T = np.ascontiguousarray(value, dtype=np.float64).copy()
        self.E = energy.energy_density(self.material, self._T, self.rho)

    @property
    def rho(self) -> np.ndarray:
        """Bulk density of the solid from chi (computed once per state; read-only)."""
        if self._rho is None:
            self._rho = self.material.density(self._chi)
            self._rho.flags.writeable = False
        return self._rho

    @property
    def mine(self) -> np.ndarray:
        """The live particles this rank computes (serial: all live ones)."""
        return self.alive & self.owned

    def stored_energy(self) -> float:
        """Sum of V (E + e_abl) over the live particles (J; per m or m^2 in 2-D/1-D)."""
        return self._energy_and_mass()[0]

    def mass_loss(self) -> float:
        """Mass turned into pyrolysis gas, removed particles included."""
        return self._energy_and_mass()[1] + self.M_removed_pyro

    def _energy_and_mass(self) -> tuple[float, float]:
        a = self.mine
        E, M = self.comm.sum(self.vol[a] * (self.E[a] + self.e_abl[a]),
                             self.vol[a] * (self.material.virgin.density - self.rho[a]))
        return E, M

    def T_range(self) -> tuple[float, float]:
        """(min, max) temperature of the live particles over all ranks."""
        T = self.T[self.mine]
        hi, neg_lo = self.comm.max([T.max(initial=-np.inf), -T.min(initial=np.inf)])
        return float(-neg_lo), float(hi)

    # -- probes --------------------------------------------------------------------------------
    def _probe_setup(self):
        """Each probe reads the multilinear interpolation of the lattice cell around it: exact
        for constant and linear fields, never outside the values of its corners. Corners that
        have been ablated are left out (the others' weights rescaled); a probe above the front
        of its column (outside the body) reads empty."""
        names = list(self.case.probes)
        self.probe_names = names
        lat = self.lattice
        d = self.dim
        self._probe_corners = np.zeros((0, 2**d), dtype=np.int64)
        self._probe_weights = np.zeros((0, 2**d))
        self._probe_owner = np.zeros(0, dtype=np.int64)
        if not names:
            self.probe_ids = np.zeros(0, dtype=int)
            return
        pos = np.array([self.case.probes[k] for k in names], dtype=float)
        u = (pos - lat.origin) / lat.spacing
        lo = np.clip(np.floor(u + 1e-9), 0, np.array(lat.shape) - 2).astype(np.int64)
        lo = np.where(np.array(lat.shape) >= 2, lo, 0)
        frac = np.clip(u - lo, 0.0, 1.0)
        frac = np.where(np.abs(frac) < 1e-9, 0.0, np.where(np.abs(frac - 1) < 1e-9, 1.0, frac))
        corners, weights = [], []
        for bits in range(2**d):
            off = np.array([(bits >> (d - 1 - a)) & 1 for a in range(d)])
            idx = lo + off
            w = np.prod(np.where(off == 1, frac, 1.0 - frac), axis=1)
            corners.append(np.ravel_multi_index(tuple(idx.T), lat.shape))
            weights.append(w)
        gcorners = np.stack(corners, axis=1)
        self._probe_weights = np.stack(weights, axis=1)
        self._probe_depth = pos[:, -1]
        # computed by the owner of the lower corner's column (its window holds all corners)
        self._probe_owner = self.decomposition.rank_of(gcorners[:, 0])
        here = self._probe_owner == self.comm.rank
        loc = np.full(gcorners.shape, -1, dtype=np.int64)
        for p in np.flatnonzero(here):
            loc[p] = self.part.local_of(gcorners[p], lat.shape)
        self._probe_corners = loc
        self.probe_ids = np.where(here, loc[:, 0], -1)

    def probe_values(self) -> np.ndarray:
        """T at the probes (K; NaN once outside the body). Collective: every rank gets all."""
        here = np.flatnonzero(self.probe_ids >= 0)
        vals = np.full(here.size, np.nan)
        front_z = self.lattice.origin[-1] + self.lattice.spacing[-1] * self._front_index()
        tol = 1e-9 * self.lattice.spacing[-1]
        for k, p in enumerate(here):
            c = self._probe_corners[p]
            w = self._probe_weights[p]
            live = self.alive[c]
            nearest = c[np.argmax(w)]  # outside the body: above the front of its column
            if not live.any() or self._probe_depth[p] < front_z[self._wcol[nearest]] - tol:
                continue
            wl = np.where(live, w, 0.0)
            vals[k] = float(np.dot(wl, self.T[c]) / wl.sum()) if wl.sum() > 0 else float(self.T[c[live][0]])
        out = np.zeros(self.probe_ids.size)
        for idx, v in self.comm.allgather((here, vals)):
            out[idx] = v
        return out

    # -- the energy equation -------------------------------------------------------------------
    def rates(self, T, rho, rho_dot, t) -> Rates:
        """dE/dt of every particle (W/m^3; 0 where E is not advanced: prescribed-temperature
        and removed particles) and the powers through the surface, from T, rho and drho/dt."""
        m = self.material
        tick = self._tick
        if self.rebuild == "every-step":  # the paper's algorithm: the systems rebuilt every stage
            t0 = _clock()
            conduction._stencil_cached.cache_clear()
            self.stencil = conduction.interior_stencil(self.case.geometry.kernel, self.case.geometry.h_over_dx,
                                                       self.lattice.spacing)
            self._build_geometry(full=True)
            tick("operator rebuild (reference)", t0)
        t0 = _clock()
        xv, cp, kp, h_g = m.stage_properties(T, rho)
        t0 = tick("properties", t0)
        Q, QD = self.cond.apply(T, kp, self.cond.row_minima(kp), self.boundary.face_temperatures(t))
        t0 = tick("conduction", t0)
        # heat through the flux faces, the laser's share in surface mode
        s = self.boundary.slots
        p = s["particle"]
        extra, q_vol, P_laser = self._laser(T, rho, t)
        t0 = tick("laser columns", t0)
        eps = None
        if self.boundary.has_radiation() and p.size:
            eps = np.zeros_like(T)
            eps[p] = m.emissivity(T[p], rho[p])
        h_in, h_loss = self.boundary.slot_heat(t, T, eps, extra)
        Qb = self.boundary.deposit(h_in - h_loss, kp, self.Rd, T.size)
        t0 = tick("boundary heat", t0)
        # the pyrolysis gas along the columns
        Qg, mdot, out = self.columns.gas_flux(rho_dot, self.vol, self.lateral_area, h_g)
        t0 = tick("gas-flux columns", t0)
        total = Q + Qb + Qg
        if q_vol is not None:
            total = total + self.vol * q_vol
        D = self.boundary.dirichlet
        hold = D | ~self.alive
        with np.errstate(divide="ignore", invalid="ignore"):
            dEdt = np.where(hold, 0.0, total / self.vol)
        eta = energy.eta_source(m, T, rho_dot, h_g)
        P_eta = 0.0
        if eta is not None:
            dEdt = dEdt + np.where(hold, 0.0, eta)
        own_slot = self.owned[p]
        f = self.columns.front
        own_front = self.owned[f]
        mine = self.mine & ~D
        # the heat a prescribed-temperature face gives: what its particles pass to the others
        # (QD), less what they receive from the other terms (gas, laser), which the face takes
        sums = self.comm.sum(h_in[own_slot], h_loss[own_slot], out[own_front], P_laser,
                             np.concatenate([QD[mine], -total[self.mine & D]]),
                             (self.vol * eta)[mine] if eta is not None else np.zeros(0))
        P_in, P_loss, P_gas, P_las, P_D, P_eta = sums
        t0 = tick("reductions", t0)
        self._mdot = mdot
        if q_vol is not None:
            P_in += P_las
        return Rates(dEdt, P_in, P_loss, P_gas - P_eta, P_las, P_D)

    def _laser(self, T, rho, t):
        """Surface mode: the absorbed flux a I0 of each front slot (W/m^2); volume mode: the
        Beer-Lambert source. Returns (per-slot flux or None, q_vol or None, the absorbed power
        of this rank's particles as terms of a sum)."""
        none = np.zeros(0)
        self._q_laser.fill(0.0)
        if self.laser is None:
            return None, None, none
        pts = self.box.points
        f = self.columns.front
        I0 = self.laser.intensity_at(f, pts, t)
        if not I0.any():
            return None, None, none
        a = laser.mixed(self.material, rho[f], T[f], "absorptance")
        if self.laser.mode == "surface":
            s = self.boundary.slots
            extra = np.zeros(s["particle"].size)
            fs = np.flatnonzero(s["front"])
            # the front slots are the column fronts: map each to its column's intensity
            pos = np.full(T.size, -1, dtype=np.int64)
            pos[f] = np.arange(f.size)
            k = pos[s["particle"][fs]]
            extra[fs] = a[k] * I0[k]
            power = extra * s["area"]
            own = self.owned[s["particle"]]
            vol = self.vol[s["particle"]]
            self._q_laser[s["particle"]] = np.where(vol > 0, power / np.where(vol > 0, vol, 1.0), 0.0)
            return extra, None, power[own]
        mu = laser.mixed(self.material, rho, T, "extinction")
        q, _passed = self.columns.beer_lambert(mu, self.vol, self.lateral_area, a * I0)
        self._q_laser = q
        own = self.mine
        return None, q, self.vol[own] * q[own]

    # -- the step -------------------------------------------------------------------------------
    def _advance_E(self, E_new, rho_new, t_new):
        """Take E_new as the state at t_new: prescribed temperatures, ablation fronts held at
        T_abl (their excess banked), T from E everywhere else."""
        m = self.material
        b = self.boundary
        T = self.T.copy()
        b.dirichlet_values(t_new, T)
        D = b.dirichlet
        dE_D = 0.0
        if D.any():
            ED = energy.energy_density(m, T[D], rho_new[D])
            own = D & self.owned
            dE_D = self.comm.sum(self.vol[own] * (ED[own[D]] - self.E[own]))[0]
            E_new = E_new.copy()
            E_new[D] = ED
        e_abl = self.e_abl
        fc = self.front_clamped & self.alive
        if fc.any():
            Tab = np.full(int(fc.sum()), self.case.ablation.temperature)
            Ec = energy.energy_density(m, Tab, rho_new[fc])
            e_abl = e_abl.copy()
            e_abl[fc] += E_new[fc] - Ec
            E_new = E_new.copy()
            E_new[fc] = Ec
            T[fc] = self.case.ablation.temperature
        skip = D | fc | ~self.alive | ~self.owned  # ghosts take their owners' T (exchange)
        energy.temperature(m, E_new, rho_new, T, skip)
        return E_new, T, e_abl, dE_D

    def step(self, dt: float):
        """Advance by dt. On a blow-up the state is put back to the start of the step (the
        last good state) before :class:`BlowUp` is raised."""
        m = self.material
        rho0 = self.rho
        t = self.t
        good = (self.T, self.E, self.chi, self.e_abl, self.t, self.step_index,
                (self.E_in, self.E_lost, self.E_gas, self.E_laser))
        if self.case.time.scheme == "euler":
            chi1 = m.advance(self.chi, self.T, dt)
            rho1 = m.density(chi1)
            r = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            E1, T1, e1, dE_D = self._advance_E(self.E + dt * r.dEdt, rho1, t + dt)
            P = (r.heat_in, r.heat_lost, r.gas, r.laser, r.dirichlet)
            self._rebind_chi(chi1, rho1)
        else:  # Heun (RK2)
            chi1 = m.advance(self.chi, self.T, dt)
            rho1 = m.density(chi1)
            r1 = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            _, T_1, _, _ = self._advance_E(self.E + dt * r1.dEdt, rho1, t + dt)
            self._exchange([T_1])
            chi2 = m.advance(self.chi, T_1, dt)
            r2 = self.rates(T_1, rho1, (m.density(chi2) - rho0) / dt, t + dt)
            chi = 0.5 * (chi1 + chi2)
            rho = m.density(chi)
            E1, T1, e1, dE_D = self._advance_E(self.E + 0.5 * dt * (r1.dEdt + r2.dEdt), rho, t + dt)
            P = tuple(0.5 * (a + b) for a, b in zip(
                (r1.heat_in, r1.heat_lost, r1.gas, r1.laser, r1.dirichlet),
                (r2.heat_in, r2.heat_lost, r2.gas, r2.laser, r2.dirichlet)))
            self._rebind_chi(chi, rho)
        self.E, self._T, self.e_abl = E1, T1, e1
        # ghosts take their owners' values
        self._exchange([self.T, self.e_abl] if self.case.ablation is not None else [self.T])
        self.t = t + dt
        self.step_index += 1
        self.E_in += dt * (P[0] + P[4]) + dE_D
        self.E_lost += dt * P[1]
        self.E_gas += dt * P[2]
        self.E_laser += dt * P[3]
        try:
            self._check_finite()
        except BlowUp:
            self._T, self.E, chi, self.e_abl, self.t, self.step_index, E = good
            self._rebind_chi(chi, rho0)
            self.E_in, self.E_lost, self.E_gas, self.E_laser = E
            raise
        if self.case.ablation is not None:
            t0 = _clock()
            self.ablate()
            self._tick("ablation (criterion, removal, local rebuild)", t0)
            if not self.comm.max([self.mine.any()])[0]:
                raise BlowUp(f"at step {self.step_index} (t = {self.t:.6g} s) every particle has "
                             f"ablated: nothing is left of the body to compute")

    # -- ablation (§6) -------------------------------------------------------------------------
    def ablate(self) -> int:
        """Hold the fronts that meet the ablation criterion at T_abl and remove those whose
        account has paid (repeatedly: a removal exposes the next particle); returns how many
        were removed (see :mod:`msph.physics.ablation`). Each rank decides for its own
        columns; the removals are applied everywhere and the ghosts refreshed."""
        spec = self.case.ablation
        m = self.material
        L = spec.latent_heat
        Tab = spec.temperature
        nz = self.box.shape[-1]
        total = 0
        changed = False
        for _ in range(10 * nz + 10):
            rho = self.rho
            f = self.columns.front
            f = f[self.owned[f] & ~self.boundary.dirichlet[f]]
            # fronts that reach the criterion are held at T_abl, the excess banked
            new = f[~self.front_clamped[f]]
            new = new[ablation.candidates(self.T[new], m.tau(rho[new]), spec)]
            if new.size:
                Ec = energy.energy_density(m, np.full(new.size, Tab), rho[new])
                self.e_abl[new] += self.E[new] - Ec
                self.E[new] = Ec
                self.T[new] = Tab
                self.front_clamped[new] = True
                changed = True
            # fronts whose account went negative (the beam went off) are solid again
            fr = f[self.front_clamped[f]]
            back = fr[self.e_abl[fr] < 0]
            if back.size:
                self.E[back] += self.e_abl[back]
                self.e_abl[back] = 0.0
                self.front_clamped[back] = False
                energy.temperature(m, self.E, rho, self.T, ~np.isin(np.arange(self.T.size), back))
                changed = True
            fr = fr[self.front_clamped[fr]]
            nxt = np.minimum(fr + 1, self.T.size - 1)
            has_next = (self._zidx[fr] < nz - 1)
            V_cut = np.where(has_next, self.vol[nxt] - self._cut_volume(nxt), 0.0)
            h_abl = m.enthalpy(np.full(fr.size, Tab), rho[nxt])
            need = ablation.removal_need(self.vol[fr], rho[fr], V_cut, rho[nxt], h_abl,
                                         m.enthalpy(self.T[nxt], rho[nxt]), L)
            ready = fr[self.e_abl[fr] * self.vol[fr] >= need]
            gids = self.comm.union(self.gid[ready])
            if gids.size == 0:
                break
            total += gids.size
            self._remove(gids)
            changed = True
        if self.comm.size > 1 and self.comm.max([1.0 if changed else 0.0])[0] > 0:
            held = self.front_clamped.astype(np.float64)
            self._exchange([self.T, self.E, self.e_abl, held])
            self.front_clamped = held > 0.5
        return total

    def _cut_volume(self, ids):
        """The volume particles ``ids`` keep once they are their column's front."""
        b = self.box
        z = self._zidx[ids]
        V = b.volumes[ids]
        inner = (z > 0) & (z < b.shape[-1] - 1)
        return np.where(inner, 0.5 * V, V)

    def _remove(self, gids: np.ndarray):
        """Take the fronts ``gids`` (global ids, the same on every rank) out: book what leaves
        with them (their cell at h(T_abl) + L, and the part of the next particle's cell above
        the new front plane), hand the rest of their account to the new front, move the
        fronts and re-assemble what they change."""
        m = self.material
        spec = self.case.ablation
        lat = self.lattice
        self.removal_log.append(np.asarray(gids, dtype=np.int64).copy())
        ids = self.part.local_of(gids, lat.shape)
        nz = self.box.shape[-1]
        rho = self.rho
        if spec is not None:
            L, Tab = spec.latent_heat, spec.temperature
        else:  # a replay without ablation settings cannot happen; keep the arithmetic defined
            L, Tab = 0.0, 0.0
        has_next = self._zidx[ids] < nz - 1
        nxt = np.where(has_next, ids + 1, ids)
        V_new = np.where(has_next, self._cut_volume(nxt), 0.0)
        V_cut = np.where(has_next, self.vol[nxt] - V_new, 0.0)
        h_abl_f = m.enthalpy(np.full(ids.size, Tab), rho[ids])
        h_abl_n = m.enthalpy(np.full(ids.size, Tab), rho[nxt])
        need = ablation.removal_need(self.vol[ids], rho[ids], V_cut, rho[nxt], h_abl_n,
                                     m.enthalpy(self.T[nxt], rho[nxt]), L)
        excess = np.where(has_next, self.e_abl[ids] * self.vol[ids] - need, 0.0)
        leaving = np.where(has_next,
                           self.vol[ids] * rho[ids] * (h_abl_f + L) + V_cut * rho[nxt] * (h_abl_n + L),
                           self.vol[ids] * (self.E[ids] + self.e_abl[ids]))
        own = self.owned[ids]
        rv = self.material.virgin.density
        E, M, Mp = self.comm.sum(leaving[own], (self.vol[ids] * rho[ids] + V_cut * rho[nxt])[own],
                                 (self.vol[ids] * (rv - rho[ids]) + V_cut * (rv - rho[nxt]))[own])
        self.E_removed += E
        self.M_removed += M
        self.M_removed_pyro += Mp
        # the new fronts: half a cell, the account's excess in their energy
        nx = nxt[has_next]
        self.E[nx] = self.E[nx] + excess[has_next] / V_new[has_next]
        self.alive[ids] = False
        self.front_clamped[ids] = False
        self.e_abl[ids] = 0.0
        self.E[ids] = 0.0
        cols = np.unique(self._gcol_of_wcol[self._wcol[ids]])
        for g in np.asarray(gids, dtype=np.int64):
            c = int(g // lat.shape[-1])
            self.fronts[c] = max(self.fronts[c], int(g % lat.shape[-1]) + 1)
        allcols = np.unique(np.asarray(gids, dtype=np.int64) // lat.shape[-1]).astype(np.int32)
        self.vol = self._volumes()
        if nx.size:
            energy.temperature(m, self.E, rho, self.T, ~np.isin(np.arange(self.T.size), nx))
        self._build_geometry(full=self.rebuild != "local", columns=allcols)
        del cols

    # -- restart state and output fields --------------------------------------------------------
    _STATE_ARRAYS = ("T", "E", "chi", "e_abl", "front_clamped", "alive", "vol", "_mdot", "_q_laser")
    _STATE_SCALARS = ("t", "step_index", "E_in", "E_lost", "E_gas", "E_laser", "E_removed",
                      "M_removed", "M_removed_pyro", "E0")

    def state(self) -> dict[str, np.ndarray] | None:
        """Everything that evolves, as arrays over the whole box (a checkpoint; under MPI
        gathered on rank 0, None on the others). The geometry (fronts, operator, slots) is a
        function of the removal history, which is stored (``removal_log``) and replayed by
        :meth:`restore`."""
        own = self.owned
        mine = {k: np.asarray(getattr(self, k))[..., own] for k in self._STATE_ARRAYS}
        full = self.comm.gather_arrays(self.gid[own], mine, self.n_global)
        if full is None:
            return None
        out = dict(full)
        out.update({k: np.asarray(getattr(self, k)) for k in self._STATE_SCALARS})
        out["worst_error"] = np.asarray(self.worst_error)
        log = self.removal_log
        out["removal_ids"] = np.concatenate(log) if log else np.zeros(0, dtype=np.int64)
        out["removal_sizes"] = np.array([b.size for b in log], dtype=np.int64)
        return out

    def restore(self, st: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`state` of a run of the same case: replay the removals (which
        rebuild the geometry exactly as it was), then overwrite the evolving fields and the
        ledger."""
        if self.removal_log or self.step_index:
            raise RuntimeError("restore() needs a freshly set-up Simulation")
        ids = st["removal_ids"]
        start = 0
        for size in st["removal_sizes"]:
            self._remove(ids[start: start + int(size)])
            start += int(size)
        g = self.gid
        for k in self._STATE_ARRAYS:
            if k in st:
                setattr(self, "_T" if k == "T" else k, np.array(np.asarray(st[k])[..., g]))
        for k in self._STATE_SCALARS:
            v = st[k]
            setattr(self, k, int(v) if k == "step_index" else float(v))
        if "worst_error" in st:
            self.worst_error = tuple(float(x) for x in st["worst_error"])

    def output_fields(self):
        """(global ids, positions, {field: values}) of the live particles, in id order, for
        ``fields.vtkhdf``. Collective under MPI: gathered on rank 0 (None elsewhere)."""
        a = np.flatnonzero(self.mine)
        rho = self.rho
        exposed = (self._zidx == self._front_index()[self._wcol]) & (self._zidx > 0)
        mine = (self.gid[a], self.box.points[a], {
            "T": self.T[a], "rho": rho[a], "tau": self.material.tau(rho)[a],
            "mdot_g": self._mdot[a], "q_laser": self._q_laser[a],
            "boundary": (self.box.face_mask[a].astype(np.int64) | np.where(exposed, 64, 0)[a]),
            "rank": np.full(a.size, self.comm.rank, dtype=np.int64),
            "id": self.gid[a],
        })
        parts = self.comm.gather(mine)
        if parts is None:
            return None
        if len(parts) == 1:
            return parts[0]
        ids = np.concatenate([p[0] for p in parts])
        order = np.argsort(ids, kind="stable")
        pts = np.concatenate([p[1] for p in parts])[order]
        fields = {k: np.concatenate([p[2][k] for p in parts])[order] for k in parts[0][2]}
        return ids[order], pts, fields

    def _check_finite(self):
        """Collective: the first (lowest id) particle out of the physical range on any rank."""
        T = self.T
        bad = self.mine & (~np.isfinite(T) | (T <= 0.0) | (T > 1.0e5))
        first = None
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            first = (int(self.gid[i]), self.box.points[i].copy(), float(T[i]))
        if self.comm.size > 1:  # one cheap reduction; the details travel only after a blow-up
            if self.comm.max([-1.0 if first is None else 1.0])[0] > 0:
                found = [f for f in self.comm.allgather(first) if f is not None]
                first = min(found, key=lambda f: f[0])
        if first is None:
            return
        i, pos, Ti = first
        st = self.stability
        dt = self.case.time.dt
        Tm = self.T[self.mine & np.isfinite(self.T)]
        hottest = float(self.comm.max([Tm.max(initial=-np.inf)])[0])
        if dt > st.dt_max:
            cause = (f"time.dt = {dt:g} s is above the stable limit {st.dt_max:.4g} s (the run was "
                     f"forced)")
        elif hottest > st.T_hot:
            cause = (f"the temperature reached {hottest:.4g} K, above the {st.T_hot:.4g} K the "
                     f"time-step check assumed for the properties and the linearised surface "
                     f"losses; set time.stability_T_max to the temperature you expect (the check "
                     f"then gives the stable time.dt)")
        else:
            cause = (f"time.dt = {dt:g} s is within the stable limit {st.dt_max:.4g} s of the "
                     f"check, so a source term changed T by more than it can follow in one step "
                     f"(an intense beam or a fast reaction); use a smaller time.dt")
        raise BlowUp(
            f"numerical blow-up at step {self.step_index} (t = {self.t:.6g} s): particle {i} at "
            f"{np.array2string(pos, precision=6)} m would have T = {Ti:.6g} K "
            f"(physical range 0 < T <= 1e5 K). Likely cause: {cause}. The outputs hold the "
            f"last good state, that of the step before.")

    def ablation_depths(self) -> tuple[float, float]:
        """(deepest recession of a column front below the original front, that of the centre
        column); an emptied column counts its full depth. Collective."""
        return self._column_diagnostics()[:2]

    def _recession(self, fronts: np.ndarray) -> np.ndarray:
        """Recession of the given fronts below the original front face, m: the front plane's
        depth plus the part of the next removal already paid for (the front's account over
        its need, times the spacing), so that it grows smoothly."""
        z = self.box.points[fronts, -1] - self.z_front0
        spec = self.case.ablation
        if spec is None or fronts.size == 0:
            return z
        dz = self.lattice.spacing[-1]
        held = self.front_clamped[fronts]
        prog = np.zeros(fronts.size)
        if held.any():
            fr = fronts[held]
            m = self.material
            rho = self.rho
            nz = self.box.shape[-1]
            has_next = self._zidx[fr] < nz - 1
            nxt = np.where(has_next, fr + 1, fr)
            V_cut = np.where(has_next, self.vol[nxt] - self._cut_volume(nxt), 0.0)
            need = ablation.removal_need(self.vol[fr], rho[fr], V_cut, rho[nxt],
                                         m.enthalpy(np.full(fr.size, spec.temperature), rho[nxt]),
                                         m.enthalpy(self.T[nxt], rho[nxt]), spec.latent_heat)
            with np.errstate(divide="ignore", invalid="ignore"):
                prog[held] = np.clip(np.where(need > 0, self.e_abl[fr] * self.vol[fr] / need, 0.0), 0.0, 1.0)
        return z + prog * dz

    def _column_diagnostics(self) -> tuple[float, float, float, float, float]:
        """(deepest recession, centre-column recession, char front, virgin front, centre gas
        flux): maxima over the ranks, the centre column's values from its owner."""
        cols = self.columns
        full = float(self.box.lengths[-1])
        f = cols.front[self.owned[cols.front]]
        empty = self._n_owned_columns - f.size
        deepest = full if empty else float(self._recession(f).max(initial=0.0))
        if self.comm.size > 1:
            deepest = float(self.comm.max([deepest])[0])
        centre_vals = None
        if self.comm.rank == self.centre_owner:
            c = self.centre_column
            here = cols.column_of[cols.front] == c
            fr = cols.front[here]
            centre = float(self._recession(fr)[0]) if here.any() else full
            tau = self.material.tau(self.rho)
            mdot = float(self._mdot[fr[0]]) if here.any() else 0.0
            centre_vals = (centre, cols.crossing_depth(tau, c, 0.02, self.z_front0, full),
                           cols.crossing_depth(tau, c, 0.98, self.z_front0, full), mdot)
        centre_vals = self.comm.bcast(centre_vals, root=self.centre_owner)
        return (deepest, *centre_vals)

    def history(self) -> dict:
        """The current history row as {column: value}."""
        return dict(zip(HISTORY_COLUMNS, self.history_row()))

    def energy_error(self, stored: float) -> float:
        """(stored + removed - (in - lost - gas)) / the largest of |in|, |stored| + |removed|,
        |lost| + |gas| (0 before anything happened)."""
        net = self.E_in - self.E_lost - self.E_gas
        scale = max(abs(self.E_in), abs(stored) + abs(self.E_removed), abs(self.E_lost) + abs(self.E_gas))
        return (stored + self.E_removed - net) / scale if scale > 0 else 0.0

    def history_row(self) -> list:
        """The history row (collective under MPI; the same on every rank)."""
        E, M = self._energy_and_mass()
        stored = E - self.E0
        err = self.energy_error(stored)
        if abs(err) > abs(self.worst_error[0]):
            self.worst_error = (err, self.t)
        deepest, centre, char, virgin, mdot = self._column_diagnostics()
        row = [self.t, self.T_range()[1], M + self.M_removed_pyro, char, virgin,
               mdot, deepest, centre, self.M_removed, self.E_laser, self.E_in, self.E_lost,
               self.E_gas, self.E_removed, stored, err]
        self.last_history = dict(zip(HISTORY_COLUMNS, row))
        return row

    # -- stability of the explicit scheme (§7.1, §8) --------------------------------------------
    def hottest_expected(self) -> float:
        """The highest temperature the time-step check assumes (K): time.stability_T_max if
        given, else the highest of the initial and prescribed temperatures, the ablation
        temperature, and the radiative equilibrium of the largest flux a face can receive
        (q_in + a I_peak = eps sigma (T^4 - T_inf^4): above it a surface only cools)."""
        case = self.case
        if case.time.stability_T_max is not None:
            return float(case.time.stability_T_max)
        m = self.material
        T = max(case.initial_temperature, self.boundary.dirichlet_max())
        if case.ablation is not None:
            return max(T, case.ablation.temperature)
        q = 0.0
        for fi in self.boundary.flux_faces:
            bc = self.boundary.faces[self.boundary.face_list[fi]]
            fl = np.asarray(bc.flux, dtype=float)
            q_face = float(np.max(fl[..., 1] if fl.ndim == 2 else fl))
            if self.laser is not None and fi == 2 * (self.dim - 1):
                a = max(m.virgin.absorptance.v if m.virgin.absorptance.is_constant else m.virgin.absorptance.v.max(),
                        m.char.absorptance.v if m.char.absorptance.is_constant else m.char.absorptance.v.max())
                q_face += a * self.laser.peak
            q = max(q, q_face)
        if q > 0:
            eps = min(float(np.min(np.atleast_1d(m.virgin.emissivity.v))),
                      float(np.min(np.atleast_1d(m.char.emissivity.v))))
            T_inf = max([self.boundary.faces[self.boundary.face_list[fi]].T_inf or case.initial_temperature
                         for fi in self.boundary.flux_faces] + [case.initial_temperature])
            radiating = self.boundary.has_radiation() and eps > 0
            if radiating:
                T = max(T, (q / (eps * SIGMA_SB) + T_inf**4) ** 0.25)
            else:  # no radiation: nothing bounds the surface but the tables; a generous guess
                T = max(T, 3000.0)
        return T

    def _assembled_rate(self, kmax, rho_cp: float, bound: np.ndarray, limit: int = 200_000) -> float:
        """The fastest decay rate of the assembled conduction operator for uniform k = kmax and
        rho cp (1/s): Lanczos on M^-1/2 L M^-1/2 (this rank's rows; the couplings to ghosts
        dropped, as if held fixed). Beyond ``limit`` rows: the rigorous bound instead."""
        import scipy.sparse.linalg as sla

        rows = np.flatnonzero(self.mine & ~self.boundary.dirichlet)
        if rows.size > limit or rows.size < 3:
            return float(bound[rows].max(initial=0.0))
        k = np.tile(np.asarray(kmax, dtype=np.float64), (self.box.size, 1))
        L = self.cond.matrix(k)[rows][:, rows]
        s = 1.0 / np.sqrt(self.vol[rows] * rho_cp)
        A = (L.multiply(s[:, None]).multiply(s[None, :])).tocsr()
        A = 0.5 * (A + A.T)
        lam = sla.eigsh(A, k=1, which="SA", tol=1e-6, return_eigenvectors=False, maxiter=20000)[0]
        return abs(float(lam)) * (1 + 1e-5)

    def check_time_step(self, force: bool) -> StabilityReport:
        """The explicit limit dt <= 2 / (fastest decay rate) (Euler and Heun alike) of the
        linearised step at the worst state the body can reach up to :meth:`hottest_expected`:
        the largest principal conductivities, the smallest heat capacity, the surface losses
        linearised there (h_c + 4 eps sigma T^3, Gershgorin over the face slots). Two rates:
        for uniform properties the most negative value of the conduction stencil's Fourier
        symbol (exact for the folded box: the refusal limit ``dt_max``), and a rigorous bound
        for any conductivity field below k_max (``dt_any``, a warning): L = L+ + L- (positive
        and negative pair weights) with L- positive semidefinite, so |lambda| <= the
        Gershgorin radius of L+, max_i 2 sum_j G+_ij / (V_i rho cp)."""
        case = self.case
        m = self.material
        T_lo = min(case.initial_temperature, self.boundary.dirichlet_max() if self.boundary.has_dirichlet
                   else case.initial_temperature)
        T_hot = max(self.hottest_expected(), T_lo)
        T = np.linspace(T_lo, T_hot, 400)
        nodes = [p.T for p in (m.virgin.cp, m.char.cp, *m.virgin.k, *m.char.k) if p.T is not None]
        if nodes:
            allT = np.concatenate(nodes)
            T = np.unique(np.concatenate([T, allT[(allT >= T_lo) & (allT <= T_hot)]]))
        kmax = np.array([max(float(np.max(kv(T))), float(np.max(kc(T))))
                         for kv, kc in zip(m.virgin.k, m.char.k)])
        rho_cp = min(float(np.min(m.virgin.density * m.virgin.cp(T))), float(np.min(m.char.density * m.char.cp(T))))
        # rigorous, any field below kmax: |lambda| <= Gershgorin of the positive part
        bound = 2.0 * self.cond.positive_rate(kmax) / rho_cp
        # uniform properties: the folded lattice operator's spectrum lies in the range of the
        # interior stencil's Fourier symbol (exact for a box)
        symbol = abs(conduction.symbol_max(self.stencil, -kmax, self.Rd)) / rho_cp
        if self.cond.averaged.any():
            # rows whose folds are not mirror symmetric (plies whose principal axes are not
            # along a face) take the larger view of each pair: stiffer than the symbol says.
            # Their spectrum, from the assembled operator (Lanczos), or the bound if too big
            symbol = max(symbol, self._assembled_rate(kmax, rho_cp, bound))
        # linearised surface losses: a slot's loss h A (T_slot - T_inf), h = d(loss)/dT, goes to
        # its targets in the face fractions F_m: row i's Gershgorin share sum F_m h A / V_i
        s = self.boundary.slots
        h_lin = 0.0
        loss = np.zeros(self.box.size)
        if s["particle"].size:
            eps_max = max(float(np.max(np.atleast_1d(m.virgin.emissivity.v))),
                          float(np.max(np.atleast_1d(m.char.emissivity.v))))
            h = s["h_conv"] + np.where(s["radiation"], 4.0 * eps_max * SIGMA_SB * T_hot**3, 0.0)
            h_lin = float(h.max(initial=0.0))
            tg = s["targets"]
            axis = s["face"] // 2
            for mm in range(tg.shape[1]):
                ok = tg[:, mm] >= 0
                F = np.array([abs(self.fractions[a][mm]).sum() if mm < self.fractions[a].shape[0] else 1.0
                              for a in axis[ok]])
                last = ok & ((mm + 1 >= tg.shape[1]) | (tg[:, min(mm + 1, tg.shape[1] - 1)] < 0))
                F = np.where(last[ok], np.maximum(F, 1.0 if mm == 0 else F), F)
                np.add.at(loss, tg[ok, mm], F * h[ok] * s["area"][ok] / (self.vol[tg[ok, mm]] * rho_cp))
        own = self.mine & ~self.boundary.dirichlet
        worst_bound, worst_loss = self.comm.max([(bound + loss)[own].max(initial=0.0), loss[own].max(initial=0.0)])
        rate = symbol + float(worst_loss)
        dt_max = 2.0 / rate if rate > 0 else math.inf
        dt_any = 2.0 / float(worst_bound) if worst_bound > 0 else math.inf
        report = StabilityReport(dt_max, min(dt_any, dt_max), rate, float(worst_bound), tuple(float(k) for k in kmax),
                                 rho_cp, T_hot, h_lin, case.time.scheme)
        problems = []
        grow = conduction.symbol_max(self.stencil, kmax, self.Rd)
        scale = abs(conduction.symbol_max(self.stencil, -kmax, self.Rd))  # |most negative|
        if grow > 1e-9 * scale:
            problems.append(
                f"geometry: the conduction stencil has a growing mode (symbol {grow:.3g} > 0) with "
                f"k = {kmax.tolist()} W/(m K), whatever the time step; change geometry.kernel or "
                f"geometry.h_over_dx (cubic_spline 1.1-1.25, wendland_c2 1.2-1.5), or the anisotropy")
        if case.time.dt > dt_max:
            problems.append(f"time.dt: {case.time.dt:g} s is unstable: {report.describe()}; "
                            f"use time.dt <= {dt_max:.4g}")
        if problems and not force:
            raise CaseError(problems, case.name)
        if problems and self.comm.rank == 0:
            for p in problems:
                print(f"warning (--force): {p}", file=sys.stderr)
        elif case.time.dt > report.dt_any and self.comm.rank == 0:
            print(f"warning: time.dt = {case.time.dt:g} s is stable for uniform properties (dt <= "
                  f"{dt_max:.4g} s) but above the bound that holds for any conductivity field "
                  f"({report.dt_any:.4g} s); a body with sharp, thin high-conductivity features may "
                  f"need the smaller step", file=sys.stderr)
        return report
