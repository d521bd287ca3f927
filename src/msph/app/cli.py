"""The msph command line: run, check and plot cases of the MSPH solver for laser-irradiated,
decomposing composites."""

from __future__ import annotations

import argparse
import os
import sys

#: the text of ``msph --help`` (plain text: argparse prints it as it is)
DESCRIPTION = ("msph: the MSPH solver for laser-irradiated, decomposing composites. Run a case "
               "(a TOML file or a built-in case), check one before running it, plot a run.")
EPILOG = ("exit codes: 0 done; 2 bad input (the case, the command line, a checkpoint); 3 "
          "numerical blow-up; 1 (msph verify) a verification case outside its tolerance; 4 stopped by --stop-after (continue with --restart); 128 + the "
          "signal when stopped by one (130 Ctrl-C, 143 SIGTERM). "
          "'msph COMMAND --help' describes a command.")

#: The case ``msph run`` runs when none is named.
DEFAULT_CASE = "gfrp-laser"


def _info(args) -> int:
    import msph

    print(f"msph {msph.__version__}")
    print(f"python {sys.version.split()[0]}")
    b = msph._core.build_info()
    print(f"core: compiler {b['compiler']}, C++ {b['cxx_standard']}, OpenMP {b['openmp']}, "
          f"{b['build_type']} {b['flags']}")
    print(f"OpenMP threads: {msph.get_max_threads()} (set OMP_NUM_THREADS to change), "
          f"wait policy {os.environ.get('OMP_WAIT_POLICY', 'default')} (OMP_WAIT_POLICY), "
          f"spin {os.environ.get('GOMP_SPINCOUNT', 'default')} (GOMP_SPINCOUNT)")
    import numpy
    import scipy

    print(f"numpy {numpy.__version__}, scipy {scipy.__version__}")
    try:
        import mpi4py
        from mpi4py import MPI

        print(f"MPI: mpi4py {mpi4py.__version__}, {MPI.Get_library_version().splitlines()[0].strip()}")
    except ImportError:
        print("MPI: not available (pip install 'msph[mpi]')")
    return 0


def _run(args) -> int:

    from .. import case as casemod
    from .driver import Interrupted, case_of_run, run
    from ..solver import BlowUp

    if args.restart is not None:
        c = case_of_run(args.restart) if args.case is None else casemod.load(args.case, args.set)
        if args.case is None and args.set:
            label = f"{args.restart}/run.json"
            raw = c.model_dump(mode="json")
            try:
                casemod.apply_overrides(raw, args.set)
            except casemod.CaseError as exc:
                exc.source = label
                raise
            c = casemod.validate(raw, label)
    else:
        c = casemod.load(args.case or DEFAULT_CASE, args.set)
    progress = "off" if (args.quiet or args.no_progress) else "auto"
    log = (lambda msg: None) if args.quiet else None
    try:
        res = run(c, out=args.out, force=args.force, overwrite=args.overwrite, log=log,
                  progress=progress, restart=args.restart, threads=args.threads,
                  stop_after=args.stop_after, stage=args.stage)
    except BlowUp as exc:
        _say(f"error: {exc}")
        return 3
    except Interrupted as exc:
        _say(f"stopped: {exc}")
        return 128 + exc.signum if exc.signum else 4
    if not args.quiet and (res.steps_run or args.restart is None):
        more = f" (from step {res.steps - res.steps_run} to {res.steps})" if args.restart is not None else ""
        worst = ""
        if res.worst_energy_error is not None:
            e, te = res.worst_energy_error
            worst = f", worst energy error {e:+.1e} (t = {te:.4g} s)"
        _say(f"{c.name}: {res.steps_run} steps{more} in {res.wall_s:.2f} s{worst} -> {res.out_dir}", sys.stdout)
    return 0


def _positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a bad one is a usage error, exit code 2)."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return n


MAX_THREADS = 1024  # (100,000 OpenMP threads crashed the runtime: a segmentation fault, no message)


def _thread_count(text: str) -> int:
    """An argparse type: a number of OpenMP threads, 1 to MAX_THREADS (exit code 2 otherwise)."""
    n = _positive_int(text)
    if n > MAX_THREADS:
        raise argparse.ArgumentTypeError(f"at most {MAX_THREADS} threads, got {text!r} (this machine has "
                                         f"{os.cpu_count()} cores)")
    return n


def _say(msg: str, stream=None) -> None:
    """Print once per run: on rank 0 of an MPI run (every rank raises the same errors)."""
    from ..parallel import world

    if world().rank == 0:
        print(msg, file=stream or sys.stderr, flush=True)


def _check(args) -> int:
    """Validate a case and report what a run would do, without writing anything."""
    import math
    import time

    import numpy as np

    from .. import case as casemod
    from .. import get_max_threads, set_num_threads
    from ..solver import BlowUp, Simulation

    c = casemod.load(args.case, args.set)
    if args.threads is not None:
        set_num_threads(args.threads)
    memory = casemod.memory_problem(c)
    if memory is not None and not args.force:
        raise casemod.CaseError([memory], c.label)
    t0 = time.perf_counter()
    try:
        sim = Simulation(c, force=args.force)
    except casemod.CaseError as exc:
        exc.source = c.label
        raise
    setup = time.perf_counter() - t0
    steps = max(1, math.ceil(c.time.end / c.time.dt - 1e-9))
    probe = min(3, steps)
    t1 = time.perf_counter()
    try:
        for _ in range(probe):
            sim.step(c.time.dt)
    except BlowUp as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    per_step = (time.perf_counter() - t1) / probe
    mem = sim.cond.storage_bytes
    print(f"case {c.name}: valid")
    print(f"  particles       {sim.box.size} ({sim.dim}-D, spacing {np.round(sim.box.spacing * 1e3, 6).tolist()} mm, "
          f"{c.geometry.kernel}, h/dx = {c.geometry.h_over_dx})")
    if sim.depth is not None:
        st = sim.depth.stretch * sim.depth.dxi
        print(f"  graded          {sim.depth.count} planes along z, spacings {st.min() * 1e3:.4g} to "
              f"{st.max() * 1e3:.4g} mm (a mapped lattice at {sim.depth.dxi * 1e3:.6g} mm, the geometry's)")
    if c.layers is not None:
        body = sim.body
        dz = float(sim.box.spacing[-1])
        for i, ply in enumerate(c.layer_stack()):
            m = ply.material
            ang = f", ply angle {m.ply_angle_deg:g} deg" if m.rotation is None else ""
            inter = ""
            if i > 0:
                h = ply.contact_conductance
                inter = (f"; interface in front: {body.interfaces[i - 1].size} particles, "
                         + ("perfect contact" if h is None else f"contact conductance {h:g} W/(m^2 K)"))
            sp = ply.spacings
            if sp is None:
                spacing = f"{ply.thickness / dz:.0f} spacings of {dz * 1e3:.6g} mm"
            elif max(sp) - min(sp) <= 1e-9 * max(sp):
                spacing = f"{len(sp)} spacings of {sp[0] * 1e3:.6g} mm"
            else:
                spacing = f"{len(sp)} spacings from {sp[0] * 1e3:.4g} to {sp[-1] * 1e3:.4g} mm"
            print(f"  layer {i:<9} z {ply.z0 * 1e3:.6g}-{(ply.z0 + ply.thickness) * 1e3:.6g} mm "
                  f"({spacing}), {m.name!r}{ang}, {int(np.sum(body.part == i))} particles inside{inter}")
    print(f"  conduction      MSPH stencil of {len(sim.stencil.offsets) + 1} points, flux form; "
          f"{sim.cond.class_count} distinct rows (faces, edges, corners folded)")
    print(f"  time step       dt = {c.time.dt:g} s, {sim.stability.describe()}")
    print(f"  steps           {steps} ({c.time.scheme}), "
          + ("in the C++ core, a run of steps per call" if sim.fused else
             f"by the Python stage ({sim.stage_reason}; docs/performance.md)"))
    need = c.memory_estimate()[1]
    print(f"  memory          about {need / 1e9:.2g} GB at the peak (estimate); {mem / 1e6:.1f} MB of it "
          f"the conduction operator ({mem / sim.box.size:.0f} B/particle)")
    print(f"  estimate        setup {setup:.1f} s, {per_step * 1e3:.1f} ms/step -> about "
          f"{setup + per_step * steps:.0f} s for the run ({get_max_threads()} thread"
          f"{'' if get_max_threads() == 1 else 's'})")
    # valid, but the outputs would not show what the user wants
    for w in (casemod.pulse_sampling_warnings(c) + casemod.probe_interface_warnings(c)
              + casemod.symmetry_plane_warnings(c)):
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _plot(args) -> int:
    from pathlib import Path

    from ..case import CaseError

    d = Path(args.run_dir)
    for f in ("run.json", "probes.csv", "history.csv"):
        if not (d / f).is_file():
            raise CaseError([f"RUN_DIR: {str(d)!r} has no {f}; is it an msph run directory?"],
                            args.run_dir)
    from ..io.plot import plot_run

    out = Path(args.out) if args.out else d / "plots"
    if out.exists() and not out.is_dir():
        raise CaseError([f"--out: {str(out)!r} exists and is not a directory; choose another"], args.run_dir)
    existed = out.exists()
    try:
        paths = plot_run(d, args.out, time=args.time)
    except (OSError, ValueError, KeyError) as exc:
        # a damaged run directory (a truncated CSV, a fields file that is not HDF5, run.json
        # that is not JSON): the error names what could not be read, and no empty folder stays
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        where = getattr(exc, "filename", None)
        raise CaseError([f"RUN_DIR: {str(d)!r} cannot be plotted: {exc}"
                         + ("" if where or str(d) in str(exc) else
                            " (run.json, probes.csv, history.csv or fields.vtkhdf is damaged)")],
                        args.run_dir) from None
    for path in paths:
        print(path)
    return 0


def _bench(args) -> int:
    import json

    from . import bench
    from ..case import CaseError

    if args.start is not None and args.what != "paper":
        raise CaseError([f"--from: {args.start}: only 'msph bench paper' times late steps"], "msph bench")
    if args.json and (os.path.isdir(args.json) or not os.path.isdir(os.path.dirname(os.path.abspath(args.json)))):
        raise CaseError([f"--json: {args.json!r} is a directory or in a folder that does not exist; "
                         f"give a file name"], "msph bench")
    if args.what == "paper":
        out = bench.paper(args.case or DEFAULT_CASE, steps=args.steps or 50, compare_reference=args.compare_reference,
                          reference_steps=args.reference_steps, overrides=args.set, stage=args.stage,
                          start=args.start or 0)
    elif args.what == "scaling":
        case = args.scaling_case or args.case or DEFAULT_CASE
        if args.model:
            out = bench.halo_model(case, ranks=_ints(args.model, "--model"), overrides=args.set)
        else:
            out = bench.scaling(case, ranks=_ints(args.ranks, "--ranks"),
                                threads=_ints(args.threads, "--threads"), steps=args.steps or 50,
                                overrides=args.set)
    elif args.what == "overhead":
        out = bench.overhead(args.case or "tacot-tc1", counts=_ints(args.counts or "41,101,201,501", "--counts"),
                             steps=args.steps or 2000)
    else:
        counts = _ints(args.counts or "20,40,60,80", "--counts")
        if min(counts) < 4:
            raise CaseError([f"--counts: {args.counts!r}: 'size' needs at least 4 particles per axis"], "msph bench")
        out = bench.size(args.case or DEFAULT_CASE, counts=counts, steps=args.steps or 50)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


def _ints(text: str, name: str) -> list[int]:
    from ..case import CaseError

    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        vals = []
    if not vals or min(vals) < 1:
        raise CaseError([f"{name}: expected a comma-separated list of positive integers, got {text!r}"],
                        "msph bench")
    return vals


def _case_description(path) -> str:
    import tomllib

    with open(path, "rb") as f:
        return tomllib.load(f).get("description", "")


def _cases(args) -> int:
    from ..case import builtin_cases, verification_cases

    cases = builtin_cases()
    checks = verification_cases()
    width = max(len(n) for n in cases)
    for name in sorted(set(cases) - set(checks)):
        mark = " (default)" if name == DEFAULT_CASE else ""
        print(f"{name:<{width}}  {_case_description(cases[name])}{mark}")
    print("\nverification cases (msph verify runs them against their references):")
    for name in sorted(checks):
        print(f"{name:<{width}}  {_case_description(checks[name])}")
    return 0


def _verify(args) -> int:
    from . import verification

    if args.threads is not None:
        from .. import set_num_threads

        set_num_threads(args.threads)
    print(f"msph verify: running {', '.join(args.names) if args.names else 'every verification case'} "
          f"into {args.out}/")
    results = verification.verify(args.names, out=args.out, plot=args.plot)
    failed = [o for o in results if not o.passed]
    print(f"{len(results) - len(failed)} of {len(results)} comparisons within tolerance"
          + (f"; outside: {', '.join(sorted({o.case for o in failed}))}" if failed else ""))
    return 1 if failed else 0


def _show_case(args) -> int:
    from ..case import CaseError, builtin_cases

    cases = builtin_cases()
    if args.name not in cases:
        raise CaseError([f"no built-in case {args.name!r} (built-in: {', '.join(sorted(cases))})"],
                        "show-case")
    sys.stdout.write(cases[args.name].read_text())
    return 0


def make_parser() -> argparse.ArgumentParser:
    from msph import __version__

    p = argparse.ArgumentParser(prog="msph", description=DESCRIPTION, epilog=EPILOG)
    p.add_argument("--version", action="version", version=f"msph {__version__}")
    sub = p.add_subparsers(dest="command")
    s = sub.add_parser("info", help="version, build, threads, MPI availability")
    s.set_defaults(func=_info)
    s = sub.add_parser("run", help="run a case (a TOML file or a built-in case name)")
    s.add_argument("case", nargs="?", default=None,
                   help=f"case file or built-in case name (default: {DEFAULT_CASE}; with "
                        f"--restart, the case the run was started with)")
    s.add_argument("--out", help="run directory (default: output.directory or runs/<name>)")
    s.add_argument("--restart", metavar="RUN_DIR",
                   help="continue RUN_DIR from its newest valid checkpoint (only time.end may change)")
    s.add_argument("--no-progress", action="store_true",
                   help="no progress bar or periodic log lines")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a case value by its dotted key, e.g. --set time.end=5")
    s.add_argument("--force", action="store_true",
                   help="run even if the time step is above the stability limit or the case "
                        "seems too large for this machine's memory")
    s.add_argument("--overwrite", action="store_true", help="reuse a non-empty run directory")
    s.add_argument("--quiet", action="store_true", help="no progress or summary output")
    s.add_argument("--threads", type=_thread_count, metavar="N",
                   help="OpenMP threads (per MPI rank under mpiexec; default OMP_NUM_THREADS "
                        "or all cores)")
    s.add_argument("--stop-after", type=_positive_int, metavar="STEPS",
                   help="stop after this many steps with a checkpoint, as on SIGTERM (job-length "
                        "control; exit code 4; continue with --restart)")
    s.add_argument("--stage", choices=["auto", "python"], default="auto",
                   help="who runs the steps: 'auto' the C++ core where it covers the case (msph "
                        "check says), 'python' always the Python stage; the same results "
                        "(docs/performance.md)")
    s.set_defaults(func=_run)
    s = sub.add_parser("check", help="validate a case and report particles, neighbours, "
                                     "conditioning, stable dt, memory and a time estimate")
    s.add_argument("case", nargs="?", default=DEFAULT_CASE, help="case file or built-in case name")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a case value")
    s.add_argument("--force", action="store_true", help="report even if dt is unstable or the case "
                                                        "seems too large for this machine's memory")
    s.add_argument("--threads", type=_thread_count, metavar="N",
                   help="OpenMP threads for the time estimate (default OMP_NUM_THREADS or all "
                        "cores)")
    s.set_defaults(func=_check)
    s = sub.add_parser("plot", help="PNG figures of a run: probes, depth profiles, fronts, "
                                    "energy balance, mid-plane maps")
    s.add_argument("run_dir", metavar="RUN_DIR")
    s.add_argument("--out", help="where to write the PNGs (default: RUN_DIR/plots)")
    s.add_argument("--time", type=float, metavar="T",
                   help="the mid-plane maps at the field output nearest T seconds (default: the last)")
    s.set_defaults(func=_plot)
    s = sub.add_parser("bench", help="benchmarks: 'paper' (the paper's case, phases, the "
                                     "paper's algorithm), 'size' (cost vs particle count), "
                                     "'overhead' (a small 1-D case: the fixed cost of a step, "
                                     "core and Python stages) or 'scaling' (MPI ranks x "
                                     "threads: the paper's Table 1)")
    s.add_argument("what", choices=["paper", "size", "overhead", "scaling"])
    s.add_argument("scaling_case", nargs="?", default=None, metavar="CASE",
                   help="'scaling': the case (default: --case)")
    s.add_argument("--ranks", default="1,2", help="'scaling': MPI ranks to run (default 1,2)")
    s.add_argument("--threads", default="1", help="'scaling': OpenMP threads per rank (default 1)")
    s.add_argument("--model", metavar="RANKS",
                   help="'scaling': no runs; the halo vs the paper's all-gather per rank for these "
                        "rank counts, from the decomposition plan (e.g. 2,4,8,16,32,64,128)")
    s.add_argument("--case", default=None, help=f"case (default {DEFAULT_CASE}; 'overhead': tacot-tc1)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a case value")
    s.add_argument("--steps", type=_positive_int, default=None,
                   help="steps to run and time (default 50; 'overhead': 2000 per timing)")
    s.add_argument("--from", dest="start", type=int, default=None, metavar="STEP",
                   help="'paper': also time --steps steps from step STEP on against reference passes "
                        "(the run advanced there first, untimed): a run's first steps are usually its "
                        "cheapest (e.g. --from 8000 for the paper case's late steps)")
    s.add_argument("--compare-reference", action="store_true",
                   help="also time the paper's algorithm (rebuild every stage) and compare")
    s.add_argument("--reference-steps", type=_positive_int, default=3,
                   help="steps of the reference comparison (default 3)")
    s.add_argument("--stage", choices=["auto", "python"], default="auto",
                   help="'paper': who runs the steps ('python': the Python stage, whose phases "
                        "are timed one by one; default auto: the C++ core where it covers the case)")
    s.add_argument("--counts", default=None, help="'size': lattice counts per axis (default 20,40,60,80); "
                                                  "'overhead': particles of the column (default 41,101,201,501)")
    s.add_argument("--json", help="also write the numbers to this JSON file")
    s.set_defaults(func=_bench)
    s = sub.add_parser("cases", help="list the built-in cases")
    s.set_defaults(func=_cases)
    s = sub.add_parser("verify", help="run the verification cases and compare them with their "
                                      "closed forms or reference data (exit code 1 if one is "
                                      "outside its tolerance)")
    s.add_argument("names", nargs="*", metavar="NAME", help="verification cases (default: all; "
                                                            "msph cases lists them)")
    s.add_argument("--out", default="verification", help="directory of the runs (default: verification)")
    s.add_argument("--plot", action="store_true", help="also write NAME/plots/verification.png")
    s.add_argument("--threads", type=_thread_count, metavar="N", help="OpenMP threads")
    s.set_defaults(func=_verify)
    s = sub.add_parser("show-case", help="print a built-in case file (to copy and edit)")
    s.add_argument("name")
    s.set_defaults(func=_show_case)
    return p


def console(argv: list[str] | None = None) -> int:
    """The ``msph`` command (:func:`main`, then ready to exit): everything still alive is
    moved out of the garbage collector's reach (``gc.freeze``), so the interpreter's last
    collection at exit skips the ~45,000 objects of the imports (30 ms of a 2 s run). The
    run's own state is gone by then (a Simulation is freed by reference counting)."""
    rc = main(argv)
    import gc

    gc.freeze()
    return rc


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the command's own usage line, not the top level's
        subs = next((a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction)), {})
        (subs.get(getattr(args, "command", None)) or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    import warnings

    warnings.showwarning = lambda message, *a, **k: print(f"warning: {message}", file=sys.stderr)
    from ..case import CaseError
    from ..io.checkpoint import CheckpointError
    from ..numerics.operators import OperatorError

    from ..parallel import world

    comm = world()
    try:
        return args.func(args)
    except CaseError as exc:
        _say("\n".join([f"error: {exc.source}: {len(exc.problems)} problem(s):",
                        *[f"  {p}" for p in exc.problems]]))
        return 2
    except OperatorError as exc:  # an MSPH system that cannot be solved: the particle set-up
        _say(f"error: {exc}\n  (set by the case keys geometry.kernel, geometry.h_over_dx and "
             f"geometry.counts or geometry.spacing)")
        return 2
    except CheckpointError as exc:
        _say(f"error: {exc}")
        return 2
    except BrokenPipeError:  # the reader went away (msph cases | head): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except BaseException as exc:
        if comm.size == 1 or isinstance(exc, SystemExit):
            raise
        # an error on this rank alone: the others may be waiting for it in a collective
        # operation; show it and stop every rank (mpiexec reports the abort). The launcher
        # forwards a rank's output from a pipe and may tear the job down on the abort before it
        # has read what was written just before (a CI run lost this very message once, on
        # 2026-12-25), so the rank waits half a second between its flushed message and the abort.
        import time
        import traceback

        sys.stdout.flush()
        print(f"msph: error on MPI rank {comm.rank} of {comm.size}: {type(exc).__name__}: {exc}\n"
              + "".join(traceback.format_exception(exc)), file=sys.stderr, flush=True)
        time.sleep(0.5)
        comm.abort(1)
        return 1


if __name__ == "__main__":
    sys.exit(main())
