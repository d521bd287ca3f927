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

The principal conductivities of all layers are given in one frame, the first layer's (the
conduction operator has one); a layer whose axes are the first's turned by a quarter turn about
z (0/90, +45/-45) has k1 and k2 swapped in it (:attr:`Body.perm`). The case refuses other
combinations (``Case._layer_problems``).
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
        # the layers' principal axes in the first layer's frame (a signed permutation)
        R0 = materials[0].rotation
        self.perm: list[np.ndarray | None] = []
        for m in materials:
            M = np.abs(R0.T @ m.rotation)
            p = np.argmax(M, axis=1)
            if not (np.allclose(np.sort(M, axis=1), [[0, 0, 1]] * 3, atol=1e-9)
                    and sorted(p) == [0, 1, 2]):
                raise ValueError(f"material {m.name!r}: its principal axes are not those of "
                                 f"{materials[0].name!r} up to quarter turns")
            self.perm.append(None if (p == [0, 1, 2]).all() else p)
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
        """(principal conductivities (N, 3) in the first layer's frame, h_g (N,), halves) for
        the energy equation's stage. ``halves`` (None for one material): (k_lo, split, Rc) for
        :meth:`msph.numerics.conduction.Conduction.set_halves`: an interface particle's k is
        the back layer's, k_lo the front layer's, Rc the interface's contact resistance."""
        if self.single:
            _, _, kp, h_g = self.first.stage_properties(T, rho)
            return kp, h_g, None
        n = T.size
        kp, h_g = np.empty((n, 3)), np.empty(n)
        k_lo = np.empty((n, 3))
        split = np.zeros(n, dtype=np.uint8)

        def props(p, sel, r):
            _, _, k, hg = self.materials[p].stage_properties(T[sel], r)
            return (k if self.perm[p] is None else k[:, self.perm[p]]), hg

        for g, sel in self._groups(None):
            if g >= 0:
                kp[sel], h_g[sel] = props(g, sel, rho[sel])
                k_lo[sel] = kp[sel]
                continue
            j = -1 - g
            ra, rb = self._half_densities(j, chi, sel)
            (ka, ga), (kb, gb) = props(j, sel, ra), props(j + 1, sel, rb)
            kp[sel], k_lo[sel] = kb, ka
            split[sel] = 1
            h_g[sel] = self._blend(j, ga, gb)
        return kp, h_g, (k_lo, split, self.contact_at)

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
        """(layers, 3): each layer's principal conductivities in the common frame, virgin, at
        its temperature ``temps[l]``."""
        out = np.empty((len(self.materials), 3))
        for p, (m, T) in enumerate(zip(self.materials, temps)):
            k = m.stage_properties(np.array([float(T)]), np.array([m.virgin.density]))[2][0]
            out[p] = k if self.perm[p] is None else k[self.perm[p]]
        return out

    def in_common_frame(self):
        """(material, the indices of its principal k in the first layer's frame) per layer."""
        return [(m, np.arange(3) if p is None else p) for m, p in zip(self.materials, self.perm)]
