"""The thermal-pyrolysis solver: orchestration of PHYSICS.md §2-§5 and §8 on a particle box.

Per step (forward Euler; Heun averages two such stages):
  1. kinetics: chi^{n+1} exact over dt at T^n (§3.1), drho/dt = (rho^{n+1} - rho^n)/dt
  2. gas mass flux mdot_g from drho/dt along the columns (eqs. 2-3)
  3. properties at (T^n, rho^n) (§3.2)
  4. boundary: flux conditions -> prescribed normal derivatives gamma (§5)
  5. MSPH derivatives of T (with gamma) -> conduction; energy equation (1) -> dT/dt
  6. T^{n+1} = T^n + dt dT/dt; Dirichlet particles take T_b(t^{n+1})
The C++ core does the neighbour sums; everything here is vectorised numpy over particles.
"""

from __future__ import annotations

from dataclasses import dataclass

import sys
from time import perf_counter as _clock

import numpy as np
import scipy.sparse as sp

from . import geometry, operators, parallel
from .case import Case, CaseError
from .kernels import support
from .physics import ablation, energy, laser
from .physics.boundary import Boundary
from .physics.columns import Columns
from .physics.material import BODY_AXES, SIGMA_SB, from_spec
from .stability import Spectrum, extreme_eigenvalues

HISTORY_COLUMNS = [
    "time", "T_max", "mass_loss_kg", "char_front_m", "virgin_front_m", "gas_flux_front",
    "ablation_depth_m", "ablation_depth_centre_m", "removed_mass_kg", "absorbed_laser_J",
    "energy_in_J", "energy_lost_J", "energy_gas_J", "energy_removed_J", "energy_stored_J",
    "energy_error",
]


def cross_rows(material, dim: int, n: int, probes) -> np.ndarray | None:
    """The rows whose mixed second derivatives of T a stage computes (Operator.derivatives'
    ``cross``), None for all. They enter div(K grad T) only through K's off-diagonal terms:
    without those (2-D and 3-D), only the probes' Taylor expansion needs them."""
    if dim == 1 or material.k_has_cross_terms(dim):
        return None
    cross = np.zeros(n, dtype=bool)
    cross[probes] = True
    return cross


class BlowUp(RuntimeError):
    """The solution left the physical range (NaN/Inf, T <= 0 or absurdly high)."""


@dataclass
class StabilityReport:
    dt_max: float  # largest stable explicit step, s
    spectrum: Spectrum
    kappa_max: float  # m^2/s, worst-case diffusivity assumed
    T_at: float
    phase: str

    def describe(self) -> str:
        return (f"stable dt <= {self.dt_max:.4g} s (most negative eigenvalue "
                f"{self.spectrum.lambda_min:.4g} 1/s of the assembled conduction operator at the "
                f"largest diffusivity {self.kappa_max:.3g} m^2/s: {self.phase} at {self.T_at:.0f} K)")


class Simulation:
    """A case set up on particles: state, operators, boundary conditions, columns, probes."""

    def __init__(self, case: Case, force: bool = False, rebuild: str = "local",
                 comm: parallel.Comm | None = None):
        """``rebuild``: after ablation, re-assemble only the particles whose neighbour set or
        boundary status changed (``local``, the default) or rebuild both operators from scratch
        on the remaining particles (``full``); ``every-step`` is the paper's algorithm, the
        reference of the benchmark: neighbour search and every MSPH system rebuilt at every
        stage of every step.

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
        self.dim = g.dim
        lat = geometry.lattice(g.lengths, counts=g.counts, spacing=g.spacing)
        self.lattice = lat
        self.n_global = lat.size
        self.h = g.h_over_dx * float(np.max(lat.spacing))
        try:
            self.decomposition = parallel.Decomposition(lat.shape, lat.spacing,
                                                        support(g.kernel) * self.h, self.comm.size)
        except parallel.DecompositionError as exc:
            raise CaseError([f"geometry.counts: {exc}"], case.name) from None
        self.part = self.decomposition.part(self.comm.rank)
        self.box = geometry.box_part(lat, self.part.ranges)
        self.gid = self.part.ids
        self.owned = self.part.owned
        self._halo = self.part.ghosts
        b = self.box
        n = b.size
        self.material = from_spec(case.material)
        self.boundary = Boundary(b, case.face_conditions(), case.initial_temperature)
        self.alive = np.ones(n, dtype=bool)
        self.vol = b.volumes.copy()  # surfaces exposed by ablation keep part of their cell
        self._build_operators()
        self.columns = Columns(b.points, b.spacing[:-1])
        self.axes = BODY_AXES[self.dim]
        # lateral area represented by each particle (for column fluxes): V / (its z weight)
        on_z = (b.face_mask & (b.face_bit("z-") | b.face_bit("z+"))) != 0
        self.lateral_area = b.volumes / np.where(on_z, 0.5, 1.0) / b.spacing[-1]
        # centre column: the one nearest the lateral centre of the front face (or the beam)
        centre = b.origin[:-1] + 0.5 * b.lengths[:-1]
        if case.laser is not None and case.laser.centre is not None:
            centre = np.asarray(case.laser.centre, dtype=float)
        if self.dim > 1:  # nearest front node (the first of equally near ones, in id order)
            axes = np.meshgrid(*[lat.axis(k) for k in range(self.dim - 1)], indexing="ij")
            dl = np.stack([x.ravel() for x in axes], axis=1) - centre
            lat_idx = np.unravel_index(int(np.argmin((dl**2).sum(axis=1))), lat.shape[:-1])
            cg = int(np.ravel_multi_index((*lat_idx, 0), lat.shape))
        else:
            cg = 0
        self.centre_owner = int(self.decomposition.rank_of([cg])[0])
        cl = self.part.local_of([cg], lat.shape)
        self.centre_column = int(self.columns.column_of[cl[0]]) if self.centre_owner == self.comm.rank else -1
        own_cols = np.unique(self.columns.column_of[self.owned])
        self._n_owned_columns = own_cols.size
        self.z_front0 = float(b.origin[-1])
        self.laser = laser.Laser(case.laser, b) if case.laser is not None else None
        self.surface = b.on_face("z-") & ~self.boundary.dirichlet  # may ablate
        # state
        self.T = np.full(n, case.initial_temperature)
        self.boundary.dirichlet_values(0.0, self.T)
        self.chi = np.zeros((len(self.material.reactions), n))
        self.e_abl = np.zeros(n)  # energy received by an ablation front (latent heat), J/m^3
        self.front_clamped = np.zeros(n, dtype=bool)  # ablation fronts held at T_abl
        self._e_rate = np.zeros(n)
        self.t = 0.0
        self.step_index = 0
        self.E_in = self.E_lost = self.E_gas = self.E_laser = self.E_removed = 0.0
        self.M_removed = self.M_removed_pyro = 0.0
        self.D = None
        self._mdot = np.zeros(n)
        # rows where grad x_v may differ from 0 (see _gradient_rows)
        self._decomposed = np.zeros(n, dtype=bool)
        self._xv_rows = np.zeros(n, dtype=bool)
        self._q_laser = np.zeros(n)  # absorbed laser power density, W/m^3 (output only)
        self.removal_log: list[np.ndarray] = []  # every _remove batch, in order (restart replay)
        self.stability = self.check_time_step(force)
        self.E0 = self.stored_energy()
        self._probe_setup()
        self._cross = cross_rows(self.material, self.dim, n, self.probe_ids[self.probe_ids >= 0])

    def _exchange(self, arrays) -> None:
        """Halo exchange (MPI): the ghosts of ``arrays`` take their owners' values."""
        if self.comm.size > 1:
            t0 = _clock()
            self.comm.exchange(self.part, arrays)
            self._tick("halo exchange", t0)

    def _tick(self, phase: str, t0: float) -> float:
        """Add the time since t0 to ``phase`` in :attr:`timers`; returns now."""
        now = _clock()
        self.timers[phase] = self.timers.get(phase, 0.0) + now - t0
        return now

    def _build_operators(self, check: bool = True):
        b = self.box
        g = self.case.geometry
        dead = np.flatnonzero(~self.alive)
        halo = self._halo if self._halo.size else None
        self.op = operators.build(b.points, self.vol, self.h, g.kernel,
                                  constraints=self.boundary.constraints(self.alive),
                                  removed=dead if dead.size else None, check=check,
                                  lattice_spacing=b.spacing, halo=halo)
        self.grad_op = operators.build(b.points, self.vol, self.h, g.kernel, gradient_only=True,
                                       removed=dead if dead.size else None, check=check,
                                       lattice_spacing=b.spacing, halo=halo)
        self._refresh_constraints()

    def _refresh_constraints(self):
        self.CW = self.op.constraint_weights()
        ids = self.boundary.constraints(self.alive).ids.astype(np.int64)
        self.cons_ids = ids[self.owned[ids]]  # ghosts' boundary conditions: their owners'
        self._cons_pos = -np.ones(self.box.size, dtype=np.int64)
        self._cons_pos[self.cons_ids] = np.arange(self.cons_ids.size)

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
        """The new state chi (made read-only), with its density if already computed."""
        self._chi = np.asarray(chi, dtype=np.float64)
        self._chi.flags.writeable = False
        self._rho = rho
        if rho is not None:
            rho.flags.writeable = False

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
        """Sum of V (rho h + e_abl) over the live particles (J; per m or m^2 in 2-D/1-D)."""
        return self._energy_and_mass()[0]

    def mass_loss(self) -> float:
        """Mass turned into pyrolysis gas, removed particles included."""
        return self._energy_and_mass()[1] + self.M_removed_pyro

    def _energy_and_mass(self) -> tuple[float, float]:
        """(stored energy, mass turned into gas by the live particles): exactly rounded sums
        over all ranks."""
        rho = self.rho
        a = self.mine
        e = rho[a] * self.material.enthalpy(self.T[a], rho[a]) + self.e_abl[a]
        E, M = self.comm.sum(self.vol[a] * e, self.vol[a] * (self.material.virgin.density - rho[a]))
        return E, M

    def T_range(self) -> tuple[float, float]:
        """(min, max) temperature of the live particles over all ranks."""
        T = self.T[self.mine]
        hi, neg_lo = self.comm.max([T.max(initial=-np.inf), -T.min(initial=np.inf)])
        return float(-neg_lo), float(hi)

    def _probe_setup(self):
        names = list(self.case.probes)
        self.probe_names = names
        if not names:
            self.probe_ids = np.zeros(0, dtype=int)
            self.probe_offsets = np.zeros((0, self.dim))
            return
        pos = np.array([self.case.probes[k] for k in names], dtype=float)
        gids = self.lattice.nearest(pos)
        self.probe_offsets = pos - self.lattice.points(gids)
        self._probe_owner = self.decomposition.rank_of(gids)
        loc = np.full(gids.size, -1, dtype=np.int64)
        here = self._probe_owner == self.comm.rank
        loc[here] = self.part.local_of(gids[here], self.lattice.shape)
        self.probe_ids = loc  # window index on the owning rank, -1 elsewhere

    def probe_values(self) -> np.ndarray:
        """T at the probes: nearest particle plus its second-order Taylor expansion (exact on
        particles; second-order accurate between them). Collective: every rank gets all."""
        here = np.flatnonzero(self.probe_ids >= 0)
        mine = self._probe_values(self.probe_ids[here], self.probe_offsets[here])
        out = np.zeros(self.probe_ids.size)
        for idx, vals in self.comm.allgather((here, mine)):
            out[idx] = vals
        return out

    def _probe_values(self, ids, offsets) -> np.ndarray:
        if ids.size == 0:
            return np.zeros(0)
        out = self.T[ids].copy()
        dead = ~self.alive[ids]
        if self.D is not None:
            dlt = offsets
            g = self.D[ids, : self.dim]
            H = self.D[ids, self.dim:]
            out += np.einsum("pa,pa->p", g, dlt)
            for p, (a, b) in enumerate(operators.hessian_pairs(self.dim)):
                out += (0.5 if a == b else 1.0) * H[:, p] * dlt[:, a] * dlt[:, b]
        out[dead] = np.nan  # an ablated probe reads as empty
        return out

    # -- the energy equation -------------------------------------------------------------------
    def rates(self, T, rho, rho_dot, t):
        """dT/dt of eq. (1) and the powers [boundary in, lost, gas outflow, laser absorbed]."""
        m = self.material
        d = self.dim
        alive = self.alive
        tick = self._tick
        if self.rebuild == "every-step":  # the paper's algorithm: search + systems every stage
            t0 = _clock()
            self._build_operators(check=False)
            tick("operator rebuild (reference)", t0)
        t0 = _clock()
        xv, cp, kp, h_g = m.stage_properties(T, rho)
        R = m.body_rotation(d)
        eps = np.zeros_like(T)  # needed on the flux surfaces only
        if self.boundary.has_radiation() and self.cons_ids.size:
            c = self.cons_ids
            eps[c] = m.emissivity(T[c], rho[c])
        t0 = tick("properties", t0)
        mdot = energy.gas_mass_flux(self.columns, rho_dot)
        t0 = tick("gas-flux columns", t0)
        # derivatives of T (eq. 11; the mixed second ones only where used) and the gradients
        # of the conductivities' basis fields and of h_g (div K, dh_g/dz) at the rows that use them
        Fk, Ck = m.k_gradient_basis(kp, rho, xv)
        nk = Fk.shape[1]
        D, G = self.op.derivatives_and_gradients(T, self.grad_op, np.column_stack([Fk, h_g]),
                                                 self._gradient_rows(rho, mdot), self._cross)  # G (N, nk+1, d)
        t0 = tick("conduction operator", t0)
        ids = self.cons_ids
        extra, P_laser, q_vol = self._laser(T, rho, t)
        t0 = tick("laser columns", t0)
        q_net, exchange = self.boundary.slot_fluxes(t, T, eps, ids, extra)
        fronts = np.flatnonzero(self.front_clamped & alive)
        fronts = fronts[self._cons_pos[fronts] >= 0]
        D0_fronts = D[fronts].copy()
        if ids.size:  # D[ids] += gamma . CW where gamma can differ from 0
            c = self.boundary.collocation_rows(ids, R, exchange[0])
            self.boundary.collocate(D, self.CW, R, kp, q_net[c], ids[c], self._cross)
        t0 = tick("boundary collocation", t0)
        div_K = energy.divergence_of_K(m.rotation, Ck, G, self.axes)
        t0 = tick("conduction operator", t0)
        cond = energy.conduction(R, kp, D, div_K)
        q, dTdt = energy.rate(m, cond, T, rho, cp, h_g, rho_dot, mdot, G, nk * d + d - 1, q_vol,
                              self.boundary.dirichlet | ~alive)
        self._e_rate = np.zeros_like(T)
        if fronts.size:  # energy account of the ablation fronts (see ablate)
            # A front is held at T_abl; its cell (half a cell at a flat surface) receives the
            # surface heat q_net A, gives (K grad T).n A to the body across the surface, and
            # its own conduction V div(K grad T) is the difference between what crosses the
            # surface and what crosses the inner side of its cell. Both with the actual,
            # one-sided gradient of the temperature field (gradient-only operator), not with
            # the flux condition, which no longer holds at a front absorbing latent heat.
            f = fronts
            pz = self._cons_pos[f]
            gfree = self.grad_op.gradient_rows(T[:, None], f)[:, 0]  # at the fronts only
            n = self.boundary.dirs[f]  # (m, d, d) outward normals per slot
            active = np.arange(d)[None, :] < self.boundary.counts[f][:, None]
            gamma_free = np.where(active, np.einsum("mka,ma->mk", n, gfree), 0.0)
            Df = D0_fronts + np.einsum("mk,mkq->mq", gamma_free, self.CW[f])
            cond_free = energy.conduction(R, kp[f], Df, div_K[f])
            Kg = np.einsum("mab,mb->ma", m.conductivity_tensor(kp[f], d), gfree)
            conducted = np.einsum("mka,ma->mk", n, Kg)  # (K grad T).n per slot
            net = np.where(active, (q_net[pz] - conducted) * self.boundary.area[f], 0.0).sum(axis=1)
            self._e_rate[f] = q[f] - cond[f] + cond_free + net / self.vol[f]
            dTdt[f] = 0.0
        t0 = tick("energy equation", t0)
        rows, e_in, e_loss = self.boundary.energy_terms(exchange)
        own = self.owned[ids[rows]]
        f = self.columns.front
        f = f[self.owned[f]]
        P_in, P_loss, P_gas, P_laser = self.comm.sum(
            e_in[own], e_loss[own], mdot[f] * h_g[f] * self.lateral_area[f], P_laser)
        t0 = tick("reductions", t0)
        self.D = D
        self._mdot = mdot
        # the laser's surface share is inside P_in (it enters through the flux condition)
        return dTdt, np.array([P_in + (P_laser if q_vol is not None else 0.0), P_loss, P_gas, P_laser])

    def _gradient_rows(self, rho, mdot):
        """The rows where this stage uses the gradients G of the conductivity basis and of
        h_g, or None for all. grad h_g enters eq. (1) only as mdot dh_g/dz: rows with
        mdot != 0. With constant phase conductivities the basis is the virgin fraction x_v,
        a function of the density, whose MSPH gradient is 0 (to round-off) on a row whose
        neighbours all have the same density: only the neighbourhoods of particles that have
        started to decompose (rho != rho_v) need it -- the heated zone, a small part of a
        laser case. Decomposition is irreversible, so that set only grows; it is kept up to
        date from the particles that join it. G is 0 elsewhere (exactly the MSPH value on
        point-symmetric rows, within round-off of it on the others)."""
        if not self.material.k_basis_is_virgin_fraction:
            return None  # k varies with T: grad k everywhere
        new = np.flatnonzero((rho != self.material.virgin.density) & self.alive & ~self._decomposed)
        if new.size:
            self._decomposed[new] = True
            self._xv_rows[self.op.neighbourhood(new)] = True
        return np.flatnonzero(self._xv_rows | (mdot != 0.0))

    def _laser(self, T, rho, t):
        """Surface mode: absorbed flux per constraint slot of the column fronts; volume mode:
        the Beer-Lambert source. Returns (extra slot flux or None, the absorbed power of this
        rank's particles (terms of a sum), q_vol or None)."""
        none = np.zeros(0)
        if self.laser is None:
            return None, none, None
        pts = self.box.points
        f = self.columns.front
        I0_front = self.laser.intensity_at(f, pts, t)
        if not I0_front.any():
            self._q_laser.fill(0.0)
            return None, none, None
        a_front = laser.mixed(self.material, rho[f], T[f], "absorptance")
        if self.laser.mode == "surface":
            pos = self._cons_pos[f]
            slot, cos = self.boundary.beam_slot(f)
            ok = (pos >= 0) & (cos > 0)
            extra = np.zeros((self.cons_ids.size, self.dim))
            q = a_front * I0_front * cos
            extra[pos[ok], slot[ok]] = q[ok]
            power = q[ok] * self.boundary.area[f[ok], slot[ok]]
            self._q_laser.fill(0.0)  # in place: no allocation per stage
            self._q_laser[f[ok]] = power / self.vol[f[ok]]  # one front per column: ids unique
            return extra, power[self.owned[f[ok]]], None
        absorbed = np.zeros(pts.shape[0])
        absorbed[f] = a_front * I0_front
        front_of = self.columns.front_of_particle()
        alive = self.alive
        absorbed[alive] = absorbed[front_of[alive]]
        mu = laser.mixed(self.material, rho, T, "extinction")
        q_vol = np.where(alive, laser.beer_lambert(self.columns, mu, absorbed), 0.0)
        self._q_laser = q_vol
        a = self.mine
        return None, self.vol[a] * q_vol[a], q_vol

    def step(self, dt: float):
        """Advance by dt. On a blow-up the state is put back to the start of the step (the
        last good state) before :class:`BlowUp` is raised."""
        m = self.material
        rho0 = self.rho
        t = self.t
        # T, chi and e_abl are rebound below (never updated in place before the check), so
        # references to the old arrays are the last good state, without copies
        good = (self.T, self.chi, self.e_abl, self.t, self.step_index,
                (self.E_in, self.E_lost, self.E_gas, self.E_laser))
        t0 = _clock()
        if self.case.time.scheme == "euler":
            chi1 = m.advance(self.chi, self.T, dt)
            rho1 = m.density(chi1)
            k1, P = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            self.T = self.T + dt * k1
            self.e_abl = self.e_abl + dt * self._e_rate
            self._rebind_chi(chi1, rho1)  # rho1 = density(chi1), already computed
            self.boundary.dirichlet_values(t + dt, self.T)
        else:  # Heun (RK2)
            chi1 = m.advance(self.chi, self.T, dt)
            rho1 = m.density(chi1)
            k1, P1 = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            e1 = self._e_rate
            T1 = self.T + dt * k1
            self.boundary.dirichlet_values(t + dt, T1)
            self._exchange([T1])
            chi2 = m.advance(self.chi, T1, dt)
            k2, P2 = self.rates(T1, rho1, (m.density(chi2) - rho0) / dt, t + dt)
            self.T = self.T + 0.5 * dt * (k1 + k2)
            self.e_abl = self.e_abl + 0.5 * dt * (e1 + self._e_rate)
            self.chi = 0.5 * (chi1 + chi2)
            P = 0.5 * (P1 + P2)
            self.boundary.dirichlet_values(t + dt, self.T)
        # ghosts take their owners' values (the ablation fronts' energy, if any, too)
        self._exchange([self.T, self.e_abl] if self.case.ablation is not None else [self.T])
        self.t = t + dt
        self.step_index += 1
        self.E_in += dt * P[0]
        self.E_lost += dt * P[1]
        self.E_gas += dt * P[2]
        self.E_laser += dt * P[3]
        try:
            self._check_finite()
        except BlowUp:
            self.T, self.chi, self.e_abl, self.t, self.step_index, E = good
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
        """Remove the surface particles that meet the ablation criterion (repeatedly, since a
        removal exposes new ones); returns how many were removed.

        A surface particle that reaches T_abl (with tau <= tau_max if set) becomes an
        ablation front: its temperature is held at T_abl, it acts on its neighbours like a
        prescribed-temperature particle, and the energy it receives -- the surface flux minus
        the heat conducted into the body, (K grad T).n from the gradient-only operator (a
        Stefan condition) -- accumulates in e_abl (J/m^3). It leaves once e_abl has paid for
        everything that leaves with it: the latent heat L of its own cell, and the heating to
        T_abl plus L of the outer half cells of the lattice neighbours it exposes (a
        node-centred surface particle owns half a cell, so each removal moves the surface by
        a whole spacing). Removing at the bare T >= T_abl would take those half cells away
        unpaid: the recession would be too fast by O(dx)."""
        spec = self.case.ablation
        m = self.material
        vol = self.vol
        L = spec.latent_heat
        shape = self.box.shape
        total = 0
        detached = np.zeros(0, dtype=np.int64)
        for _ in range(1000):
            rho = self.rho
            sid = np.flatnonzero(self.alive & self.surface & ~self.front_clamped)  # candidates
            new = sid[ablation.candidates(self.T[sid], m.tau(rho[sid]), spec)]
            # the enthalpy above T_abl opens the front's energy account
            cp = m.cp(self.T[new], rho[new])
            self.e_abl[new] += rho[new] * cp * (self.T[new] - spec.temperature)
            self.T[new] = spec.temperature
            self.front_clamped[new] = True
            # a front that lost its energy (the laser went off) is solid again
            fronts = np.flatnonzero(self.front_clamped & self.alive)
            back = fronts[self.e_abl[fronts] < 0]
            if back.size:
                cpb = m.cp(self.T[back], rho[back])
                self.T[back] += self.e_abl[back] / (rho[back] * cpb)
                self.e_abl[back] = 0.0
                self.front_clamped[back] = False
            fid = fronts[self.front_clamped[fronts]]
            need = vol[fid] * rho[fid] * L
            if fid.size:  # the outer half cells of the neighbours each front exposes, all at once
                nbs = list(ablation.lattice_neighbours(shape, fid))
                p = np.concatenate([x[2] for x in nbs])
                of = np.tile(np.arange(fid.size), len(nbs))  # direction-major: the same order of sums
                ok = np.concatenate([x[3] for x in nbs])
                ok &= self.alive[p] & ~self.boundary.dirichlet[p] & ~self.front_clamped[p]
                q = p[ok]
                if q.size:
                    h_abl = m.enthalpy(np.full(q.size, spec.temperature), rho[q])
                    np.add.at(need, of[ok], 0.5 * vol[q] * rho[q] * (h_abl - m.enthalpy(self.T[q], rho[q]) + L))
            ready = fid[self.e_abl[fid] * vol[fid] >= need]
            ready = ready[self.owned[ready]]  # each rank decides for its own particles
            gids = self.comm.union(self.gid[np.union1d(ready, detached).astype(np.int64)])
            if gids.size == 0:
                break
            total += gids.size
            ids = self.part.local_of(gids, self.lattice.shape)
            self._book_removed(ids, vol[ids])
            self.front_clamped[ids] = False
            detached = self._remove(gids)
        return total

    def _book_removed(self, ids, volume):
        """Energy and mass leaving with the (window) particles ``ids`` and the ``volume`` of
        each that leaves (collective: the own ones of every rank)."""
        m = self.material
        own = self.owned[ids]
        ids, volume = ids[own], volume[own]
        rho = self.rho[ids]
        e = rho * m.enthalpy(self.T[ids], rho) + self.e_abl[ids]  # J/m^3
        E, M, Mp = self.comm.sum(volume * e, volume * rho, volume * (m.virgin.density - rho))
        self.E_removed += E
        self.M_removed += M
        self.M_removed_pyro += Mp

    def _remove(self, gids: np.ndarray) -> np.ndarray:
        """Take particles out (global ids, the same on every rank); expose their lattice
        neighbours (constraints, normals, the part of their cell left); returns this rank's
        particles left without a solvable Taylor system (detached debris, removed next)."""
        b = self.box
        self.removal_log.append(np.asarray(gids, dtype=np.int64).copy())
        ids = self.part.local_of(gids, self.lattice.shape)
        self.alive[ids] = False
        self.e_abl[ids] = 0.0
        exposed = ablation.exposed_by(b.shape, self.alive, ids)
        exposed = exposed[~self.boundary.dirichlet[exposed]]
        new_vol = ablation.surface_volumes(b.shape, self.alive, b.volumes, exposed)
        shrink = self.vol[exposed] - new_vol
        lost = shrink > 0  # the part of the cell now outside the body leaves with the removal
        self._book_removed(exposed[lost], shrink[lost])  # (collective: on every rank)
        if exposed.size:
            self.vol[exposed] = new_vol
            normals = ablation.indicator_normals(b.points, self.vol, self.alive, exposed, self.h,
                                                 self.case.geometry.kernel)
            self.boundary.expose(exposed, normals, b.spacing, self.vol)
            self.surface[exposed] = True
        self.columns.set_alive(self.alive)
        if self.rebuild == "local":
            self.op.remove(ids, check=False)
            self.grad_op.remove(ids, check=False)
            if exposed.size:
                c = self.boundary.constraints()
                sel = np.isin(c.ids, exposed)
                self.op.set_constraints(operators.Constraints(c.ids[sel], c.counts[sel], c.directions[sel]),
                                        check=False)
                self.op.set_volumes(exposed, self.vol[exposed], check=False)
                self.grad_op.set_volumes(exposed, self.vol[exposed], check=False)
            self._refresh_constraints()
        else:
            self._build_operators(check=False)
        status = self.op._core.status()
        live = np.flatnonzero(self.mine)
        bad = live[(status[live] != 0) | ~(self.op.condition_numbers[live] <= self.op.cond_limit)]
        return bad.astype(np.int64)

    # -- restart state and output fields --------------------------------------------------------
    _STATE_ARRAYS = ("T", "chi", "e_abl", "front_clamped", "alive", "vol", "surface", "D",
                     "_mdot", "_q_laser")
    _STATE_SCALARS = ("t", "step_index", "E_in", "E_lost", "E_gas", "E_laser", "E_removed",
                      "M_removed", "M_removed_pyro", "E0")

    def state(self) -> dict[str, np.ndarray] | None:
        """Everything that evolves, as arrays over the whole box (a checkpoint; under MPI
        gathered on rank 0, None on the others). The operators, boundary slots and columns
        are not stored: they are functions of the removal history, which is
        (``removal_log``) and is replayed by :meth:`restore`."""
        own = self.owned
        mine = {}
        for k in self._STATE_ARRAYS:
            v = getattr(self, k)
            if v is not None:  # particle axis last for the gather (D is (n, ncomp))
                mine[k] = np.asarray(v).T[..., own] if k == "D" else np.asarray(v)[..., own]
        full = self.comm.gather_arrays(self.gid[own], mine, self.n_global)
        if full is None:
            return None
        out = {k: (v.T.copy() if k == "D" else v) for k, v in full.items()}
        out.update({k: np.asarray(getattr(self, k)) for k in self._STATE_SCALARS})
        log = self.removal_log
        out["removal_ids"] = np.concatenate(log) if log else np.zeros(0, dtype=np.int64)
        out["removal_sizes"] = np.array([b.size for b in log], dtype=np.int64)
        return out

    def restore(self, st: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`state` of a run of the same case: replay the removals (which
        rebuild operators, boundary slots and columns exactly as they were built), then
        overwrite the evolving fields and the ledger."""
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
                v = np.asarray(st[k])
                setattr(self, k, np.array(v[g] if k == "D" else v[..., g]))
        for k in self._STATE_SCALARS:
            v = st[k]
            setattr(self, k, int(v) if k == "step_index" else float(v))

    def output_fields(self):
        """(global ids, positions, {field: values}) of the live particles, in id order, for
        ``fields.vtkhdf``. Collective under MPI: gathered on rank 0 (None elsewhere)."""
        a = np.flatnonzero(self.mine)
        rho = self.rho
        mine = (self.gid[a], self.box.points[a], {
            "T": self.T[a], "rho": rho[a], "tau": self.material.tau(rho)[a],
            "mdot_g": self._mdot[a], "q_laser": self._q_laser[a],
            "boundary": (self.box.face_mask[a].astype(np.int64)
                         | np.where(self.surface & ~self.box.on_face("z-"), 64, 0)[a]),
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
        if first is not None:
            i, pos, Ti = first
            lim = self.stability.dt_max if self.stability else float("nan")
            lo, hi = self.material.table_range()
            if self.case.time.dt > lim:
                cause = (f"time.dt = {self.case.time.dt:g} s is above the stable limit {lim:.4g} s "
                         f"(the run was forced)")
            else:
                cause = (f"time.dt = {self.case.time.dt:g} s against a stable limit of {lim:.4g} s "
                         f"at the assumed T_max; the temperature may have left the property tables "
                         f"[{lo:g}, {hi:g}] K, where a lower stable dt applies (time.stability_T_max)")
            raise BlowUp(
                f"numerical blow-up at step {self.step_index} (t = {self.t:.6g} s): particle {i} at "
                f"{np.array2string(pos, precision=6)} m would have T = {Ti:.6g} K "
                f"(physical range 0 < T <= 1e5 K). Likely cause: {cause}. The outputs hold the "
                f"last good state, that of the step before.")

    def ablation_depths(self) -> tuple[float, float]:
        """(deepest recession of a column front below the original front, that of the centre
        column); an emptied column counts its full depth. Collective."""
        return self._column_diagnostics()[:2]

    def _column_diagnostics(self) -> tuple[float, float, float, float, float]:
        """(deepest recession, centre-column recession, char front, virgin front, centre gas
        flux): maxima over the ranks, the centre column's values from its owner."""
        cols = self.columns
        full = float(self.box.lengths[-1])
        f = cols.front[self.owned[cols.front]]
        zf = self.box.points[f, -1] - self.z_front0
        empty = self._n_owned_columns - f.size
        deepest = full if empty else float(zf.max(initial=0.0))
        if self.comm.size > 1:
            deepest = float(self.comm.max([deepest])[0])
        centre_vals = None
        if self.comm.rank == self.centre_owner:
            c = self.centre_column
            here = cols.column_of[cols.front] == c
            centre = float(self.box.points[cols.front[here][0], -1] - self.z_front0) if here.any() else full
            tau = self.material.tau(self.rho)
            mdot = float(self._mdot[cols.front[here][0]]) if here.any() else 0.0
            centre_vals = (centre, cols.crossing_depth(tau, c, 0.02, self.z_front0, full),
                           cols.crossing_depth(tau, c, 0.98, self.z_front0, full), mdot)
        centre_vals = self.comm.bcast(centre_vals, root=self.centre_owner)
        return (deepest, *centre_vals)

    def history(self) -> dict:
        """The current history row as {column: value}."""
        return dict(zip(HISTORY_COLUMNS, self.history_row()))

    def history_row(self) -> list:
        """The history row (collective under MPI; the same on every rank)."""
        E, M = self._energy_and_mass()
        stored = E - self.E0
        if self.boundary.has_dirichlet:
            err = ""  # the heat through a prescribed-temperature face is not prescribed
        else:
            net = self.E_in - self.E_lost - self.E_gas
            scale = max(abs(self.E_in), abs(stored) + abs(self.E_removed),
                        abs(self.E_lost) + abs(self.E_gas), 1e-300)
            err = (stored + self.E_removed - net) / scale
        deepest, centre, char, virgin, mdot = self._column_diagnostics()
        row = [self.t, self.T_range()[1], M + self.M_removed_pyro, char, virgin,
               mdot, deepest, centre, self.M_removed, self.E_laser, self.E_in, self.E_lost,
               self.E_gas, self.E_removed, stored, err]
        self.last_history = dict(zip(HISTORY_COLUMNS, row))
        return row

    # -- stability of the explicit scheme (§7-§8) ----------------------------------------------
    def conduction_matrix(self, K: np.ndarray, rho_cp: float, h_lin: np.ndarray | None = None) -> sp.csr_matrix:
        """The assembled, linearised semi-discrete operator dT/dt = A T for uniform
        conductivity K (d x d) and heat capacity rho_cp, boundary conditions included
        (flux faces homogeneous, convection/radiation linearised with ``h_lin`` per slot,
        Dirichlet particles removed)."""
        d = self.dim
        indptr, idx, w = self.op.weights()
        n = self.box.size
        pairs = operators.hessian_pairs(d)
        coefK = np.array([(1.0 if a == b else 2.0) * K[a, b] for a, b in pairs])
        row_coef = np.zeros((n, w.shape[1]))
        row_coef[:, d:] = coefK
        diag = np.zeros(n)
        cons = self.boundary.constraints(self.alive)
        if cons.ids.size:
            if h_lin is None:
                h_lin = self.boundary.slot_params(np.arange(n))[2]
            for c in range(1, d + 1):
                sel = (cons.counts == c) & self.owned[cons.ids]
                if not sel.any():
                    continue
                i = cons.ids[sel]
                nK = np.einsum("mka,ab->mkb", cons.directions[sel, :c], K)
                hl = h_lin[i, :c]
                Cg = self.CW[i, :c, :d]
                M = np.einsum("mkb,mlb->mkl", nK, Cg)
                e = self.CW[i, :c, d:] @ coefK  # conduction per unit gamma_l
                Minv_T_e = np.linalg.solve(np.transpose(M, (0, 2, 1)), e[..., None])[..., 0]
                u = np.einsum("mkb,mk->mb", nK, Minv_T_e)  # gamma = -M^-1 (nK G0 + h T_i)
                row_coef[i, :d] = -u
                diag[i] = -np.einsum("mk,mk->m", Minv_T_e, hl)
        rows = np.repeat(np.arange(n), np.diff(indptr))
        vals = np.einsum("kq,kq->k", w, row_coef[rows])
        A = sp.csr_matrix((vals, idx, indptr), shape=(n, n)) + sp.diags(diag)
        keep = np.flatnonzero(~self.boundary.dirichlet & self.mine)  # own rows and columns
        return (A[keep][:, keep] / rho_cp).tocsr()

    def check_time_step(self, force: bool) -> StabilityReport:
        case = self.case
        T_lo = case.initial_temperature
        T_hi = case.time.stability_T_max
        if T_hi is None:
            T_hi = max(self.boundary.dirichlet_max(), T_lo)
            if not self.boundary.has_dirichlet or T_hi <= T_lo:
                tabs = [p.range[1] for ph in (self.material.virgin, self.material.char)
                        for p in (ph.cp, *ph.k) if not p.is_constant]
                T_hi = max(tabs) if tabs else T_lo
        T_lo = min(T_lo, T_hi)
        kappa, T_at, phase = self.material.max_diffusivity(T_lo, max(T_hi, T_lo + 1e-9))
        kp = np.array([k(np.array([T_at]))[0] for k in phase.k])
        K = self.material.conductivity_tensor(kp[None], self.dim)[0]
        rho_cp = phase.density * float(phase.cp(np.array([T_at]))[0])
        # radiation linearised at the hottest temperature assumed
        _, _, hc, _, rad = self.boundary.slot_params(np.arange(self.box.size))
        h_lin = hc + np.where(rad, 4 * SIGMA_SB * max(T_hi, T_lo) ** 3, 0.0)
        A = self.conduction_matrix(K, rho_cp, h_lin)
        # MPI: each rank the principal submatrix of its own particles (the couplings to the
        # ghosts dropped, as if they were held at zero), the extreme eigenvalues over the ranks
        pure_neumann = (not self.boundary.has_dirichlet and not np.any(h_lin > 0)
                        and self.comm.size == 1)
        self.stability_matrix = A  # kept for inspection (tests compare with dense eigenvalues)
        spec = extreme_eigenvalues(A, deflate=np.ones(A.shape[0]) if pure_neumann else None,
                                   tol=1e-8, maxiter=20000)
        if self.comm.size > 1:
            specs = self.comm.allgather(spec)
            dom = [x.dominant for x in specs if x.dominant is not None]
            spec = Spectrum(min(x.lambda_min for x in specs), max(x.lambda_max for x in specs),
                            max(x.iterations for x in specs), all(x.converged for x in specs),
                            np.concatenate(dom) if dom else None)
        if not spec.converged and self.comm.rank == 0:
            print("warning: the eigenvalue iteration of the time-step check did not converge; "
                  "the stable dt reported is an estimate", file=sys.stderr)
        report = StabilityReport(spec.stable_dt(case.time.scheme), spec, kappa, T_at,
                                 "virgin" if phase is self.material.virgin else "char")
        problems = []
        if spec.lambda_max > 1e-8 * abs(spec.lambda_min):
            problems.append(
                f"geometry: the assembled conduction operator has a growing mode (eigenvalue "
                f"{spec.lambda_max:.3g} 1/s > 0) whatever the time step; change geometry.kernel "
                f"or geometry.h_over_dx (cubic_spline 1.1-1.25, wendland_c2 1.2-1.5)")
        if case.time.dt > report.dt_max:
            problems.append(f"time.dt: {case.time.dt:g} s is unstable: {report.describe()}; "
                            f"use time.dt <= {report.dt_max:.4g}")
        if problems and not force:
            raise CaseError(problems, case.name)
        if problems and self.comm.rank == 0:
            for p in problems:
                print(f"warning (--force): {p}", file=sys.stderr)
        return report
