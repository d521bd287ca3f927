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
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time as _time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__, checkpoint, operators, output
from .case import Case, CaseError, validate
from .solver import HISTORY_COLUMNS, BlowUp, Simulation


class Interrupted(RuntimeError):
    """The run was stopped by a signal after a checkpoint was written."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


@dataclass
class RunResult:
    """A finished (or interrupted) run: its directory and how to read it back."""

    out_dir: Path
    steps: int
    wall_s: float
    status: str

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
    return RunResult(d, int(meta.get("steps", 0)), float(meta.get("wall_s", 0.0)), meta.get("status", ""))


def _fmt(x) -> str:
    """A CSV cell: empty for "" and NaN (an ablated probe, an undefined balance)."""
    return "" if (isinstance(x, str) or not np.isfinite(x)) else repr(float(x))


def prepare_output(case: Case, out, overwrite: bool) -> Path:
    out_dir = Path(out) if out is not None else Path(case.output.directory or f"runs/{case.name}")
    if out_dir.exists() and not out_dir.is_dir():
        raise CaseError([f"output.directory: {str(out_dir)!r} exists and is not a directory; "
                         f"choose another with --out"], case.name)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise CaseError([f"output.directory: {str(out_dir)!r} exists and is not empty; choose another "
                         f"with --out, pass --overwrite, or continue it with --restart"], case.name)
    return out_dir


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
    """Which steps write outputs: every ``every`` steps and the last one."""

    def __init__(self, interval: float, dt: float, nsteps: int):
        self.every = max(1, round(interval / dt))
        self.nsteps = nsteps

    def __call__(self, k: int) -> bool:
        return k % self.every == 0 or k == self.nsteps


class Progress:
    """A progress bar on a terminal, else a one-line log record every ``log_every`` s."""

    def __init__(self, sim: Simulation, end: float, nsteps: int, mode: str, stream=None,
                 log_every: float = 10.0):
        self.sim, self.end, self.nsteps, self.mode = sim, end, nsteps, mode
        self.stream = stream or sys.stderr
        self.log_every = log_every
        self.t0 = _time.perf_counter()
        self.k0 = sim.step_index
        self.last = -math.inf

    def _rate(self):
        el = _time.perf_counter() - self.t0
        done = self.sim.step_index - self.k0
        rate = done / el if el > 0 else 0.0
        eta = (self.nsteps - self.sim.step_index) / rate if rate > 0 else math.inf
        return rate, eta

    @staticmethod
    def _hms(s):
        if not math.isfinite(s):
            return "--:--"
        s = int(s + 0.5)
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"

    def update(self, force: bool = False):
        if self.mode == "off":
            return
        now = _time.perf_counter()
        period = 0.25 if self.mode == "bar" else self.log_every
        if not force and now - self.last < period:
            return
        self.last = now
        sim = self.sim
        rate, eta = self._rate()
        frac = min(1.0, sim.t / self.end)
        if self.mode == "bar":
            w = 30
            bar = "#" * int(frac * w) + "." * (w - int(frac * w))
            self.stream.write(f"\r[{bar}] {100 * frac:5.1f}%  t = {sim.t:.4g}/{self.end:g} s  "
                              f"{rate:.1f} steps/s  ETA {self._hms(eta)}  T_max {sim.T[sim.alive].max():.0f} K ")
        else:
            h = sim.history()
            err = h["energy_error"]
            err = f"{err:.2e}" if err != "" else "n/a"
            self.stream.write(
                f"t = {sim.t:.6g} s ({100 * frac:.1f}%), step {sim.step_index}/{self.nsteps}, "
                f"T_max = {h['T_max']:.1f} K, char front {h['char_front_m'] * 1e3:.3f} mm, "
                f"ablation {h['ablation_depth_centre_m'] * 1e3:.3f} mm, energy error {err}, "
                f"{rate:.1f} steps/s, ETA {self._hms(eta)}\n")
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


def run(case: Case, out=None, force: bool = False, overwrite: bool = False, log=None,
        progress: str = "auto", restart=None, stop_after: int | None = None,
        rebuild: str = "local") -> RunResult:
    """Run a validated case (the Python API of ``msph run``).

    ``out``: run directory (default ``output.directory`` or ``runs/<name>``); ``overwrite``
    reuses a non-empty one. ``restart``: a run directory to continue from its newest valid
    checkpoint (its files are continued in place). ``progress``: ``"auto"`` (a bar on a
    terminal, log lines otherwise), ``"bar"``, ``"log"`` or ``"off"``; ``log`` is a callable
    for messages (default: stderr). ``stop_after``: stop (with a checkpoint, as on SIGTERM)
    after that many steps -- for tests and job-length control. ``rebuild``: see
    :class:`~msph.solver.Simulation` (``every-step`` is the paper's algorithm, for benchmarks).
    Raises :class:`CaseError` before anything is written, :class:`BlowUp` on a numerical
    blow-up (after writing the last good state), :class:`Interrupted` on a signal."""
    say = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    if restart is not None:
        out_dir = Path(restart)
        ckpt_path, ck_meta, ck_state = checkpoint.load_latest(out_dir / "checkpoints")
        saved = case_of_run(out_dir)
        if saved.model_dump(exclude={"time": {"end"}}) != case.model_dump(exclude={"time": {"end"}}):
            raise CaseError(["--restart: the case differs from the one the run was started with "
                             "(only time.end may change)"], case.name)
    else:
        out_dir = prepare_output(case, out, overwrite)
        ck_state = None
    t_setup = _time.perf_counter()
    sim = Simulation(case, force=force, rebuild=rebuild)  # raises CaseError before anything is written
    t_setup = _time.perf_counter() - t_setup
    dt, end = case.time.dt, case.time.end
    nsteps = max(1, math.ceil(end / dt - 1e-9))
    probes_at = Schedule(case.output.interval or end / 200, dt, nsteps)
    fi = case.output.fields_interval
    fields_at = None if fi == 0 else Schedule(fi or end / 20, dt, nsteps)
    cp = case.checkpoint
    ck_every = None if cp.interval is None else max(1, round(cp.interval / dt))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CaseError([f"output.directory: cannot create {str(out_dir)!r}: {exc.strerror}; "
                         f"choose another with --out"], case.name) from None
    ck_dir = out_dir / "checkpoints"
    fields_path = out_dir / "fields.vtkhdf"
    writer = output.VTKHDFWriter(fields_path, case.output.precision) if fields_at else None
    meta = {
        "msph_version": __version__, "case": case.model_dump(mode="json"),
        "particles": sim.box.size, "dim": sim.dim, "ranks": 1,
        "threads": operators._core.get_max_threads(), "dt_max_s": sim.stability.dt_max,
        "stability": sim.stability.describe(), "status": "running",
        "fields": {k: {"unit": u, "description": d} for k, (u, d) in output.FIELDS.items()},
    }
    if ck_state is not None:
        sim.restore(ck_state)
        rows, fsteps = int(ck_meta["probe_rows"]), int(ck_meta["field_steps"])
        meta["restarted_from"] = str(ckpt_path)
        fp = output.CSVWriter(out_dir / "probes.csv", [], resume_rows=rows)
        fh = output.CSVWriter(out_dir / "history.csv", [], resume_rows=rows)
        if writer is not None:
            writer.resume(fsteps)
        say(f"restarting from {ckpt_path} (step {sim.step_index}, t = {sim.t:.6g} s)")
    else:
        rows = fsteps = 0
        fp = output.CSVWriter(out_dir / "probes.csv", ["time", *sim.probe_names])
        fh = output.CSVWriter(out_dir / "history.csv", HISTORY_COLUMNS)
        if writer is not None:
            writer.create()
    (out_dir / "run.json").write_text(json.dumps(meta, indent=2))
    counts = {"rows": rows, "fields": fsteps}

    def emit_rows():
        t_out = _time.perf_counter()
        fp.write([_fmt(x) for x in [sim.t, *sim.probe_values()]])
        fh.write([_fmt(x) for x in sim.history_row()])
        counts["rows"] += 1
        sim._tick("output", t_out)

    def emit_fields():
        t_out = _time.perf_counter()
        ids, f = sim.output_fields()
        writer.append(sim.t, ids, sim.box.points[ids], f)
        counts["fields"] += 1
        sim._tick("output", t_out)

    def save_checkpoint():
        info = {"time": sim.t, "probe_rows": counts["rows"], "field_steps": counts["fields"],
                "msph_version": __version__, "case": case.name}
        t_ck = _time.perf_counter()
        path = checkpoint.write(ck_dir, sim.step_index, sim.state(), info, keep=cp.keep)
        sim._tick("checkpoints", t_ck)
        return path

    mode = progress
    if mode == "auto":
        mode = "bar" if sys.stderr.isatty() else "log"
    bar = Progress(sim, end, nsteps, mode)
    t0 = _time.perf_counter()
    status = "completed"
    last_ck = _time.perf_counter()
    warned_range = False
    lo, hi = sim.material.table_range()
    try:
        with _Signals() as sig:
            if ck_state is None:
                sim.rates(sim.T, sim.rho, np.zeros(sim.box.size), 0.0)  # derivatives for row 0
                emit_rows()
                if writer is not None:
                    emit_fields()
            start = sim.step_index
            for k in range(start + 1, nsteps + 1):
                step_dt = min(dt, end - sim.t) if k == nsteps else dt
                if step_dt <= 0:
                    break
                try:
                    sim.step(step_dt)
                except BlowUp:
                    if writer is not None:  # the last good state (step() restored it)
                        emit_fields()
                    save_checkpoint()
                    raise
                sim.t = min(k * dt, end)  # no drift from summing dt
                Tl = sim.T[sim.alive]
                if not warned_range and (Tl.max() > hi or Tl.min() < lo):
                    what = f"above {hi:g} K" if Tl.max() > hi else f"below {lo:g} K"
                    if case.material.beyond_tables == "stop":
                        save_checkpoint()
                        raise BlowUp(f"at step {k} (t = {sim.t:.6g} s) the temperature went {what}, "
                                     f"outside the property tables, and material.beyond_tables = "
                                     f"'stop'; extend the tables or set it to 'clamp'")
                    warnings.warn(f"t = {sim.t:.6g} s: temperature {what}, beyond the property "
                                  f"tables; properties are held at their end values (clamped). "
                                  f"Set material.beyond_tables = 'stop' to stop instead.",
                                  stacklevel=2)
                    warned_range = True
                if probes_at(k):
                    emit_rows()
                if fields_at is not None and fields_at(k):
                    emit_fields()
                wall_due = cp.wall_interval is not None and _time.perf_counter() - last_ck > cp.wall_interval
                if (ck_every is not None and k % ck_every == 0) or (wall_due and k < nsteps):
                    save_checkpoint()
                    last_ck = _time.perf_counter()
                bar.update()
                stop = sig.received is not None or (stop_after is not None and k - start >= stop_after)
                if stop and k < nsteps:
                    path = save_checkpoint()
                    name = signal.Signals(sig.received).name if sig.received else "stop_after"
                    status = f"interrupted ({name}) at step {k}"
                    raise Interrupted(sig.received or 0,
                                      f"interrupted by {name} at step {k} (t = {sim.t:.6g} s); checkpoint "
                                      f"{path}; continue with: msph run --restart {out_dir}")
    except BlowUp as exc:
        status = f"failed: {exc}"
        raise
    except KeyboardInterrupt:
        status = "killed by a second SIGINT (no checkpoint)"
        raise
    except Interrupted:
        raise
    except Exception as exc:
        status = f"failed: {type(exc).__name__}: {exc}"
        raise
    finally:
        bar.close()
        fp.close()
        fh.close()
        meta.update(status=status, steps=sim.step_index, wall_s=_time.perf_counter() - t0,
                    setup_s=t_setup, end_time_s=sim.t, phase_s=dict(sim.timers),
                    operator_bytes=sim.op.storage_bytes + sim.grad_op.storage_bytes)
        tmp = out_dir / ".run.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2))
        os.replace(tmp, out_dir / "run.json")
    return RunResult(out_dir, sim.step_index, meta["wall_s"], status)
