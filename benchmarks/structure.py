"""The shape of the code (issue 16): the largest files and functions of the msph package, and
the files one run passes through.

    python benchmarks/structure.py [CASE] [--steps N]

The trace counts, over the set-up and N steps of CASE (default gfrp-laser-small), every
Python call whose caller is in a different file of the msph package than the callee (a
"change of file"), and the distinct files touched; C++ calls are not seen (they are one
place: the core)."""

from __future__ import annotations

import argparse
import ast
import sys
import warnings
from collections import Counter
from pathlib import Path

import msph

ROOT = Path(msph.__file__).parent


def sizes(top: int = 5):
    files = sorted(((len(p.read_text().splitlines()), p.relative_to(ROOT)) for p in ROOT.rglob("*.py")),
                   reverse=True)
    cpp = ROOT.parents[1] / "cpp"
    cfiles = sorted(((len(p.read_text().splitlines()), p.name) for p in cpp.glob("*.[ch]pp")), reverse=True) \
        if cpp.is_dir() else []
    funcs = []
    for p in ROOT.rglob("*.py"):
        tree = ast.parse(p.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                funcs.append((node.end_lineno - node.lineno + 1, f"{p.relative_to(ROOT)}:{node.name}"))
    return files[:top], sorted(funcs, reverse=True)[:top], len(files), cfiles[:top]


def trace(case_name: str, steps: int):
    from msph import case as casemod
    from msph.solver import Simulation

    changes = Counter()
    touched = set()
    root = str(ROOT)

    def prof(frame, event, arg):
        if event != "call":
            return
        callee = frame.f_code.co_filename
        if not callee.startswith(root):
            return
        touched.add(callee)
        caller = frame.f_back.f_code.co_filename if frame.f_back is not None else ""
        if caller.startswith(root) and caller != callee:
            changes[(Path(caller).relative_to(ROOT).as_posix(), Path(callee).relative_to(ROOT).as_posix())] += 1

    c = casemod.load(case_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sys.setprofile(prof)
        sim = Simulation(c)
        setup = (sum(changes.values()), len(touched))
        changes.clear()
        touched.clear()
        for _ in range(steps):
            sim.step(c.time.dt)
        sys.setprofile(None)
    return setup, sum(changes.values()) / steps, len(touched), changes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="gfrp-laser-small")
    ap.add_argument("--steps", type=int, default=5)
    a = ap.parse_args(argv)
    files, funcs, n, cfiles = sizes()
    print(f"{n} Python files in msph; the largest:")
    for k, p in files:
        print(f"  {k:5d} lines  {p}")
    print("the largest C++ files (cpp/):")
    for k, p in cfiles:
        print(f"  {k:5d} lines  {p}")
    print("the longest functions:")
    for k, f in funcs:
        print(f"  {k:5d} lines  {f}")
    (s_changes, s_files), per_step, step_files, changes = trace(a.case, a.steps)
    print(f"{a.case}: set-up {s_changes} changes of file over {s_files} files; a step "
          f"{per_step:.0f} changes of file over {step_files} files")
    for (x, y), k in changes.most_common(8):
        print(f"  {k / a.steps:6.1f} per step  {x} -> {y}")


if __name__ == "__main__":
    main()
