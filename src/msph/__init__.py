"""msph -- Modified SPH solver for laser-irradiated, decomposing resin-matrix composites.

Layers (one module per concern):

- :mod:`msph.kernels`    smoothing kernels W(r, h) and their derivatives
- :mod:`msph.neighbours` cell-linked-list neighbour search
- :mod:`msph.operators`  MSPH gradient/Hessian/Laplacian operators (paper eqs. 4-14)
- :mod:`msph.stability`  growing-mode checks of the assembled operators (PHYSICS.md §7)
- :mod:`msph.geometry`   particle generation (boxes) and face tags
- :mod:`msph.cli`        the ``msph`` command line
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("msph")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0+unknown"

from . import geometry, kernels, neighbours, operators, stability  # noqa: E402
from . import case, solver  # noqa: E402
from .case import load as load_case  # noqa: E402
from .solver import run  # noqa: E402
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
    "load_case",
    "run",
    "get_max_threads",
    "set_num_threads",
]
