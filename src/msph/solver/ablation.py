"""Ablation of a Simulation (PHYSICS.md §6): which fronts are held at T_abl, which have paid
for their removal, the energy account of the fronts and the removal itself (volumes, columns,
the local re-assembly of the conduction rows)."""

from __future__ import annotations


import numpy as np

from ..physics import ablation



class Ablation:
    """Mixin of :class:`msph.solver.Simulation` (its attributes are the Simulation's)."""

    def _front_index(self) -> np.ndarray:
        """z index of the front (first live node) of each window column (nz: empty)."""
        return self.fronts[self._gcol_of_wcol]

    def ablate(self) -> int:
        """Hold the fronts that meet the ablation criterion at T_abl and remove those whose
        account has paid (repeatedly: a removal exposes the next particle); returns how many
        were removed (see :mod:`msph.physics.ablation`). Each rank decides for its own
        columns; the removals are applied everywhere and the ghosts refreshed."""
        spec = self.case.ablation
        body = self.body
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
            new = new[ablation.candidates(self.T[new], body.tau(self.chi, rho[new], at=new), spec)]
            if new.size:
                Ec = body.energy_density(np.full(new.size, Tab), self.chi, rho[new], at=new)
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
                body.temperature(self.E, self.chi, rho, self.T, ~np.isin(np.arange(self.T.size), back))
                changed = True
            fr = fr[self.front_clamped[fr]]
            nxt = np.minimum(fr + 1, self.T.size - 1)
            has_next = (self._zidx[fr] < nz - 1)
            V_cut = np.where(has_next, self.vol[nxt] - self._cut_volume(nxt), 0.0)
            h_abl = body.enthalpy(np.full(fr.size, Tab), self.chi, rho[nxt], at=nxt)
            need = ablation.removal_need(self.vol[fr], rho[fr], V_cut, rho[nxt], h_abl,
                                         body.enthalpy(self.T[nxt], self.chi, rho[nxt], at=nxt), L)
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
        full, back = self._cell_volumes
        inner = (z > 0) & (z < b.shape[-1] - 1)
        return np.where(inner, back[ids], full[ids])

    def _remove(self, gids: np.ndarray):
        """Take the fronts ``gids`` (global ids, the same on every rank) out: book what leaves
        with them (their cell at h(T_abl) + L, and the part of the next particle's cell above
        the new front plane), hand the rest of their account to the new front, move the
        fronts and re-assemble what they change."""
        body = self.body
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
        chi = self.chi
        h_abl_f = body.enthalpy(np.full(ids.size, Tab), chi, rho[ids], at=ids)
        h_abl_n = body.enthalpy(np.full(ids.size, Tab), chi, rho[nxt], at=nxt)
        need = ablation.removal_need(self.vol[ids], rho[ids], V_cut, rho[nxt], h_abl_n,
                                     body.enthalpy(self.T[nxt], chi, rho[nxt], at=nxt), L)
        excess = np.where(has_next, self.e_abl[ids] * self.vol[ids] - need, 0.0)
        leaving = np.where(has_next,
                           self.vol[ids] * rho[ids] * (h_abl_f + L) + V_cut * rho[nxt] * (h_abl_n + L),
                           self.vol[ids] * (self.E[ids] + self.e_abl[ids]))
        own = self.owned[ids]
        rv = body.virgin_density()
        rv_f, rv_n = (rv, rv) if np.isscalar(rv) else (rv[ids], rv[nxt])
        E, M, Mp = self.comm.sum(leaving[own], (self.vol[ids] * rho[ids] + V_cut * rho[nxt])[own],
                                 (self.vol[ids] * (rv_f - rho[ids]) + V_cut * (rv_n - rho[nxt]))[own])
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
            body.temperature(self.E, chi, rho, self.T, ~np.isin(np.arange(self.T.size), nx))
        self._build_geometry(full=self.rebuild != "local", columns=allcols)
        del cols
