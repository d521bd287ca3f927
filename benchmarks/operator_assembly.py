"""Assembly time and memory of the MSPH operators (issue 2 note).

    python benchmarks/operator_assembly.py [--n 40] [--hdx 1.2] [--kernel cubic_spline]

Builds the operator of an n^3 lattice (64,000 particles by default) with 1 and with all
threads, and prints the time per particle, operator storage per particle and the time of one
Laplacian application.
"""

import argparse
import time

import numpy as np

import msph
from msph.numerics import geometry, operators


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=40)
    p.add_argument("--hdx", type=float, default=1.2)
    p.add_argument("--kernel", default="cubic_spline")
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    b = geometry.box([0.01] * 3, counts=a.n)
    nmax = msph.get_max_threads()
    print(f"{b.size} particles, {a.kernel}, h/dx = {a.hdx}")
    for nt in sorted({1, nmax}):
        msph.set_num_threads(nt)
        best = np.inf
        for _ in range(a.repeat):
            t = time.perf_counter()
            op = operators.build(b.points, b.volumes, a.hdx * b.spacing[0], a.kernel)
            best = min(best, time.perf_counter() - t)
        f = np.sin(b.points[:, 0] * 300)
        t = time.perf_counter()
        for _ in range(20):
            op.laplacian(f)
        lap = (time.perf_counter() - t) / 20
        print(f"  threads {nt}: build {best:.3f} s = {best / b.size * 1e6:.2f} us/particle; "
              f"storage {op.storage_bytes / b.size:.0f} B/particle "
              f"(mean {op.neighbour_counts.mean():.1f} neighbours); laplacian {lap * 1e3:.2f} ms")
    msph.set_num_threads(nmax)


if __name__ == "__main__":
    main()
