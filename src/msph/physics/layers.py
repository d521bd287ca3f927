"""The body's materials along the depth: one material, or layers (PHYSICS.md §3; ``[[layers]]``).

Each layer (a layup's plies count as layers) has its own :class:`~msph.physics.material.Material`.
Interfaces lie on particle planes, so the particle on an interface is half in each layer -- the
front half of its cell in the layer in front, the back half in the one behind -- and is their
volume mixture: with A, B the two layers,

    E = w E_A(T, rho_A) + (1 - w) E_B(T, rho_B),     rho = w rho_A + (1 - w) rho_B,

w the front half's share of the cell (1/2; with graded layers whose spacing changes at the
interface, the front spacing over the two together: :attr:`Body.front_share`),

each half with its own reactions (``chi`` holds the reactions of every layer, layer after
layer; a particle advances the reactions of the layers it is in, the others stay 0). Its
conductivity, read by the conduction operator's path means (msph.numerics.conduction): the
path means count each half of its cell with its own layer's conductivity, a part of a path in
the cell's centre plane (the interface) with the mean of the two (side by side), and a path
through the front half crosses the contact plane and adds the contact resistance 1/h_c to its
through-thickness resistance (cpp/conduction.hpp, ``use_halves``): the interface particle
carries the temperature of the back side of the contact, and a steady multi-layer wall is
exact at every particle, the interface particles included (``tests/test_layers.py``).
Emissivity, absorptance, extinction, tau and h_g of an interface particle are the halves'
means with the same weights (so the extinction gives the exact optical depth of its cell).

The conductivities of all layers are given in one frame, the first layer's principal axes (the
conduction operator has one). A layer whose axes are the first's turned by a quarter turn about
z (0/90, +45/-45), or whose k1 = k2 (in-plane isotropic), has diagonal principal k in it, k1 and
k2 swapped for a quarter turn (:attr:`Body.perm`). A ply turned by any other angle phi about z
(a quasi-isotropic [0/45/90/-45] layup) has the tensor K' = M diag(k1, k2, k3) M^T in it, M the
rotation by phi: K'_11 = c^2 k1 + s^2 k2, K'_22 = s^2 k1 + c^2 k2, K'_33 = k3 and an in-plane
off-diagonal K'_12 = c s (k1 - k2) (c, s: cos and sin of phi), which the conduction operator
takes as a fourth component (:attr:`Body.mixed`; ``Conduction.set_mixed``).
"""

from __future__ import annotations

import numpy as np

from . import energy, laser
from .material import Material, from_spec


class Body:
    """The materials of a window of particles: ``materials`` (one per layer, front to back),
    per particle its layer (``part``; -1 on an interface) and the interfaces' particles.

    ``zidx``: the z index of every particle, ``plane``: the z index of each interface (between
    layer j and j + 1), ``contact``: its contact conductance (None: perfect), ``dz``: the
    spacing along z."""

    def __init__(self, materials: list[Material], zidx: np.ndarray, plane: list[int],
                 contact: list[float | None], dz: float, front_share: list[float] | None = None):
        self.materials = materials
        #: per interface, the front half's share of the interface particle's cell (1/2 on a
        #: uniform lattice; graded layers: its spacing over the two halves' together)
        self.front_share = [0.5] * len(plane) if front_share is None else [float(w) for w in front_share]
        self.single = len(materials) == 1
        self.dz = float(dz)
        zidx = np.asarray(zidx)
        #: the layer of every particle (on an interface plane: the layer in front of it)
        self.layer = np.searchsorted(np.asarray(plane, dtype=np.int64), zidx, side="left").astype(np.int64)
        self.part = np.where(np.isin(zidx, plane), -1, self.layer)  # -1: on an interface
        self.interfaces = [np.flatnonzero(zidx == p) for p in plane]  # particles of interface j
        self.contact_resistance = [0.0 if h is None else 1.0 / h for h in contact]
        #: the layer of every particle's back half (its front half's is :attr:`layer`)
        self.back_layer = self.layer + (self.part < 0)
        #: per particle, the contact resistance at its centre plane (m^2 K/W; 0 off interfaces)
        self.contact_at = np.zeros(zidx.size)
        for j, idx in enumerate(self.interfaces):
            self.contact_at[idx] = self.contact_resistance[j]
        self.contact_at.flags.writeable = False
        counts = [len(m.reactions) for m in materials]
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        self.rows = [slice(int(a), int(b)) for a, b in zip(starts[:-1], starts[1:])]
        self.n_reactions = int(starts[-1])
        # the layers' principal axes in the first layer's frame: a signed permutation (perm),
        # or a rotation about the frame's third axis (turn: the rotation matrix M)
        R0 = materials[0].rotation
        self.perm: list[np.ndarray | None] = []
        #: per layer, M = R0^T R (its axes in the first layer's frame) where that is not a
        #: signed permutation and k1 != k2 (else None)
        self.turn: list[np.ndarray | None] = []
        for m in materials:
            M = R0.T @ m.rotation
            A = np.abs(M)
            p = np.argmax(A, axis=1)
            if _in_plane_isotropic(m) and abs(abs(M[2, 2]) - 1.0) <= 1e-9:
                self.perm.append(None)  # k1 = k2: any turn about z leaves K as it is
                self.turn.append(None)
            elif np.allclose(np.sort(A, axis=1), [[0, 0, 1]] * 3, atol=1e-9) and sorted(p) == [0, 1, 2]:
                self.perm.append(None if (p == [0, 1, 2]).all() else p)
                self.turn.append(None)
            elif abs(abs(M[2, 2]) - 1.0) <= 1e-9:
                self.perm.append(None)
                self.turn.append(np.where(np.abs(M) < 1e-15, 0.0, M))
            else:
                raise ValueError(f"material {m.name!r}: its principal axes are not those of "
                                 f"{materials[0].name!r} turned about their third axis")
        #: some ply has an in-plane off-diagonal K'_12 in the common frame
        self.mixed = any(M is not None for M in self.turn)
        self._pure = [np.flatnonzero(self.part == p) for p in range(len(materials))]
        # particles in layer p, interfaces included (their reactions advance)
        self._touch = [np.sort(np.concatenate([self._pure[p]] + [self.interfaces[j] for j in (p - 1, p)
                                                                  if 0 <= j < len(plane)]))
                       for p in range(len(materials))]

    @classmethod
    def from_case(cls, case, zidx: np.ndarray, dz: float, depth=None) -> Body:
        """``depth``: the planes of graded layers (:class:`msph.numerics.geometry.DepthMap`)."""
        plies = case.layer_stack()
        mats = [from_spec(p.material) for p in plies]
        share = None
        if depth is None:
            plane = [int(round((p.z0 + p.thickness) / dz)) for p in plies[:-1]]
        else:
            plane = [int(np.argmin(np.abs(depth.planes - (p.z0 + p.thickness)))) for p in plies[:-1]]
            share = [depth.stretch[k - 1] / (depth.stretch[k - 1] + depth.stretch[k]) for k in plane]
        return cls(mats, zidx, plane, [p.contact_conductance for p in plies[1:]], dz, share)

    def common(self, p: int, k: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Layer p's principal conductivities k (..., 3) in the common frame: (the diagonal
        (..., 3), K'_12 (...) or None where the layer's axes are the frame's up to quarter
        turns). K'_ab = sum_c M_ac M_bc k_c for a turned ply."""
        M = self.turn[p]
        if M is None:
            return (k if self.perm[p] is None else k[..., self.perm[p]]), None
        return k @ (M.T ** 2), k @ (M[0] * M[1])

    @property
    def first(self) -> Material:
        """The front layer's material (the only one of a single-material body)."""
        return self.materials[0]

    # -- evaluation by layer -----------------------------------------------------------------
    def _groups(self, at):
        """(layer, positions among ``at``) of the pure particles, then (interface j,
        positions) of the interface particles; ``at`` None: all particles."""
        part = self.part if at is None else self.part[at]
        for p in range(len(self.materials)):
            sel = self._pure[p] if at is None else np.flatnonzero(part == p)
            if sel.size:
                yield p, sel
        if len(self.materials) > 1:
            for j in range(len(self.interfaces)):
                sel = self.interfaces[j] if at is None else np.flatnonzero(np.isin(at, self.interfaces[j]))
                if sel.size:
                    yield -1 - j, sel

    def _blend(self, j: int, a, b):
        """The value of interface j's particles from their front (a) and back (b) halves,
        weighted by the halves' shares of the cell (w a + (1 - w) b; w = 1/2: (a + b) / 2 to
        the bit)."""
        w = self.front_share[j]
        return w * a + (1.0 - w) * b

    def _half_densities(self, j: int, chi, cols):
        """The densities of the two halves of interface j's particles ``cols``."""
        a, b = self.materials[j], self.materials[j + 1]
        return (a.density(chi[self.rows[j]][:, cols]), b.density(chi[self.rows[j + 1]][:, cols]))

    def _mix(self, fn, T, chi, rho, at=None):
        """fn(material, T, rho) per layer; interface particles take the mean of their halves."""
        if self.single:
            return fn(self.first, T, rho)
        T = np.broadcast_to(np.asarray(T, dtype=np.float64), np.shape(rho))
        out = None
        for g, sel in self._groups(at):
            if g >= 0:
                v = fn(self.materials[g], T[sel], rho[sel])
            else:
                j = -1 - g
                cols = sel if at is None else np.asarray(at)[sel]
                ra, rb = self._half_densities(j, chi, cols)
                v = self._blend(j, fn(self.materials[j], T[sel], ra), fn(self.materials[j + 1], T[sel], rb))
            v = np.asarray(v, dtype=np.float64)
            if v.ndim == 0:
                v = np.full(sel.size, float(v))
            if out is None:
                out = np.zeros((np.shape(rho)[0],) + v.shape[1:])
            out[sel] = v
        return out if out is not None else np.zeros(np.shape(rho)[0])

    # -- the state -----------------------------------------------------------------------------
    def density(self, chi: np.ndarray) -> np.ndarray:
        """rho of every particle from chi (n_reactions, N)."""
        if self.single:
            return self.first.density(chi)
        rho = np.empty(chi.shape[1])
        for g, sel in self._groups(None):
            if g >= 0:
                rho[sel] = self.materials[g].density(chi[self.rows[g]][:, sel])
            else:
                ra, rb = self._half_densities(-1 - g, chi, sel)
                rho[sel] = self._blend(-1 - g, ra, rb)
        return rho

    def advance(self, chi: np.ndarray, T: np.ndarray, dt: float) -> np.ndarray:
        """Exact kinetics update over dt at T: each layer's reactions where it is."""
        if self.single:
            return self.first.advance(chi, T, dt)
        out = chi.copy()
        for p, m in enumerate(self.materials):
            sel, r = self._touch[p], self.rows[p]
            if sel.size and r.stop > r.start:
                out[r, sel] = m.advance(np.ascontiguousarray(chi[r][:, sel]), T[sel], dt)
        return out

    def energy_density(self, T, chi, rho, at=None) -> np.ndarray:
        """E = rho h(T, rho), J/m^3 (``at``: the particles T and rho belong to; None: all)."""
        return self._mix(energy.energy_density, T, chi, rho, at)

    def enthalpy(self, T, chi, rho, at=None) -> np.ndarray:
        """Specific enthalpy h = E / rho, J/kg."""
        if self.single:
            return self.first.enthalpy(T, rho)
        return self.energy_density(T, chi, rho, at) / rho

    def tau(self, chi, rho, at=None) -> np.ndarray:
        return self._mix(lambda m, T, r: m.tau(r), 0.0, chi, rho, at)

    def emissivity(self, T, chi, rho, at=None) -> np.ndarray:
        return self._mix(lambda m, t, r: m.emissivity(t, r), T, chi, rho, at)

    def optical(self, which: str, T, chi, rho, at=None) -> np.ndarray:
        """The mixed ``absorptance`` or ``extinction`` (1/m)."""
        return self._mix(lambda m, t, r: laser.mixed(m, r, t, which), T, chi, rho, at)

    def virgin_density(self) -> np.ndarray | float:
        """rho_v of every particle (a number for one material)."""
        if self.single:
            return self.first.virgin.density
        rv = np.array([m.virgin.density for m in self.materials])
        out = np.where(self.part >= 0, rv[np.maximum(self.part, 0)], 0.0)
        for j, idx in enumerate(self.interfaces):
            out[idx] = self._blend(j, rv[j], rv[j + 1])
        return out

    @property
    def has_interfaces(self) -> bool:
        return any(idx.size for idx in self.interfaces)

    def stage_properties(self, T, chi, rho):
        """(conductivities (N, 3) in the first layer's frame -- its principal axes; the diagonal
        of a turned ply's tensor --, h_g (N,), halves, mixed) for the energy equation's stage.
        ``halves`` (None for one material): (k_lo, split, Rc) for
        :meth:`msph.numerics.conduction.Conduction.set_halves`: an interface particle's k is
        the back layer's, k_lo the front layer's, Rc the interface's contact resistance.
        ``mixed`` (None unless :attr:`mixed`): (K'_12, K'_12 of the front halves) for
        :meth:`~msph.numerics.conduction.Conduction.set_mixed`."""
        if self.single:
            _, _, kp, h_g = self.first.stage_properties(T, rho)
            return kp, h_g, None, None
        n = T.size
        kp, h_g = np.empty((n, 3)), np.empty(n)
        k_lo = np.empty((n, 3))
        split = np.zeros(n, dtype=np.uint8)
        k12, k12_lo = (np.zeros(n), np.zeros(n)) if self.mixed else (None, None)

        def props(p, sel, r):
            _, _, k, hg = self.materials[p].stage_properties(T[sel], r)
            kd, off = self.common(p, k)
            return kd, (0.0 if off is None else off), hg

        for g, sel in self._groups(None):
            if g >= 0:
                kp[sel], off, h_g[sel] = props(g, sel, rho[sel])
                k_lo[sel] = kp[sel]
                if self.mixed:
                    k12[sel] = k12_lo[sel] = off
                continue
            j = -1 - g
            ra, rb = self._half_densities(j, chi, sel)
            (ka, oa, ga), (kb, ob, gb) = props(j, sel, ra), props(j + 1, sel, rb)
            kp[sel], k_lo[sel] = kb, ka
            if self.mixed:
                k12[sel], k12_lo[sel] = ob, oa
            split[sel] = 1
            h_g[sel] = self._blend(j, ga, gb)
        return kp, h_g, (k_lo, split, self.contact_at), (None if k12 is None else (k12, k12_lo))

    def temperature(self, E, chi, rho, T, skip=None) -> int:
        """T from E in place (``skip``: particles left as they are); the most iterations."""
        if self.single:
            return energy.temperature(self.first, E, rho, T, skip)
        skip = np.zeros(T.size, dtype=bool) if skip is None else np.asarray(skip, dtype=bool)
        its = 0
        for p, m in enumerate(self.materials):
            its = max(its, energy.temperature(m, E, rho, T, skip | (self.part != p)))
        for j, idx in enumerate(self.interfaces):
            idx = idx[~skip[idx]]
            if idx.size:
                ra, rb = self._half_densities(j, chi, idx)
                T[idx], n = self._blend_temperature(j, E[idx], ra, rb, T[idx])
                its = max(its, n)
        return its

    def _blend_temperature(self, j, E, ra, rb, T):
        """Newton for (E_A(T, rho_A) + E_B(T, rho_B)) / 2 = E (dE/dT = mean of rho cp > 0)."""
        a, b = self.materials[j], self.materials[j + 1]
        T = np.array(T, dtype=np.float64)
        for n in range(1, 101):
            f = self._blend(j, energy.energy_density(a, T, ra), energy.energy_density(b, T, rb)) - E
            df = self._blend(j, ra * a.cp(T, ra), rb * b.cp(T, rb))
            step = f / df
            T_new = np.clip(T - step, 0.5 * T, 2.0 * T)
            done = np.abs(T_new - T) <= 1e-13 * T
            T = T_new
            if done.all():
                return T, n
        raise RuntimeError(f"the temperature of the particles on interface {j} did not converge")

    def initial_temperatures(self, temps: list[float]) -> np.ndarray:
        """T of every particle at the start from the layers' initial temperatures: an
        interface particle holds the energy of its two halves (each at its layer's)."""
        T = np.empty(self.part.size)
        T[self.part >= 0] = np.asarray(temps)[self.part[self.part >= 0]]
        for j, idx in enumerate(self.interfaces):
            if not idx.size:
                continue
            a, b = self.materials[j], self.materials[j + 1]
            ra, rb = np.full(idx.size, a.virgin.density), np.full(idx.size, b.virgin.density)
            E = self._blend(j, energy.energy_density(a, np.full(idx.size, temps[j]), ra),
                            energy.energy_density(b, np.full(idx.size, temps[j + 1]), rb))
            T[idx] = self._blend_temperature(j, E, ra, rb, np.full(idx.size, 0.5 * (temps[j] + temps[j + 1])))[0]
        return T

    def eta_source(self, T, rho_dot, h_g):
        """(hbar_0 - hbar_eta) drho/dt (one material; a layered body has eta = 0)."""
        return energy.eta_source(self.first, T, rho_dot, h_g) if self.single else None

    # -- what the checks read ------------------------------------------------------------------
    def table_range(self) -> tuple[float, float]:
        lo, hi = -np.inf, np.inf
        for m in self.materials:
            a, b = m.table_range()
            lo, hi = max(lo, a), min(hi, b)
        return lo, hi

    def reference_conductivities(self, temps: list[float]) -> np.ndarray:
        """(layers, 3): each layer's conductivities in the common frame (the diagonal),
        virgin, at its temperature ``temps[l]``."""
        out = np.empty((len(self.materials), 3))
        for p, (m, T) in enumerate(zip(self.materials, temps)):
            k = m.stage_properties(np.array([float(T)]), np.array([m.virgin.density]))[2][0]
            out[p] = self.common(p, k)[0]
        return out

    def extremes(self, T) -> list[tuple[np.ndarray, float, float]]:
        """Per layer over the temperatures T, virgin and char: (the common-frame diagonal of
        M diag(k_max) M^T (3,), its K'_12, the smallest rho cp), k_max the largest principal
        conductivities. M diag(k_max) M^T - K'(T) = M diag(k_max - k(T)) M^T is positive
        semidefinite for every state between the phases: the tensor bounds every one of them."""
        out = []
        for p, m in enumerate(self.materials):
            kmax = np.array([max(float(np.max(m.virgin.k[a](T))), float(np.max(m.char.k[a](T)))) for a in range(3)])
            kd, off = self.common(p, kmax)
            rc = min(float(np.min(m.virgin.density * m.virgin.cp(T))), float(np.min(m.char.density * m.char.cp(T))))
            out.append((np.asarray(kd, dtype=np.float64), 0.0 if off is None else float(off), rc))
        return out


def _in_plane_isotropic(m: Material) -> bool:
    """k1 and k2 the same (constants or tables) in both phases: a turn about z changes nothing."""
    def same(a, b):
        return (a.T is None and b.T is None and a.v == b.v) or (
            a.T is not None and b.T is not None and np.array_equal(a.T, b.T) and np.array_equal(a.v, b.v))
    return all(same(ph.k[0], ph.k[1]) for ph in (m.virgin, m.char))
