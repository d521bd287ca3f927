"""msph -- Modified SPH solver for laser-irradiated, decomposing resin-matrix composites.

Layers (one module per concern):

- :mod:`msph.kernels`    smoothing kernels W(r, h) and their derivatives
- :mod:`msph.neighbours` cell-linked-list neighbour search
- :mod:`msph.operators`  MSPH gradient/Hessian/Laplacian operators (paper eqs. 4-14)
- :mod:`msph.stability`  growing-mode checks of the assembled operators (PHYSICS.md §7)
- :mod:`msph.geometry`   particle generation (boxes) and face tags
- :mod:`msph.case`       case files: TOML schema, validation, overrides
- :mod:`msph.physics`    material, kinetics, boundary conditions, laser, ablation, columns
- :mod:`msph.solver`     the Simulation: state and one time step
- :mod:`msph.driver`     running a case: outputs, progress, checkpoints, signals
- :mod:`msph.output`     CSV and VTKHDF writers and readers
- :mod:`msph.checkpoint` atomic, checksummed restart files
- :mod:`msph.plot`       the PNG figures of a run (``msph plot``)
- :mod:`msph.verification` the verification cases and their references (``msph verify``)
- :mod:`msph.cli`        the ``msph`` command line
"""

import os
from importlib.metadata import PackageNotFoundError, version

# OpenMP threads that wait for work sleep instead of spinning, unless the user chose otherwise.
# libgomp spins ~300,000 iterations at every barrier by default; on a shared machine (another
# process on a core) that doubled the step time of gfrp-laser with 2 threads (measured
# 2026-12-18, 2 cores, `msph bench paper --steps 80`: 25.7-28.3 ms/step spinning, 12.0-14.9 ms
# passive; idle machine 9.3-12.2 spinning, 9.5-9.6 passive). libgomp reads the variable when
# it is loaded, i.e. at the import of the core below (not if another library loaded it first).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

try:
    __version__ = version("msph")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0+unknown"

from . import geometry, kernels, neighbours, operators, stability  # noqa: E402
from . import case, driver, output, solver  # noqa: E402
from .case import load as load_case  # noqa: E402
from .driver import open_run, run  # noqa: E402
from .output import read_fields  # noqa: E402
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
