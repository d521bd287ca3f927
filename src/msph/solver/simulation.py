"""The thermal-pyrolysis solver: PHYSICS.md §2-§8 on a particle lattice, in conservative form.

The state of every particle is its energy density E = rho h (J/m^3), its temperature T
(recovered from E), the advancements chi of the reactions and, at ablation fronts, the
energy account e_abl. Per step (forward Euler; Heun averages two such stages):

  1. kinetics: chi^{n+1} exact over dt at T^n (§3.1), drho/dt = (rho^{n+1} - rho^n)/dt
  2. properties at (T^n, rho^n) (§3.2): principal conductivities, h_g, emissivity
  3. rates of E (:meth:`Simulation.rates`), each a flux between two places of the body or
     across its surface (§7.1): conduction exchanges (msph.numerics.conduction), the heat of the flux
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

import operator
from dataclasses import dataclass
from time import perf_counter as _clock

import numpy as np

from ..numerics import conduction, geometry
from .. import parallel
from ..case import Case, CaseError
from ..physics import laser
from ..physics.boundary import Boundary
from ..physics.columns import Columns
from ..physics.layers import Body
from ..physics.material import BODY_AXES
from . import stage as _stage
from .ablation import Ablation
from .diagnostics import BlowUp, Diagnostics
from .timestep import TimeStepCheck


def case_lattice(case: Case) -> tuple[geometry.Lattice, geometry.DepthMap | None]:
    """The lattice the computation runs on, and for graded layers the map of its planes to the
    physical depths (None: a uniform lattice)."""
    g = case.geometry
    planes = case.z_planes()
    if planes is None:
        return geometry.lattice(g.lengths, counts=g.counts, spacing=g.spacing), None
    # a mapped lattice: its own count of planes at the geometry's z spacing
    dxi = g.z_spacing()
    lat = geometry.lattice([*g.lengths[:-1], (len(planes) - 1) * dxi], counts=[*g.particle_counts()[:-1], len(planes)])
    return lat, geometry.DepthMap(planes, float(lat.spacing[-1]))


def case_stencil(case: Case, lat) -> conduction.Stencil:
    """The interior conduction stencil of the case's kernel and h/dx on lattice ``lat``."""
    g = case.geometry
    try:
        return conduction.interior_stencil(g.kernel, g.h_over_dx, lat.spacing)
    except ValueError as exc:
        raise CaseError([f"geometry.h_over_dx: {g.h_over_dx:g} with geometry.kernel = {g.kernel!r}: {exc}; "
                         f"use cubic_spline with h/dx 1.1-1.25 (default 1.2) or wendland_c2 with "
                         f"1.2-1.5"], case.name) from None


def ghost_radius(lat, stencil) -> float:
    """The radius of a rank's ghost columns: the stencil's reach twice (a partner's terms and its
    support minima are then computed on the rank too)."""
    return float(np.max((2 * stencil.reach) * lat.spacing))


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


class Simulation(TimeStepCheck, Diagnostics, Ablation):
    """A case set up on particles: state, the conduction operator, faces, columns, probes.

    This module holds the set-up, the state and the step (rates of E, kinetics, the update);
    the time-step check (:mod:`.timestep`), what the run reports (:mod:`.diagnostics`) and
    the ablation of fronts (:mod:`.ablation`) are in their own modules, as mixins."""

    def __init__(self, case: Case, force: bool = False, rebuild: str = "local",
                 comm: parallel.Comm | None = None, stage: str = "auto"):
        """``rebuild``: after ablation, re-assemble the conduction rows near the columns
        whose front moved (``local``, the default) or the whole operator (``full``);
        ``every-step`` is the paper's algorithm, the reference of the benchmark: the stencil
        (an MSPH system) and every row rebuilt at every stage of every step.

        ``comm``: the communication of an MPI run (:class:`msph.parallel.MPIComm`); this rank
        then holds its window of the box (:attr:`part`; ``box`` is the window, ``gid`` the
        global ids of its particles, ``owned`` those it computes). Serial: the whole box,
        through the same code (results are bitwise identical for any number of ranks).

        ``stage``: ``auto`` runs the steps in the C++ core, a run of steps per call
        (:mod:`msph.solver.stage`), where it covers the case, else the Python stage of this
        module; ``python``: always the Python stage. The two give the same bits."""
        if stage not in ("auto", "python"):
            raise ValueError(f"stage must be 'auto' or 'python', got {stage!r}")
        if rebuild not in ("local", "full", "every-step"):
            raise ValueError(f"rebuild must be 'local', 'full' or 'every-step', got {rebuild!r}")
        self.timers: dict[str, float] = {}  # wall seconds per phase of the step
        self.case = case
        self.rebuild = rebuild
        self.comm = comm if comm is not None else parallel.Comm()
        g = case.geometry
        self.dim = d = g.dim
        #: graded layers: the physical depth of the lattice's planes (None: uniform)
        lat, self.depth = case_lattice(case)
        self.lattice = lat
        self.n_global = lat.size
        self.h = g.h_over_dx * float(np.max(lat.spacing))
        self.stencil = case_stencil(case, lat)
        try:
            self.decomposition = parallel.Decomposition(lat.shape, lat.spacing, ghost_radius(lat, self.stencil),
                                                        self.comm.size)
        except parallel.DecompositionError as exc:
            raise CaseError([f"geometry.counts: {exc}"], case.name) from None
        self.part = self.decomposition.part(self.comm.rank)
        self.box = b = geometry.box_part(lat, self.part.ranges)
        self.gid = self.part.ids
        self.owned = self.part.owned
        n = b.size
        self._zidx = np.arange(n) % b.shape[-1]
        #: the materials (one per layer) and where they are
        self.body = Body.from_case(case, self._zidx, float(lat.spacing[-1]), self.depth)
        self.material = self.body.first  # the front layer's (the only one without layers)
        self.Rd = self.material.body_rotation(d)
        self._grading_setup()
        self.fractions = [conduction.face_fractions(self.stencil, a) for a in range(d)]
        beam = case.laser is not None and case.laser.absorption == "surface"
        self.boundary = Boundary(b, case.face_conditions(), case.initial_temperature, self.fractions, beam)
        self.columns = Columns(self.points, b.spacing[:-1])
        self.axes = BODY_AXES[d]
        # lateral area of each particle's column (its cell's cross section)
        on_z = (b.face_mask & (b.face_bit("z-") | b.face_bit("z+"))) != 0
        self.lateral_area = b.volumes / np.where(on_z, 0.5, 1.0) / b.spacing[-1]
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
        plies = case.layer_stack()
        self.initial_temperatures = [case.initial_temperature if p.initial_temperature is None
                                     else p.initial_temperature for p in plies]
        self._build_geometry(full=True)
        # state
        self.chi = np.zeros((self.body.n_reactions, n))
        T0 = (np.full(n, case.initial_temperature) if self.body.single
              else self.body.initial_temperatures(self.initial_temperatures))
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
        # a start outside the property tables of a material that says beyond_tables = 'stop'
        # would stop the run at its first step, after its directory is written: bad input
        lo, hi = self.body.table_range()
        stop = [p for p in plies if p.material.beyond_tables == "stop"]
        off = [(p, T) for p, T in zip(plies, self.initial_temperatures) if not lo <= T <= hi]
        if stop and off and not force:
            p, T = off[0]
            key = "initial_temperature" if p.initial_temperature is None else f"{p.key}.initial_temperature"
            raise CaseError([f"{key}: {T:g} K lies outside the property tables ({lo:g} to {hi:g} K) and "
                             f"beyond_tables = 'stop': the run would stop at its first step; extend the "
                             f"tables, start within them, or set beyond_tables = 'clamp'"], case.name)
        self.stability = self.check_time_step(force)
        self.E0 = self.stored_energy()
        a = self.mine
        self._E0_abs = self.comm.sum(self.vol[a] * np.abs(self.E[a]))[0]
        self._probe_setup()
        self.last_history = None
        #: why the steps take the Python stage (None: the core's, :mod:`msph.solver.stage`)
        self.stage_reason = "stage = 'python'" if stage == "python" else _stage.unsupported(self)
        self._fused = _stage.FusedStage(self) if self.stage_reason is None else None

    # -- geometry -------------------------------------------------------------------------------

    def _grading_setup(self) -> None:
        """Physical positions and cell volumes, and for graded layers (:attr:`depth`) the
        factors that turn each half cell's principal conductivities into those of the mapped
        lattice (:class:`msph.numerics.geometry.DepthMap`): s along the lateral principal
        axes, 1/s along the one on z."""
        b = self.box
        V = b.volumes
        #: (full cell, back half) volumes of every particle, physical (a front keeps the back half)
        self._cell_volumes = (V, 0.5 * V)
        self.points = b.points
        if self.depth is None:
            return
        z = self._zidx
        nz = b.shape[-1]
        s_f, s_b = self.depth.halves(z)
        a_f = np.where(z > 0, 0.5, 0.0)
        a_b = np.where(z < nz - 1, 0.5, 0.0)
        self._cell_volumes = (V * (a_f * s_f + a_b * s_b) / (a_f + a_b), 0.5 * V * s_b)
        pts = b.points.copy()
        pts[:, -1] = b.origin[-1] + self.depth.depth(z)
        self.points = np.ascontiguousarray(pts)
        # a principal axis along z or in the layers' plane: graded spacing comes with layers,
        # whose axes the case allows to turn about z only (Case._layer_problems)
        on_z = np.abs(np.asarray(self.Rd)[-1]) > 1 - 1e-12
        #: per particle, the factors of the front and back halves' principal conductivities
        self._k_factor = tuple(np.where(on_z, 1.0 / s[:, None], s[:, None]) for s in (s_f, s_b))
        self._split = (s_f != s_b).astype(np.uint8)

    def _cap_factors(self):
        """Layered or graded bodies: the factors f (front halves, back halves; N x 3) by which
        the conduction operator's cap divides each half cell's conductivities before comparing
        them (``Conduction.set_stretch``), so that it acts on what is rough in k, not on the
        structure of the body: the mapping of graded layers (s laterally, 1/s along z) and, on
        the lateral principal axes, the layer's own conductivity (at its initial temperature,
        virgin). With the cap reading the structure as roughness, a linear lateral field through
        [0/90] plies carried 15 to 21 % too much heat in 3-D, and one through graded layers
        4.6 to 7.8 % (the capped z components of the diagonal pairs no longer cancel). The
        through-thickness component keeps the cap on the layers' own k_z: at a jump of k_z
        between layers it is what keeps thin plies of high conductivity free of growing modes
        (measured: docs/numerics.md, tests/test_grading.py); the case limits the jump of the
        spacing between neighbouring planes to a factor of 2 for the same reason. None for a
        body of one material on a uniform lattice."""
        body = self.body
        if body.single and self.depth is None:
            return None
        n = self.box.size
        f_lo, f_hi = self._k_factor if self.depth is not None else (np.ones((n, 3)), np.ones((n, 3)))
        if body.single:
            return f_lo, f_hi
        zc = np.abs(np.asarray(self.Rd)[-1])
        lateral = zc < 1e-12  # principal axes in the layers' plane (layered bodies turn about z)
        ref = np.where(lateral, body.reference_conductivities(self.initial_temperatures), 1.0)
        return f_lo * ref[body.layer], f_hi * ref[body.back_layer]

    def _volumes(self, xi: bool = False) -> np.ndarray:
        """Cell volumes of the window's particles: the box's trapezoidal weights with the z
        half taken from the column's front (a front keeps the half of its cell below its
        plane), a removed particle 0. Physical volumes, or ``xi``: those of the mapped
        lattice, the conduction operator's (the same without graded layers)."""
        b = self.box
        full, back = (b.volumes, 0.5 * b.volumes) if xi else self._cell_volumes
        z = self._zidx
        nz = b.shape[-1]
        f = self._front_index()[self._wcol]
        inner = (z > 0) & (z < nz - 1)  # full in z in the box
        V = np.where((z == f) & inner, back, full)
        return np.where(z < f, 0.0, V)

    def _build_geometry(self, full: bool, columns=None):
        """The conduction operator, the flux faces' slots and the columns for the current
        fronts (``columns``: the global columns whose front moved, for a local update)."""
        b = self.box
        f = self._front_index()[self._wcol]
        is_front = self._zidx == f
        if full:
            self.cond = conduction.Conduction(self.lattice.shape, [r[0] for r in self.part.ranges], b.shape,
                                              b.spacing, self.stencil, self.Rd, self.boundary.face_odd,
                                              mixed=self.body.mixed)
            self.cond.set_active(self.owned)
            if not self.body.single or self.depth is not None:
                self.cond.use_halves()  # layers: path means by half cells (cpp/conduction.hpp)
            cap = self._cap_factors()
            if cap is not None:  # layered or graded: what the cap compares (see there)
                self.cond.set_stretch(*cap)
        self.cond.set_geometry(self.fronts, self.boundary.dirichlet,
                               self.vol if self.depth is None else self._volumes(xi=True))
        if full or columns is None:
            self.cond.build()
        else:
            self.cond.update(columns)
        self.boundary.set_geometry(self.alive, is_front, self.vol,
                                   None if self.depth is None else self.lateral_area)
        self.columns.set_alive(self.alive)
        if getattr(self, "_fused", None) is not None:  # the core's stage sees the new fronts
            if full:  # (a new operator: rebuild = "full" after a removal)
                self._fused = _stage.FusedStage(self)
            else:
                self._fused.sync()

    def tick(self, phase: str, t0: float) -> float:
        """Add the time since t0 to ``phase`` in :attr:`timers`; returns now."""
        now = _clock()
        self.timers[phase] = self.timers.get(phase, 0.0) + now - t0
        return now

    def _exchange(self, arrays) -> None:
        """Halo exchange (MPI): the ghosts of ``arrays`` take their owners' values."""
        if self.comm.size > 1:
            t0 = _clock()
            self.comm.exchange(self.part, arrays)
            self.tick("halo exchange", t0)

    # -- properties -----------------------------------------------------------------------------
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
        self.E = self.body.energy_density(self._T, self._chi, self.rho)

    @property
    def rho(self) -> np.ndarray:
        """Bulk density of the solid from chi (computed once per state; read-only)."""
        if self._rho is None:
            self._rho = self.body.density(self._chi)
            self._rho.flags.writeable = False
        return self._rho

    @property
    def mine(self) -> np.ndarray:
        """The live particles this rank computes (serial: all live ones)."""
        return self.alive & self.owned

    # -- the energy equation -------------------------------------------------------------------
    def rates(self, T, rho, rho_dot, t, chi=None) -> Rates:
        """dE/dt of every particle (W/m^3; 0 where E is not advanced: prescribed-temperature
        and removed particles) and the powers through the surface, from T, rho (from ``chi``,
        default the state's) and drho/dt."""
        body = self.body
        chi = self.chi if chi is None else chi
        tick = self.tick
        if self.rebuild == "every-step":  # the paper's algorithm: the systems rebuilt every stage
            t0 = _clock()
            conduction._stencil_cached.cache_clear()
            self.stencil = conduction.interior_stencil(self.case.geometry.kernel, self.case.geometry.h_over_dx,
                                                       self.lattice.spacing)
            self._build_geometry(full=True)
            tick("operator rebuild (reference)", t0)
        t0 = _clock()
        kp, h_g, halves, mixed = body.stage_properties(T, chi, rho)
        if self.depth is not None:  # graded: the mapped lattice's conductivities
            kp, halves, mixed = self._mapped_conductivities(kp, halves, mixed)
        if halves is not None:
            self.cond.set_halves(*halves)
        if mixed is not None:  # plies turned by other than quarter turns: K'_12
            self.cond.set_mixed(*mixed)
        t0 = tick("properties", t0)
        Q, QD = self.cond.apply(T, kp, self.cond.row_minima(kp), self.boundary.face_temperatures(t))
        t0 = tick("conduction", t0)
        # heat through the flux faces, the laser's share in surface mode
        s = self.boundary.slots
        p = s["particle"]
        extra, q_vol, P_laser = self._laser(T, chi, rho, t)
        t0 = tick("laser columns", t0)
        eps = None
        if self.boundary.has_radiation() and p.size:
            eps = np.zeros_like(T)
            eps[p] = body.emissivity(T[p], chi, rho[p], at=p)
        h_in, h_loss = self.boundary.slot_heat(t, T, eps, extra)
        Qb = self.boundary.deposit(h_in - h_loss, kp, self.Rd, T.size, None if mixed is None else mixed[0])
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
        eta = body.eta_source(T, rho_dot, h_g)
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

    def _mapped_conductivities(self, kp, halves, mixed=None):
        """Graded layers: (back halves' k, halves, mixed) on the mapped lattice
        (:meth:`_grading_setup`; K'_12 lies in the layers' plane: the lateral factor s)."""
        f_lo, f_hi = self._k_factor
        if halves is None:
            k_lo, split, Rc = kp, self._split, np.zeros(kp.shape[0])
        else:
            k_lo, split, Rc = halves
            split = split | self._split
        if mixed is not None:
            mixed = (mixed[0] * f_hi[:, 0], mixed[1] * f_lo[:, 0])
        return kp * f_hi, (k_lo * f_lo, split, Rc), mixed

    def _laser(self, T, chi, rho, t):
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
        a = self.body.optical("absorptance", T[f], chi, rho[f], at=f)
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
        mu = self.body.optical("extinction", T, chi, rho)
        q, _passed = self.columns.beer_lambert(mu, self.vol, self.lateral_area, a * I0)
        self._q_laser = q
        own = self.mine
        return None, q, self.vol[own] * q[own]

    # -- the step -------------------------------------------------------------------------------
    def _kinetics(self, T, dt):
        """(chi, rho) after dt of the reactions at T from the state's chi."""
        t0 = _clock()
        chi = self.body.advance(self.chi, T, dt)
        rho = self.body.density(chi)
        self.tick("kinetics", t0)
        return chi, rho

    def _advance_E(self, E_new, chi_new, rho_new, t_new):
        """Take E_new as the state at t_new: prescribed temperatures, ablation fronts held at
        T_abl (their excess banked), T from E everywhere else."""
        t0 = _clock()
        out = self._energy_update(E_new, chi_new, rho_new, t_new)
        self.tick("energy update (T from E)", t0)
        return out

    def _energy_update(self, E_new, chi_new, rho_new, t_new):
        body = self.body
        b = self.boundary
        T = self.T.copy()
        b.dirichlet_values(t_new, T)
        D = b.dirichlet
        dE_D = 0.0
        if D.any():
            d_ = np.flatnonzero(D)
            ED = body.energy_density(T[d_], chi_new, rho_new[d_], at=d_)
            own = D & self.owned
            dE_D = self.comm.sum(self.vol[own] * (ED[own[D]] - self.E[own]))[0]
            E_new = E_new.copy()
            E_new[D] = ED
        e_abl = self.e_abl
        fc = self.front_clamped & self.alive
        if fc.any():
            Tab = np.full(int(fc.sum()), self.case.ablation.temperature)
            c_ = np.flatnonzero(fc)
            Ec = body.energy_density(Tab, chi_new, rho_new[c_], at=c_)
            e_abl = e_abl.copy()
            e_abl[fc] += E_new[fc] - Ec
            E_new = E_new.copy()
            E_new[fc] = Ec
            T[fc] = self.case.ablation.temperature
        skip = D | fc | ~self.alive | ~self.owned  # ghosts take their owners' T (exchange)
        body.temperature(E_new, chi_new, rho_new, T, skip)
        return E_new, T, e_abl, dE_D

    @property
    def fused(self) -> bool:
        """Whether the steps run in the core's stage (:mod:`msph.solver.stage`)."""
        return self._fused is not None

    def advance(self, steps: int, dt: float, t_last: float | None = None, range_=None):
        """Up to ``steps`` steps of dt (the last one ending at ``t_last`` if given), like as
        many :meth:`step` calls; ``range_``: (lo, hi) to stop after the first step whose
        temperatures leave it. Returns (steps done, T_min, T_max after the last). The core's
        stage (:mod:`msph.solver.stage`) runs them in one call where it covers the case. A
        blow-up raises :class:`BlowUp` with the state of the last good step. ``steps = 0``
        does nothing (and returns the range now); a negative count is refused."""
        steps = operator.index(steps)
        if steps < 0:
            raise ValueError(f"advance: steps must be >= 0, got {steps}")
        if steps == 0:
            return 0, *self.T_range()
        if self._fused is None:
            for k in range(steps):
                self.step(dt, t_last if k == steps - 1 else None)
                if range_ is not None:
                    lo, hi = self.T_range()  # (collective)
                    if hi > range_[1] or lo < range_[0]:
                        return k + 1, lo, hi
            return steps, *self.T_range()
        done = 0
        while done < steps:
            t0 = _clock()
            n = steps - done
            got, status, bad, T_bad, hottest, Tmax, Tmin, _, _ = self._fused.run(
                n, dt, t_last, range_)
            t0 = self.tick("whole steps (C++ stage)", t0)
            done += got
            if status == 1:  # the step after the last good one blew up (on some rank)
                k = self.step_index
                t_fail = t_last if done == steps - 1 and t_last is not None else (
                    (k + 1) * dt if self.t == k * dt else self.t + dt)
                first = None if bad < 0 else (int(self.gid[bad]), self.points[bad].copy(), float(T_bad))
                if self.comm.size > 1:
                    first = self._first_over_ranks(first)
                self._blow_up(first, float(hottest), k + 1, t_fail)
            if status == 3:  # an ablation front may change: the criterion acts (Python)
                self._ablation_step(t0)
                Tmin, Tmax = self.T_range()
            if status == 2 or (range_ is not None and (Tmax > range_[1] or Tmin < range_[0])):
                break
        return done, Tmin, Tmax

    def step(self, dt: float, t_new: float | None = None):
        """Advance by dt; the clock then reads ``t_new`` if given (a run's shorter last step
        ends exactly at time.end), else (k + 1) dt while it reads k dt after k steps (every step
        so far of this dt: no drift from summing dt), else t + dt. On a blow-up the state is
        put back to the start of the step (the last good state) before :class:`BlowUp` is
        raised."""
        if self._fused is not None:
            self.advance(1, dt, t_new)
            return
        m = self.body
        rho0 = self.rho
        t = self.t
        good = (self.T, self.E, self.chi, self.e_abl, self.t, self.step_index,
                (self.E_in, self.E_lost, self.E_gas, self.E_laser), self._mdot, self._q_laser.copy())
        if self.case.time.scheme == "euler":
            chi1, rho1 = self._kinetics(self.T, dt)
            r = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            E1, T1, e1, dE_D = self._advance_E(self.E + dt * r.dEdt, chi1, rho1, t + dt)
            P = (r.heat_in, r.heat_lost, r.gas, r.laser, r.dirichlet)
            self._rebind_chi(chi1, rho1)
        else:  # Heun (RK2)
            chi1, rho1 = self._kinetics(self.T, dt)
            r1 = self.rates(self.T, rho0, (rho1 - rho0) / dt, t)
            _, T_1, _, _ = self._advance_E(self.E + dt * r1.dEdt, chi1, rho1, t + dt)
            self._exchange([T_1])
            chi2, rho2 = self._kinetics(T_1, dt)
            r2 = self.rates(T_1, rho1, (rho2 - rho0) / dt, t + dt, chi=chi1)
            chi = 0.5 * (chi1 + chi2)
            rho = m.density(chi)
            E1, T1, e1, dE_D = self._advance_E(self.E + 0.5 * dt * (r1.dEdt + r2.dEdt), chi, rho, t + dt)
            P = tuple(0.5 * (a + b) for a, b in zip(
                (r1.heat_in, r1.heat_lost, r1.gas, r1.laser, r1.dirichlet),
                (r2.heat_in, r2.heat_lost, r2.gas, r2.laser, r2.dirichlet)))
            self._rebind_chi(chi, rho)
        self.E, self._T, self.e_abl = E1, T1, e1
        # ghosts take their owners' values
        self._exchange([self.T, self.e_abl] if self.case.ablation is not None else [self.T])
        if t_new is None:
            t_new = (self.step_index + 1) * dt if t == self.step_index * dt else t + dt
        self.t = t_new
        self.step_index += 1
        self.E_in += dt * (P[0] + P[4]) + dE_D
        self.E_lost += dt * P[1]
        self.E_gas += dt * P[2]
        self.E_laser += dt * P[3]
        try:
            t0 = _clock()
            self._check_finite()
            self.tick("blow-up check", t0)
        except BlowUp:
            self._T, self.E, chi, self.e_abl, self.t, self.step_index, E, self._mdot, self._q_laser = good
            self._rebind_chi(chi, rho0)
            self.E_in, self.E_lost, self.E_gas, self.E_laser = E
            raise
        if self.case.ablation is not None:
            self._ablation_step(_clock())

    def _ablation_step(self, t0: float) -> None:
        """After a step: the ablation criterion acts (:meth:`ablate`); a body ablated away
        stops the run."""
        self.ablate()
        self.tick("ablation (criterion, removal, local rebuild)", t0)
        if not self.comm.max([self.mine.any()])[0]:
            raise BlowUp(f"at step {self.step_index} (t = {self.t:.6g} s) every particle has "
                         f"ablated: nothing is left of the body to compute")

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
