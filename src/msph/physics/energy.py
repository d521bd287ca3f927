"""The terms of the energy equation (PHYSICS.md eq. 1), each a small vectorised function:

    rho cp dT/dt = div(K grad T) + (h_g - hbar) drho/dt + mdot_g dh_g/dz + q_laser     (1)
"""

from __future__ import annotations

import numpy as np

from .. import _core


def _rows(a: np.ndarray, n: int) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).reshape(n, -1)


def conduction(K: np.ndarray, D: np.ndarray, div_K: np.ndarray) -> np.ndarray:
    """div(K grad T) = K : Hess T + (div K) . grad T   (§3.4), per particle (C++ core).

    K (N, d, d); D (N, d + d(d+1)/2): the gradient then the Hessian in the order of eq. (12);
    div_K (N, d), or (N, m*d) whose first d columns are div K."""
    n, d = K.shape[0], K.shape[1]
    return _core.conduction(_rows(K, n), _rows(D, n), _rows(div_K, n), d)


def divergence_of_K(R: np.ndarray, C: np.ndarray, grad_rows: np.ndarray, axes: list[int]) -> np.ndarray:
    """(div K)_a = sum_b dK_ab/dx_b with K = R diag(k_i) R^T, R constant:
    (div K)_a = sum_i R_ai (R_{:,i} . grad k_i)   (C++ core).

    The gradients of k_1..k_3 are combinations of basis fields, grad k_i = sum_b C_ib grad F_b
    (:meth:`Material.k_gradient_basis`); grad_rows (N, m, d): per particle the gradients of m
    fields, the first C.shape[1] the basis."""
    n, m, d = grad_rows.shape
    Rd = np.ascontiguousarray(R[axes], dtype=np.float64)  # rows of the body's axes
    return _core.divergence_of_K(Rd, np.ascontiguousarray(C, dtype=np.float64), _rows(grad_rows, n), d)


def decomposition(h_g: np.ndarray, hbar: np.ndarray, rho_dot: np.ndarray) -> np.ndarray:
    """(h_g - hbar) drho/dt   (eq. 1): heat absorbed (< 0) when the gas leaves with more
    enthalpy than the solid it came from."""
    return (h_g - hbar) * rho_dot


def transpiration(mdot_g: np.ndarray, dhg_dz: np.ndarray) -> np.ndarray:
    """mdot_g dh_g/dz   (eq. 1): mdot_g >= 0 flows toward the front (-z), so this cools
    where the gas heats up on its way out (dh_g/dz < 0)."""
    return mdot_g * dhg_dz


def gas_mass_flux(columns, rho_dot: np.ndarray) -> np.ndarray:
    """mdot_g(z) = - integral_z^{z_b} drho/dt dz'   (eqs. 2-3), back face impermeable."""
    return columns.integral_to_back(-rho_dot)
