"""Domain decomposition over MPI ranks and the communication of a run.

Python owns communication, C++ owns the loops: the core never sees MPI. A run on N ranks
splits the box's particle *columns* (the lines along the beam, z) over the ranks, so that
every column -- the laser absorption and the gas-flux integral run along it -- lies whole
on one rank. Each rank computes a :class:`Simulation <msph.solver.Simulation>` on its
*window*: its own columns plus ``ghost_width`` columns of its neighbours' on every side.
The ghosts make every neighbour of an own particle (and every lattice neighbour that the
ablation bookkeeping reads) local; their values are refreshed from their owners after every
stage by :meth:`Comm.exchange` (point-to-point, non-blocking, on one contiguous buffer per
neighbour rank, over a plan built once). Rows of ghosts are not assembled (the operators
skip them); what a ghost computes itself is a pointwise function of exchanged values, so it
is the owner's number.

Results do not depend on the number of ranks or threads, bit for bit:

* every own row sees the same neighbours, in the same (id) order, with the same weights as
  in a serial run (the window keeps the global id order);
* reductions (energy ledger, boundary and laser powers, mass loss) are *exactly rounded*
  sums (:meth:`Comm.sum`: error-free partials per rank, one rounding of the exact total),
  maxima are exact, and per-column quantities come from the column's owner.

Decomposition (:class:`Decomposition`): a px x py grid of rectangles of columns, px py = N,
chosen to minimise the cut length (the halo); cuts balanced by work (the neighbour count of
each column's particles, which is what the operator applications cost). A cloud that cannot
be cut this way (a 1-D column, more ranks than columns) is refused with a clear message.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import _core


class DecompositionError(ValueError):
    """The box cannot be split over this many ranks."""


# -- decomposition ---------------------------------------------------------------------------
def lattice_offsets(spacing, radius: float) -> np.ndarray:
    """Integer lattice offsets (k, d) with |offset * spacing| < radius: a particle's
    neighbours inside the box."""
    h = np.asarray(spacing, dtype=float)
    r = [int(math.floor(radius / s + 1e-9)) for s in h]
    grids = np.meshgrid(*[np.arange(-k, k + 1) for k in r], indexing="ij")
    off = np.stack([g.ravel() for g in grids], axis=1)
    return off[((off * h) ** 2).sum(axis=1) < radius**2]


def column_work(shape, spacing, radius: float) -> np.ndarray:
    """Neighbour count summed over each column's particles (array of the lateral shape):
    the cost of the operator applications, the largest part of a step."""
    d = len(shape)
    lat_shape = tuple(shape[:-1]) or (1,)
    work = np.zeros(lat_shape)
    nz = shape[-1]
    iz = np.arange(nz)
    for off in lattice_offsets(spacing, radius):
        zc = np.count_nonzero((iz + off[-1] >= 0) & (iz + off[-1] < nz))
        if d == 1:
            work[0] += zc
            continue
        vx = np.arange(shape[0]) + off[0]
        mx = ((vx >= 0) & (vx < shape[0])).astype(float)
        if d == 2:
            work += mx * zc
        else:
            vy = np.arange(shape[1]) + off[1]
            my = ((vy >= 0) & (vy < shape[1])).astype(float)
            work += mx[:, None] * my[None, :] * zc
    return work


def balanced_cuts(weights: np.ndarray, parts: int) -> np.ndarray:
    """Cut positions 0 = c_0 < c_1 < ... < c_parts = len(weights) splitting a row of weights
    into contiguous pieces of (nearly) equal sum, each at least one entry wide."""
    n = weights.size
    if parts > n:
        raise DecompositionError(f"cannot cut {n} columns into {parts} pieces")
    cum = np.cumsum(weights)
    total = cum[-1]
    cuts = [0]
    for k in range(1, parts):
        c = int(np.searchsorted(cum, total * k / parts)) + 1  # the piece ends after the crossing
        # round to the nearer side of the crossing column
        if c - 1 >= 1 and abs(cum[c - 2] - total * k / parts) < abs(cum[c - 1] - total * k / parts):
            c -= 1
        c = max(c, cuts[-1] + 1)
        c = min(c, n - (parts - k))
        cuts.append(c)
    cuts.append(n)
    return np.asarray(cuts, dtype=np.int64)


@dataclass
class Part:
    """One rank's share: its window of the lattice and its communication plan."""

    rank: int
    owned_ranges: list[tuple[int, int]]  # lateral index ranges of its own columns
    ranges: list[tuple[int, int]]  # per axis: its window (own + ghost columns, all of z)
    ids: np.ndarray  # global ids of the window's particles (ascending)
    owned: np.ndarray  # bool per window particle
    owner: np.ndarray  # rank owning each window particle
    recv: dict[int, np.ndarray] = field(default_factory=dict)  # rank -> window idx of its ghosts
    send: dict[int, np.ndarray] = field(default_factory=dict)  # rank -> own idx it holds as ghosts

    @property
    def ghosts(self) -> np.ndarray:
        return np.flatnonzero(~self.owned)

    @property
    def halo_size(self) -> int:
        """Ghost particles received per exchange of one field."""
        return int(sum(v.size for v in self.recv.values()))

    def local_of(self, gids: np.ndarray, shape) -> np.ndarray:
        """Window index of each global id that lies in the window (others dropped)."""
        g = np.asarray(gids, dtype=np.int64)
        if g.size == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.unravel_index(g, shape)
        inside = np.ones(g.size, dtype=bool)
        loc = []
        for a, (lo, hi) in enumerate(self.ranges):
            inside &= (idx[a] >= lo) & (idx[a] < hi)
            loc.append(idx[a] - lo)
        wshape = tuple(hi - lo for lo, hi in self.ranges)
        return np.ravel_multi_index(tuple(x[inside] for x in loc), wshape).astype(np.int64)


class Decomposition:
    """Columns of a lattice box over ``nranks`` ranks (see the module docstring).

    ``shape``: lattice nodes per axis (depth last), ``spacing`` (m), ``radius``: the kernel
    support (m). ``ghost_width[a]`` lateral lattice layers of ghosts: the neighbours of an
    own particle reach ``floor(radius / spacing)`` layers; one more keeps the lattice
    neighbours of those (the ablation's exposure and cell volumes) local too."""

    def __init__(self, shape, spacing, radius: float, nranks: int):
        self.shape = tuple(int(k) for k in shape)
        self.dim = len(self.shape)
        self.nranks = int(nranks)
        spacing = np.asarray(spacing, dtype=float)
        lat = self.shape[:-1]
        self.ghost_width = [int(math.floor(radius / spacing[a] + 1e-9)) + 1 for a in range(len(lat))]
        work = column_work(self.shape, spacing, radius)
        self.work = work
        ncols = int(np.prod(lat)) if lat else 1
        if self.nranks < 1:
            raise DecompositionError("the number of ranks must be at least 1")
        if self.nranks > 1 and self.dim == 1:
            raise DecompositionError(
                f"a 1-D case is a single column along the beam, which is never split over ranks "
                f"(the laser and gas-flux integrals run along it): run it on 1 rank, not {self.nranks}")
        if self.nranks > ncols:
            raise DecompositionError(
                f"{self.nranks} ranks for {ncols} particle columns ({' x '.join(map(str, lat))}): every "
                f"rank needs at least one whole column along the beam; use at most {ncols} ranks or "
                f"more particles across the beam (geometry.counts)")
        nx = lat[0] if lat else 1
        ny = lat[1] if len(lat) > 1 else 1
        best = None
        for px in range(1, self.nranks + 1):
            if self.nranks % px:
                continue
            py = self.nranks // px
            if px > nx or py > ny:
                continue
            cut = (px - 1) * ny + (py - 1) * nx  # cut length in columns ~ halo
            if best is None or cut < best[0]:
                best = (cut, px, py)
        if best is None:
            raise DecompositionError(
                f"{self.nranks} ranks cannot form a grid of rectangles over {nx} x {ny} columns; "
                f"use a number of ranks that factors as px * py with px <= {nx}, py <= {ny}")
        _, px, py = best
        self.grid = (px, py)
        w2 = work.reshape(nx, ny)
        xcuts = balanced_cuts(w2.sum(axis=1), px)
        self.rects: list[tuple[int, int, int, int]] = []
        owner = np.zeros((nx, ny), dtype=np.int64)
        for i in range(px):
            x0, x1 = int(xcuts[i]), int(xcuts[i + 1])
            ycuts = balanced_cuts(w2[x0:x1].sum(axis=0), py)
            for j in range(py):
                y0, y1 = int(ycuts[j]), int(ycuts[j + 1])
                owner[x0:x1, y0:y1] = len(self.rects)
                self.rects.append((x0, x1, y0, y1))
        self.owner_of_column = owner  # (nx, ny)

    def rank_of(self, gids: np.ndarray) -> np.ndarray:
        """Owning rank of each global particle id."""
        idx = np.unravel_index(np.asarray(gids, dtype=np.int64), self.shape)
        if self.dim == 1:
            return np.zeros(np.size(gids), dtype=np.int64)
        ix = idx[0]
        iy = idx[1] if self.dim == 3 else np.zeros_like(ix)
        return self.owner_of_column[ix, iy]

    def _window(self, r: int):
        x0, x1, y0, y1 = self.rects[r]
        lat = self.shape[:-1]
        own = [(x0, x1), (y0, y1)][: len(lat)]
        win = [(max(0, lo - g), min(n, hi + g)) for (lo, hi), g, n in zip(own, self.ghost_width, lat)]
        return own, win + [(0, self.shape[-1])]

    def _ids(self, ranges) -> np.ndarray:
        sub = [np.arange(lo, hi) for lo, hi in ranges]
        grids = np.meshgrid(*sub, indexing="ij")
        return np.ravel_multi_index(tuple(g.ravel() for g in grids), self.shape).astype(np.int64)

    def part(self, r: int) -> Part:
        """Rank r's window and plan (computable on any rank: no communication)."""
        own, win = self._window(r)
        ids = self._ids(win)
        owner = self.rank_of(ids)
        p = Part(r, own, win, ids, owner == r, owner)
        for s in range(self.nranks):
            if s == r:
                continue
            mine = np.flatnonzero(owner == s)
            if mine.size:
                p.recv[s] = mine
            _, swin = self._window(s)
            theirs = self._ids(swin)
            want = theirs[self.rank_of(theirs) == r]  # my particles in s's window
            if want.size:
                p.send[s] = p.local_of(want, self.shape)
        return p

    def halo_table(self, fields_per_step: int) -> list[dict]:
        """Per rank: own particles, ghosts, halo bytes per step (``fields_per_step`` doubles
        per ghost per step) and, for comparison, the bytes per step an all-gather of the same
        fields of every particle (the paper's scheme) brings to each rank."""
        n = int(np.prod(self.shape))
        rows = []
        for r in range(self.nranks):
            p = self.part(r)
            rows.append({"rank": r, "own": int(p.owned.sum()), "ghosts": p.halo_size,
                         "neighbours": len(p.recv),
                         "halo_bytes": 8 * fields_per_step * p.halo_size,
                         "allgather_bytes": 8 * fields_per_step * (n - int(p.owned.sum()))})
        return rows


# -- communication ---------------------------------------------------------------------------
def _partials(a) -> np.ndarray:
    return _core.exact_partials(np.ascontiguousarray(np.asarray(a, dtype=np.float64).ravel()))


def _round_exact(parts: list[np.ndarray]) -> float:
    p = np.concatenate(parts) if parts else np.zeros(0)
    if not np.isfinite(p).all():
        return float(np.sum(p))
    return math.fsum(p)


class Comm:
    """The communication of a run on one rank: the serial stand-in for :class:`MPIComm`,
    with the same results (every reduction goes through the same exact arithmetic)."""

    rank = 0
    size = 1

    def __init__(self):
        self.stats = {"exchange_s": 0.0, "exchange_bytes": 0, "exchanges": 0, "reduce_s": 0.0}

    def exchange(self, part: Part, arrays) -> None:
        """Overwrite the ghosts of ``arrays`` (float64, particle axis last) with the owners'."""

    def allgather(self, obj) -> list:
        return [obj]

    def bcast(self, obj, root: int = 0):
        return obj

    def max(self, values) -> np.ndarray:
        """Element-wise maximum over the ranks (exact)."""
        return np.asarray(values, dtype=float)

    def sum(self, *arrays) -> list[float]:
        """Exactly rounded sum of each array over all ranks: independent of the number of
        ranks and of how the terms are split between them."""
        t0 = time.perf_counter()
        if self.size == 1:  # one C++ call: the same bits as math.fsum of the partials
            out = _core.exact_sums([np.ascontiguousarray(a, dtype=np.float64).ravel() for a in arrays])
        else:
            parts = self.allgather([_partials(a) for a in arrays])
            out = [_round_exact([p[q] for p in parts]) for q in range(len(arrays))]
        self.stats["reduce_s"] += time.perf_counter() - t0
        return out

    def union(self, ids: np.ndarray) -> np.ndarray:
        """Sorted union over the ranks of integer id arrays."""
        ids = np.asarray(ids, dtype=np.int64)
        if self.size == 1:
            return np.unique(ids)
        if self.max([float(ids.size)])[0] == 0:  # nothing anywhere (the usual case): one reduction
            return ids[:0]
        return np.unique(np.concatenate(self.allgather(ids)))

    def gather_arrays(self, gids: np.ndarray, arrays: dict, n: int, root: int = 0) -> dict | None:
        """Assemble per-particle arrays (particle axis last) of own particles, by global id,
        into whole-box arrays of ``n`` particles on ``root`` (None elsewhere)."""
        parts = self.gather((gids, arrays), root)
        if parts is None:
            return None
        out = {}
        for k in arrays:
            proto = np.asarray(arrays[k])
            full = np.zeros(proto.shape[:-1] + (n,), dtype=proto.dtype)
            for g, a in parts:
                full[..., g] = a[k]
            out[k] = full
        return out

    def gather(self, obj, root: int = 0):
        return [obj]

    def abort(self, code: int) -> None:
        raise SystemExit(code)


SERIAL = Comm()


class MPIComm(Comm):
    """:class:`Comm` over an mpi4py communicator (``MPI.COMM_WORLD`` by default)."""

    def __init__(self, comm=None):
        super().__init__()
        from mpi4py import MPI

        self.MPI = MPI
        self.comm = MPI.COMM_WORLD if comm is None else comm
        self.rank = self.comm.Get_rank()
        self.size = self.comm.Get_size()

    def exchange(self, part: Part, arrays) -> None:
        if not part.recv and not part.send:
            return
        t0 = time.perf_counter()
        rows = [a.reshape(-1, a.shape[-1]) for a in arrays]  # views
        for a, r in zip(arrays, rows):
            if a.dtype != np.float64 or not np.shares_memory(a, r):
                raise TypeError("exchange: float64 arrays with the particle axis last")
        nrow = sum(r.shape[0] for r in rows)
        reqs, inbox, outbox = [], {}, []
        for s, idx in part.recv.items():
            buf = np.empty((nrow, idx.size))
            inbox[s] = buf
            reqs.append(self.comm.Irecv(buf, source=s, tag=17))
        for s, idx in part.send.items():
            buf = np.empty((nrow, idx.size))  # C order: the layout the receiver reads
            k = 0
            for r in rows:
                buf[k: k + r.shape[0]] = r[:, idx]
                k += r.shape[0]
            outbox.append(buf)
            reqs.append(self.comm.Isend(buf, dest=s, tag=17))
            self.stats["exchange_bytes"] += buf.nbytes
        self.MPI.Request.Waitall(reqs)
        for s, idx in part.recv.items():
            k = 0
            for r in rows:
                r[:, idx] = inbox[s][k: k + r.shape[0]]
                k += r.shape[0]
        self.stats["exchanges"] += 1
        self.stats["exchange_s"] += time.perf_counter() - t0

    def allgather(self, obj) -> list:
        return self.comm.allgather(obj)

    #: partials per array in :meth:`sum`'s fixed-size buffer: a finite double sum has at most
    #: ~40 non-overlapping partials (2098 bits of exponent range / 53), so this never overflows
    #: in practice; an overflow on any rank sends everyone through the general gather
    SUM_WIDTH = 64

    def sum(self, *arrays) -> list[float]:
        """As :meth:`Comm.sum`, the partials travelling in one fixed-size Allgather."""
        t0 = time.perf_counter()
        W = self.SUM_WIDTH
        parts = [_partials(a) for a in arrays]
        buf = np.zeros((len(arrays), W + 1))
        for q, p in enumerate(parts):
            buf[q, 0] = p.size
            buf[q, 1: 1 + min(p.size, W)] = p[:W]
        out_buf = np.empty((self.size,) + buf.shape)
        self.comm.Allgather(buf, out_buf)
        if (out_buf[:, :, 0] > W).any():
            gathered = self.comm.allgather(parts)
        else:
            gathered = [[out_buf[r, q, 1: 1 + int(out_buf[r, q, 0])] for q in range(len(arrays))]
                        for r in range(self.size)]
        out = [_round_exact([g[q] for g in gathered]) for q in range(len(arrays))]
        self.stats["reduce_s"] += time.perf_counter() - t0
        return out

    def bcast(self, obj, root: int = 0):
        return self.comm.bcast(obj, root=root)

    def max(self, values) -> np.ndarray:
        v = np.ascontiguousarray(values, dtype=float)
        out = np.empty_like(v)
        self.comm.Allreduce(v, out, op=self.MPI.MAX)
        return out

    def gather(self, obj, root: int = 0):
        return self.comm.gather(obj, root=root)

    def abort(self, code: int) -> None:
        self.comm.Abort(code)


def world() -> Comm:
    """The communicator of this process: :class:`MPIComm` when started by an MPI launcher
    with more than one rank (and mpi4py is installed), else the serial :data:`SERIAL`."""
    if not launched_by_mpi():
        return SERIAL
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        return SERIAL
    c = MPIComm()
    return c if c.size > 1 else SERIAL


def launched_by_mpi() -> bool:
    """True when an MPI launcher (mpiexec of MPICH or Open MPI, srun) started this process."""
    import os

    keys = ("PMI_RANK", "PMI_SIZE", "PMIX_RANK", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "HYDRA_CONTROL_FD")
    return any(k in os.environ for k in keys)
