"""Smoothing kernels (PHYSICS.md §7, eq. 4).

All kernels are radial, W(r, h) = sigma_d / h^d * w(r/h), with compact support and analytic
first and second derivatives, implemented in C++ (``cpp/kernels.hpp``):

==================  =========  ===============================================
name                support    reference
==================  =========  ===============================================
``cubic_spline``    2 h        Monaghan & Lattanzio (1985), M4 B-spline
``wendland_c2``     2 h        Wendland (1995), C2 (psi_{3,1}; psi_{2,1} in 1-D)
``quintic_spline``  3 h        Morris (1996), M6 B-spline
==================  =========  ===============================================
"""

from __future__ import annotations

import numpy as np

from .. import _core

KERNELS = {
    "cubic_spline": _core.Kernel.cubic_spline,
    "wendland_c2": _core.Kernel.wendland_c2,
    "quintic_spline": _core.Kernel.quintic_spline,
}


def kernel_id(name: str) -> "_core.Kernel":
    """The core's kernel enum for a kernel name; ValueError naming the choices otherwise."""
    try:
        return KERNELS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown kernel {name!r}: choose one of {', '.join(sorted(KERNELS))}"
        ) from None


def support(name: str) -> float:
    """Support radius in units of h."""
    return _core.kernel_support(kernel_id(name))


def evaluate(name: str, dim: int, r, h: float):
    """W, W'(r)/r and W''(r) at distances ``r`` (arrays)."""
    if dim not in (1, 2, 3):
        raise ValueError(f"dim must be 1, 2 or 3, got {dim!r}")
    if not h > 0:
        raise ValueError(f"h must be positive, got {h!r}")
    r = np.ascontiguousarray(r, dtype=np.float64).ravel()
    return _core.kernel_eval(kernel_id(name), dim, r, float(h))
