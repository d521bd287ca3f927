"""The whole time step in one call of the C++ core (cpp/stage.hpp), for runs of steps.

:meth:`msph.solver.Simulation.step` is written in Python as a sequence of the core's loops
(kinetics, mixture properties, conduction, boundary heat, gas, T from E, exact sums), each
called with numpy arrays: about 40 calls a step, which for a small body (a 1-D column of a
few hundred particles) cost far more than the arithmetic. :class:`FusedStage` hands the
core the same loops in the same order, once, and advances the state there for a run of
steps, without returning to Python in between: the results are the Python stage's bit for
bit (``tests/test_stage.py`` runs every case both ways and compares every array).

It covers what the core's step holds (:func:`unsupported`): one material on a uniform
lattice with its principal axes along the body's, eta = 0, the local operator (not the
paper's algorithm), on any number of MPI ranks (the core calls back for the halo exchanges
and the exact reductions, which stay Python's: :meth:`FusedStage._exchange`,
:meth:`FusedStage._reduce`); the laser (the beam's intensity at the column fronts computed
here for every stage of the run, :class:`msph.physics.laser.Laser`) and ablation fronts held at
T_abl. A run of steps stops after a step where an ablation front may reach the criterion,
fall back or leave; :meth:`Simulation.ablate` then acts in Python and the run goes on (the
core sees the new fronts: :meth:`FusedStage.sync`). Every other case takes the Python stage,
which is also the reference the tests compare with.
"""

from __future__ import annotations

import weakref

import numpy as np

from .. import _core
from ..physics.material import R_GAS, SIGMA_SB


def unsupported(sim) -> str | None:
    """Why ``sim``'s steps cannot be run by the core's stage (None: they can)."""
    case, body = sim.case, sim.body
    Rd = np.asarray(sim.Rd)
    reasons = [
        (sim.rebuild == "every-step", "the paper's algorithm (rebuild = 'every-step')"),
        (not body.single, "layers"),
        (sim.depth is not None, "graded layers"),
        (body.mixed, "turned plies"),
        (body.first.eta != 0.0, "eta != 0"),
        (not np.all((Rd == 0.0) | (np.abs(Rd) == 1.0)), "principal axes turned against the body's"),
    ]
    why = [w for bad, w in reasons if bad]
    return ", ".join(why) if why else None


def _table(prop) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in prop.core_table())


class FusedStage:
    """The core's :class:`Stepper` set up from a Simulation (its operator, material, faces,
    columns); :meth:`run` advances the Simulation's state in place."""

    #: steps of one call of the core with a laser (see :meth:`run`)
    LASER_CHUNK = 16

    def __init__(self, sim):
        # (a proxy: the Simulation owns this stage, and a reference back would make the two a
        # cycle, freed only by the garbage collector -- a finished run's arrays kept until then)
        self.sim = weakref.proxy(sim)
        m = sim.body.first
        b = sim.boundary
        heun = sim.case.time.scheme != "euler"
        self.core = _core.Stepper(sim.cond._core, len(m.reactions), heun)
        props = [m.virgin.cp, m.char.cp, *m.virgin.k, *m.char.k, m.gas_h,
                 m.virgin.cp, m.char.cp, m.virgin.emissivity, m.char.emissivity]
        tabs = [_table(p) for p in props]
        scalars = np.array([m.virgin.h_ref, m.char.h_ref, m.T_ref, m.virgin.density, m.char.density])
        reactions = np.array([[r.drho, r.A, r.E, r.m, r.n, r.T_onset] for r in m.reactions],
                             dtype=np.float64).reshape(len(m.reactions), 6)
        self.core.set_material([t[0] for t in tabs], [t[1] for t in tabs], [t[2] for t in tabs], scalars,
                               reactions, R_GAS)
        self.sync()
        las = sim.laser
        if las is not None:
            opt = [_table(p)[:2] for p in (m.virgin.absorptance, m.char.absorptance,
                                           m.virgin.extinction or m.virgin.absorptance,
                                           m.char.extinction or m.char.absorptance)]
            self.core.set_laser(1 if las.mode == "surface" else 2, [o[0] for o in opt], [o[1] for o in opt])
        ab = sim.case.ablation
        if ab is not None:
            n = sim.box.size
            self.core.set_ablation(float(ab.temperature), np.nan if ab.tau_max is None else float(ab.tau_max),
                                   float(ab.latent_heat),
                                   np.ascontiguousarray(sim._cut_volume(np.arange(n)), dtype=np.float64),
                                   (sim._zidx < sim.box.shape[-1] - 1).astype(np.uint8))

    def sync(self) -> None:
        """Give the core the geometry as it is now: volumes, live particles, columns,
        prescribed temperatures and the flux faces' slots (at set-up and after a removal)."""
        sim = self.sim
        b = sim.boundary
        cols = sim.columns
        self.core.set_geometry(np.ascontiguousarray(sim.vol, dtype=np.float64),
                               np.ascontiguousarray(sim.lateral_area, dtype=np.float64),
                               b.dirichlet.astype(np.uint8), sim.alive.astype(np.uint8),
                               sim.owned.astype(np.uint8),
                               np.ascontiguousarray(cols._o, dtype=np.int64),
                               np.ascontiguousarray(cols._last, dtype=np.uint8), int(cols.front.size),
                               int(sim.box.size))
        empty = (np.zeros(1), np.zeros(1))
        face_T = [_table(p)[:2] if p is not None else empty for p in b._face_T]
        groups = [_table(p)[:2] for _, p in b.dirichlet_groups]
        self.core.set_dirichlet([f[0] for f in face_T], [f[1] for f in face_T],
                                [int(p is not None) for p in b._face_T],
                                [np.ascontiguousarray(ids, dtype=np.int64) for ids, _ in b.dirichlet_groups],
                                [g[0] for g in groups], [g[1] for g in groups])
        s = b.slots
        nf = 2 * sim.dim
        flux = [_table(b._flux[f])[:2] if f in b._flux else empty for f in range(nf)]
        # body axis a lies along the principal axis kaxis[a] (|Rd[a]| a unit vector: unsupported())
        kaxis = [int(np.argmax(np.abs(np.asarray(sim.Rd)[a]))) for a in range(sim.dim)]
        self.core.set_slots(np.ascontiguousarray(s["particle"], dtype=np.int64),
                            np.ascontiguousarray(s["face"], dtype=np.int64),
                            np.ascontiguousarray(s["area"], dtype=np.float64),
                            np.ascontiguousarray(s["h_conv"], dtype=np.float64),
                            np.ascontiguousarray(s["T_inf"], dtype=np.float64),
                            s["radiation"].astype(np.uint8),
                            np.ascontiguousarray(s["targets"], dtype=np.int64).reshape(s["particle"].size, -1)
                            if s["particle"].size else np.full((0, 1), -1, dtype=np.int64),
                            [f[0] for f in flux], [f[1] for f in flux], [int(f in b._flux) for f in range(nf)],
                            [np.ascontiguousarray(f, dtype=np.float64) for f in b.fractions], kaxis, SIGMA_SB)

    def _exchange(self, arrays) -> None:
        """(MPI, called by the core) the ghosts of these per-particle arrays (views of the
        core's buffers) take their owners' values."""
        self.sim.comm.exchange(self.sim.part, arrays)

    def _reduce(self, terms, maxima):
        """(MPI, called by the core) the exactly rounded sum over every rank of each term
        array, and the element-wise maximum of ``maxima``: as the Python stage reduces them
        (:meth:`msph.parallel.Comm.sum`, ``max``)."""
        comm = self.sim.comm
        return comm.sum(*terms), comm.max(np.array(maxima))

    def _intensities(self, steps: int, dt: float, t_last):
        """The laser's intensity at the column fronts for every stage of the next ``steps``
        steps (rows: Euler one per step at its start, Heun two: at t and t + dt), the clock
        advanced as :meth:`Simulation.step` advances it; None without a laser."""
        sim = self.sim
        las = sim.laser
        if las is None:
            return None
        f, pts = sim.columns.front, sim.box.points
        heun = sim.case.time.scheme != "euler"
        rows = []
        t, k = sim.t, sim.step_index
        for j in range(steps):
            rows.append(las.intensity_at(f, pts, t))
            if heun:
                rows.append(las.intensity_at(f, pts, t + dt))
            t = t_last if (j == steps - 1 and t_last is not None) else ((k + 1) * dt if t == k * dt else t + dt)
            k += 1
        return np.ascontiguousarray(np.array(rows, dtype=np.float64).reshape(len(rows), f.size))

    def run(self, steps: int, dt: float, t_last: float | None = None, range_=None):
        """Up to ``steps`` steps of dt (the last ending at ``t_last`` if given); ``range_``:
        (lo, hi) to stop after a step whose live temperatures leave it. Returns the core's
        result: (done, status (0 all done, 1 the next step blew up, 2 left the range, 3 an
        ablation front may change: :meth:`Simulation.ablate` to act), the first bad
        particle, its T, the hottest finite T of that state, T_max, T_min, t, step index).
        With a laser at most :attr:`LASER_CHUNK` steps are run (status 0, fewer done)."""
        sim = self.sim
        if sim.laser is not None and steps > self.LASER_CHUNK:
            # the beam's intensities are computed ahead for the steps of a call: at most
            # LASER_CHUNK of them (a call may end early, at an ablation event)
            steps, t_last = self.LASER_CHUNK, None
        T = sim.T.copy()
        E = np.array(sim.E, dtype=np.float64)
        chi = np.array(sim.chi, dtype=np.float64).reshape(len(sim.body.first.reactions), sim.box.size)
        mdot = np.array(sim._mdot, dtype=np.float64)
        rho = np.empty(sim.box.size)
        ledger = np.array([sim.E_in, sim.E_lost, sim.E_gas, sim.E_laser])
        q_laser = np.array(sim._q_laser, dtype=np.float64)
        ablating = sim.case.ablation is not None
        e_abl = np.array(sim.e_abl, dtype=np.float64) if ablating else None
        clamped = sim.front_clamped.astype(np.uint8) if ablating else None
        lo, hi = range_ if range_ is not None else (-np.inf, np.inf)
        mpi = sim.comm.size > 1
        out = self.core.run(int(steps), float(dt), np.nan if t_last is None else float(t_last), range_ is not None,
                            float(lo), float(hi), T, E, chi, mdot, rho, ledger, float(sim.t), int(sim.step_index),
                            self._intensities(int(steps), float(dt), t_last), q_laser, clamped, e_abl,
                            self._exchange if mpi else None, self._reduce if mpi else None)
        if out[0] > 0:
            sim._T, sim.E, sim._mdot, sim._q_laser = T, E, mdot, q_laser
            if ablating:
                sim.e_abl = e_abl
            sim._rebind_chi(chi, rho)
            sim.E_in, sim.E_lost, sim.E_gas, sim.E_laser = (float(x) for x in ledger)
            sim.t, sim.step_index = float(out[7]), int(out[8])
        return out
