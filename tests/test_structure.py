"""The package's structure: no import cycles among msph's modules at import time (a module
may import another inside a function, lazily, and says why where it does)."""

import ast
from pathlib import Path

import msph

SRC = Path(msph.__file__).resolve().parent


def module_graph() -> dict[str, set[str]]:
    mods = {}
    for p in SRC.rglob("*.py"):
        parts = p.relative_to(SRC.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = p
    graph = {}
    for name, p in mods.items():
        pkg = p.name == "__init__.py"
        deps = set()
        for node in ast.parse(p.read_text()).body:  # top-level statements only
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if pkg else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    deps.add(sub if sub in mods else target)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        # the top package is the API facade (it imports everything); names of msph itself
        # (_core, __version__) are not module edges
        graph[name] = {d for d in deps if d in mods and d not in (name, "msph")}
    return graph


def test_no_import_cycles():
    graph = module_graph()
    assert len(graph) > 30 and "msph.solver.simulation" in graph and "msph.case.schema" in graph
    state, cycles = {}, []

    def visit(u, stack):
        state[u] = "open"
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                cycles.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = "done"

    for m in sorted(graph):
        if m != "msph" and m not in state:
            visit(m, [])
    assert not cycles, cycles


def test_the_graph_sees_imports():
    """The graph is not empty by mistake: known edges are in it."""
    g = module_graph()
    assert "msph.solver.timestep" in g["msph.solver.simulation"]
    assert "msph.case.errors" in g["msph.case.schema"]
    assert "msph.numerics.conduction" in g["msph.solver.simulation"]


def test_every_module_lives_in_its_concern():
    """The package is a tree by concern: numerics, case, physics, solver, io, app (and
    parallel); at the top only the facade, ``python -m msph`` and the parallel module."""
    top = sorted(p.name for p in SRC.glob("*.py"))
    assert top == ["__init__.py", "__main__.py", "parallel.py"], top
    folders = sorted(p.parent.name for p in SRC.glob("*/__init__.py"))
    assert folders == ["app", "case", "io", "numerics", "physics", "solver"], folders


def test_the_core_compiles_for_arm():
    """The core's loops build where there is no AVX2 (aarch64: ARM laptops and cluster nodes):
    the AVX2 clones are x86-64 only (MSPH_AVX2_CLONES, cpp/bits.hpp; an "avx2" target is an
    error elsewhere). Compiled with a cross compiler where one is installed (Debian:
    g++-aarch64-linux-gnu); skipped otherwise."""
    import shutil
    import subprocess

    import pytest

    cxx = shutil.which("aarch64-linux-gnu-g++")
    if cxx is None:
        pytest.skip("no aarch64 cross compiler (apt install g++-aarch64-linux-gnu)")
    root = Path(__file__).resolve().parent.parent
    if not (root / "cpp").is_dir():
        pytest.skip("the C++ sources are not beside the tests")
    sources = sorted(p for p in (root / "cpp").glob("*.cpp") if not p.name.startswith("bindings"))
    sources.append(root / "benchmarks" / "reference_kernel.cpp")
    # (-O0: the target attributes are checked all the same; the files side by side)
    runs = [(src, subprocess.Popen([cxx, "-std=c++20", "-O0", "-fopenmp", "-I", str(root / "cpp"), "-I",
                                    str(root / "benchmarks"), "-c", str(src), "-o", "/dev/null"],
                                   stderr=subprocess.PIPE, text=True)) for src in sources]
    for src, proc in runs:
        err = proc.communicate()[1]
        assert proc.returncode == 0, f"{src.name}:\n{err[-2000:]}"
