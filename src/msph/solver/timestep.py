"""The explicit time-step check of a Simulation (PHYSICS.md §7.1, §8): the stencil's Fourier
symbol for the conductivities that act, a Lanczos iteration where rows have two views, and a
rigorous Gershgorin bound for any conductivity field. Refuses an unstable dt with the largest
stable one."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..numerics import conduction
from ..case import CaseError
from ..physics.material import SIGMA_SB



@dataclass
class StabilityReport:
    dt_max: float  # largest stable explicit step for uniform properties (the refusal limit), s
    dt_any: float  # largest step the rigorous bound allows for any conductivity field, s
    rate: float  # fastest decay rate for uniform properties at the worst state, 1/s
    rate_bound: float  # rigorous bound on it for any conductivity field up to k_max, 1/s
    k_max: tuple[float, float, float]  # principal conductivities assumed, W/(m K)
    rho_cp_min: float  # J/(m^3 K)
    T_hot: float  # hottest temperature assumed (properties, linearised surface losses), K
    h_lin: float  # largest linearised surface loss coefficient, W/(m^2 K)
    scheme: str
    source: str = "the conduction stencil's Fourier symbol"  # what gives ``rate``

    def describe(self) -> str:
        ks = ", ".join(f"{k:.3g}" for k in self.k_max)
        loss = f", surface losses linearised at {self.h_lin:.3g} W/(m^2 K)" if self.h_lin > 0 else ""
        return (f"stable dt <= {self.dt_max:.4g} s (fastest decay rate {self.rate:.4g} 1/s: "
                f"{self.source} with k = ({ks}) W/(m K) and rho cp >= "
                f"{self.rho_cp_min:.4g} J/(m^3 K) up to {self.T_hot:.0f} K{loss}); for any "
                f"conductivity field, however rough, dt <= {self.dt_any:.4g} s (Gershgorin bound)")


class TimeStepCheck:
    """Mixin of :class:`msph.solver.Simulation` (its attributes are the Simulation's)."""

    def hottest_expected(self) -> float:
        """The highest temperature the time-step check assumes (K): time.stability_T_max if
        given, else the highest of the initial and prescribed temperatures, the ablation
        temperature, and the radiative equilibrium of the largest flux a face can receive
        (q_in + a I_peak = eps sigma (T^4 - T_inf^4): above it a surface only cools)."""
        case = self.case
        if case.time.stability_T_max is not None:
            return float(case.time.stability_T_max)
        mats = self.body.materials
        T = max(max(self.initial_temperatures), self.boundary.dirichlet_max())
        if case.ablation is not None:
            return max(T, case.ablation.temperature)
        q = 0.0
        for fi in self.boundary.flux_faces:
            bc = self.boundary.faces[self.boundary.face_list[fi]]
            fl = np.asarray(bc.flux, dtype=float)
            q_face = float(np.max(fl[..., 1] if fl.ndim == 2 else fl))
            if self.laser is not None and fi == 2 * (self.dim - 1):
                a = max(max(ph.absorptance.v if ph.absorptance.is_constant else ph.absorptance.v.max()
                            for ph in (m.virgin, m.char)) for m in mats)
                q_face += a * self.laser.peak
            q = max(q, q_face)
        if q > 0:
            eps = min(min(float(np.min(np.atleast_1d(m.virgin.emissivity.v))),
                          float(np.min(np.atleast_1d(m.char.emissivity.v)))) for m in mats)
            T_inf = max([self.boundary.faces[self.boundary.face_list[fi]].T_inf or case.initial_temperature
                         for fi in self.boundary.flux_faces] + [case.initial_temperature])
            radiating = self.boundary.has_radiation() and eps > 0
            if radiating:
                T = max(T, (q / (eps * SIGMA_SB) + T_inf**4) ** 0.25)
            else:  # no radiation: nothing bounds the surface but the tables; a generous guess
                T = max(T, 3000.0)
        return T

    def _assembled_rate(self, kmax, rho_cp: float, bound: np.ndarray, limit: int = 200_000) -> float:
        """The fastest decay rate of the assembled conduction operator for uniform k = kmax and
        rho cp (1/s): Lanczos on M^-1/2 L M^-1/2 (this rank's rows; the couplings to ghosts
        dropped, as if held fixed). Beyond ``limit`` rows: the rigorous bound instead."""
        import scipy.sparse.linalg as sla

        rows = np.flatnonzero(self.mine & ~self.boundary.dirichlet)
        if rows.size > limit or rows.size < 3:
            return float(bound[rows].max(initial=0.0))
        k = np.tile(np.asarray(kmax, dtype=np.float64), (self.box.size, 1))
        L = self.cond.matrix(k)[rows][:, rows]
        s = 1.0 / np.sqrt(self.vol[rows] * rho_cp)
        A = (L.multiply(s[:, None]).multiply(s[None, :])).tocsr()
        A = 0.5 * (A + A.T)
        lam = sla.eigsh(A, k=1, which="SA", tol=1e-6, return_eigenvectors=False, maxiter=20000)[0]
        return abs(float(lam)) * (1 + 1e-5)

    def _structure_spectrum(self, ext, limit: int = 200_000):
        """Layered or graded bodies: (most negative, largest) eigenvalue of M^-1/2 L M^-1/2
        (1/s) with every half cell at its layer's extremes (``Body.extremes``: the tensor of
        its largest principal k, smallest rho cp) on
        the mapped lattice of graded layers: Lanczos on this rank's rows (the couplings to
        ghosts dropped, as if held fixed), the largest over the ranks. None beyond ``limit``
        rows (on any rank). A largest eigenvalue above 0 is a growing mode of the stack."""
        import scipy.sparse.linalg as sla

        body = self.body
        rows = np.flatnonzero(self.mine & ~self.boundary.dirichlet)
        big = self.comm.max([0.0 if 3 <= rows.size <= limit else 1.0])[0] > 0
        if big:
            return None
        kl = np.array([e[0] for e in ext])
        rc = np.array([e[2] for e in ext])
        lf, lb = body.layer, body.back_layer  # the layers of the two halves
        n = self.box.size
        f_lo, f_hi = self._k_factor if self.depth is not None else (np.ones((n, 3)), np.ones((n, 3)))
        split = (body.part < 0).astype(np.uint8)
        if self.depth is not None:
            split |= self._split
        self.cond.set_halves(kl[lf] * f_lo, split, body.contact_at)
        if body.mixed:  # K'_12 is in-plane: the lateral factor of the mapping
            k12 = np.array([e[1] for e in ext])
            self.cond.set_mixed(k12[lb] * f_hi[:, 0], k12[lf] * f_lo[:, 0])
        L = self.cond.matrix(kl[lb] * f_hi)[rows][:, rows]
        sc = 1.0 / np.sqrt(self.vol[rows] * np.minimum(rc[lf], rc[lb])[rows])
        A = (L.multiply(sc[:, None]).multiply(sc[None, :])).tocsr()
        A = 0.5 * (A + A.T)
        lo = float(sla.eigsh(A, k=1, which="SA", tol=1e-6, return_eigenvectors=False, maxiter=20000)[0])
        try:  # the top of the spectrum clusters near 0: a growing mode stands out fast, else stop
            hi = float(sla.eigsh(A, k=1, which="LA", tol=1e-8, return_eigenvectors=False, maxiter=3000)[0])
        except sla.ArpackNoConvergence as exc:
            hi = float(np.max(exc.eigenvalues, initial=0.0))
        lo_all, hi_all = self.comm.max([abs(lo), hi])
        return -float(lo_all), float(hi_all)

    def _graded_rates(self, ext, spectrum):
        """Graded layers (:class:`msph.numerics.geometry.DepthMap`): (fastest decay rate for
        each layer's uniform properties, the rigorous bound per row, problems). On the mapped
        lattice a segment of stretch s in layer l acts with k' = k_l (s, s, 1/s) (lateral,
        lateral, z) and rho cp' = s rho cp_l. The rate: up to 200,000 rows the assembled
        operator's (Lanczos) with every half cell at its layer's extremes, the step's real
        limit (tests/test_grading.py); beyond, the largest of the stencil symbol's over the
        segments, which overstates it (the finest spacing is only a few planes thick: by 16 % for
        the test's 2-D body). Without the assembled operator the symbols also look for growing
        modes (a segment's uniform lattice; they overstate them for thin layers, which the
        assembled operator's largest eigenvalue decides). The bound takes per row the largest k'
        of the segments its stencil reaches and its own cell's smallest rho cp."""
        depth, body = self.depth, self.body
        zc = np.abs(np.asarray(self.Rd)[-1])
        on_z = zc > 1 - 1e-12
        nz = self.box.shape[-1]
        # the layer of each segment (between planes k and k + 1): that of the back half of plane k
        first = np.arange(nz - 1)  # the window's first column: particle k is on plane k
        seg_layer = body.back_layer[first]
        s = depth.stretch
        kseg = np.array([ext[l][0] for l in seg_layer]) * np.where(on_z, 1.0 / s[:, None], s[:, None])
        lf, lb = body.layer, body.back_layer  # the layers of each particle's two halves
        rc = np.array([e[2] for e in ext])
        rc_i = np.minimum(rc[lf], rc[lb])
        problems, symbol = [], 0.0
        for key in sorted(set(zip(seg_layer.tolist(), np.round(s, 12).tolist()))):
            l, sk = key
            k_m = ext[l][0] * np.where(on_z, 1.0 / sk, sk)
            k12 = ext[l][1] * sk  # in-plane: the lateral factor
            grow = conduction.symbol_max(self.stencil, k_m, self.Rd, k12=k12)
            scale = abs(conduction.symbol_max(self.stencil, -k_m, self.Rd, k12=-k12))
            symbol = max(symbol, scale / (ext[l][2] * sk))
            if grow > 1e-9 * scale and not problems and spectrum is None:
                problems.append(
                    f"layers: the conduction stencil has a growing mode (symbol {grow:.3g} > 0) in "
                    f"{body.materials[l].name!r} where its spacing along z is {sk:.3g} times the geometry's "
                    f"(the mapped lattice's conductivities {k_m.tolist()} W/(m K)), whatever the "
                    f"time step; keep the layers' spacings closer to the lateral spacing, or change "
                    f"geometry.kernel or geometry.h_over_dx")
        # rigorous: per row the largest k' of the segments within the stencil's reach along z
        R = int(self.stencil.reach[-1]) + 1
        if body.mixed:  # |K'_12| <= sqrt(K'_11 K'_22) (positive semidefinite): a fourth bound
            kseg = np.column_stack([kseg, np.sqrt(kseg[:, 0] * kseg[:, 1])])
        kz = np.array([kseg[max(0, k - R): min(nz - 1, k + R)].max(axis=0) for k in range(nz)])
        vxi = self._volumes(xi=True)
        # positive_rate divides by the operator's (xi) volume; M_i = V_i rho cp_i (physical)
        live = self.vol > 0
        bound = np.zeros(self.box.size)
        bound[live] = (2.0 * self.cond.positive_rate(kz[self._zidx])[live] * vxi[live]
                       / (self.vol[live] * rc_i[live]))
        if spectrum is not None:
            symbol = abs(spectrum[0]) * (1 + 1e-5)
            source = "the assembled operator of the graded layers (Lanczos)"
        else:
            symbol = float(self.comm.max([symbol])[0])
            source = "the largest of the graded layers' stencil symbols"
        return symbol, bound, problems, source

    def check_time_step(self, force: bool) -> StabilityReport:
        """The explicit limit dt <= 2 / (fastest decay rate) (Euler and Heun alike) of the
        linearised step at the worst state the body can reach up to :meth:`hottest_expected`:
        the largest principal conductivities, the smallest heat capacity, the surface losses
        linearised there (h_c + 4 eps sigma T^3, Gershgorin over the face slots). Two rates:
        for uniform properties the most negative value of the conduction stencil's Fourier
        symbol (exact for the folded box: the refusal limit ``dt_max``), and a rigorous bound
        for any conductivity field below k_max (``dt_any``, a warning): L = L+ + L- (positive
        and negative pair weights) with L- positive semidefinite, so |lambda| <= the
        Gershgorin radius of L+, max_i 2 sum_j G+_ij / (V_i rho cp)."""
        case = self.case
        body = self.body
        mats = body.materials
        T_init = min(self.initial_temperatures)
        T_lo = min(T_init, self.boundary.dirichlet_max() if self.boundary.has_dirichlet else T_init)
        T_hot = max(self.hottest_expected(), T_lo)
        T = np.linspace(T_lo, T_hot, 400)
        nodes = [p.T for m in mats for p in (m.virgin.cp, m.char.cp, *m.virgin.k, *m.char.k) if p.T is not None]
        if nodes:
            allT = np.concatenate(nodes)
            T = np.unique(np.concatenate([T, allT[(allT >= T_lo) & (allT <= T_hot)]]))
        # the largest conductivities (in the common frame of the layers) and smallest heat
        # capacity of any layer
        ext = body.extremes(T)
        kmax = np.max([e[0] for e in ext], axis=0)
        rho_cp = min(e[2] for e in ext)
        problems = []
        source = "the conduction stencil's Fourier symbol"
        # layers: the assembled operator with every layer at its extremes (the rate, and
        # whether the stack has a growing mode)
        layered = not self.body.single or self.depth is not None
        spectrum = self._structure_spectrum(ext) if layered else None
        if self.depth is not None:  # graded layers: the mapped lattice, segment by segment
            symbol, bound, problems, source = self._graded_rates(ext, spectrum)
        else:
            # rigorous, any field below kmax: |lambda| <= Gershgorin of the positive part
            # (turned plies: |K'_12| <= sqrt(K'_11 K'_22), a fourth bound)
            kb = np.append(kmax, max(math.sqrt(e[0][0] * e[0][1]) for e in ext)) if body.mixed else kmax
            bound = 2.0 * self.cond.positive_rate(kb) / rho_cp
            # uniform properties: the folded lattice operator's spectrum lies in the range of the
            # interior stencil's Fourier symbol (exact for a box)
            symbol = abs(conduction.symbol_max(self.stencil, -kmax, self.Rd)) / rho_cp
            if body.mixed and spectrum is None:  # a turned ply's tensor need not lie below
                # diag(kmax): its own symbol
                symbol = max([symbol] + [abs(conduction.symbol_max(self.stencil, -k_l, self.Rd, k12=-k12)) / rho_cp
                                         for k_l, k12, _ in ext])
            if spectrum is not None:  # the layers' own extremes, not all of them everywhere
                symbol = abs(spectrum[0]) * (1 + 1e-5)
                source = "the assembled operator of the layers (Lanczos)"
        if spectrum is not None and spectrum[1] > 1e-6 * abs(spectrum[0]) and spectrum[1] * case.time.end > 6.9:
            cause = ("the MSPH stencil cannot follow the contrast of conductivities between these layers; "
                     "give thin layers more planes (their own spacing), or reduce the contrast")
            if self.depth is not None and self.dim > 1:
                # graded planes: on the mapped lattice conduction along z is k_z / s and across
                # it s k (DepthMap), so planes much finer or coarser than the lateral spacing
                # are an anisotropy the stencil may not follow, in a single material too
                dz = np.diff(self.depth.planes)
                cause = (f"the MSPH stencil cannot follow this stack: its planes are {dz.min():.3g} to "
                         f"{dz.max():.3g} m apart against a lateral spacing of {self.lattice.spacing[0]:.3g} m "
                         f"(on the lattice the computation runs on, whose z spacing is "
                         f"{self.depth.dxi:.3g} m, that is an anisotropy of the conductivities), or the "
                         f"contrast of conductivities between its layers; bring the finest and the coarsest "
                         f"spacings along z closer to the lateral spacing, or reduce the contrast")
            problems.append(
                f"layers: the conduction operator of this stack has a growing mode (rate {spectrum[1]:.3g} "
                f"1/s, {spectrum[1] / abs(spectrum[0]):.2g} of the fastest decay: a round-off error would "
                f"grow by a factor e^{spectrum[1] * case.time.end:.3g} by time.end), whatever the time "
                f"step: {cause} (docs/numerics.md)")
        # (every rank decides alike: the ranks' rates differ, their largest is the limit)
        two_views = self.comm.max([float(self.cond.averaged.any())])[0] > 0
        if two_views and not layered:
            # rows whose folds are not mirror symmetric (plies whose principal axes are not
            # along a face) take the larger view of each pair: stiffer than the symbol says.
            # Their spectrum, from the assembled operator (Lanczos), or the bound if too big
            symbol = max(symbol, self._assembled_rate(kmax, rho_cp, bound))
        elif two_views and spectrum is None:
            # layers with too many rows for the assembled operator, and such rows: the symbols
            # can understate the rate (a [45/-45] stack on an in-plane isotropic ply: 1718
            # against 2033 1/s), the rigorous bound does not
            own = self.mine & ~self.boundary.dirichlet
            g = float(self.comm.max([bound[own].max(initial=0.0)])[0])
            if g > symbol:
                symbol, source = g, ("the rigorous bound (plies turned against a face, too many rows "
                                     "for the assembled operator)")
        symbol = float(self.comm.max([symbol])[0])
        # linearised surface losses: a slot's loss h A (T_slot - T_inf), h = d(loss)/dT, goes to
        # its targets in the face fractions F_m: row i's Gershgorin share sum F_m h A / V_i
        s = self.boundary.slots
        h_lin = 0.0
        loss = np.zeros(self.box.size)
        if s["particle"].size:
            eps_max = max(max(float(np.max(np.atleast_1d(m.virgin.emissivity.v))),
                              float(np.max(np.atleast_1d(m.char.emissivity.v)))) for m in mats)
            h = s["h_conv"] + np.where(s["radiation"], 4.0 * eps_max * SIGMA_SB * T_hot**3, 0.0)
            h_lin = float(h.max(initial=0.0))
            tg = s["targets"]
            axis = s["face"] // 2
            for mm in range(tg.shape[1]):
                ok = tg[:, mm] >= 0
                F = np.array([abs(self.fractions[a][mm]).sum() if mm < self.fractions[a].shape[0] else 1.0
                              for a in axis[ok]])
                last = ok & ((mm + 1 >= tg.shape[1]) | (tg[:, min(mm + 1, tg.shape[1] - 1)] < 0))
                F = np.where(last[ok], np.maximum(F, 1.0 if mm == 0 else F), F)
                np.add.at(loss, tg[ok, mm], F * h[ok] * s["area"][ok] / (self.vol[tg[ok, mm]] * rho_cp))
        own = self.mine & ~self.boundary.dirichlet
        worst_bound, worst_loss = self.comm.max([(bound + loss)[own].max(initial=0.0), loss[own].max(initial=0.0)])
        rate = symbol + float(worst_loss)
        dt_max = 2.0 / rate if rate > 0 else math.inf
        dt_any = 2.0 / float(worst_bound) if worst_bound > 0 else math.inf
        report = StabilityReport(dt_max, min(dt_any, dt_max), rate, float(worst_bound), tuple(float(k) for k in kmax),
                                 rho_cp, T_hot, h_lin, case.time.scheme, source)
        # a growing mode of the stencil for the conductivities of one layer (of each layer)
        for m, (k_l, k12, _) in zip(mats, ext) if self.depth is None and spectrum is None else []:
            k_m = kmax if len(mats) == 1 else k_l
            grow = conduction.symbol_max(self.stencil, k_m, self.Rd, k12=k12)
            scale = abs(conduction.symbol_max(self.stencil, -k_m, self.Rd, k12=-k12))  # |most negative|
            if grow > 1e-9 * scale:
                problems.append(
                    f"geometry: the conduction stencil has a growing mode (symbol {grow:.3g} > 0) with "
                    f"k = {k_m.tolist()} W/(m K){'' if len(mats) == 1 else f' (material {m.name!r})'}, "
                    f"whatever the time step; change geometry.kernel or geometry.h_over_dx "
                    f"(cubic_spline 1.1-1.25, wendland_c2 1.2-1.5), or the anisotropy")
                break
        if case.time.dt > dt_max:
            problems.append(f"time.dt: {case.time.dt:g} s is unstable: {report.describe()}; "
                            f"use time.dt <= {dt_max:.4g}")
        if problems and not force:
            raise CaseError(problems, case.name)
        # one warning channel (the driver's too): the command line prints them as "warning: ..."
        if problems and self.comm.rank == 0:
            for p in problems:
                warnings.warn(f"{p} (going on anyway: --force)", stacklevel=2)
        elif case.time.dt > report.dt_any and self.comm.rank == 0:
            warnings.warn(f"time.dt = {case.time.dt:g} s is stable for uniform properties (dt <= "
                          f"{dt_max:.4g} s) but above the bound that holds for any conductivity field "
                          f"({report.dt_any:.4g} s); a body with sharp, thin high-conductivity features "
                          f"may need the smaller step", stacklevel=2)
        return report
