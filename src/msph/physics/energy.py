"""The terms of the energy equation (PHYSICS.md eq. 1), each a small vectorised function:

    rho cp dT/dt = div(K grad T) + (h_g - hbar) drho/dt + mdot_g dh_g/dz + q_laser     (1)
"""

from __future__ import annotations

import numpy as np

from ..operators import hessian_pairs


def conduction(K: np.ndarray, grad: np.ndarray, hess: np.ndarray, div_K: np.ndarray) -> np.ndarray:
    """div(K grad T) = K : Hess T + (div K) . grad T   (§3.4).

    K (N, d, d); grad (N, d); hess (N, d(d+1)/2) in the order of eq. (12); div_K (N, d)."""
    d = grad.shape[1]
    out = np.einsum("na,na->n", div_K, grad)
    for p, (a, b) in enumerate(hessian_pairs(d)):
        out += (1.0 if a == b else 2.0) * K[:, a, b] * hess[:, p]
    return out


def divergence_of_K(R: np.ndarray, grad_k: np.ndarray, axes: list[int]) -> np.ndarray:
    """(div K)_a = sum_b dK_ab/dx_b with K = R diag(k_i) R^T, R constant:
    (div K)_a = sum_i R_ai (R_{:,i} . grad k_i). grad_k (3, N, d): gradients of k_1..k_3."""
    Rd = R[axes]  # rows of the body's axes
    proj = np.einsum("bi,inb->in", Rd, grad_k)  # R_{:,i} . grad k_i
    return np.einsum("ai,in->na", Rd, proj)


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
