"""Running a case: the step loop with its outputs, progress, checkpoints and signals.

A run directory holds::

    run.json        the case as run, versions, threads, stability report, status
    probes.csv      T at the probes (K) every output.interval
    history.csv     scalar histories (T_max, fronts, mass loss, energy ledger)
    fields.vtkhdf   particle fields every output.fields_interval (ParaView >= 5.12)
    checkpoints/    restart files (the newest checkpoint.keep)

The files are appended row by row / step by step and flushed, so a run that stops for
any reason leaves readable outputs up to its last output. ``run(..., restart=DIR)``
continues from the newest valid checkpoint; the files are cut back to the checkpoint's
rows and steps and continued, so the result is identical to an uninterrupted run.

A run that finishes writes a final checkpoint too, so that it can be extended
(``restart=DIR`` with a later ``time.end``) with the result of a single longer run: the
final checkpoint holds the state after the last full time step and the output counts
without the rows written only because the run ended there (a longer run does not write
them); when the last step was a shorter one (``time.end`` not a multiple of ``time.dt``),
it holds the state before that step.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import threading
import time as _time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__, parallel
from ..io import checkpoint, output
from .._core import get_max_threads, set_num_threads
from ..numerics.operators import OperatorError
from ..case import checks as _checks
from ..case import (Case, CaseError, probe_interface_warnings, pulse_sampling_warnings, symmetry_plane_warnings,
                    validate)
from ..solver import HISTORY_COLUMNS, BlowUp, Simulation


class Interrupted(RuntimeError):
    """The run was stopped by a signal after a checkpoint was written (or during set-up,
    before anything was written)."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


#: A run warns when |energy_error| passes this at any output time (it closes to round-off
#: when all is well: conduction in flux form, docs/verification.md).
ENERGY_WARN = 0.01


@dataclass
class RunResult:
    """A finished (or interrupted) run: its directory and how to read it back. ``steps`` is
    the run's step count (its time over time.dt), ``steps_run`` the steps this call ran
    (fewer after a restart), ``wall_s`` the wall-clock seconds of this call."""

    out_dir: Path
    steps: int
    wall_s: float
    status: str
    steps_run: int | None = None
    #: (largest |energy_error| of the run's history rows, signed, and its time in s)
    worst_energy_error: tuple[float, float] | None = None

    def __post_init__(self):
        if self.steps_run is None:
            self.steps_run = self.steps

    def probes(self) -> dict[str, np.ndarray]:
        """probes.csv as {column: array}; ``time`` in s, probe temperatures in K."""
        return output.read_csv(self.out_dir / "probes.csv")

    def history(self) -> dict[str, np.ndarray]:
        """history.csv as {column: array} (see :data:`msph.solver.HISTORY_COLUMNS`)."""
        return output.read_csv(self.out_dir / "history.csv")

    def fields(self) -> output.Fields:
        """fields.vtkhdf: ``times`` and per step the particle ``points`` and fields."""
        return output.read_fields(self.out_dir / "fields.vtkhdf")

    @property
    def meta(self) -> dict:
        return json.loads((self.out_dir / "run.json").read_text())


def open_run(run_dir) -> RunResult:
    """A run directory written earlier, for reading its outputs."""
    d = Path(run_dir)
    meta = json.loads((d / "run.json").read_text())
    steps = int(meta.get("steps", 0))
    return RunResult(d, steps, float(meta.get("wall_s", 0.0)), meta.get("status", ""),
                     int(meta.get("steps_run", steps)))


#: significant digits of the time column of the CSV files (and of the fields file's step
#: times): k * dt carries float noise in its last bits (0.7000000000000001); 12 digits drop
#: it and still tell apart any two output times of a run (at most 1e9 steps).
TIME_DIGITS = 12


def output_time(t: float) -> float:
    """An output time without float noise: ``t`` rounded to :data:`TIME_DIGITS` digits."""
    return float(f"{t:.{TIME_DIGITS}g}")


def _fmt(x) -> str:
    """A CSV cell: empty for "" and NaN (an ablated probe, an undefined balance), else the
    shortest text that reads back as the same double."""
    if isinstance(x, str):
        return ""
    v = float(x)
    return repr(v) if math.isfinite(v) else ""


def prepare_output(case: Case, out, overwrite: bool) -> Path:
    out_dir = Path(out) if out is not None else Path(case.output.directory or f"runs/{case.name}")
    if out_dir.exists() and not out_dir.is_dir():
        raise CaseError([f"output.directory: {str(out_dir)!r} exists and is not a directory; "
                         f"choose another with --out"], case.label)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        how = "choose another with --out or pass --overwrite"
        if (out_dir / "run.json").is_file() and checkpoint.list_checkpoints(out_dir / "checkpoints"):
            how = (f"choose another with --out, pass --overwrite, or continue it with "
                   f"msph run --restart {out_dir}")
        raise CaseError([f"output.directory: {str(out_dir)!r} exists and is not empty; {how}"],
                        case.label)
    return out_dir


# what a run (and msph plot) writes into its directory: --overwrite removes them all, once the
# new run is set up, so that no file of the old run is left beside the new ones (a stale
# checkpoint would be what a later --restart continues from)
RUN_OUTPUTS = ("run.json", "probes.csv", "history.csv", "fields.vtkhdf", "checkpoints", "plots")


def clear_outputs(out_dir: Path) -> None:
    """Remove an earlier run's outputs (:data:`RUN_OUTPUTS`) from ``out_dir``; other files stay."""
    for name in RUN_OUTPUTS:
        p = out_dir / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def case_of_run(run_dir) -> Case:
    """The case a run directory was run with (from its run.json)."""
    path = Path(run_dir) / "run.json"
    try:
        meta = json.loads(path.read_text())
        raw = meta["case"]
    except (OSError, ValueError, KeyError):
        raise CaseError([f"--restart: {str(run_dir)!r} is not an msph run directory (no readable run.json)"],
                        str(run_dir)) from None
    return validate(raw, str(path))


class Schedule:
    """Which steps write outputs: every ``every`` steps (``interval`` rounded to whole time
    steps); the run's last step writes one too (see :func:`run`)."""

    def __init__(self, interval: float, dt: float):
        self.every = max(1, round(interval / dt))

    def __call__(self, k: int) -> bool:
        return k % self.every == 0


class Progress:
    """A progress bar on a terminal, else a one-line log record every ``log_every`` s.

    The speed (steps/s) and the ETA are measured from the end of the first step this call
    runs (which also pays for first-time set-up: the first output, caches) and shown only
    once they have been measured over at least :attr:`ETA_MIN_STEPS` steps and
    :attr:`ETA_MIN_SECONDS` seconds; before that the line says ``ETA (measuring)``."""

    ETA_MIN_STEPS = 10
    ETA_MIN_SECONDS = 2.0

    def __init__(self, sim: Simulation, end: float, nsteps: int, mode: str, stream=None,
                 log_every: float = 10.0, clock=_time.perf_counter):
        self.sim, self.end, self.nsteps, self.mode = sim, end, nsteps, mode
        self.stream = stream or sys.stderr
        self.log_every = log_every
        self.clock = clock
        self.ref: tuple[float, int] | None = None  # (clock, step) the speed is measured from
        self.last = -math.inf

    def _rate(self):
        """(steps/s, ETA in s), both None while not measured well enough."""
        now, k = self.clock(), self.sim.step_index
        if self.ref is None:
            self.ref = (now, k)
        el, done = now - self.ref[0], k - self.ref[1]
        if done < self.ETA_MIN_STEPS or el < self.ETA_MIN_SECONDS:
            return None, None
        rate = done / el
        return rate, (self.nsteps - k) / rate

    @staticmethod
    def _hms(s):
        if not math.isfinite(s):
            return "--:--"
        s = int(s + 0.5)
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"

    def _speed(self, rate, eta):
        if rate is None:
            return "ETA (measuring)"
        return f"{rate:.1f} steps/s, ETA {self._hms(eta)}"

    def update(self, force: bool = False):
        if self.mode == "off":
            return
        rate, eta = self._rate()  # every step: the first call sets the reference
        now = self.clock()
        period = 0.25 if self.mode == "bar" else self.log_every
        if not force and now - self.last < period:
            return
        self.last = now
        sim = self.sim
        frac = min(1.0, sim.t / self.end)
        h = sim.last_history  # the last history row (no collective operation here)
        if self.mode == "bar":
            w = 30
            bar = "#" * int(frac * w) + "." * (w - int(frac * w))
            self.stream.write(f"\r[{bar}] {100 * frac:5.1f}%  t = {sim.t:.4g}/{self.end:g} s  "
                              f"{self._speed(rate, eta).replace(', ', '  ')}  T_max {h['T_max']:.0f} K ")
        else:
            err = h["energy_error"]
            err = f"{err:.2e}" if err != "" else "n/a"
            self.stream.write(
                f"t = {sim.t:.6g} s ({100 * frac:.1f}%), step {sim.step_index}/{self.nsteps}, "
                f"T_max = {h['T_max']:.1f} K, char front {h['char_front_m'] * 1e3:.3f} mm, "
                f"ablation {h['ablation_depth_centre_m'] * 1e3:.3f} mm, energy error {err}, "
                f"{self._speed(rate, eta)}\n")
        self.stream.flush()

    def close(self):
        if self.mode == "bar":
            self.update(force=True)
            self.stream.write("\n")
            self.stream.flush()


class _Signals:
    """SIGINT/SIGTERM set a flag; the loop finishes its step, checkpoints and stops."""

    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        self.received = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False


class _SetupInterrupted(BaseException):
    """A signal during set-up (a BaseException: no ``except Exception`` on the way swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class _SetupSignals(_Signals):
    """SIGINT/SIGTERM during set-up, before anything is written. Serial: stop at once (the
    handler raises; a long core call finishes first). Under MPI a rank may be inside a
    collective operation, so the signal is only noted and the ranks agree on it when set-up
    is over (:meth:`check`), then stop together."""

    def __init__(self, comm: parallel.Comm):
        super().__init__()
        self.comm = comm

    def _handle(self, signum, frame):
        self.received = self.received or signum
        if self.comm.size == 1:
            raise _SetupInterrupted(signum)

    def check(self):
        got = int(self.comm.max([float(self.received or 0)])[0]) if self.comm.size > 1 else self.received
        if got:
            raise _SetupInterrupted(int(got))


def _collective(comm: parallel.Comm, fn, root_only: bool = False):
    """Run ``fn`` on every rank (or on rank 0 only, the result broadcast) so that an error
    raised on any rank is raised on all of them, with the first failing rank's message:
    nobody is left waiting in a collective operation."""
    if comm.size == 1:
        return fn()
    result, error = None, None
    if not root_only or comm.rank == 0:
        try:
            result = fn()
        except (CaseError, checkpoint.CheckpointError, OperatorError, BlowUp) as exc:
            error = exc
    if root_only:
        result, error = comm.bcast((result, error), root=0)
    else:
        errors = [e for e in comm.allgather(error) if e is not None]
        error = errors[0] if errors else None
    if error is not None:
        raise error
    return result


def single_threaded_blas(fn):
    """Run ``fn`` with numpy's/scipy's BLAS on one thread. The solver's linear algebra is tiny
    systems per particle, which BLAS threads do not speed up; their spinning threads take the
    cores from the core's OpenMP loops (measured on gfrp-laser, 2 cores, 2 OpenMP threads:
    41 ms/step with one BLAS thread, 59 ms with two)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kw):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kw)

    return wrapper


def _steps_to(end: float, dt: float) -> int:
    """Time steps of a run to ``end``: the last one shorter when ``end`` is not a multiple of
    ``dt`` (a remainder below 1e-9 dt is dropped)."""
    return max(1, math.ceil(end / dt - 1e-9))


#: wall seconds a call of the core's stage may run between the driver's checks (signals, wall clock)
BATCH_SECONDS = 0.2


def _batch(k: int, nsteps: int, every: list[int], stop_at: int | None, step_s: float | None) -> int:
    """Steps for one call of the core's stage after step k: up to the next step that writes an
    output or a checkpoint (a multiple of one of ``every``), the step before the last one
    (which may be shorter), ``stop_at``, and about :data:`BATCH_SECONDS` at ``step_s`` a step
    (one step while that is not measured yet)."""
    if step_s is None:
        return 1
    n = nsteps - 1 - k
    for e in every:
        n = min(n, e - k % e)
    if stop_at is not None:
        n = min(n, stop_at - k)
    if step_s > 0:
        n = min(n, int(BATCH_SECONDS / step_s))
    return max(1, n)


def _open_restart(case: Case, restart) -> tuple[Path, Path, dict, dict, float, dict]:
    """Rank 0: (run dir, checkpoint path, its meta, its state, the run's current time, the
    run's run.json) of ``msph run --restart``; a :class:`CaseError` if it cannot go on."""
    d = Path(restart)
    saved = case_of_run(d)
    try:
        ckpt_path, ck_meta, ck_state = checkpoint.load_latest(d / "checkpoints")
    except checkpoint.CheckpointError as exc:
        if checkpoint.list_checkpoints(d / "checkpoints"):
            raise
        raise checkpoint.CheckpointError(
            f"{exc}: a run writes one when it finishes, when it is stopped (Ctrl-C, SIGTERM, "
            f"--stop-after) and every checkpoint.wall_interval of wall time") from None
    was, now = saved.model_dump(exclude={"time": {"end"}}), case.model_dump(exclude={"time": {"end"}})
    if was != now:
        changed = [f"{k}: {a!r} in the run, {b!r} now" for k, (a, b) in _differences(was, now).items()]
        raise CaseError(["--restart: the case differs from the one the run was started with (only "
                         "time.end may change): " + "; ".join(changed[:8]) + (" ..." if len(changed) > 8 else "")],
                        case.label)
    # the time the run has reached: a final checkpoint may hold the state before a shorter
    # last step (see run()), the run itself got to its time.end
    reached = float(ck_meta.get("reached", ck_meta["time"]))
    end = case.time.end
    if end < reached - 1e-9 * case.time.dt:
        raise CaseError([f"time.end: {end:g} s is before the run's current time, t = {reached:g} s "
                         f"(checkpoint {ckpt_path.name}); a restart continues a run: give a "
                         f"time.end of at least {reached:g} s"], case.label)
    # the outputs the run goes on writing: as many complete rows as the checkpoint recorded
    need = int(ck_meta["probe_rows"])
    for name in ("probes.csv", "history.csv"):
        have = output.complete_rows(d / name)
        if have is None or have < need:
            what = "is missing" if have is None else f"has {have} complete rows, the checkpoint needs {need}"
            raise CaseError([f"--restart: {str(d / name)!r} {what}: the run's outputs are not those of its "
                             f"checkpoint; start the run again (--overwrite) or restart a copy that has them"],
                            case.label)
    try:
        run_meta = json.loads((d / "run.json").read_text())
    except (OSError, ValueError):
        run_meta = {}
    return d, ckpt_path, ck_meta, ck_state, reached, run_meta


def _differences(a, b, prefix: str = "") -> dict:
    """{dotted key: (value in a, value in b)} where two nested dicts differ."""
    out = {}
    for k in sorted(set(a) | set(b), key=str):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out.update(_differences(x, y, f"{prefix}{k}."))
        elif x != y:
            out[f"{prefix}{k}"] = (x, y)
    return out


class _RunFiles:
    """The files a run writes as it goes: probes.csv and history.csv (a row per output time,
    flushed at once), fields.vtkhdf (its steps written together at most once a second, before
    every checkpoint and at the end; rank 0 writes; every method is collective) and the
    checkpoints; ``counts`` are the rows and field steps written (a checkpoint records them, a
    restart resumes them)."""

    def __init__(self, sim, case: Case, out_dir: Path, comm: parallel.Comm, fields: bool,
                 resume: tuple[int, int] | None):
        self.sim, self.case, self.comm = sim, case, comm
        self.root = comm.rank == 0
        self.ck_dir = out_dir / "checkpoints"
        self.fp = self.fh = self.writer = None
        rows, fsteps = resume if resume is not None else (0, 0)
        if self.root:
            if fields:
                self.writer = output.VTKHDFWriter(out_dir / "fields.vtkhdf", case.output.precision)
            if resume is not None:
                self.fp = output.CSVWriter(out_dir / "probes.csv", [], resume_rows=rows)
                self.fh = output.CSVWriter(out_dir / "history.csv", [], resume_rows=rows)
                if self.writer is not None:
                    self.writer.resume(fsteps)
            else:
                self.fp = output.CSVWriter(out_dir / "probes.csv", ["time", *sim.probe_names])
                self.fh = output.CSVWriter(out_dir / "history.csv", HISTORY_COLUMNS)
                if self.writer is not None:
                    self.writer.create()
        self.counts = {"rows": rows, "fields": fsteps}

    def rows(self):
        """A row of probes.csv and of history.csv at the current time."""
        sim = self.sim
        t_out = _time.perf_counter()
        probes = sim.probe_values()
        hist = sim.history_row()
        if self.root:
            t = output_time(sim.t)
            self.fp.write([_fmt(x) for x in [t, *probes]])
            self.fh.write([_fmt(x) for x in [t, *hist[1:]]])
        self.counts["rows"] += 1
        sim.tick("output", t_out)

    def fields(self):
        """A step of fields.vtkhdf at the current time."""
        sim = self.sim
        t_out = _time.perf_counter()
        got = sim.output_fields()
        if self.root and self.writer is not None:
            ids, pts, f = got
            self.writer.append(output_time(sim.t), ids, pts, f)
        self.counts["fields"] += 1
        sim.tick("output", t_out)

    def checkpoint(self, st=None, at=None, **extra):
        """A checkpoint of the state now, or of ``st`` with the output counts ``at``; returns
        its path (on every rank)."""
        sim = self.sim
        at = self.counts if at is None else at
        if self.root and self.writer is not None:  # every field step it counts is in the file first
            t_out = _time.perf_counter()
            self.writer.flush()
            sim.tick("output", t_out)
        t_ck = _time.perf_counter()
        st = sim.state() if st is None else st
        path = None
        if self.root:
            info = {"time": float(st["t"]), "probe_rows": at["rows"], "field_steps": at["fields"],
                    "msph_version": __version__, "case": self.case.name, **extra}
            path = checkpoint.write(self.ck_dir, int(st["step_index"]), st, info, keep=self.case.checkpoint.keep)
        sim.tick("checkpoints", t_ck)
        return self.comm.bcast(path, root=0)

    def close(self):
        if self.root:
            self.fp.close()
            self.fh.close()
            if self.writer is not None:
                self.writer.close()


def _set_up(case: Case, force: bool, rebuild: str, comm: parallel.Comm, out_dir: Path, kept: bool,
            stage: str = "auto") -> Simulation:
    """The Simulation of every rank, after the memory check (MPI: each rank's share);
    CaseError before anything is written, Interrupted on a signal during set-up."""
    if not force:
        n, need = case.memory_estimate()
        have = _checks.physical_memory()
        if have and need / comm.size > have:
            raise CaseError([_checks.memory_problem(case) if comm.size == 1 else
                             f"geometry: {n} particles need about {need / 1e9:.3g} GB of memory, "
                             f"{need / comm.size / 1e9:.3g} GB per rank, more than a node's "
                             f"{have / 1e9:.3g} GB; use more ranks or fewer particles"], case.label)

    def setup():
        try:
            return Simulation(case, force=force, rebuild=rebuild, comm=comm, stage=stage)
        except CaseError as exc:
            exc.source = case.label
            raise

    try:
        with _SetupSignals(comm) as stopper:
            sim = _collective(comm, setup)
            stopper.check()
    except _SetupInterrupted as stop:
        name = signal.Signals(stop.signum).name
        state = f"{out_dir} is as it was" if kept else f"{out_dir} was not created"
        raise Interrupted(stop.signum, f"interrupted by {name} during set-up, nothing written ({state}); "
                                       f"run it again") from None
    return sim


class _TableRange:
    """Temperatures beyond the property tables: a warning the first time (clamped), or a
    stop (with a checkpoint) where a layer's material says ``beyond_tables = 'stop'``."""

    def __init__(self, case: Case, lo_hi: tuple[float, float], root: bool):
        self.lo, self.hi = lo_hi
        self.root = root
        plies = case.layer_stack()
        stop = [p for p in plies if p.material.beyond_tables == "stop"]
        self.stop_key = None if not stop else (
            "material.beyond_tables" if case.layers is None else f"{stop[0].key}: its material's beyond_tables")
        self.warned = False

    def check(self, k: int, t: float, Tmax: float, Tmin: float, save_checkpoint) -> None:
        if self.warned or not (Tmax > self.hi or Tmin < self.lo):
            return
        what = f"above {self.hi:g} K" if Tmax > self.hi else f"below {self.lo:g} K"
        if self.stop_key is not None:
            save_checkpoint()
            raise BlowUp(f"at step {k} (t = {t:.6g} s) the temperature went {what}, outside the "
                         f"property tables, and {self.stop_key} = 'stop'; extend the tables or set "
                         f"it to 'clamp'")
        if self.root:
            warnings.warn(f"t = {t:.6g} s: temperature {what}, beyond the property tables; properties "
                          f"are held at their end values (clamped). Set material.beyond_tables = 'stop' "
                          f"to stop instead.", stacklevel=3)
        self.warned = True


def _write_run_record(sim: Simulation, comm: parallel.Comm, out_dir: Path, meta: dict, collective: bool) -> None:
    """run.json at the end (atomically): status, steps, timings per phase (and per rank under
    MPI, if every rank got here), the worst energy error."""
    timers = dict(sim.timers)
    ranks = None
    if collective and comm.size > 1:  # per-rank timings and halo traffic
        ranks = comm.allgather({"rank": comm.rank, "own": int(sim.owned.sum()),
                                "ghosts": sim.part.halo_size, "phase_s": timers, **comm.stats})
    meta.update(end_time_s=output_time(sim.t), phase_s=timers, operator_bytes=sim.cond.storage_bytes,
                worst_energy_error=sim.worst_error[0], worst_energy_error_time_s=sim.worst_error[1])
    if ranks is not None:
        meta["per_rank"] = ranks
    if comm.rank == 0:
        tmp = out_dir / ".run.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2))
        os.replace(tmp, out_dir / "run.json")


@single_threaded_blas
def run(case: Case, out=None, force: bool = False, overwrite: bool = False, log=None,
        progress: str = "auto", restart=None, stop_after: int | None = None,
        rebuild: str = "local", comm: parallel.Comm | None = None,
        threads: int | None = None, stage: str = "auto") -> RunResult:
    """Run a validated case (the Python API of ``msph run``).

    ``out``: run directory (default ``output.directory`` or ``runs/<name>``); ``overwrite``
    reuses a non-empty one. ``restart``: a run directory to continue from its newest valid
    checkpoint (its files are continued in place): an interrupted run, or a finished one
    with a later ``time.end`` (only ``time.end`` may differ from the run's case; the result
    is that of a single run to the new end). ``progress``: ``"auto"`` (a bar on a
    terminal, log lines otherwise), ``"bar"``, ``"log"`` or ``"off"``; ``log`` is a callable
    for messages (default: stderr). ``stop_after``: stop (with a checkpoint, as on SIGTERM)
    after that many steps -- for tests and job-length control. ``rebuild``: see
    :class:`~msph.solver.Simulation` (``every-step`` is the paper's algorithm, for benchmarks).
    ``comm``: the ranks of an MPI run (default :func:`msph.parallel.world`: all ranks of
    ``mpiexec``, or serial); every rank calls ``run``, rank 0 writes the files. ``threads``:
    OpenMP threads per rank (default: ``OMP_NUM_THREADS`` or all cores). ``stage``: see
    :class:`~msph.solver.Simulation` (``python``: the Python stage even where the core's
    covers the case; the same results).
    Raises :class:`CaseError` before anything is written, :class:`BlowUp` on a numerical
    blow-up (after writing the last good state), :class:`Interrupted` on a signal -- under
    MPI on every rank alike."""
    comm = parallel.world() if comm is None else comm
    root = comm.rank == 0
    if threads is not None:
        set_num_threads(int(threads))
    quiet = (lambda msg: None)
    say = (log or (lambda msg: print(msg, file=sys.stderr, flush=True))) if root else quiet
    dt, end = case.time.dt, case.time.end

    if restart is not None:
        out_dir, ckpt_path, ck_meta, ck_state, reached, run_meta = _collective(
            comm, lambda: _open_restart(case, restart), root_only=True)
        if ck_meta.get("final") and abs(end - reached) <= 1e-9 * dt:
            say(f"{out_dir}: the run is complete at t = {reached:g} s (time.end); nothing to run. "
                f"To run longer: msph run --restart {out_dir} --set time.end=LATER")
            return RunResult(out_dir, int(run_meta.get("steps", ck_meta["step"])), 0.0,
                             run_meta.get("status", "completed"), 0)
        ended_at = run_meta.get("end_time_s")
        if isinstance(ended_at, (int, float)) and ended_at > reached + 1e-9 * dt:
            say(f"note: the run got to t = {ended_at:g} s, but its newest checkpoint is at "
                f"t = {reached:g} s: continuing from there (the outputs after it are recomputed)")
    else:
        out_dir = _collective(comm, lambda: prepare_output(case, out, overwrite), root_only=True)
        ck_state = None
    t_setup = _time.perf_counter()
    sim = _set_up(case, force, rebuild, comm, out_dir, kept=restart is not None or out_dir.exists(), stage=stage)
    t_setup = _time.perf_counter() - t_setup
    if root:
        for w in pulse_sampling_warnings(case) + probe_interface_warnings(case) + symmetry_plane_warnings(case):
            warnings.warn(w, stacklevel=2)
    nsteps = _steps_to(end, dt)
    probes_at = Schedule(case.output.interval or end / 200, dt)
    fi = case.output.fields_interval
    fields_at = None if fi == 0 else Schedule(fi or end / 20, dt)
    cp = case.checkpoint
    ck_every = None if cp.interval is None else max(1, round(cp.interval / dt))

    def make_dir():
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            if restart is None and overwrite:
                clear_outputs(out_dir)
        except OSError as exc:
            raise CaseError([f"output.directory: cannot create {str(out_dir)!r}: {exc.strerror}; "
                             f"choose another with --out"], case.label) from None

    _collective(comm, make_dir, root_only=True)
    threads_now = get_max_threads()
    meta = {
        "msph_version": __version__, "case": case.model_dump(mode="json"),
        "particles": sim.n_global, "dim": sim.dim, "ranks": comm.size,
        "threads": threads_now, "decomposition": list(sim.decomposition.grid),
        "dt_max_s": sim.stability.dt_max,
        "stage": "core" if sim.fused else f"python ({sim.stage_reason})",
        "stability": sim.stability.describe(), "status": "running",
        "fields": {k: {"unit": u, "description": d} for k, (u, d) in output.FIELDS.items()},
    }
    if comm.size > 1:
        say(f"{comm.size} MPI ranks x {threads_now} OpenMP threads, columns split "
            f"{sim.decomposition.grid[0]} x {sim.decomposition.grid[1]}")
    resume = None
    if ck_state is not None:
        sim.restore(ck_state)
        resume = (int(ck_meta["probe_rows"]), int(ck_meta["field_steps"]))
        meta["restarted_from"] = str(ckpt_path)
    files = _RunFiles(sim, case, out_dir, comm, fields=fields_at is not None, resume=resume)
    if ck_state is not None:
        say(f"restarting from {ckpt_path} (step {sim.step_index}, t = {sim.t:.6g} s) to "
            f"time.end = {end:g} s")
    if root:
        (out_dir / "run.json").write_text(json.dumps(meta, indent=2))
    emit_rows, emit_fields, save_checkpoint = files.rows, files.fields, files.checkpoint
    counts = files.counts

    mode = progress
    if mode == "auto":
        mode = "bar" if sys.stderr.isatty() else "log"
    bar = Progress(sim, end, nsteps, mode if root else "off")
    t0 = _time.perf_counter()
    status = "completed"
    last_ck = _time.perf_counter()
    tables = _TableRange(case, sim.body.table_range(), root)
    collective = True  # False after an error raised on this rank alone
    start = sim.step_index
    try:
        with _Signals() as sig:
            if ck_state is None:
                emit_rows()
                if fields_at is not None:
                    emit_fields()
            else:
                sim.history_row()  # for the progress display
            before_last = None  # (state, output counts) before a shorter last step
            # the steps a call runs: one (the Python stage), or with the core's stage a run of
            # steps up to the next output, checkpoint or stop, about BATCH_SECONDS of wall time
            every = [x for x in (probes_at.every, fields_at.every if fields_at is not None else None, ck_every)
                     if x is not None]
            step_s = None  # wall seconds per step of the last batch
            k = start
            while k < nsteps:
                # every step a full dt (the time k * dt, no drift from summing dt), but the
                # last one when time.end is not a multiple of dt
                full = k + 1 < nsteps or end - sim.t >= dt * (1 - 1e-9)
                step_dt = dt if full else end - sim.t
                if step_dt <= 0:
                    break
                if not full:  # what a longer run continues from (the final checkpoint)
                    before_last = (sim.state(), dict(counts))
                n = 1
                if sim.fused and full:
                    n = _batch(k, nsteps, every, None if stop_after is None else start + stop_after, step_s)
                t_batch = _time.perf_counter()
                try:  # the clock: k dt, or time.end
                    done, Tmin, Tmax = sim.advance(n, step_dt, None if full else end,
                                                   None if tables.warned else (tables.lo, tables.hi))
                except BlowUp:
                    if fields_at is not None:  # the last good state (step() restored it)
                        emit_fields()
                    save_checkpoint()
                    raise
                k += done
                # one small collective per call: signals, wall clock, the slowest rank's time per
                # step (every rank sizes its next run of steps alike; the temperature range:
                # advance's, collective)
                wall_due = cp.wall_interval is not None and _time.perf_counter() - last_ck > cp.wall_interval
                got_sig, wall_due, step_s = comm.max([float(sig.received or 0), float(wall_due),
                                                      (_time.perf_counter() - t_batch) / max(done, 1)])
                received = int(got_sig) or None
                tables.check(k, sim.t, Tmax, Tmin, save_checkpoint)
                if probes_at(k):
                    emit_rows()
                if fields_at is not None and fields_at(k):
                    emit_fields()
                if (ck_every is not None and k % ck_every == 0) or (wall_due and k < nsteps):
                    save_checkpoint()
                    last_ck = _time.perf_counter()
                bar.update()
                stop = received is not None or (stop_after is not None and k - start >= stop_after)
                if stop and k < nsteps:
                    path = save_checkpoint()
                    name = signal.Signals(received).name if received else "stop_after"
                    status = f"interrupted ({name}) at step {k}"
                    raise Interrupted(received or 0,
                                      f"interrupted by {name} at step {k} (t = {sim.t:.6g} s); checkpoint "
                                      f"{path}; continue with: msph run --restart {out_dir}")
            # the end: the final checkpoint (for extending the run) holds what a longer run
            # has at this step -- the outputs so far without the rows written only because
            # the run ends here -- then those rows
            last = sim.step_index
            st, at = before_last if before_last is not None else (None, dict(counts))
            save_checkpoint(st, at, final=True, reached=float(sim.t), end=end)
            if not probes_at(last):
                emit_rows()
            if fields_at is not None and not fields_at(last):
                emit_fields()
    except BlowUp as exc:
        status = f"failed: {exc}"
        raise
    except KeyboardInterrupt:
        status = "killed by a second SIGINT (no checkpoint)"
        collective = False
        raise
    except Interrupted:
        raise
    except Exception as exc:
        status = f"failed: {type(exc).__name__}: {exc}"
        collective = False
        raise
    finally:
        bar.close()
        files.close()
        meta.update(status=status, steps=sim.step_index, steps_run=sim.step_index - start,
                    wall_s=_time.perf_counter() - t0, setup_s=t_setup)
        _write_run_record(sim, comm, out_dir, meta, collective)
    if root and abs(sim.worst_error[0]) > ENERGY_WARN:
        warnings.warn(f"the energy ledger's error reached {sim.worst_error[0]:+.2e} at t = {sim.worst_error[1]:.6g} s "
                      f"(more than {ENERGY_WARN:.0%} of the energy in): the bookkeeping of this run is "
                      f"suspect, see history.csv", stacklevel=2)
    return RunResult(out_dir, sim.step_index, meta["wall_s"], status, sim.step_index - start, sim.worst_error)
