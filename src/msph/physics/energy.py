"""The terms of the energy equation (PHYSICS.md eq. 1), computed per particle by the C++ core:

    rho cp dT/dt = div(K grad T) + (h_g - hbar) drho/dt + mdot_g dh_g/dz + q_laser     (1)
"""

from __future__ import annotations

import numpy as np

from .. import _core
from .material import P_AMBIENT, R_GAS


def _rows(a: np.ndarray, n: int) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).reshape(n, -1)


def conduction(R: np.ndarray, kp: np.ndarray, D: np.ndarray, div_K: np.ndarray) -> np.ndarray:
    """div(K grad T) = K : Hess T + (div K) . grad T   (§3.4), per particle (C++ core), with
    K = R diag(k_i) R^T formed in the loop (not stored).

    R (d, 3): the rows of the rotation for the body's axes (:meth:`Material.body_rotation`);
    kp (N, 3): the principal conductivities; D (N, d + d(d+1)/2): the gradient then the
    Hessian in the order of eq. (12); div_K (N, d), or (N, m*d) whose first d columns are div K."""
    n = D.shape[0]
    return _core.conduction(np.ascontiguousarray(R, dtype=np.float64), _rows(kp, n), _rows(D, n), _rows(div_K, n))


def divergence_of_K(R: np.ndarray, C: np.ndarray, grad_rows: np.ndarray, axes: list[int]) -> np.ndarray:
    """(div K)_a = sum_b dK_ab/dx_b with K = R diag(k_i) R^T, R constant:
    (div K)_a = sum_i R_ai (R_{:,i} . grad k_i)   (C++ core).

    The gradients of k_1..k_3 are combinations of basis fields, grad k_i = sum_b C_ib grad F_b
    (:meth:`Material.k_gradient_basis`); grad_rows (N, m, d): per particle the gradients of m
    fields, the first C.shape[1] the basis."""
    n, m, d = grad_rows.shape
    Rd = np.ascontiguousarray(R[axes], dtype=np.float64)  # rows of the body's axes
    return _core.divergence_of_K(Rd, np.ascontiguousarray(C, dtype=np.float64), _rows(grad_rows, n), d)


def rate(material, cond, T, rho, cp, h_g, rho_dot, mdot, G, dhg_col: int, q_vol, hold):
    """q and dT/dt of eq. (1) per particle (C++ ``energy_rate``):
        q = div(K grad T) + (h_g - hbar) drho/dt + mdot_g dh_g/dz + q_laser,  dT/dt = q/(rho cp),
    dT/dt = 0 where ``hold`` (prescribed temperature, removed). hbar as :meth:`Material.hbar`;
    the decomposition and transpiration terms only with reactions. G (N, k): dh_g/dz in
    column ``dhg_col``."""
    n = T.shape[0]
    m = material
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    tables, scalars = [], None
    if m.reactions:
        M_gas = m.gas_molar_mass.core_table() if m.gas_molar_mass is not None else (np.zeros(1), np.zeros(1))
        tables = [*m.virgin.cp.core_table(), *m.char.cp.core_table(), *M_gas[:2]]
        scalars = np.array([m.virgin.h_ref, m.char.h_ref, m.T_ref, m.virgin.density, m.char.density,
                            m.eta, P_AMBIENT, R_GAS])
    return _core.energy_rate(f64(cond), f64(T), f64(rho), f64(cp), f64(h_g), f64(rho_dot), f64(mdot),
                             f64(G).reshape(n, -1), int(dhg_col), None if q_vol is None else f64(q_vol),
                             np.ascontiguousarray(hold, dtype=np.uint8), tables, scalars)


def gas_mass_flux(columns, rho_dot: np.ndarray) -> np.ndarray:
    """mdot_g(z) = - integral_z^{z_b} drho/dt dz'   (eqs. 2-3), back face impermeable."""
    return columns.integral_to_back(-rho_dot)
