"""The ``msph`` command line."""

from __future__ import annotations

import argparse
import sys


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


def make_parser() -> argparse.ArgumentParser:
    from msph import __version__

    p = argparse.ArgumentParser(prog="msph", description=__doc__)
    p.add_argument("--version", action="version", version=f"msph {__version__}")
    sub = p.add_subparsers(dest="command")
    s = sub.add_parser("info", help="version, build, threads, MPI availability")
    s.set_defaults(func=_info)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
