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
- :mod:`msph.cli`        the ``msph`` command line
"""

from importlib.metadata import PackageNotFoundError, version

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
