"""The ``msph`` command line."""

from __future__ import annotations

import argparse
import sys

#: The case ``msph run`` runs when none is named.
DEFAULT_CASE = "gfrp-laser"


def _info(args) -> int:
    import msph

    print(f"msph {msph.__version__}")
    print(f"python {sys.version.split()[0]}")
    print(f"OpenMP threads: {msph.get_max_threads()}")
    try:
        import mpi4py  # noqa: F401

        print("MPI: mpi4py available")
    except ImportError:
        print("MPI: not available (pip install 'msph[mpi]')")
    return 0


def _run(args) -> int:
    from . import case as casemod
    from .solver import BlowUp, run

    c = casemod.load(args.case, args.set)
    log = None if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    try:
        res = run(c, out=args.out, force=args.force, overwrite=args.overwrite, log=log)
    except BlowUp as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    if not args.quiet:
        print(f"{c.name}: {res.steps} steps in {res.wall_s:.2f} s -> {res.out_dir}")
    return 0


def _check(args) -> int:
    """Validate a case and report what a run would do, without writing anything."""
    import math
    import time

    import numpy as np

    from . import case as casemod
    from . import get_max_threads
    from .solver import BlowUp, Simulation

    c = casemod.load(args.case, args.set)
    t0 = time.perf_counter()
    sim = Simulation(c, force=args.force)
    setup = time.perf_counter() - t0
    nb = sim.op.neighbour_counts[sim.alive]
    cond = sim.op.condition_numbers[sim.alive]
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
    mem = sim.op.storage_bytes + sim.grad_op.storage_bytes
    print(f"case {c.name}: valid")
    print(f"  particles       {sim.box.size} ({sim.dim}-D, spacing {np.round(sim.box.spacing * 1e3, 6).tolist()} mm, "
          f"{c.geometry.kernel}, h/dx = {c.geometry.h_over_dx})")
    print(f"  neighbours      min {nb.min()}, mean {nb.mean():.1f}, max {nb.max()} per particle (itself included)")
    print(f"  Taylor systems  worst condition number {cond.max():.3g} (limit {sim.op.cond_limit:.3g})")
    print(f"  time step       dt = {c.time.dt:g} s, {sim.stability.describe()}")
    print(f"  steps           {steps} ({c.time.scheme})")
    print(f"  memory          {mem / 1e6:.1f} MB of operators ({mem / sim.box.size:.0f} B/particle)")
    print(f"  estimate        setup {setup:.1f} s, {per_step * 1e3:.1f} ms/step -> about "
          f"{setup + per_step * steps:.0f} s for the run ({get_max_threads()} threads)")
    return 0


def _case_description(path) -> str:
    import tomllib

    with open(path, "rb") as f:
        return tomllib.load(f).get("description", "")


def _cases(args) -> int:
    from .case import builtin_cases

    cases = builtin_cases()
    width = max(len(n) for n in cases)
    for name in sorted(cases):
        mark = " (default)" if name == DEFAULT_CASE else ""
        print(f"{name:<{width}}  {_case_description(cases[name])}{mark}")
    return 0


def _show_case(args) -> int:
    from .case import CaseError, builtin_cases

    cases = builtin_cases()
    if args.name not in cases:
        raise CaseError([f"no built-in case {args.name!r} (built-in: {', '.join(sorted(cases))})"],
                        "show-case")
    sys.stdout.write(cases[args.name].read_text())
    return 0


def make_parser() -> argparse.ArgumentParser:
    from msph import __version__

    p = argparse.ArgumentParser(prog="msph", description=__doc__)
    p.add_argument("--version", action="version", version=f"msph {__version__}")
    sub = p.add_subparsers(dest="command")
    s = sub.add_parser("info", help="version, build, threads, MPI availability")
    s.set_defaults(func=_info)
    s = sub.add_parser("run", help="run a case (a TOML file or a built-in case name)")
    s.add_argument("case", nargs="?", default=DEFAULT_CASE,
                   help=f"case file or built-in case name (default: {DEFAULT_CASE})")
    s.add_argument("--out", help="run directory (default: output.directory or runs/<name>)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a case value by its dotted key, e.g. --set time.end=5")
    s.add_argument("--force", action="store_true",
                   help="run even if the time step is above the stability limit")
    s.add_argument("--overwrite", action="store_true", help="reuse a non-empty run directory")
    s.add_argument("--quiet", action="store_true", help="no progress or summary output")
    s.set_defaults(func=_run)
    s = sub.add_parser("check", help="validate a case and report particles, neighbours, "
                                     "conditioning, stable dt, memory and a time estimate")
    s.add_argument("case", nargs="?", default=DEFAULT_CASE, help="case file or built-in case name")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a case value")
    s.add_argument("--force", action="store_true", help="report even if dt is unstable")
    s.set_defaults(func=_check)
    s = sub.add_parser("cases", help="list the built-in cases")
    s.set_defaults(func=_cases)
    s = sub.add_parser("show-case", help="print a built-in case file (to copy and edit)")
    s.add_argument("name")
    s.set_defaults(func=_show_case)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from .case import CaseError
    from .operators import OperatorError

    try:
        return args.func(args)
    except CaseError as exc:
        print(f"error: {exc.source}: {len(exc.problems)} problem(s):", file=sys.stderr)
        for p in exc.problems:
            print(f"  {p}", file=sys.stderr)
        return 2
    except OperatorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        print("  (set by the case keys geometry.kernel, geometry.h_over_dx and geometry.counts "
              "or geometry.spacing)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
