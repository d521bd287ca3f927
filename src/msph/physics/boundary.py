"""Boundary conditions (PHYSICS.md §5) in flux form: the heat through each face enters the
energy balance of the particles at the face, exactly as much as the face receives.

Each face carries one condition. A particle on a ``temperature`` face is held at T_b(t) (on
an edge with another condition the prescribed temperature wins); the conduction operator
folds oddly across such a face (:mod:`msph.numerics.conduction`), and the heat it takes from the
face is booked from the exchanges. Every ``flux`` face is a set of *slots*, one per face
particle (after ablation: the front of every particle column), each with the area of its
cell on the face, ``A = V / (dx_n / 2)``. A slot receives

    q A = [q_in(t) + absorbed laser - h_c (T - T_inf) - eps sigma (T^4 - T_inf^4)] A

(W; per m or m^2 in 2-D/1-D) with the temperature of its particle, and passes it to that
particle and the ones behind it along the inward normal in the fixed proportions of
:func:`msph.numerics.conduction.face_fractions` (all of it, to round-off: the last share is the
rest). Adiabatic faces have no slots.
"""

from __future__ import annotations

import numpy as np

from ..case import FaceBC
from .material import SIGMA_SB
from .properties import Property


class Boundary:
    def __init__(self, box, faces: dict[str, FaceBC], T_initial: float, fractions: list[np.ndarray],
                 beam: bool = False):
        """``box``: this rank's window; ``fractions``: per axis the (R, d) shares of
        :func:`msph.numerics.conduction.face_fractions`; ``beam``: a beam absorbed at the front face
        (which then has slots even if adiabatic: the laser is its only heat)."""
        self.box = box
        self.dim = d = box.dim
        self.faces = faces
        self.face_list = list(box.faces)
        self.fractions = [np.asarray(f, dtype=np.float64) for f in fractions]
        n = box.size
        self.dirichlet = np.zeros(n, dtype=bool)
        self.dirichlet_groups = []  # (ids, Property of t)
        self._face_T = []  # per face: Property of t, or None
        for f in self.face_list:
            bc = faces[f]
            if bc.type == "temperature":
                prop = Property(bc.temperature, f"boundary {f}")
                ids = np.flatnonzero(box.on_face(f) & ~self.dirichlet)
                self.dirichlet[ids] = True
                self.dirichlet_groups.append((ids, prop))
                self._face_T.append(prop)
            else:
                self._face_T.append(None)
        self.has_dirichlet = bool(self.dirichlet.any()) or any(p is not None for p in self._face_T)
        self.face_odd = np.array([p is not None for p in self._face_T], dtype=np.int8)
        self.T_initial = T_initial
        front = 2 * (d - 1)
        self.flux_faces = [fi for fi, f in enumerate(self.face_list)
                           if faces[f].type == "flux" or (beam and fi == front and faces[f].type == "adiabatic")]
        strides = np.ones(d, dtype=np.int64)
        for a in range(d - 2, -1, -1):
            strides[a] = strides[a + 1] * box.shape[a + 1]
        self.strides = strides
        self.slots = None

    # -- prescribed temperatures -----------------------------------------------------------
    def dirichlet_values(self, t: float, T: np.ndarray) -> None:
        """Set T_b(t) on the particles of prescribed-temperature faces (in place)."""
        for ids, prop in self.dirichlet_groups:
            T[ids] = prop(np.float64(t))

    def face_temperatures(self, t: float) -> np.ndarray:
        """(2d,) T_b(t) of each prescribed-temperature face (0 elsewhere)."""
        return np.array([0.0 if p is None else float(p(np.float64(t))) for p in self._face_T])

    def dirichlet_max(self) -> float:
        vals = [float(np.max(p.v)) for p in self._face_T if p is not None]
        return max(vals) if vals else -np.inf

    def has_radiation(self) -> bool:
        return any(self.faces[self.face_list[fi]].radiation for fi in self.flux_faces)

    # -- slots ---------------------------------------------------------------------------------
    def set_geometry(self, alive: np.ndarray, is_front: np.ndarray, volumes: np.ndarray,
                     cross_section: np.ndarray | None = None) -> None:
        """(Re)build the slots of the flux faces for the live particles: the face particles of
        the lateral faces and the back, and the front of every column for the front face. A
        slot's area is its particle's volume over half the spacing normal to the face, or on
        the z faces ``cross_section`` if given (graded layers, whose z spacing varies)."""
        box, d = self.box, self.dim
        parts, faces, areas, targets = [], [], [], []
        idx = np.stack(np.unravel_index(np.arange(box.size), box.shape), axis=1)
        ok = alive & ~self.dirichlet
        for fi in self.flux_faces:
            a, side = fi // 2, fi % 2
            if a == d - 1 and side == 0:
                p = np.flatnonzero(is_front & ok)  # the front face moves with ablation
            else:
                p = np.flatnonzero(box.on_face(self.face_list[fi]) & ok)
            R = self.fractions[a].shape[0]
            step = 1 if side == 0 else -1
            tg = np.full((p.size, R), -1, dtype=np.int64)
            for m in range(R):
                pos = idx[p, a] + step * m
                inside = (pos >= 0) & (pos < box.shape[a])
                cand = p + step * m * self.strides[a]
                cand = np.where(inside, cand, 0)
                good = inside & ok[cand]
                if m:
                    good &= tg[:, m - 1] >= 0
                tg[:, m] = np.where(good, cand, -1)
            parts.append(p)
            faces.append(np.full(p.size, fi))
            areas.append(cross_section[p] if cross_section is not None and a == d - 1
                         else volumes[p] / (0.5 * box.spacing[a]))
            targets.append(tg)
        R = max([t.shape[1] for t in targets], default=1)
        self.slots = {
            "particle": np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64),
            "face": np.concatenate(faces) if faces else np.zeros(0, dtype=np.int64),
            "area": np.concatenate(areas) if areas else np.zeros(0),
            "targets": (np.concatenate([np.pad(t, ((0, 0), (0, R - t.shape[1])), constant_values=-1)
                                        for t in targets]) if targets else np.zeros((0, R), dtype=np.int64)),
        }
        sf = self.slots["face"]
        bcs = [self.faces[f] for f in self.face_list]
        self.slots["h_conv"] = np.array([bcs[f].h_conv for f in sf], dtype=np.float64)
        self.slots["T_inf"] = np.array([bcs[f].T_inf if bcs[f].T_inf is not None else self.T_initial for f in sf],
                                       dtype=np.float64)
        self.slots["radiation"] = np.array([bcs[f].radiation for f in sf], dtype=bool)
        self.slots["front"] = sf == 2 * (d - 1)
        self._flux = {fi: Property(bcs[fi].flux, f"boundary {self.face_list[fi]}.flux") for fi in self.flux_faces}

    def slot_heat(self, t: float, T: np.ndarray, emissivity: np.ndarray | None, extra_in: np.ndarray | None):
        """(heat in, heat lost) per slot, W: q_in A (prescribed flux plus ``extra_in``, the
        absorbed laser of the slot (W/m^2)) and [h_c (T - T_inf) + eps sigma (T^4 - T_inf^4)] A."""
        s = self.slots
        p = s["particle"]
        q_in = np.zeros(p.size)
        for fi, prop in self._flux.items():
            if not (prop.is_constant and prop.v == 0.0):
                q_in[s["face"] == fi] = prop(np.float64(t))
        if extra_in is not None:
            q_in = q_in + extra_in
        Tp = T[p]
        loss = s["h_conv"] * (Tp - s["T_inf"])
        if s["radiation"].any():
            T2, Ti2 = Tp * Tp, s["T_inf"] * s["T_inf"]
            loss = loss + np.where(s["radiation"], emissivity[p] * SIGMA_SB * (T2 * T2 - Ti2 * Ti2), 0.0)
        A = s["area"]
        return q_in * A, loss * A

    def deposit(self, net: np.ndarray, kp: np.ndarray, Rd: np.ndarray, n: int, k12=None) -> np.ndarray:
        """The net heat of every slot (W) passed to its particles: target m of a slot with
        normal axis a takes F_m = f[m, a] + sum_{b != a} (K_bb / K_aa) f[m, b] of it (K of the
        slot's particle on the body's axes; the last live target takes the rest). ``k12``:
        the in-plane off-diagonal component of turned plies in the principal frame (or None)."""
        s = self.slots
        p = s["particle"]
        out = np.zeros(n)
        if p.size == 0:
            return out
        axis = s["face"] // 2
        Kd = kp[p] @ (Rd.T ** 2)  # (m, d): the diagonal of Rd diag(k) Rd^T
        if k12 is not None:  # + the diagonal of Rd K_12 (e1 e2^T + e2 e1^T) Rd^T
            Kd = Kd + np.outer(k12[p], 2.0 * Rd[:, 0] * Rd[:, 1])
        tg = s["targets"]
        given = np.zeros(p.size)
        R = tg.shape[1]
        for m in range(R):
            F = np.zeros(p.size)
            for a in range(self.dim):
                sel = axis == a
                if not sel.any():
                    continue
                f = self.fractions[a]
                if m >= f.shape[0]:
                    continue
                Fa = np.full(int(sel.sum()), f[m, a])
                for b in range(self.dim):
                    if b != a:
                        Fa = Fa + Kd[sel, b] / Kd[sel, a] * f[m, b]
                F[sel] = Fa
            has = tg[:, m] >= 0
            last = has & ((m + 1 >= R) | (tg[:, min(m + 1, R - 1)] < 0))
            share = np.where(last, net - given, F * net)
            share = np.where(has, share, 0.0)
            given = given + share
            out += np.bincount(np.where(has, tg[:, m], 0), weights=share, minlength=n)
        return out
