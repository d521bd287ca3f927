"""What a Simulation reports: probes, the history row and its energy ledger, column
diagnostics (fronts, recession), output fields, and the blow-up check."""

from __future__ import annotations


import numpy as np

from ..physics import ablation


HISTORY_COLUMNS = [
    "time", "T_max", "mass_loss_kg", "char_front_m", "virgin_front_m", "gas_flux_front",
    "ablation_depth_m", "ablation_depth_centre_m", "removed_mass_kg", "absorbed_laser_J",
    "energy_in_J", "energy_lost_J", "energy_gas_J", "energy_removed_J", "energy_stored_J",
    "energy_error",
]


class BlowUp(RuntimeError):
    """The solution left the physical range (NaN/Inf, T <= 0 or absurdly high)."""


class Diagnostics:
    """Mixin of :class:`msph.solver.Simulation` (its attributes are the Simulation's)."""

    def stored_energy(self) -> float:
        """Sum of V (E + e_abl) over the live particles (J; per m or m^2 in 2-D/1-D)."""
        return self._energy_and_mass()[0]

    def mass_loss(self) -> float:
        """Mass turned into pyrolysis gas, removed particles included."""
        return self._energy_and_mass()[1] + self.M_removed_pyro

    def _mine_selection(self):
        """The index of the live particles this rank computes: all of them (serial, none
        removed) as a slice, so that their arrays are read in place, not copied."""
        a = self.mine
        return slice(None) if a.all() else a

    def _energy_and_mass(self) -> tuple[float, float]:
        a = self._mine_selection()
        E, M = self.comm.sum(self.vol[a] * (self.E[a] + self.e_abl[a]),
                             self.vol[a] * (self._virgin_density(a) - self.rho[a]))
        return E, M

    def _virgin_density(self, a):
        rv = self.body.virgin_density()
        return rv if np.isscalar(rv) else rv[a]

    def T_range(self) -> tuple[float, float]:
        """(min, max) temperature of the live particles over all ranks."""
        T = self.T[self._mine_selection()]
        hi, neg_lo = self.comm.max([T.max(initial=-np.inf), -T.min(initial=np.inf)])
        return float(-neg_lo), float(hi)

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
        self._probe_here = np.zeros(0, dtype=np.int64)
        if not names:
            self.probe_ids = np.zeros(0, dtype=int)
            return
        pos = np.array([self.case.probes[k] for k in names], dtype=float)
        u = (pos - lat.origin) / lat.spacing
        if self.depth is not None:  # graded layers: the plane index of the physical depth
            u[:, -1] = self.depth.index_of(pos[:, -1] - lat.origin[-1])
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
        # what probe_values reads of this rank's probes on every row: the corner with the
        # largest weight (which column a probe is in) and the weights' sum (all corners live)
        mine = np.flatnonzero(here)
        self._probe_here = mine
        self._probe_nearest = np.array([loc[p][np.argmax(self._probe_weights[p])] for p in mine], dtype=np.int64)
        self._probe_wsum = np.array([self._probe_weights[p].sum() for p in mine])
        # what every row reads of this rank's probes, gathered once: corners, weights, depths,
        # the lattice column of each (the front index is read there only)
        self._probe_C = self._probe_corners[mine]
        self._probe_W = self._probe_weights[mine]
        self._probe_z = self._probe_depth[mine]
        self._probe_gcol = self._gcol_of_wcol[self._wcol[self._probe_nearest]]

    def probe_values(self) -> np.ndarray:
        """T at the probes (K; NaN once outside the body). Collective: every rank gets all."""
        here = self._probe_here
        vals = np.full(here.size, np.nan)
        if here.size:
            fi = self.fronts[self._probe_gcol]  # (_front_index at the probes' columns)
            z0, dz = float(self.lattice.origin[-1]), float(self.lattice.spacing[-1])
            front_z = z0 + dz * fi if self.depth is None else z0 + self.depth.depth(fi)
            tol = 1e-9 * dz
            C, W = self._probe_C, self._probe_W
            live = self.alive[C]
            # outside the body: no live corner, or above the front of its column
            inside = live.any(axis=1) & ~(self._probe_z < front_z - tol)
            full = live.all(axis=1)
            TC = self.T[C]
            # every corner live (the usual): sum_c W_c T_c / sum_c W_c for all such probes at
            # once, the products summed corner by corner (in the order of np.dot of a probe's
            # two rows, which gives the same bits with OpenBLAS)
            wsum = self._probe_wsum
            fast = inside & full & (wsum > 0)
            dot = W[:, 0] * TC[:, 0]
            for c in range(1, W.shape[1]):
                dot = dot + W[:, c] * TC[:, c]
            vals[fast] = dot[fast] / wsum[fast]
            for k in np.flatnonzero(inside & ~fast):  # some corner ablated: the live ones
                wl = np.where(live[k], W[k], 0.0)
                vals[k] = float(np.dot(wl, TC[k]) / wl.sum()) if wl.sum() > 0 else float(TC[k][live[k]][0])
        out = np.zeros(self.probe_ids.size)
        for idx, v in self.comm.allgather((here, vals)):
            out[idx] = v
        return out

    def output_fields(self):
        """(global ids, positions, {field: values}) of the live particles, in id order, for
        ``fields.vtkhdf``. Collective under MPI: gathered on rank 0 (None elsewhere)."""
        a = np.flatnonzero(self.mine)
        rho = self.rho
        exposed = (self._zidx == self._front_index()[self._wcol]) & (self._zidx > 0)
        mine = (self.gid[a], self.points[a], {
            "T": self.T[a], "rho": rho[a], "tau": self.body.tau(self.chi, rho)[a],
            "mdot_g": self._mdot[a], "q_laser": self._q_laser[a],
            "boundary": (self.box.face_mask[a].astype(np.int64) | np.where(exposed, 64, 0)[a]),
            "rank": np.full(a.size, self.comm.rank, dtype=np.int64),
            "id": self.gid[a],
            "layer": self.body.layer[a].astype(np.int64),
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
            first = (int(self.gid[i]), self.points[i].copy(), float(T[i]))
        if self.comm.size > 1:  # one cheap reduction; the details travel only after a blow-up
            if self.comm.max([-1.0 if first is None else 1.0])[0] > 0:
                first = self._first_over_ranks(first)
        if first is None:
            return
        Tm = self.T[self.mine & np.isfinite(self.T)]
        self._blow_up(first, float(self.comm.max([Tm.max(initial=-np.inf)])[0]), self.step_index, self.t)

    def _first_over_ranks(self, first):
        """Collective, after a blow-up somewhere: the bad particle (global id, position, T) of
        lowest id over the ranks, from each rank's own (None where it has none)."""
        return min((f for f in self.comm.allgather(first) if f is not None), key=lambda f: f[0])

    def _blow_up(self, first, hottest: float, step: int, t: float):
        """Raise :class:`BlowUp` for the particle ``first`` (global id, position, T) of the
        state of step ``step`` (time t), whose hottest finite temperature is ``hottest``."""
        i, pos, Ti = first
        st = self.stability
        dt = self.case.time.dt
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
            f"numerical blow-up at step {step} (t = {t:.6g} s): particle {i} at "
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
        z = self.points[fronts, -1] - self.z_front0
        spec = self.case.ablation
        if spec is None or fronts.size == 0:
            return z
        # the spacing behind each front (graded layers: its back half's segment)
        dz = (self.lattice.spacing[-1] if self.depth is None
              else self.depth.dxi * self.depth.halves(self._zidx[fronts])[1])
        held = self.front_clamped[fronts]
        prog = np.zeros(fronts.size)
        if held.any():
            fr = fronts[held]
            body, chi = self.body, self.chi
            rho = self.rho
            nz = self.box.shape[-1]
            has_next = self._zidx[fr] < nz - 1
            nxt = np.where(has_next, fr + 1, fr)
            V_cut = np.where(has_next, self.vol[nxt] - self._cut_volume(nxt), 0.0)
            need = ablation.removal_need(self.vol[fr], rho[fr], V_cut, rho[nxt],
                                         body.enthalpy(np.full(fr.size, spec.temperature), chi, rho[nxt], at=nxt),
                                         body.enthalpy(self.T[nxt], chi, rho[nxt], at=nxt), spec.latent_heat)
            with np.errstate(divide="ignore", invalid="ignore"):
                prog[held] = np.clip(np.where(need > 0, self.e_abl[fr] * self.vol[fr] / need, 0.0), 0.0, 1.0)
        return z + prog * dz

    def _column_diagnostics(self) -> tuple[float, float, float, float, float]:
        """(deepest recession, centre-column recession, char front, virgin front, centre gas
        flux): maxima over the ranks, the centre column's values from its owner."""
        cols = self.columns
        full = float(self.box.lengths[-1] if self.depth is None else self.depth.planes[-1])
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
            o = cols.column_members(c)[0]
            tau = self.body.tau(self.chi, self.rho[o], at=o)  # the centre column's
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
        |lost| + |gas| and 1e-6 sum V |E| at the start (0 before anything happened). The last
        one keeps a body that only exchanges heat inside (layers at different initial
        temperatures) from dividing the round-off of its stored energy by itself."""
        net = self.E_in - self.E_lost - self.E_gas
        scale = max(abs(self.E_in), abs(stored) + abs(self.E_removed), abs(self.E_lost) + abs(self.E_gas),
                    1e-6 * self._E0_abs)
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
