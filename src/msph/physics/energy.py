"""The energy equation (PHYSICS.md eq. 1) in conservative form (§7.1):

    d(rho h)/dt = div(K grad T) + d(mdot_g h_g)/dz + q_laser,

which is eq. (1) with the mixture rule of §3.2 (d(rho h)/dt = rho cp dT/dt + hbar drho/dt,
eta = 0). The solver advances the energy density E = rho h of every particle and recovers
T from it (:func:`temperature`), so the discrete balance is exact: what the terms put in
or take out is what the stored energy sum_i V_i E_i gains or loses. With eta != 0 eq. (1)
keeps the source (hbar_0 - hbar_eta) drho/dt (:func:`eta_source`), which the ledger books
with the gas.
"""

from __future__ import annotations

import numpy as np

from .. import _core


def enthalpy_model(material) -> tuple[list[np.ndarray], np.ndarray]:
    """The tables and scalars the core reads for h(T, rho): cp_v and cp_c (nodes, values,
    cumulative integral) and (h_ref_v, h_ref_c, T_ref, rho_v, rho_c)."""
    m = material
    tables = [*m.virgin.cp.core_table(), *m.char.cp.core_table()]
    scalars = np.array([m.virgin.h_ref, m.char.h_ref, m.T_ref, m.virgin.density, m.char.density])
    return tables, scalars


def energy_density(material, T: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """E = rho h(T, rho), J/m^3 (C++ ``energy_density``; the same numbers as
    ``rho * material.enthalpy(T, rho)``)."""
    tables, sc = enthalpy_model(material)
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    return _core.energy_density(f64(T), f64(rho), tables, sc)


def temperature(material, E: np.ndarray, rho: np.ndarray, T: np.ndarray, skip=None) -> int:
    """T from E = rho h(T, rho) in place (safeguarded Newton from the current T, C++
    ``temperature_from_energy``); ``skip`` (N flags) leaves those particles as they are.
    Returns the most iterations a particle needed."""
    tables, sc = enthalpy_model(material)
    if not (T.flags.c_contiguous and T.dtype == np.float64):
        raise ValueError("temperature: T must be a C-contiguous float64 array (updated in place)")
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    return _core.temperature_from_energy(f64(E), f64(rho), None if skip is None else
                                         np.ascontiguousarray(skip, dtype=np.uint8), tables, sc, T)


def eta_source(material, T: np.ndarray, rho_dot: np.ndarray, h_g: np.ndarray) -> np.ndarray | None:
    """(hbar_0 - hbar_eta) drho/dt, W/m^3: what eq. (1) adds to the flux form when eta != 0
    (None for eta = 0)."""
    m = material
    if m.eta == 0.0:
        return None
    rv, rc = m.virgin.density, m.char.density
    hv, hc = m.phase_enthalpy(m.virgin, T), m.phase_enthalpy(m.char, T)
    hbar0 = (rv * hv - rc * hc) / (rv - rc)
    return (hbar0 - m.hbar(T, h_g)) * rho_dot
