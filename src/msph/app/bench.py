"""Benchmarks (``msph bench``): where the time of a run goes, against the paper's algorithm.

``paper``   the paper's case (gfrp-laser: 64,000 particles, 12,000 steps of 1 ms) run for
            N steps through the real run path (outputs included) and extrapolated to the full
            run -- stated as such; time per step, ns per particle-step, peak memory, operator
            bytes per particle, a breakdown by phase. ``--compare-reference`` also runs the
            paper's algorithm (neighbour search and MSPH systems rebuilt every stage) for a few
            steps on the same machine and prints both per-step times, their ratio and the
            largest temperature difference between the two after those steps.
``size``    cost per step, set-up and peak memory vs problem size (counts^3 lattices of the
            same case, each in its own process).

Timings are wall-clock on whatever else the machine is doing: compare numbers of one run.
"""

from __future__ import annotations

import math
import resource
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from .. import case as casemod
from .driver import Interrupted, run, single_threaded_blas
from ..solver import Simulation

#: the paper's numbers (PHYSICS.md §9): serial time, and 128 MPI processes
PAPER_SERIAL_S = 117_159.0
PAPER_128_S = 1_653.0


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _timed_run(c, steps: int, rebuild: str = "local", stage: str = "auto"):
    """Run ``steps`` steps of case ``c`` through msph.run in a scratch directory; returns
    (run.json meta, seconds of the step loop)."""
    with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = run(c, out=Path(d) / "run", progress="off", stop_after=steps, rebuild=rebuild, stage=stage)
        except Interrupted:
            res = None
        from .driver import open_run

        meta = open_run(Path(d) / "run").meta
        return meta, res


def paper(case_name: str = "gfrp-laser", steps: int = 50, compare_reference: bool = False,
          reference_steps: int = 3, overrides=None, say=print, stage: str = "auto", start: int = 0) -> dict:
    """The case's first ``steps`` steps timed through ``msph.run`` (phases, setup, memory), the
    reference kernel's pass on its lattice and the interleaved ratio (3-D cases), the
    conduction operator alone; ``start`` > 0: also ``steps`` steps from step ``start`` on,
    interleaved with reference passes (the run advanced there first, untimed), since the
    first steps are usually a run's cheapest; ``compare_reference``: the paper's algorithm."""
    c = casemod.load(case_name, overrides)
    nsteps = max(1, math.ceil(c.time.end / c.time.dt - 1e-9))
    steps = min(steps, nsteps)
    if start < 0 or start + steps > nsteps:
        raise casemod.CaseError([f"--from: {start} is not a step from which {steps} step(s) of {c.name} can "
                                 f"run (0 <= --from <= {nsteps - steps}: the run has {nsteps} steps)"],
                                "msph bench paper")
    if start > 0 and c.geometry.dim != 3:
        raise casemod.CaseError([f"--from: {start}: the late steps are timed against the reference kernel, "
                                 f"which is 3-D; {c.name} is {c.geometry.dim}-D"], "msph bench paper")
    meta, _ = _timed_run(c, steps, stage=stage)
    n = int(meta["particles"])
    loop = float(meta["wall_s"])
    per_step = loop / steps
    setup = float(meta["setup_s"])
    full = setup + per_step * nsteps
    out = {"case": c.name, "particles": n, "steps_run": steps, "steps_full": nsteps,
           "threads": meta["threads"], "setup_s": setup, "per_step_s": per_step,
           "ns_per_particle_step": per_step / n * 1e9, "full_run_s": full,
           "operator_bytes_per_particle": meta["operator_bytes"] / n,
           "peak_rss_mb": _peak_rss_mb(), "phase_s": meta["phase_s"]}
    out["stage"] = meta["stage"]
    say(f"msph bench paper: {c.name}, {n} particles, {meta['threads']} thread(s), steps by the "
        + ("C++ core's stage" if meta["stage"] == "core" else "Python stage" + meta["stage"][len("python"):]))
    say(f"  setup (lattice stencil, conduction rows, dt check)  {setup:8.2f} s")
    say(f"  {steps} steps run                                     {loop:8.2f} s")
    say(f"  per step                                           {per_step * 1e3:8.2f} ms "
        f"({out['ns_per_particle_step']:.0f} ns per particle-step)")
    how = "measured" if steps == nsteps else f"extrapolated from the first {steps}"
    say(f"  full run, {nsteps} steps ({how})".ljust(53) + f"{full:8.1f} s "
        f"(paper: {PAPER_SERIAL_S:.0f} s serial, {PAPER_128_S:.0f} s on 128 processes)")
    if steps < nsteps:
        say("    (a lower bound: a run's first steps are usually its cheapest -- in the paper's case the "
            "last ones cost\n     2-3x as much, as the charring zone, where k varies, and the crater grow; "
            f"--steps {nsteps} runs them all,\n     --from STEP times --steps steps from STEP on)")
    say(f"  operator storage                                   {out['operator_bytes_per_particle']:8.0f} B/particle")
    say(f"  peak memory (RSS)                                  {out['peak_rss_mb']:8.0f} MB")
    say("  time per step by phase:")
    phases = meta["phase_s"]
    total = sum(phases.values())
    for k, v in sorted(phases.items(), key=lambda kv: -kv[1]):
        say(f"    {k:<46} {v / steps * 1e3:8.2f} ms  {100 * v / total:5.1f} %")
    other = loop - total
    say(f"    {'(python orchestration, not in a phase)':<46} {other / steps * 1e3:8.2f} ms")
    if c.geometry.dim == 3:
        ref = reference_pass_time(c)
        out["reference_pass_s"] = ref["pass_s"]
        out["reference_passes_per_step"] = per_step / ref["pass_s"]
        say(f"  reference kernel (benchmarks/reference_kernel.cpp: one scalar pass, 6 weighted sums of the "
            f"{ref['points']}-point stencil over {ref['rows']} rows): {ref['pass_s'] * 1e3:.2f} ms;")
        say(f"    a step costs {out['reference_passes_per_step']:.2f} reference passes (the run's mean step "
            f"against the best pass)")
        il = interleaved_ratio(c, steps, stage=stage)
        out["interleaved"] = il
        say(f"    interleaved, the first {il['blocks'] * il['block_steps']} steps in blocks of {il['block_steps']}, "
            f"a pass before each: the mean step {il['step_s'] * 1e3:.2f} ms against the best pass "
            f"{il['pass_s'] * 1e3:.2f} ms, {il['ratio']:.2f} passes per step")
        say(f"      (the best block {il['best_step_s'] * 1e3:.2f} ms, {il['best_ratio']:.2f} passes: the first "
            f"steps, where the bulk is still cold; steps cost more as the heat spreads)")
        if start > 0:
            late = interleaved_ratio(c, steps, stage=stage, start=start)
            out["interleaved_late"] = late
            say(f"    late in the run, steps {late['first_step'] + 1}-{late['last_step']} (the run advanced "
                f"there first, untimed: {late['advance_s']:.1f} s) in blocks of {late['block_steps']}, a pass "
                f"before each:")
            say(f"      the mean step {late['step_s'] * 1e3:.2f} ms against the best pass "
                f"{late['pass_s'] * 1e3:.2f} ms, {late['ratio']:.2f} passes per step (the best block "
                f"{late['best_step_s'] * 1e3:.2f} ms, {late['best_ratio']:.2f} passes)")
    kern = conduction_kernel(c)
    bw = copy_bandwidth()
    out["conduction_kernel"] = kern
    out["copy_bandwidth_GB_s"] = bw
    say(f"  conduction operator alone (support minima and exchanges of every row, as a stage): "
        f"{kern['pass_s'] * 1e3:.2f} ms, {kern['neighbours_per_particle']:.1f} neighbours/particle,")
    say(f"    at least {kern['bytes_per_pass'] / 1e6:.1f} MB moved: {kern['achieved_GB_s']:.1f} GB/s against "
        f"{bw:.1f} GB/s memory copy bandwidth (numpy, one core): "
        + ("compute-bound" if kern["achieved_GB_s"] < 0.5 * bw else "memory-bound"))
    if compare_reference:
        ref = compare(c, reference_steps)
        out["reference"] = ref
        ratio = ref["reference_per_step_s"] / ref["cached_per_step_s"]
        say(f"  reference (the paper's algorithm: neighbour search and MSPH systems rebuilt every stage),"
            f" {reference_steps} steps:")
        say(f"    reference {ref['reference_per_step_s'] * 1e3:9.1f} ms/step, cached "
            f"{ref['cached_per_step_s'] * 1e3:9.1f} ms/step: ratio {ratio:.1f}")
        say(f"    largest |T_reference - T_cached| after {reference_steps} steps: {ref['max_abs_dT_K']:.3g} K")
        out["reference_ratio"] = ratio
    return out


def reference_inputs(c):
    """The inputs of the reference kernel for case ``c`` (3-D): the padded field of the case's
    lattice, the flat offsets of its interior stencil and six weights per offset (the
    stencil's W_xx, W_yy, W_zz, W_xy, W_xz, W_yz)."""
    from ..numerics import conduction, geometry

    g = c.geometry
    lat = geometry.lattice(g.lengths, counts=g.counts, spacing=g.spacing)
    st = conduction.interior_stencil(g.kernel, g.h_over_dx, lat.spacing)
    pad = int(st.reach.max())
    shape = np.array(lat.shape, dtype=np.int64)
    ps = shape + 2 * pad
    flat = (st.offsets[:, 0] * ps[1] + st.offsets[:, 1]) * ps[2] + st.offsets[:, 2]
    W = st.W
    w = np.ascontiguousarray(np.stack([W[:, 0, 0], W[:, 1, 1], W[:, 2, 2], W[:, 0, 1], W[:, 0, 2],
                                       W[:, 1, 2]], axis=1), dtype=np.float64)
    T = np.random.default_rng(0).uniform(300.0, 1000.0, int(np.prod(ps)))
    return T, shape, pad, np.ascontiguousarray(flat, dtype=np.int64), w


def reference_pass_time(c, repeat: int = 7) -> dict:
    """The reference kernel (benchmarks/reference_kernel.cpp) on case ``c``'s lattice: the best
    of ``repeat`` passes, s, with the rows and stencil points."""
    from .. import _core

    T, shape, pad, flat, w = reference_inputs(c)
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        _core.reference_pass(T, int(shape[0]), int(shape[1]), int(shape[2]), pad, flat, w)
        best = min(best, time.perf_counter() - t0)
    return {"pass_s": best, "rows": int(np.prod(shape)), "points": int(flat.size) + 1}


def interleaved_ratio(c, steps: int = 30, block_steps: int = 5, stage: str = "auto", start: int = 0) -> dict:
    """The first ``steps`` steps of case ``c`` (the Simulation alone, no outputs; with ``start``
    > 0 the steps after step ``start``, the Simulation advanced there first, untimed:
    ``advance_s``) in blocks of ``block_steps``, a reference pass before each block
    (``first_step``, ``last_step``: the Simulation's step index before and after them).
    ``ratio``: their mean step over the best pass; ``best_ratio``: the best block's step over it. Both are measured side by side,
    so a busy moment of the machine does not land on one of them only (the run's mean step
    against a best pass, with outputs, overstates the ratio when it is noisy). The first
    blocks are the cheapest (the best one is usually the first): the cold bulk, untouched by
    the heat yet, takes its neighbour's properties and temperature; it shrinks step by step."""
    from .. import _core
    from ..solver import Simulation

    T, shape, pad, flat, w = reference_inputs(c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(c, force=True, stage=stage)
    dt = c.time.dt
    t0 = time.perf_counter()
    if start > 0:
        sim.advance(start, dt)
    else:
        sim.step(dt)  # warm
    advance_s = time.perf_counter() - t0
    first_step = sim.step_index
    blocks = max(1, math.ceil(steps / block_steps))
    best_step = best_pass = math.inf
    total = 0.0
    for _ in range(blocks):
        t0 = time.perf_counter()
        _core.reference_pass(T, int(shape[0]), int(shape[1]), int(shape[2]), pad, flat, w)
        best_pass = min(best_pass, time.perf_counter() - t0)
        t0 = time.perf_counter()
        sim.advance(block_steps, dt)
        took = time.perf_counter() - t0
        total += took
        best_step = min(best_step, took / block_steps)
    mean_step = total / (blocks * block_steps)
    return {"blocks": blocks, "block_steps": block_steps, "step_s": mean_step, "best_step_s": best_step,
            "pass_s": best_pass, "ratio": mean_step / best_pass, "best_ratio": best_step / best_pass,
            "first_step": first_step, "last_step": sim.step_index, "advance_s": advance_s}


def copy_bandwidth(mb: int = 128, repeat: int = 5) -> float:
    """This machine's memory bandwidth as one core sees it, GB/s: the best of ``repeat``
    copies of ``mb`` MB with numpy (read + write counted; a STREAM-'copy'-like figure)."""
    n = mb * 1024 * 1024 // 8
    a, b = np.ones(n), np.empty(n)
    np.copyto(b, a)
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t0)
    return 2 * a.nbytes / best / 1e9


def conduction_kernel(c, repeat: int = 10) -> dict:
    """The conduction operator's pass on the case's lattice at its initial state -- the
    support minima of k and the exchanges of every row (msph.numerics.conduction), as every stage
    needs them -- timed alone: seconds per pass and the bytes it must move at least (the
    row classes, T and k read once, Q written once), hence the achieved rate against
    :func:`copy_bandwidth`. The temperatures differ from row to row by a nanokelvin (k is
    that of the initial state): no row is in the cold bulk, whose exchanges the pass skips."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(c, force=True)
    kp = sim.body.stage_properties(sim.T.copy(), sim.chi, sim.rho)[0]  # one material: no halves
    T = sim.T + 1e-9 * np.arange(sim.box.size)
    Tf = sim.boundary.face_temperatures(0.0)
    sim.cond.apply(T, kp, sim.cond.row_minima(kp), Tf)
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        sim.cond.apply(T, kp, sim.cond.row_minima(kp), Tf)
        best = min(best, time.perf_counter() - t0)
    n = sim.box.size
    compulsory = n * (4 + 8 + 3 * 8 + 2 * 8 + 1)
    return {"particles": n, "neighbours_per_particle": len(sim.stencil.offsets) + 1, "pass_s": best,
            "bytes_per_pass": compulsory, "achieved_GB_s": compulsory / best / 1e9,
            "stencils": sim.cond.class_count}


@single_threaded_blas
def compare(c, steps: int) -> dict:
    """Same case, ``steps`` steps, cached operators vs rebuilt every stage."""
    res = {}
    T = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for mode in ("local", "every-step"):
            sim = Simulation(c, rebuild=mode)
            t0 = time.perf_counter()
            for _ in range(steps):
                sim.step(c.time.dt)
            res[mode] = (time.perf_counter() - t0) / steps
            T[mode] = sim.T.copy()
    a = np.isfinite(T["local"]) & np.isfinite(T["every-step"])
    return {"cached_per_step_s": res["local"], "reference_per_step_s": res["every-step"],
            "max_abs_dT_K": float(np.max(np.abs(T["local"][a] - T["every-step"][a]), initial=0.0))}


def size_one(case_name: str, n: int, steps: int) -> dict:
    """One row of :func:`size`, in this process: the case on an n^3 lattice, its time step
    scaled with the spacing squared from the case's (the explicit limit scales so), run for
    ``steps`` steps; the process's peak RSS is this size's (call it in a fresh process)."""
    base = casemod.load(case_name)
    n0 = base.geometry.particle_counts()[0]
    dt = base.time.dt * min(1.0, ((n0 - 1) / (n - 1)) ** 2)
    c = casemod.load(case_name, [f"geometry.counts=[{n},{n},{n}]", f"time.dt={dt!r}",
                                 f"time.end={dt * (steps + 1)!r}"])
    rss0 = _peak_rss_mb()
    meta, _ = _timed_run(c, steps)
    per = float(meta["wall_s"]) / steps
    p = int(meta["particles"])
    return {"particles": p, "dt_s": dt, "setup_s": meta["setup_s"], "per_step_s": per,
            "ns_per_particle_step": per / p * 1e9, "operator_bytes_per_particle": meta["operator_bytes"] / p,
            "peak_rss_mb": _peak_rss_mb(), "rss_before_mb": rss0,
            "rss_bytes_per_particle": (_peak_rss_mb() - rss0) * 2**20 / p}


def size(case_name: str = "gfrp-laser", counts=(20, 40, 60, 80), steps: int = 20, say=print) -> list[dict]:
    """Cost vs particle count on counts^3 lattices of the case, each size in its own process
    (so that its peak RSS is its own): set-up, time per step, operator bytes and peak RSS per
    particle (the RSS above what the process held before the case: Python, numpy, msph)."""
    import json
    import subprocess
    import sys

    rows = []
    say(f"msph bench size: {case_name}, {steps} steps each, dt scaled with the spacing squared, "
        f"each size in its own process")
    say(f"  {'particles':>10} {'setup (s)':>10} {'ms/step':>10} {'ns/particle-step':>17} "
        f"{'operator B/particle':>20} {'peak RSS (MB)':>14} {'RSS B/particle':>15}")
    for n in counts:
        code = (f"import json, msph.app.bench as b; print(json.dumps(b.size_one({case_name!r}, {int(n)}, "
                f"{int(steps)})))")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if r.returncode != 0:  # say why (the last line of the error) and go on
            why = (r.stderr.strip().splitlines() or ["no message"])[-1]
            rows.append({"counts": int(n), "error": why})
            say(f"  {int(n)}^3: not run: {why}")
            continue
        row = json.loads(r.stdout.strip().splitlines()[-1])
        rows.append(row)
        say(f"  {row['particles']:>10} {row['setup_s']:>10.2f} {row['per_step_s'] * 1e3:>10.2f} "
            f"{row['ns_per_particle_step']:>17.0f} {row['operator_bytes_per_particle']:>20.0f} "
            f"{row['peak_rss_mb']:>14.0f} {row['rss_bytes_per_particle']:>15.0f}")
    return rows


def overhead(case_name: str = "tacot-tc1", counts=(41, 101, 201, 501), steps: int = 2000,
             say=print) -> dict:
    """The cost of a step of a small 1-D case against its particle count, for the core's stage
    (:mod:`msph.solver.stage`) and the Python stage, in this process: per count, the best of
    three timings of ``steps`` steps after 50 to warm up (the case's spacing changed to give
    ``counts`` particles, its dt kept); then a least-squares line through them: the fixed cost
    of a step (its intercept, microseconds) and the cost per particle-step (its slope, ns)."""
    import time

    base = casemod.load(case_name)
    if base.geometry.dim != 1:
        raise casemod.CaseError([f"msph bench overhead: {case_name!r} is {base.geometry.dim}-D; the "
                                 f"benchmark changes the spacing of a 1-D case"], case_name)
    L = base.geometry.lengths[0]
    say(f"msph bench overhead: {case_name}, {steps} steps per timing (best of 3), 1-D, dt = "
        f"{base.time.dt:g} s")
    say(f"  {'particles':>10} {'core stage (us/step)':>22} {'Python stage (us/step)':>24}")
    rows = []
    for n in counts:
        c = casemod.load(case_name, [f"geometry.spacing={L / (int(n) - 1)!r}"])
        row = {"particles": int(n)}
        for stage in ("auto", "python"):
            sim = Simulation(c, stage=stage)
            dt = c.time.dt
            sim.advance(50, dt)
            best = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                if stage == "auto":
                    sim.advance(steps, dt)
                else:
                    for _ in range(steps):
                        sim.step(dt)
                best = min(best, (time.perf_counter() - t0) / steps)
            row["core_us" if stage == "auto" else "python_us"] = best * 1e6
            row["fused" if stage == "auto" else "_"] = sim.fused
        row.pop("_", None)
        rows.append(row)
        say(f"  {row['particles']:>10} {row['core_us']:>22.1f} {row['python_us']:>24.1f}"
            f"{'' if row['fused'] else '  (the core stage does not cover this case)'}")
    out = {"case": case_name, "steps": steps, "rows": rows}
    if len(rows) >= 2:
        x = np.array([r["particles"] for r in rows], dtype=float)
        for key in ("core_us", "python_us"):
            slope, icpt = np.polyfit(x, [r[key] for r in rows], 1)
            out[key.replace("_us", "_fixed_us")] = float(icpt)
            out[key.replace("_us", "_ns_per_particle_step")] = float(slope * 1e3)
        say(f"  fixed cost per step: core stage {out['core_fixed_us']:.1f} us, Python stage "
            f"{out['python_fixed_us']:.1f} us; per particle-step: {out['core_ns_per_particle_step']:.0f} "
            f"and {out['python_ns_per_particle_step']:.0f} ns")
    return out


def _mpiexec() -> str | None:
    import shutil
    import sys

    return shutil.which("mpiexec") or shutil.which("mpiexec", path=str(Path(sys.executable).parent))


def halo_model(case_name: str = "gfrp-laser", ranks=(2, 4, 8, 16, 32, 64, 128), overrides=None,
               say=print) -> list[dict]:
    """Communication per rank per step from the decomposition's plan (no run, no MPI): the
    halo of this code against the paper's all-gather of the same fields of every particle."""
    from .. import parallel
    from ..solver.simulation import case_lattice, case_stencil, ghost_radius

    c = casemod.load(case_name, overrides)
    lat, _ = case_lattice(c)  # the Simulation's lattice, stencil and ghost columns
    radius = ghost_radius(lat, case_stencil(c, lat))
    f = exchanged_fields_per_step(c)
    rows = []
    say(f"msph bench scaling --model: {c.name}, {lat.size} particles, {f} field(s) exchanged "
        f"per step (8 B each per ghost)")
    say(f"  {'ranks':>5} {'grid':>7} {'own/rank':>9} {'ghosts/rank':>12} {'halo kB/rank':>13} "
        f"{'all-gather kB/rank':>19} {'halo/all-gather':>16}")
    for P in ranks:
        try:
            d = parallel.Decomposition(lat.shape, lat.spacing, radius, P)
        except parallel.DecompositionError as exc:
            say(f"  {P:>5}  not possible: {exc}")
            continue
        t = d.halo_table(f)
        halo = np.array([r["halo_bytes"] for r in t], dtype=float)
        allg = np.array([r["allgather_bytes"] for r in t], dtype=float)
        row = {"ranks": P, "grid": list(d.grid), "own_mean": float(np.mean([r["own"] for r in t])),
               "ghosts_mean": float(np.mean([r["ghosts"] for r in t])),
               "ghosts_max": int(max(r["ghosts"] for r in t)),
               "halo_bytes_mean": float(halo.mean()), "halo_bytes_max": float(halo.max()),
               "allgather_bytes_mean": float(allg.mean())}
        rows.append(row)
        say(f"  {P:>5} {d.grid[0]:>3}x{d.grid[1]:<3} {row['own_mean']:>9.0f} {row['ghosts_mean']:>12.0f} "
            f"{halo.mean() / 1e3:>13.1f} {allg.mean() / 1e3:>19.1f} {halo.mean() / allg.mean():>16.3f}")
    return rows


def exchanged_fields_per_step(c) -> int:
    """Doubles per ghost per step: T after the first Heun stage, T (and the ablation fronts'
    energy) at the end of the step."""
    end = 2 if c.ablation is not None else 1
    return end + (1 if c.time.scheme == "heun" else 0)


def scaling(case_name: str = "gfrp-laser", ranks=(1, 2), threads=(1,), steps: int = 50,
            overrides=None, say=print) -> list[dict]:
    """The paper's Table 1 on this machine: the case run for ``steps`` steps with every
    (ranks, threads) configuration (``mpiexec -n R msph run ... --threads T``), time per step,
    speed-up and parallel efficiency against the first configuration, halo volume per rank
    per step and the time spent communicating."""
    import json
    import os
    import subprocess
    import sys

    c = casemod.load(case_name, overrides)
    nsteps = max(1, math.ceil(c.time.end / c.time.dt - 1e-9))
    steps = min(steps, nsteps)
    mpiexec = _mpiexec()
    rows = []
    say(f"msph bench scaling: {c.name}, {steps} steps per configuration (full run extrapolated "
        f"to {nsteps} steps), on {os.cpu_count()} cores")
    head = (f"  {'ranks x threads':>15} {'ms/step':>9} {'full run (s)':>13} {'speed-up':>9} "
            f"{'efficiency':>10} {'halo kB/rank/step':>18} {'comm ms/step':>13} {'comm %':>7}")
    lines = []
    base = None
    with tempfile.TemporaryDirectory() as tmp:
        for R in ranks:
            for T in threads:
                out = Path(tmp) / f"r{R}t{T}"
                cmd = [sys.executable, "-m", "msph", "run", case_name, "--out", str(out),
                       "--no-progress", "--quiet", "--threads", str(T), "--stop-after", str(steps)]
                for s in overrides or []:
                    cmd += ["--set", s]
                if R > 1:
                    if mpiexec is None:
                        raise RuntimeError("msph bench scaling: no mpiexec found (pip install 'msph[mpi]')")
                    cmd = [mpiexec, "-n", str(R), *cmd]
                env = dict(os.environ, OMP_NUM_THREADS=str(T))
                p = subprocess.run(cmd, env=env, capture_output=True, text=True)
                if p.returncode not in (0, 4):  # 4: stopped after --stop-after steps
                    raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
                meta = json.loads((out / "run.json").read_text())
                done = int(meta["steps"])
                ph = meta["phase_s"]
                loop = float(meta["wall_s"]) - ph.get("checkpoints", 0.0) - ph.get("output", 0.0)
                per = loop / done
                pr = meta.get("per_rank") or [{"exchange_bytes": 0, "exchange_s": 0.0, "reduce_s": 0.0}]
                halo = max(r["exchange_bytes"] for r in pr) / done
                comm_s = max(r["exchange_s"] + r["reduce_s"] for r in pr) / done
                if base is None:
                    base = (per, R * T)
                speed = base[0] / per
                eff = speed / (R * T / base[1])
                row = {"ranks": R, "threads": T, "per_step_s": per, "full_run_s": meta["setup_s"] + per * nsteps,
                       "speed_up": speed, "efficiency": eff, "halo_bytes_per_rank_step": halo,
                       "comm_s_per_step": comm_s, "setup_s": meta["setup_s"]}
                rows.append(row)
                lines.append(f"  {f'{R} x {T}':>15} {per * 1e3:>9.2f} {row['full_run_s']:>13.1f} {speed:>9.2f} "
                             f"{100 * eff:>9.1f}% {halo / 1e3:>18.1f} {comm_s * 1e3:>13.2f} "
                             f"{100 * comm_s / per:>6.1f}%")
                say(lines[-1] if len(lines) > 1 else head + "\n" + lines[-1])
    say("  (speed-up and efficiency against the first configuration; comm = halo exchange + "
        "reductions, slowest rank; the paper: 55 % efficiency on 128 processes)")
    return rows
