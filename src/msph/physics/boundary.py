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
"""

from __future__ import annotations

import numpy as np

from ..case import FaceBC
from ..operators import Constraints
from .material import SIGMA_SB
from .properties import Property


class Boundary:
    def __init__(self, box, faces: dict[str, FaceBC], T_initial: float):
        self.box = box
        d = box.dim
        n = box.size
        self.faces = faces
        dirichlet_faces = [f for f, bc in faces.items() if bc.type == "temperature"]
        self.dirichlet = np.zeros(n, dtype=bool)
        self.dirichlet_groups = []  # (ids, Property of t)
        claimed = np.zeros(n, dtype=bool)
        for f in dirichlet_faces:
            ids = np.flatnonzero(box.on_face(f) & ~claimed)
            claimed[ids] = True
            self.dirichlet[ids] = True
            self.dirichlet_groups.append((ids, Property(faces[f].temperature, f"boundary {f}")))
        # constraints: one slot per non-Dirichlet face of each non-Dirichlet boundary particle
        cons_ids = np.flatnonzero(box.boundary & ~self.dirichlet)
        counts = np.zeros(cons_ids.size, dtype=np.int8)
        dirs = np.zeros((cons_ids.size, d, d))
        slot_face = -np.ones((cons_ids.size, d), dtype=np.int64)
        area = np.zeros((cons_ids.size, d))
        self.face_list = list(box.faces)
        for fi, f in enumerate(self.face_list):
            if faces[f].type == "temperature":
                continue
            on = box.on_face(f)[cons_ids]
            axis = fi // 2
            dirs[on, counts[on]] = box.outward_normal(f)
            slot_face[on, counts[on]] = fi
            # face area represented by the particle: its volume / (half spacing normal to the face)
            area[on, counts[on]] = box.volumes[cons_ids[on]] / (0.5 * box.spacing[axis])
            counts[on] += 1
        keep = counts > 0
        self.constraints = Constraints(cons_ids[keep].astype(np.int32), counts[keep], dirs[keep])
        self.slot_face = slot_face[keep]
        self.area = area[keep]
        self.T_initial = T_initial
        # per-face parameters, broadcast to slots
        nf = len(self.face_list)
        self._hc = np.zeros(nf)
        self._Tinf = np.full(nf, T_initial)
        self._rad = np.zeros(nf, dtype=bool)
        self._flux = [Property(0.0)] * nf
        for fi, f in enumerate(self.face_list):
            bc = faces[f]
            if bc.type == "flux":
                self._hc[fi] = bc.h_conv
                self._Tinf[fi] = bc.T_inf if bc.T_inf is not None else T_initial
                self._rad[fi] = bc.radiation
                self._flux[fi] = Property(bc.flux, f"boundary {f} flux")
        self.active = self.slot_face >= 0
        sf = np.where(self.active, self.slot_face, 0)
        self.slot_hc = np.where(self.active, self._hc[sf], 0.0)
        self.slot_Tinf = self._Tinf[sf]
        self.slot_rad = self.active & self._rad[sf]
        self.has_dirichlet = bool(self.dirichlet.any())

    # -- values --------------------------------------------------------------------------------
    def dirichlet_values(self, t: float, T: np.ndarray) -> None:
        """Set T_b(t) on the Dirichlet particles (in place)."""
        for ids, prop in self.dirichlet_groups:
            T[ids] = prop(np.float64(t))

    def dirichlet_max(self) -> float:
        vals = [float(np.max(p.v)) for _, p in self.dirichlet_groups]
        return max(vals) if vals else -np.inf

    def slot_fluxes(self, t: float, T: np.ndarray, emissivity: np.ndarray, extra_in=None):
        """(q_net, q_in, q_loss) per constraint slot (m, d), W/m^2; ``extra_in`` (m, d) adds an
        absorbed flux (the laser's surface mode)."""
        ids = self.constraints.ids
        qin = np.zeros(self.active.shape)
        for fi, prop in enumerate(self._flux):
            on = self.slot_face == fi
            if on.any():
                qin = np.where(on, prop(np.float64(t)), qin)
        if extra_in is not None:
            qin = qin + extra_in
        Ti = T[ids][:, None]
        conv = self.slot_hc * (Ti - self.slot_Tinf)
        rad = np.where(self.slot_rad, emissivity[ids][:, None] * SIGMA_SB * (Ti**4 - self.slot_Tinf**4), 0.0)
        qin = np.where(self.active, qin, 0.0)
        loss = np.where(self.active, conv + rad, 0.0)
        return qin - loss, qin, loss

    def solve_gamma(self, D0: np.ndarray, CW: np.ndarray, K: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Prescribed normal derivatives gamma (N, d) from (K grad T).n_k = q_k.

        D0 (N, ncomp): derivatives with gamma = 0; CW (N, d, ncomp): constraint weights;
        K (N, d, d); q (m, d) per slot."""
        ids = self.constraints.ids
        counts = self.constraints.counts
        d = K.shape[1]
        gamma = np.zeros((D0.shape[0], d))
        normals = self.constraints.directions
        for c in range(1, d + 1):
            sel = counts == c
            if not sel.any():
                continue
            i = ids[sel]
            Ki = K[i]
            n = normals[sel, :c]  # (m, c, d)
            nK = np.einsum("mka,mab->mkb", n, Ki)  # n_k . K
            Cg = CW[i, :c, :d]  # (m, c, d): gradient weights of gamma_l
            M = np.einsum("mkb,mlb->mkl", nK, Cg)
            rhs = q[sel, :c] - np.einsum("mkb,mb->mk", nK, D0[i, :d])
            gamma[i, :c] = np.linalg.solve(M, rhs[..., None])[..., 0]
        return gamma

    def energy_rates(self, q_in: np.ndarray, q_loss: np.ndarray) -> tuple[float, float]:
        """Heat entering and lost through the flux faces, W (per m or m^2 in 2-D/1-D)."""
        return float((q_in * self.area).sum()), float((q_loss * self.area).sum())
