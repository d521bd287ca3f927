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
from scipy.spatial import cKDTree

from . import geometry, operators
from .case import Case, CaseError
from .physics import ablation, energy, laser
from .physics.boundary import Boundary
from .physics.columns import Columns
from .physics.material import SIGMA_SB, from_spec
from .stability import Spectrum, extreme_eigenvalues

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

    def __init__(self, case: Case, force: bool = False, rebuild: str = "local"):
        """``rebuild``: after ablation, re-assemble only the particles whose neighbour set or
        boundary status changed (``local``, the default) or rebuild both operators from scratch
        on the remaining particles (``full``); ``every-step`` is the paper's algorithm, the
        reference of the benchmark: neighbour search and every MSPH system rebuilt at every
        stage of every step."""
        if rebuild not in ("local", "full", "every-step"):
            raise ValueError(f"rebuild must be 'local', 'full' or 'every-step', got {rebuild!r}")
        self.timers: dict[str, float] = {}  # wall seconds per phase of the step
        self.case = case
        self.rebuild = rebuild
        g = case.geometry
        self.dim = g.dim
        if g.counts is not None:
            self.box = geometry.box(g.lengths, counts=g.counts)
        else:
            self.box = geometry.box(g.lengths, spacing=g.spacing)
        b = self.box
        n = b.size
        self.material = from_spec(case.material)
        self.boundary = Boundary(b, case.face_conditions(), case.initial_temperature)
        self.h = g.h_over_dx * float(np.max(b.spacing))
        self.alive = np.ones(n, dtype=bool)
        self.vol = b.volumes.copy()  # surfaces exposed by ablation keep part of their cell
        self._build_operators()
        self.columns = Columns(b.points, b.spacing[:-1])
        self.axes = {1: [2], 2: [0, 2], 3: [0, 1, 2]}[self.dim]
        # lateral area represented by each particle (for column fluxes): V / (its z weight)
        on_z = (b.face_mask & (b.face_bit("z-") | b.face_bit("z+"))) != 0
        self.lateral_area = b.volumes / np.where(on_z, 0.5, 1.0) / b.spacing[-1]
        # centre column: the one nearest the lateral centre of the front face (or the beam)
        front = self.columns.front
        centre = b.origin[:-1] + 0.5 * b.lengths[:-1]
        if case.laser is not None and case.laser.centre is not None:
            centre = np.asarray(case.laser.centre, dtype=float)
        lat = b.points[front, :-1] - centre
        cp = int(front[np.argmin((lat**2).sum(axis=1))]) if self.dim > 1 else int(front[0])
        self.centre_column = int(self.columns.column_of[cp])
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
        self._q_laser = np.zeros(n)  # absorbed laser power density, W/m^3 (output only)
        self.removal_log: list[np.ndarray] = []  # every _remove batch, in order (restart replay)
        self.stability = self.check_time_step(force)
        self.E0 = self.stored_energy()
        self._probe_setup()

    def _tick(self, phase: str, t0: float) -> float:
        """Add the time since t0 to ``phase`` in :attr:`timers`; returns now."""
        now = _clock()
        self.timers[phase] = self.timers.get(phase, 0.0) + now - t0
        return now

    def _build_operators(self, check: bool = True):
        b = self.box
        g = self.case.geometry
        dead = np.flatnonzero(~self.alive)
        self.op = operators.build(b.points, self.vol, self.h, g.kernel,
                                  constraints=self.boundary.constraints(self.alive),
                                  removed=dead if dead.size else None, check=check,
                                  lattice_spacing=b.spacing)
        self.grad_op = operators.build(b.points, self.vol, self.h, g.kernel, gradient_only=True,
                                       removed=dead if dead.size else None, check=check,
                                       lattice_spacing=b.spacing)
        self._refresh_constraints()

    def _refresh_constraints(self):
        self.CW = self.op.constraint_weights()
        self.cons_ids = self.boundary.constraints(self.alive).ids.astype(np.int64)
        self._cons_pos = -np.ones(self.box.size, dtype=np.int64)
        self._cons_pos[self.cons_ids] = np.arange(self.cons_ids.size)

    # -- properties and diagnostics ------------------------------------------------------------
    @property
    def rho(self):
        return self.material.density(self.chi)

    def stored_energy(self) -> float:
        """Sum of V (rho h + e_abl) over the live particles (J; per m or m^2 in 2-D/1-D)."""
        rho = self.rho
        a = self.alive
        e = rho[a] * self.material.enthalpy(self.T[a], rho[a]) + self.e_abl[a]
        return float(np.sum(self.vol[a] * e))

    def mass_loss(self) -> float:
        """Mass turned into pyrolysis gas, removed particles included."""
        a = self.alive
        return float(np.sum(self.vol[a] * (self.material.virgin.density - self.rho[a]))) + self.M_removed_pyro

    def _probe_setup(self):
        names = list(self.case.probes)
        self.probe_names = names
        if not names:
            self.probe_ids = np.zeros(0, dtype=int)
            self.probe_offsets = np.zeros((0, self.dim))
            return
        pos = np.array([self.case.probes[k] for k in names], dtype=float)
        tree = cKDTree(self.box.points)
        _, ids = tree.query(pos)
        self.probe_ids = np.asarray(ids, dtype=int)
        self.probe_offsets = pos - self.box.points[self.probe_ids]

    def probe_values(self) -> np.ndarray:
        """T at the probes: nearest particle plus its second-order Taylor expansion (exact on
        particles; second-order accurate between them)."""
        ids = self.probe_ids
        if ids.size == 0:
            return np.zeros(0)
        out = self.T[ids].copy()
        dead = ~self.alive[ids]
        if self.D is not None:
            dlt = self.probe_offsets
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
        xv = m.virgin_fraction(rho)
        cp = m.mix(m.virgin.cp(T), m.char.cp(T), xv)
        kp = m.k_principal(T, rho)
        if m.isotropic:
            K = kp[:, 0, None, None] * np.eye(d)[None]
        else:
            K = m.conductivity_tensor(kp, d)
        h_g = m.gas_h(T)
        eps = m.emissivity(T, rho) if self.boundary.has_radiation() else np.zeros_like(T)
        t0 = tick("properties", t0)
        mdot = energy.gas_mass_flux(self.columns, rho_dot)
        t0 = tick("gas-flux columns", t0)
        D = self.op.derivatives(T)
        t0 = tick("conduction operator", t0)
        ids = self.cons_ids
        extra, P_laser, q_vol = self._laser(T, rho, t)
        t0 = tick("laser columns", t0)
        q_net, q_in, q_loss = self.boundary.slot_fluxes(t, T, eps, ids, extra)
        fronts = np.flatnonzero(self.front_clamped & alive)
        fronts = fronts[self._cons_pos[fronts] >= 0]
        D0_fronts = D[fronts].copy()
        if ids.size:
            gamma = self.boundary.solve_gamma(D, self.CW, K, q_net, ids)
            D[ids] += np.einsum("mk,mkq->mq", gamma, self.CW[ids])
        t0 = tick("boundary collocation", t0)
        grad, hess = D[:, :d], D[:, d:]
        # the gradients of k (1 or 3 principal values) and of h_g in one pass
        nk = 1 if m.isotropic else 3
        G = self.grad_op.gradients(np.column_stack([kp[:, :nk], h_g]))
        if m.isotropic:
            div_K = G[0]
        else:
            div_K = energy.divergence_of_K(m.rotation, G[:3], self.axes)
        t0 = tick("conduction operator", t0)
        cond = energy.conduction(K, grad, hess, div_K)
        q = cond.copy()
        if m.reactions:
            dhg_dz = G[nk][:, -1]
            q += energy.decomposition(h_g, m.hbar(T), rho_dot)
            q += energy.transpiration(mdot, dhg_dz)
        if q_vol is not None:
            q += q_vol
        dTdt = q / (rho * cp)
        dTdt[self.boundary.dirichlet | ~alive] = 0.0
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
            gfree = self.grad_op.gradient(T)[f]
            n = self.boundary.dirs[f]  # (m, d, d) outward normals per slot
            active = np.arange(d)[None, :] < self.boundary.counts[f][:, None]
            gamma_free = np.where(active, np.einsum("mka,ma->mk", n, gfree), 0.0)
            Df = D0_fronts + np.einsum("mk,mkq->mq", gamma_free, self.CW[f])
            cond_free = energy.conduction(K[f], Df[:, :d], Df[:, d:], div_K[f])
            Kg = np.einsum("mab,mb->ma", K[f], gfree)
            conducted = np.einsum("mka,ma->mk", n, Kg)  # (K grad T).n per slot
            net = np.where(active, (q_net[pz] - conducted) * self.boundary.area[f], 0.0).sum(axis=1)
            self._e_rate[f] = q[f] - cond[f] + cond_free + net / self.vol[f]
            dTdt[f] = 0.0
        tick("energy equation", t0)
        P_in, P_loss = self.boundary.energy_rates(q_in, q_loss, ids)
        f = self.columns.front
        P_gas = float(np.sum(mdot[f] * h_g[f] * self.lateral_area[f]))
        self.D = D
        self._mdot = mdot
        # the laser's surface share is inside P_in (it enters through the flux condition)
        return dTdt, np.array([P_in + (P_laser if q_vol is not None else 0.0), P_loss, P_gas, P_laser])

    def _laser(self, T, rho, t):
        """Surface mode: absorbed flux per constraint slot of the column fronts; volume mode:
        the Beer-Lambert source. Returns (extra slot flux or None, absorbed power, q_vol or None)."""
        if self.laser is None:
            return None, 0.0, None
        pts = self.box.points
        f = self.columns.front
        I0_front = self.laser.intensity(pts[f], t)
        if not I0_front.any():
            self._q_laser.fill(0.0)
            return None, 0.0, None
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
            np.add.at(self._q_laser, f[ok], power / self.vol[f[ok]])
            return extra, float(np.sum(power)), None
        absorbed = np.zeros(pts.shape[0])
        absorbed[f] = a_front * I0_front
        front_of = self.columns.front_of_particle()
        alive = self.alive
        absorbed[alive] = absorbed[front_of[alive]]
        mu = laser.mixed(self.material, rho, T, "extinction")
        q_vol = np.where(alive, laser.beer_lambert(self.columns, mu, absorbed), 0.0)
        self._q_laser = q_vol
        return None, float(np.sum(self.vol * q_vol)), q_vol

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
            rdot = (m.density(chi1) - rho0) / dt
            k1, P = self.rates(self.T, rho0, rdot, t)
            self.T = self.T + dt * k1
            self.e_abl = self.e_abl + dt * self._e_rate
            self.chi = chi1
        else:  # Heun (RK2)
            chi1 = m.advance(self.chi, self.T, dt)
            rho1 = m.density(chi1)
            k1, P1 = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            e1 = self._e_rate
            T1 = self.T + dt * k1
            self.boundary.dirichlet_values(t + dt, T1)
            chi2 = m.advance(self.chi, T1, dt)
            k2, P2 = self.rates(T1, rho1, (m.density(chi2) - rho0) / dt, t + dt)
            self.T = self.T + 0.5 * dt * (k1 + k2)
            self.e_abl = self.e_abl + 0.5 * dt * (e1 + self._e_rate)
            self.chi = 0.5 * (chi1 + chi2)
            P = 0.5 * (P1 + P2)
        self.t = t + dt
        self.step_index += 1
        self.boundary.dirichlet_values(self.t, self.T)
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
            if not self.alive.any():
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
            eligible = self.alive & self.surface
            cand = ablation.candidates(self.T, m.tau(rho), eligible, spec)
            new = np.flatnonzero(cand & ~self.front_clamped)
            # the enthalpy above T_abl opens the front's energy account
            cp = m.cp(self.T[new], rho[new])
            self.e_abl[new] += rho[new] * cp * (self.T[new] - spec.temperature)
            self.T[new] = spec.temperature
            self.front_clamped[new] = True
            # a front that lost its energy (the laser went off) is solid again
            back = np.flatnonzero(self.front_clamped & self.alive & (self.e_abl < 0))
            if back.size:
                cpb = m.cp(self.T[back], rho[back])
                self.T[back] += self.e_abl[back] / (rho[back] * cpb)
                self.e_abl[back] = 0.0
                self.front_clamped[back] = False
            fid = np.flatnonzero(self.front_clamped & self.alive)
            need = vol[fid] * rho[fid] * L
            for _a, _s, p, valid in ablation.lattice_neighbours(shape, fid):
                ok = valid & self.alive[p] & ~self.boundary.dirichlet[p] & ~self.front_clamped[p]
                q = p[ok]
                if q.size:
                    h_abl = m.enthalpy(np.full(q.size, spec.temperature), rho[q])
                    need[ok] += 0.5 * vol[q] * rho[q] * (h_abl - m.enthalpy(self.T[q], rho[q]) + L)
            ready = fid[self.e_abl[fid] * vol[fid] >= need]
            ids = np.union1d(ready, detached).astype(np.int64)
            if ids.size == 0:
                break
            total += ids.size
            self._book_removed(ids, vol[ids])
            self.front_clamped[ids] = False
            detached = self._remove(ids)
        return total

    def _book_removed(self, ids, volume):
        m = self.material
        rho = self.rho[ids]
        e = rho * m.enthalpy(self.T[ids], rho) + self.e_abl[ids]  # J/m^3
        self.E_removed += float(np.sum(volume * e))
        self.M_removed += float(np.sum(volume * rho))
        self.M_removed_pyro += float(np.sum(volume * (m.virgin.density - rho)))

    def _remove(self, ids: np.ndarray) -> np.ndarray:
        """Take particles out; expose their lattice neighbours (constraints, normals, the part
        of their cell left); returns particles left without a solvable Taylor system
        (detached debris, removed next)."""
        b = self.box
        self.removal_log.append(np.asarray(ids, dtype=np.int64).copy())
        self.alive[ids] = False
        self.e_abl[ids] = 0.0
        exposed = ablation.exposed_by(b.shape, self.alive, ids)
        exposed = exposed[~self.boundary.dirichlet[exposed]]
        if exposed.size:
            new_vol = ablation.surface_volumes(b.shape, self.alive, b.volumes, exposed)
            shrink = self.vol[exposed] - new_vol
            lost = shrink > 0
            if lost.any():  # the part of the cell now outside the body leaves with the removal
                self._book_removed(exposed[lost], shrink[lost])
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
        live = np.flatnonzero(self.alive)
        bad = live[(status[live] != 0) | ~(self.op.condition_numbers[live] <= self.op.cond_limit)]
        return bad.astype(np.int64)

    # -- restart state and output fields --------------------------------------------------------
    _STATE_ARRAYS = ("T", "chi", "e_abl", "front_clamped", "alive", "vol", "surface", "D",
                     "_mdot", "_q_laser")
    _STATE_SCALARS = ("t", "step_index", "E_in", "E_lost", "E_gas", "E_laser", "E_removed",
                      "M_removed", "M_removed_pyro", "E0")

    def state(self) -> dict[str, np.ndarray]:
        """Everything that evolves, as arrays (a checkpoint). The operators, boundary slots
        and columns are not stored: they are functions of the removal history, which is
        (``removal_log``) and is replayed by :meth:`restore`."""
        out = {k: np.asarray(getattr(self, k)) for k in self._STATE_ARRAYS if getattr(self, k) is not None}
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
        for k in self._STATE_ARRAYS:
            if k in st:
                setattr(self, k, np.array(st[k]))
        for k in self._STATE_SCALARS:
            v = st[k]
            setattr(self, k, int(v) if k == "step_index" else float(v))

    def output_fields(self, rank: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(live particle ids, {field: values of the live particles}) for ``fields.vtkhdf``."""
        a = np.flatnonzero(self.alive)
        rho = self.rho
        return a, {
            "T": self.T[a], "rho": rho[a], "tau": self.material.tau(rho)[a],
            "mdot_g": self._mdot[a], "q_laser": self._q_laser[a],
            "boundary": (self.box.face_mask[a].astype(np.int64)
                         | np.where(self.surface & ~self.box.on_face("z-"), 64, 0)[a]),
            "rank": (np.zeros(a.size, dtype=np.int64) if rank is None else rank[a]),
            "id": a,
        }

    def _check_finite(self):
        T = self.T
        bad = self.alive & (~np.isfinite(T) | (T <= 0.0) | (T > 1.0e5))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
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
                f"{np.array2string(self.box.points[i], precision=6)} m would have T = {float(T[i]):.6g} K "
                f"(physical range 0 < T <= 1e5 K). Likely cause: {cause}. The outputs hold the "
                f"last good state, that of the step before.")

    def ablation_depths(self) -> tuple[float, float]:
        """(deepest recession of a column front below the original front, that of the centre
        column); an emptied column counts its full depth."""
        cols = self.columns
        full = float(self.box.lengths[-1])
        zf = self.box.points[cols.front, -1] - self.z_front0
        deepest = full if cols.empty_columns else float(zf.max(initial=0.0))
        here = cols.column_of[cols.front] == self.centre_column
        centre = float(zf[here][0]) if here.any() else full
        return deepest, centre

    def history(self) -> dict:
        """The current history row as {column: value}."""
        return dict(zip(HISTORY_COLUMNS, self.history_row()))

    def history_row(self) -> list:
        a = self.alive
        tau = self.material.tau(self.rho)
        stored = self.stored_energy() - self.E0
        if self.boundary.has_dirichlet:
            err = ""  # the heat through a prescribed-temperature face is not prescribed
        else:
            net = self.E_in - self.E_lost - self.E_gas
            scale = max(abs(self.E_in), abs(stored) + abs(self.E_removed),
                        abs(self.E_lost) + abs(self.E_gas), 1e-300)
            err = (stored + self.E_removed - net) / scale
        deepest, centre = self.ablation_depths()
        cols = self.columns
        here = cols.front[cols.column_of[cols.front] == self.centre_column]
        mdot = float(self._mdot[here[0]]) if here.size else 0.0
        full = float(self.box.lengths[-1])
        return [self.t, float(self.T[a].max()), self.mass_loss(),
                cols.crossing_depth(tau, self.centre_column, 0.02, self.z_front0, full),
                cols.crossing_depth(tau, self.centre_column, 0.98, self.z_front0, full),
                mdot, deepest, centre, self.M_removed, self.E_laser, self.E_in, self.E_lost,
                self.E_gas, self.E_removed, stored, err]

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
                sel = cons.counts == c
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
        keep = np.flatnonzero(~self.boundary.dirichlet & self.alive)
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
        pure_neumann = not self.boundary.has_dirichlet and not np.any(h_lin > 0)
        self.stability_matrix = A  # kept for inspection (tests compare with dense eigenvalues)
        spec = extreme_eigenvalues(A, deflate=np.ones(A.shape[0]) if pure_neumann else None,
                                   tol=1e-8, maxiter=20000)
        if not spec.converged:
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
        if problems:
            for p in problems:
                print(f"warning (--force): {p}", file=sys.stderr)
        return report
