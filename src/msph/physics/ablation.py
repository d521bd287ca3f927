"""Ablation (PHYSICS.md §6): removal of the column fronts.

The body is a height field over the front face: every particle column recedes from its
front (its first live particle), and the surface is the fronts' top faces. A front becomes
an *ablation front* when it meets the criterion -- ``T >= T_abl`` (and, if ``tau_max`` is
set, charred: tau <= tau_max): its temperature is held at T_abl and the energy it receives
beyond that (its energy balance, exact in flux form) accumulates in its account e_abl
(J/m^3). It leaves once the account pays for what leaves with it (:func:`removal_need`):
the latent heat of its own (half) cell and the heating to T_abl plus the latent heat of the
half of the next particle's cell that the new front plane cuts off. The removed material
leaves with the enthalpy h(T_abl) + L per kg ("removed" in the ledger); what the account
holds beyond the need stays in the body, with the new front. A front whose account falls
below zero (the beam went off) is solid again.
"""

from __future__ import annotations



def candidates(T, tau, spec):
    """Which of the particles (their T and tau) meet the temperature (and char) condition."""
    ok = T >= spec.temperature
    if spec.tau_max is not None:
        ok &= tau <= spec.tau_max
    return ok


def removal_need(V_front, rho_front, V_cut, rho_next, h_abl_next, h_next, L):
    """Energy (J) a front must have received beyond T_abl to leave: L for its own cell, and
    heating to T_abl plus L for the cut-off part ``V_cut`` of the next particle's cell."""
    return V_front * rho_front * L + V_cut * rho_next * (h_abl_next - h_next + L)
