"""Boundary conditions (PHYSICS.md §5), imposed in the boundary particles' own Taylor systems.

Each face carries one condition. A particle on a ``temperature`` face is a Dirichlet particle
(it takes T_b(t); on an edge with another condition the prescribed temperature wins). Every
other boundary particle keeps its energy equation; for each of its faces the MSPH operator
carries a constraint along the outward normal n_k (edges 2, corners 3), and every step the
prescribed normal derivatives gamma_k are solved from the flux conditions

    (K grad T_i) . n_k = q_k,   q_k = q_in(t) - h_c (T_i - T_inf) - eps sigma (T_i^4 - T_inf^4)

with grad T_i = G0_i + sum_l C_il gamma_l (G0: the neighbour part, C: the constraint weights
of the operator). For isotropic K this is gamma_k = q_k / k; with anisotropy the tangential
derivatives enter and a c x c system per particle is solved (vectorised). Nonlinear losses use
the particle's current T (explicit).

Surfaces exposed by ablation (§6) take the front face's condition, with the normal
``n_i = -m_i/|m_i|``, ``m_i = sum_j (x_j - x_i) W_ij V_j`` (see :mod:`msph.physics.ablation`).
All per-particle data are dense arrays indexed by particle id, so exposing a particle is an
assignment.
"""

from __future__ import annotations

import numpy as np

from .. import _core
from ..case import FaceBC
from ..operators import Constraints
from .material import SIGMA_SB
from .properties import Property


class Boundary:
    def __init__(self, box, faces: dict[str, FaceBC], T_initial: float):
        self.box = box
        d = box.dim
        n = box.size
        self.dim = d
        self.faces = faces
        self.face_list = list(box.faces)
        self.dirichlet = np.zeros(n, dtype=bool)
        self.dirichlet_groups = []  # (ids, Property of t)
        for f in self.face_list:
            if faces[f].type == "temperature":
                ids = np.flatnonzero(box.on_face(f) & ~self.dirichlet)
                self.dirichlet[ids] = True
                self.dirichlet_groups.append((ids, Property(faces[f].temperature, f"boundary {f}")))
        self.has_dirichlet = bool(self.dirichlet.any())
        # dense per-particle constraint slots
        self.counts = np.zeros(n, dtype=np.int8)
        self.dirs = np.zeros((n, d, d))
        self.slot_face = -np.ones((n, d), dtype=np.int64)
        self.area = np.zeros((n, d))
        for fi, f in enumerate(self.face_list):
            if faces[f].type == "temperature":
                continue
            on = np.flatnonzero(box.on_face(f) & ~self.dirichlet)
            c = self.counts[on]
            self.dirs[on, c] = box.outward_normal(f)
            self.slot_face[on, c] = fi
            # face area represented by the particle: its volume / (half the spacing across the face)
            self.area[on, c] = box.volumes[on] / (0.5 * box.spacing[fi // 2])
            self.counts[on] += 1
        # per-face parameters; the extra last entry is "a surface exposed by ablation", which
        # takes the front face's condition
        self.ablated_face = len(self.face_list)
        front = faces.get("z-", FaceBC())
        params = [faces[f] for f in self.face_list] + [front]
        self._hc = np.array([bc.h_conv if bc.type == "flux" else 0.0 for bc in params])
        self._Tinf = np.array([bc.T_inf if bc.type == "flux" and bc.T_inf is not None else T_initial
                               for bc in params])
        self._rad = np.array([bc.type == "flux" and bc.radiation for bc in params])
        self._flux = [Property(bc.flux if bc.type == "flux" else 0.0, "flux") for bc in params]
        self.T_initial = T_initial
        self._version = 0  # bumped whenever the slots change (expose)
        self._cache = {}  # what / (ids array, version, value): see _cached

    # -- the constraint set --------------------------------------------------------------------
    def constraints(self, alive=None) -> Constraints:
        sel = self.counts > 0
        if alive is not None:
            sel &= alive
        ids = np.flatnonzero(sel).astype(np.int32)
        return Constraints(ids, self.counts[ids], self.dirs[ids])

    def expose(self, ids: np.ndarray, normals: np.ndarray, spacing: np.ndarray,
               volumes: np.ndarray) -> np.ndarray:
        """Make particles surfaces exposed by ablation: slot 0 the outward normal, then each
        box face they lie on (other than the front) whose normal is independent enough.
        Returns the ids whose constraints changed."""
        box = self.box
        ids = np.asarray(ids, dtype=np.int64)
        self.dirs[ids] = 0.0
        self.slot_face[ids] = -1
        self.area[ids] = 0.0
        self.dirs[ids, 0] = normals
        self.slot_face[ids, 0] = self.ablated_face
        self.counts[ids] = 1
        self._version += 1
        for fi, f in enumerate(self.face_list):  # axis order, as at construction
            if f == "z-" or self.faces[f].type == "temperature":
                continue
            m = box.outward_normal(f)
            sel = box.on_face(f)[ids] & (np.abs(normals @ m) < 0.8) & (self.counts[ids] < self.dim)
            i = ids[sel]
            self.dirs[i, self.counts[i]] = m
            self.slot_face[i, self.counts[i]] = fi
            self.counts[i] += 1
        # area of the surface each slot represents: the (part-)cell / half the spacing across it
        axis = np.argmax(np.abs(self.dirs[ids]), axis=2)  # (m, d)
        used = np.arange(self.dim)[None, :] < self.counts[ids, None]
        self.area[ids] = np.where(used, volumes[ids, None] / (0.5 * spacing[axis]), 0.0)
        return np.asarray(ids, dtype=np.int32)

    def beam_slot(self, ids: np.ndarray):
        """For each particle, the slot whose normal faces the beam (most negative z
        component) and that cosine -n_z (0 if none faces it). Cached while the slots and the
        ids array stay the same."""
        return self._cached("beam", ids, self._beam_slot)

    def _beam_slot(self, ids: np.ndarray):
        nz = self.dirs[ids, :, -1]
        nz = np.where(np.arange(self.dim)[None, :] < self.counts[ids, None], nz, np.inf)
        slot = np.argmin(nz, axis=1)
        cos = -nz[np.arange(ids.size), slot]
        return slot, np.where(np.isfinite(cos) & (cos > 0), cos, 0.0)

    # -- values --------------------------------------------------------------------------------
    def dirichlet_values(self, t: float, T: np.ndarray) -> None:
        """Set T_b(t) on the Dirichlet particles (in place)."""
        for ids, prop in self.dirichlet_groups:
            T[ids] = prop(np.float64(t))

    def dirichlet_max(self) -> float:
        vals = [float(np.max(p.v)) for _, p in self.dirichlet_groups]
        return max(vals) if vals else -np.inf

    def slot_params(self, ids):
        sf = self.slot_face[ids]
        active = sf >= 0
        sfi = np.where(active, sf, 0)
        hc = np.where(active, self._hc[sfi], 0.0)
        return active, sfi, hc, self._Tinf[sfi], active & self._rad[sfi]

    def has_radiation(self) -> bool:
        return bool(self._rad.any())

    def _cached(self, what, ids: np.ndarray, compute):
        """compute(ids), kept while the slots (expose bumps the version) and the very ids array
        stay the same: the solver passes the same arrays every stage between ablation events."""
        c = self._cache.get(what)
        if c is None or c[0] is not ids or c[1] != self._version:
            c = self._cache[what] = (ids, self._version, compute(ids))
        return c[2]

    def _slots(self, ids):
        """The slot parameters (:meth:`_slot_rows`, cached) of the rows (positions in ``ids``)
        that can exchange heat: a slot with a non-zero flux, a heat transfer coefficient or
        radiation. The others (adiabatic walls) have q = 0."""
        def compute(ids):
            active, sfi, hc, _, rad = self.slot_params(ids)
            exchanging = active & ((hc != 0.0) | rad | self._fluxed[sfi])
            return self._slot_rows(ids, np.flatnonzero(exchanging.any(axis=1)))
        return self._cached("slots", ids, compute)

    @property
    def _fluxed(self) -> np.ndarray:
        """Per face: whether its prescribed flux is not identically 0."""
        return np.array([not (p.is_constant and p.v == 0.0) for p in self._flux], dtype=bool)

    def _slot_rows(self, ids, rows):
        """(rows, active, hc, T_inf, T_inf^4, the radiating slots (as 0/1), whether any
        radiates, the slots of each face with a non-zero flux, the slot areas) at those rows
        of ``ids``."""
        active, sfi, hc, Tinf, rad = self.slot_params(ids[rows])
        nonzero = self._fluxed
        fluxed = [(prop, sfi == fi) for fi, prop in enumerate(self._flux) if nonzero[fi]]
        return (rows, active, hc, Tinf, Tinf**4, rad.astype(np.float64), bool(rad.any()), fluxed,
                np.where(active, self.area[ids[rows]], 0.0))

    def slot_fluxes(self, t: float, T: np.ndarray, emissivity: np.ndarray, ids: np.ndarray,
                    extra_in=None):
        """(q_net, exchange) per constraint slot of the particles ``ids``, W/m^2: q_net (m, d),
        and exchange = (rows, q_in, q_loss, slot areas) at the rows (positions in ``ids``)
        that exchange heat, the only ones where q_net can differ from 0 (adiabatic walls are 0
        without computing them). ``extra_in`` (m, d) adds an absorbed flux (the laser in surface mode):
            q_in = flux(t) [+ laser],  q_loss = h (T - T_inf) + eps sigma (T^4 - T_inf^4)."""
        rows, active, hc, Tinf, Tinf4, rad, any_rad, fluxed, area = self._slots(ids)
        extra = None
        if extra_in is not None:
            extra = extra_in[rows]
            if np.count_nonzero(extra) != np.count_nonzero(extra_in):  # absorbed on an adiabatic row
                lit = np.flatnonzero(extra_in) // extra_in.shape[1]
                rows, active, hc, Tinf, Tinf4, rad, any_rad, fluxed, area = self._slot_rows(
                    ids, np.union1d(rows, lit))
                extra = extra_in[rows]
        qin = np.zeros(active.shape)
        for prop, on in fluxed:
            qin[on] = prop(np.float64(t))
        if extra is not None:
            qin = qin + extra
        sel = ids[rows]
        Ti = T[sel][:, None]
        loss = hc * (Ti - Tinf)
        if any_rad:
            T2 = Ti * Ti
            loss = loss + rad * (emissivity[sel][:, None] * SIGMA_SB) * (T2 * T2 - Tinf4)
        qin = np.where(active, qin, 0.0)
        loss = np.where(active, loss, 0.0)
        q_net = np.zeros((ids.size, self.dim))
        q_net[rows] = qin - loss
        return q_net, (rows, qin, loss, area)

    def collocation_rows(self, ids: np.ndarray, R: np.ndarray, exchanging: np.ndarray) -> np.ndarray:
        """The rows (positions in ``ids``) whose gamma can differ from 0: the ``exchanging``
        ones (q != 0, from :meth:`slot_fluxes`) and those with a slot normal n that is not a
        principal axis of K = R diag(k) R^T (R^T n not a coordinate axis). On the others every
        slot has K n = k_i n, and since the constraint makes n_k . grad T = gamma_k, the
        condition (K grad T) . n_k = q_k = 0 gives gamma_k = 0 exactly: nothing to solve."""
        def compute(ids):
            n = np.einsum("ai,mka->mki", R, self.dirs[ids])  # R^T n per slot
            used = np.arange(self.dim)[None, :] < self.counts[ids, None]
            oblique = (used & (np.count_nonzero(n, axis=2) != 1)).any(axis=1)
            return np.flatnonzero(oblique)
        key = ("oblique", np.asarray(R, dtype=np.float64).tobytes())
        return np.union1d(exchanging, self._cached(key, ids, compute))

    def collocate(self, D: np.ndarray, CW: np.ndarray, R: np.ndarray, kp: np.ndarray, q: np.ndarray,
                  ids: np.ndarray, cross=None) -> np.ndarray:
        """Prescribed normal derivatives gamma (m, d) of the particles ``ids`` from the flux
        conditions (K grad T).n_k = q_k, a c x c system per particle (C++ core,
        ``_core.collocate``), and D's rows completed in place: D += sum_l gamma_l CW_l.
        D (N, ncomp): derivatives computed with gamma = 0; CW (N, d, ncomp): constraint
        weights; K = R diag(k_i) R^T from R (d, 3) and the principal conductivities kp (N, 3);
        q (m, d) per slot. ``cross`` (N booleans, optional): D's mixed second derivatives are
        completed only on those rows (elsewhere D leaves them 0: Operator.derivatives)."""
        n, d = D.shape[0], self.dim
        if not (D.flags.c_contiguous and D.dtype == np.float64):
            raise ValueError("collocate: D must be a C-contiguous float64 array (updated in place)")
        return _core.collocate(np.ascontiguousarray(ids, dtype=np.int64), self.counts,
                               self.dirs.reshape(n, d * d), np.ascontiguousarray(R, dtype=np.float64),
                               np.ascontiguousarray(kp, dtype=np.float64), np.ascontiguousarray(CW).reshape(n, -1),
                               np.ascontiguousarray(q, dtype=np.float64), D,
                               None if cross is None else np.ascontiguousarray(cross, dtype=np.uint8))

    def energy_terms(self, exchange) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, heat entering, heat lost) through the flux surfaces at the exchanging rows
        (positions in ids; ``exchange`` from :meth:`slot_fluxes`), W (per m or m^2 in 2-D/1-D): the
        non-zero terms of the boundary powers."""
        rows, q_in, q_loss, a = exchange
        return rows, (q_in * a).sum(axis=1), (q_loss * a).sum(axis=1)
