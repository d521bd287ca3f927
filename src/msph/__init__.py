"""msph -- Modified SPH solver for laser-irradiated, decomposing resin-matrix composites.

The package by concern (PHYSICS.md sections in brackets):

- :mod:`msph.numerics`   kernels, neighbour search, MSPH operators (paper eqs. 4-14), their
                          growing-mode checks, particle lattices, conduction in flux form (§7)
- :mod:`msph.case`       case files: the schema, loading and overrides, error messages,
                          machine checks, the generated reference (docs/case-reference.md)
- :mod:`msph.physics`    properties and materials (§3), layers, energy terms (eq. 1), boundary
                          heat (§5), the laser (§4), columns (gas, Beer-Lambert), ablation (§6)
- :mod:`msph.solver`     the Simulation: state, the step, time-step check, diagnostics, ablation
- :mod:`msph.parallel`   the decomposition into windows and the halo exchange (mpi4py)
- :mod:`msph.io`         CSV and VTKHDF writers and readers, checkpoints, the PNG figures
- :mod:`msph.app`        running a case (driver), the ``msph`` command line, benchmarks,
                          the verification cases (``msph verify``)

The names below are the Python API (``msph.run``, ``msph.load_case``, ...); ``msph.geometry``,
``msph.operators`` etc. are the numerics modules under their short names.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# OpenMP threads that wait for work sleep instead of spinning, after a short spin, unless the
# user chose otherwise. libgomp spins ~300,000 iterations at every barrier by default; on a
# shared machine (another process on a core) that doubled the step time of gfrp-laser with 2
# threads (measured 2026-12-18, 2 cores, `msph bench paper --steps 80`: 25.7-28.3 ms/step
# spinning, 12.0-14.9 ms passive; idle machine 9.3-12.2 spinning, 9.5-9.6 passive). Sleeping
# at once costs a wake-up at every parallel loop, though: a late gfrp-laser step on 2 threads
# of the idle machine took 4.0-4.2 ms passive, 2.7 spinning; libgomp's GOMP_SPINCOUNT (which
# PASSIVE leaves to the user, other runtimes ignore) spins 300 iterations first (a few
# microseconds): 3.3-4.05 ms idle, and with another process on one core 5.3 against 5.0-5.5
# passive (1,000 iterations: 2.8-3.4 idle, 6.5 loaded; 2026-12-24, docs/performance.md).
# libgomp reads the variables when it is loaded, i.e. at the import of the core below (not if
# another library loaded it first).
if "OMP_WAIT_POLICY" not in os.environ:
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    os.environ.setdefault("GOMP_SPINCOUNT", "300")

try:
    __version__ = version("msph")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0+unknown"

from .numerics import geometry, kernels, neighbours, operators, stability  # noqa: E402
from . import case, solver  # noqa: E402
from .app import driver  # noqa: E402
from .io import output  # noqa: E402
from .case import load as load_case  # noqa: E402
from .app.driver import open_run, run  # noqa: E402
from .io.output import read_fields  # noqa: E402
from ._core import get_max_threads, set_num_threads  # noqa: E402

__all__ = [
    "__version__",
    "geometry",
    "kernels",
    "neighbours",
    "operators",
    "stability",
    "case",
    "solver",
    "driver",
    "output",
    "load_case",
    "run",
    "open_run",
    "read_fields",
    "get_max_threads",
    "set_num_threads",
]
