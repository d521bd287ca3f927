"""Benchmarks (``msph bench``): where the time of a run goes, against the paper's algorithm.

``paper``   the paper's case (gfrp-laser: 64,000 particles, 12,000 steps of 1 ms) run for
            N steps through the real run path (outputs included) and extrapolated to the full
            run -- stated as such; time per step, ns per particle-step, peak memory, operator
            bytes per particle, a breakdown by phase. ``--compare-reference`` also runs the
            paper's algorithm (neighbour search and MSPH systems rebuilt every stage) for a few
            steps on the same machine and prints both per-step times, their ratio and the
            largest temperature difference between the two after those steps.
``size``    cost per step vs problem size (counts^3 lattices of the same case).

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

from . import case as casemod
from .driver import Interrupted, run
from .solver import Simulation

#: the paper's numbers (PHYSICS.md §9): serial time, and 128 MPI processes
PAPER_SERIAL_S = 117_159.0
PAPER_128_S = 1_653.0


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _timed_run(c, steps: int, rebuild: str = "local"):
    """Run ``steps`` steps of case ``c`` through msph.run in a scratch directory; returns
    (run.json meta, seconds of the step loop)."""
    with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = run(c, out=Path(d) / "run", progress="off", stop_after=steps, rebuild=rebuild)
        except Interrupted:
            res = None
        from .driver import open_run

        meta = open_run(Path(d) / "run").meta
        return meta, res


def paper(case_name: str = "gfrp-laser", steps: int = 50, compare_reference: bool = False,
          reference_steps: int = 3, overrides=None, say=print) -> dict:
    c = casemod.load(case_name, overrides)
    nsteps = max(1, math.ceil(c.time.end / c.time.dt - 1e-9))
    steps = min(steps, nsteps)
    meta, _ = _timed_run(c, steps)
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
    say(f"msph bench paper: {c.name}, {n} particles, {meta['threads']} thread(s)")
    say(f"  setup (neighbours + MSPH systems, stability check)  {setup:8.2f} s")
    say(f"  {steps} steps run                                     {loop:8.2f} s")
    say(f"  per step                                           {per_step * 1e3:8.2f} ms "
        f"({out['ns_per_particle_step']:.0f} ns per particle-step)")
    say(f"  full run, {nsteps} steps (extrapolated from {steps})     {full:8.1f} s "
        f"(paper: {PAPER_SERIAL_S:.0f} s serial, {PAPER_128_S:.0f} s on 128 processes)")
    say(f"  operator storage                                   {out['operator_bytes_per_particle']:8.0f} B/particle")
    say(f"  peak memory (RSS)                                  {out['peak_rss_mb']:8.0f} MB")
    say("  time per step by phase:")
    phases = meta["phase_s"]
    total = sum(phases.values())
    for k, v in sorted(phases.items(), key=lambda kv: -kv[1]):
        say(f"    {k:<46} {v / steps * 1e3:8.2f} ms  {100 * v / total:5.1f} %")
    other = loop - total
    say(f"    {'(python orchestration, not in a phase)':<46} {other / steps * 1e3:8.2f} ms")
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


def size(case_name: str = "gfrp-laser", counts=(20, 40, 60, 80), steps: int = 20, say=print) -> list[dict]:
    """Cost per step vs particle count on counts^3 lattices of the case (same dt)."""
    rows = []
    say(f"msph bench size: {case_name}, {steps} steps each")
    say(f"  {'particles':>10} {'setup (s)':>10} {'ms/step':>10} {'ns/particle-step':>17} {'B/particle':>11}")
    for n in counts:
        c = casemod.load(case_name, [f"geometry.counts=[{n},{n},{n}]"])
        meta, _ = _timed_run(c, steps)
        per = float(meta["wall_s"]) / steps
        p = int(meta["particles"])
        r = {"particles": p, "setup_s": meta["setup_s"], "per_step_s": per,
             "ns_per_particle_step": per / p * 1e9, "operator_bytes_per_particle": meta["operator_bytes"] / p}
        rows.append(r)
        say(f"  {p:>10} {r['setup_s']:>10.2f} {per * 1e3:>10.2f} {r['ns_per_particle_step']:>17.0f} "
            f"{r['operator_bytes_per_particle']:>11.0f}")
    return rows
