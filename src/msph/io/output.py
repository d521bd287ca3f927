"""Run outputs: CSV time series and the time-dependent VTKHDF particle file.

``fields.vtkhdf`` follows the VTKHDF 2.x specification for a temporal ``UnstructuredGrid``
(https://docs.vtk.org/en/latest/vtk_file_formats/vtkhdf_file_format/): one partition per
step, one ``VTK_VERTEX`` cell per particle, the per-particle quantities as point data.
Everything is appended along the first axis of resizable datasets; the ``/VTKHDF/Steps``
group says where each step starts. A step whose particle set did not change (no ablation
since the previous output) reuses the previous step's points and cells through those
offsets, and so do the constant fields (``id``, ``boundary``, ``rank``), so a long run costs
only its changing fields per output.

Writing: the steps wait in memory and are written together, at most once per
:data:`FLUSH_SECONDS` of wall time (the first step at once), before every checkpoint and at
the end of the run: a step costs about 10 ms of HDF5 calls whatever its size (some twenty
small appends), which was a sixth of a small 1-D case's run when every step was written
alone. The file is opened, appended to and closed at every write, data before the step
table, the step count last, so ParaView can read it while the run goes on (up to
:data:`FLUSH_SECONDS` behind). A run killed in the middle of a write leaves at worst trailing
data that no step refers to; :func:`repair` (run on restart) trims it; a run killed between
writes loses the steps after the last one, which a restart from its last checkpoint (written
after them) computes again.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: point fields written per output: name -> (unit, description)
FIELDS = {
    "T": ("K", "temperature"),
    "rho": ("kg/m^3", "bulk density of the solid"),
    "tau": ("-", "degree of decomposition left, tau = (rho - rho_c)/(rho_v - rho_c): 1 virgin, 0 char"),
    "mdot_g": ("kg/(m^2 s)", "pyrolysis-gas mass flux towards the heated face"),
    "q_laser": ("W/m^3", "absorbed laser power per unit volume (surface absorption spread "
                         "over the front particle's volume)"),
    "boundary": ("-", "face bit mask: 1 x-, 2 x+, 4 y-, 8 y+, 16 z- (front), 32 z+ (back), "
                          "64 surface exposed by ablation"),
    "rank": ("-", "MPI rank that owns the particle"),
    "id": ("-", "particle id (C order of the initial lattice)"),
    "layer": ("-", "layer of the body, 0 at the front ([[layers]], a layup's plies counted one by one; "
                   "a particle on an interface: the layer in front of it)"),
}
#: fields that never change for a particle: written once per particle set
STATIC_FIELDS = ("boundary", "rank", "id", "layer")
VTK_VERTEX = 1
#: fields.vtkhdf is written at most this often (s of wall time); the steps between wait in memory
FLUSH_SECONDS = 1.0
#: ... or as soon as they hold this many bytes
FLUSH_BYTES = 64 << 20


def _ds(g, name, shape_tail=(), dtype="f8"):
    return g.create_dataset(name, shape=(0, *shape_tail), maxshape=(None, *shape_tail),
                            dtype=dtype, chunks=(4096, *shape_tail))


def _append(ds, values):
    values = np.asarray(values, dtype=ds.dtype)
    n = ds.shape[0]
    ds.resize(n + values.shape[0], axis=0)
    ds[n:] = values
    return n


#: the per-step tables of /VTKHDF/Steps (besides PointDataOffsets)
_STEP_TABLES = ("PartOffsets", "NumberOfParts", "PointOffsets", "CellOffsets", "ConnectivityIdOffsets", "Values")


@dataclass
class _Step:  # a step waiting to be written
    t: float
    n: int
    points: np.ndarray | None  # (n, 3); None: the previous step's particle set (same ids)
    fields: dict[str, np.ndarray]  # every field, but the static ones when points is None


class VTKHDFWriter:
    """Appends steps to ``path`` (created by :meth:`create`): :meth:`append` keeps a step,
    :meth:`flush` writes those kept (``append`` calls it every ``flush_seconds`` of wall time;
    0 writes every step at once), :meth:`close` writes the rest."""

    def __init__(self, path: str | os.PathLike, precision: str = "single", flush_seconds: float = FLUSH_SECONDS):
        self.path = Path(path)
        self.ftype = "f4" if precision == "single" else "f8"
        self.flush_seconds = flush_seconds
        self._last_ids: np.ndarray | None = None
        self._pending: list[_Step] = []
        self._pending_bytes = 0
        self._flushed = -np.inf  # time.monotonic() of the last write: the first step goes at once

    def create(self):
        import h5py

        with h5py.File(self.path, "w") as f:
            v = f.create_group("VTKHDF")
            v.attrs["Version"] = np.array([2, 0], dtype=np.int64)
            v.attrs.create("Type", np.bytes_(b"UnstructuredGrid"))
            for name in ("NumberOfPoints", "NumberOfCells", "NumberOfConnectivityIds"):
                _ds(v, name, dtype="i8")
            _ds(v, "Points", (3,), "f8")
            _ds(v, "Types", dtype="u1")
            _ds(v, "Connectivity", dtype="i8")
            _ds(v, "Offsets", dtype="i8")
            pd = v.create_group("PointData")
            for name in FIELDS:
                _ds(pd, name, dtype=self._dtype(name))
            v.create_group("CellData")
            v.create_group("FieldData")
            s = v.create_group("Steps")
            s.attrs["NSteps"] = np.int64(0)
            for name in _STEP_TABLES:
                _ds(s, name, dtype="f8" if name == "Values" else "i8")
            po = s.create_group("PointDataOffsets")
            for name in FIELDS:
                _ds(po, name, dtype="i8")
            s.create_group("CellDataOffsets")
            s.create_group("FieldDataOffsets")

    def _dtype(self, name):
        return "i8" if name in STATIC_FIELDS else self.ftype

    def resume(self, nsteps: int):
        """Continue an existing file after its first ``nsteps`` steps (the rest is cut)."""
        self._pending.clear()
        self._pending_bytes = 0
        repair(self.path, nsteps)
        self._last_ids = None

    def append(self, t: float, ids: np.ndarray, points: np.ndarray, fields: dict[str, np.ndarray]):
        """One output step: the live particles ``ids`` at ``points`` (n, 1..3) with
        ``fields[name]`` per particle for every name in :data:`FIELDS` (copied: the arrays
        may change after the call)."""
        n = ids.size
        same = self._last_ids is not None and np.array_equal(self._last_ids, ids)
        pts = None
        if not same:
            pts = np.zeros((n, 3))
            pts[:, : points.shape[1]] = points
            if points.shape[1] == 1:  # 1-D runs along z: put it on the z axis
                pts[:, 2], pts[:, 0] = pts[:, 0], 0.0
            elif points.shape[1] == 2:  # 2-D (x, z)
                pts[:, 2], pts[:, 1] = pts[:, 1], 0.0
        data = {name: np.array(np.asarray(fields[name])[:n] if name != "id" else ids, dtype=self._dtype(name))
                for name in FIELDS if not (same and name in STATIC_FIELDS)}
        self._pending.append(_Step(float(t), n, pts, data))
        self._pending_bytes += sum(a.nbytes for a in data.values()) + (0 if pts is None else pts.nbytes)
        self._last_ids = ids.copy()
        if time.monotonic() - self._flushed >= self.flush_seconds or self._pending_bytes >= FLUSH_BYTES:
            self.flush()

    def flush(self):
        """Write the steps kept by :meth:`append`: data first, then the step table, the step
        count last (a write cut short leaves only data that no step refers to)."""
        if not self._pending:
            return
        import h5py

        with h5py.File(self.path, "a") as f:
            v = f["VTKHDF"]
            s = v["Steps"]
            pdo = s["PointDataOffsets"]
            k = int(s.attrs["NSteps"])
            size = {name: v[name].shape[0] for name in ("NumberOfPoints", "Points", "Types", "Connectivity")}
            fsize = {name: v["PointData"][name].shape[0] for name in FIELDS}
            new = {name: [] for name in ("NumberOfPoints", "Points", "Types", "Connectivity", "Offsets")}
            fnew = {name: [] for name in FIELDS}
            table = {name: [] for name in _STEP_TABLES}
            offsets = {name: [] for name in FIELDS}
            prev = None  # the last step's (part, point, cell, connectivity offsets) and field offsets
            if k > 0 and self._pending[0].points is None:
                prev = (tuple(int(s[name][k - 1]) for name in _STEP_TABLES[:1] + _STEP_TABLES[2:5]),
                        {name: int(pdo[name][k - 1]) for name in STATIC_FIELDS})
            for st in self._pending:
                n = st.n
                if st.points is None:  # the previous step's partition: points, cells and sizes
                    at = prev[0]
                else:
                    # readers find this partition's n + 1 cell offsets at CellOffsets + PartOffsets
                    at = (size["NumberOfPoints"], size["Points"], size["Types"], size["Connectivity"])
                    new["NumberOfPoints"].append([n])
                    new["Points"].append(st.points)
                    new["Types"].append(np.full(n, VTK_VERTEX, dtype=np.uint8))
                    new["Connectivity"].append(np.arange(n))
                    new["Offsets"].append(np.arange(n + 1))
                    size["NumberOfPoints"] += 1
                    for name in ("Points", "Types", "Connectivity"):
                        size[name] += n
                fo = {}
                for name in FIELDS:
                    if name in st.fields:
                        fo[name] = fsize[name]
                        fnew[name].append(st.fields[name])
                        fsize[name] += n
                    else:  # a static field of the same particle set
                        fo[name] = prev[1][name]
                    offsets[name].append(fo[name])
                for name, value in zip(_STEP_TABLES, (at[0], 1, at[1], at[2], at[3], st.t)):
                    table[name].append(value)
                prev = (at, fo)
            for name, parts in new.items():
                if parts:
                    _append(v[name], np.concatenate(parts))
                    if name == "NumberOfPoints":
                        _append(v["NumberOfCells"], np.concatenate(parts))
                        _append(v["NumberOfConnectivityIds"], np.concatenate(parts))
            for name, parts in fnew.items():
                if parts:
                    _append(v["PointData"][name], np.concatenate(parts))
            for name in FIELDS:
                _append(pdo[name], offsets[name])
            for name in _STEP_TABLES:
                _append(s[name], table[name])
            s.attrs["NSteps"] = np.int64(k + len(self._pending))  # last: the steps exist once this is written
        self._pending.clear()
        self._pending_bytes = 0
        self._flushed = time.monotonic()

    def close(self):
        """Write what is kept (the writer can go on appending after it)."""
        self.flush()


def _complete_steps(f) -> int:
    s = f["VTKHDF/Steps"]
    lens = [int(s.attrs["NSteps"])]
    lens += [s[name].shape[0] for name in ("Values", "PartOffsets", "NumberOfParts", "PointOffsets",
                                           "CellOffsets", "ConnectivityIdOffsets")]
    lens += [s["PointDataOffsets"][name].shape[0] for name in s["PointDataOffsets"]]
    return min(lens)


def repair(path, nsteps: int | None = None) -> int:
    """Cut ``path`` to its first ``nsteps`` steps (default: all complete steps) and drop the
    data no kept step refers to. Returns the number of steps kept."""
    import h5py

    with h5py.File(path, "a") as f:
        v = f["VTKHDF"]
        s = v["Steps"]
        k = _complete_steps(f)
        if nsteps is not None:
            if nsteps > k:
                raise ValueError(f"{path}: has {k} complete steps, cannot keep {nsteps}")
            k = nsteps
        for name in ("Values", "PartOffsets", "NumberOfParts", "PointOffsets", "CellOffsets",
                     "ConnectivityIdOffsets"):
            s[name].resize(k, axis=0)
        for name in s["PointDataOffsets"]:
            s["PointDataOffsets"][name].resize(k, axis=0)
        part = s["PartOffsets"][:k]
        parts = int(part.max()) + 1 if k else 0
        npts = v["NumberOfPoints"][:parts]
        for name in ("NumberOfPoints", "NumberOfCells", "NumberOfConnectivityIds"):
            v[name].resize(parts, axis=0)

        def end(offsets, extra=0):  # the furthest a kept step reaches into a data array
            return int(np.max(offsets + npts[part] + extra)) if k else 0

        v["Points"].resize(end(s["PointOffsets"][:k]), axis=0)
        v["Types"].resize(end(s["CellOffsets"][:k]), axis=0)
        v["Connectivity"].resize(end(s["ConnectivityIdOffsets"][:k]), axis=0)
        v["Offsets"].resize(end(s["CellOffsets"][:k] + part, 1), axis=0)
        for name in v["PointData"]:
            v["PointData"][name].resize(end(s["PointDataOffsets"][name][:k]), axis=0)
        s.attrs["NSteps"] = np.int64(k)
    return k


@dataclass
class Fields:
    """A ``fields.vtkhdf`` read back: ``times`` (s) and, per step, the particle ``ids``,
    ``points`` (n, 3) and ``data[name]`` arrays."""

    times: np.ndarray
    steps: list[dict[str, np.ndarray]]

    def __len__(self):
        return len(self.steps)

    def step(self, k: int) -> dict[str, np.ndarray]:
        return self.steps[k]


def read_fields(path) -> Fields:
    """Read every complete step of a ``fields.vtkhdf`` into numpy arrays."""
    import h5py

    with h5py.File(path, "r") as f:
        v = f["VTKHDF"]
        s = v["Steps"]
        k = _complete_steps(f)
        times = s["Values"][:k]
        steps = []
        for i in range(k):
            n = int(v["NumberOfPoints"][s["PartOffsets"][i]])
            p = int(s["PointOffsets"][i])
            d = {"points": v["Points"][p: p + n]}
            for name in v["PointData"]:
                o = int(s["PointDataOffsets"][name][i])
                d[name] = v["PointData"][name][o: o + n]
            steps.append(d)
    return Fields(times, steps)


class CSVWriter:
    """A CSV time series, flushed row by row (a killed run keeps every flushed row)."""

    def __init__(self, path, header: list[str], resume_rows: int | None = None):
        self.path = Path(path)
        if resume_rows is None:
            self.f = open(self.path, "w")
            self.f.write(",".join(header) + "\n")
            self.f.flush()
        else:
            truncate_csv(self.path, resume_rows)
            self.f = open(self.path, "a")

    def write(self, cells: list[str]):
        self.f.write(",".join(cells) + "\n")
        self.f.flush()

    def close(self):
        self.f.close()


def complete_rows(path) -> int | None:
    """The complete data rows of CSV file ``path`` (those ended by a line break, the header
    not counted); None if it cannot be read."""
    try:
        with open(path, "rb") as f:
            return max(f.read().count(b"\n") - 1, 0)
    except OSError:
        return None


def truncate_csv(path, rows: int):
    """Keep the header and the first ``rows`` complete data rows of ``path``."""
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    complete = lines[:-1]  # the last piece has no newline: incomplete (or empty)
    if len(complete) < rows + 1:
        raise ValueError(f"{path}: has {len(complete) - 1} complete rows, the checkpoint needs {rows}")
    keep = b"\n".join(complete[: rows + 1]) + b"\n"
    with open(path, "wb") as f:
        f.write(keep)


def read_csv(path) -> dict[str, np.ndarray]:
    """A CSV written by msph as {column: float array} (empty cells -> NaN). A last line
    without its newline (a run killed while writing it) is ignored."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        rows = [line.rstrip("\n").split(",") for line in f if line.endswith("\n") and line.strip()]
    data = np.array([[float(x) if x != "" else np.nan for x in r] for r in rows]).reshape(-1, len(header))
    return {k: data[:, i] for i, k in enumerate(header)}
