// Per-particle terms of the energy equation (PHYSICS.md eq. 1, §3.4) and the property tables
// they read: plain loops over particles, one pass each, no allocation. The Python layer
// (msph.physics.properties, msph.physics.energy) owns the meaning and the checks; these are
// the numerics it calls.
#pragma once

#include <cstdint>

namespace msph {

// Piecewise-linear table (nodes Tn[0..m-1] strictly increasing, values v), held constant
// beyond its ends:  P(x) = v_k + s_k (x - T_k),  s_k = (v_{k+1} - v_k)/(T_{k+1} - T_k).
void table_values(const double* Tn, const double* v, int m, const double* x, std::int64_t n, double* out);

// Its primitive  Prim(x) = ∫_{T_0}^{x} P  (exact: the integral of a linear segment is a
// quadratic), cum_k = Prim(T_k), with the constant extension beyond both ends:
//     Prim(x) = cum_k + v_k dt + s_k dt^2 / 2,  dt = clamp(x) - T_k,
//               + min(x - T_0, 0) v_0 + max(x - T_{m-1}, 0) v_{m-1}.
void table_primitive(const double* Tn, const double* v, const double* cum, int m, const double* x,
                     std::int64_t n, double* out);

// A property table as the stage loops read it: m >= 2 nodes T[0..m-1] with values v (as
// table_values), or m == 1: the constant v[0].
struct Table {
  const double* T;
  const double* v;
  int m;
  const double* cum = nullptr;  // primitive at the nodes (table_primitive), where needed
};

// The phases' enthalpies and the gas for h-bar of eq. (1).
struct Decomposition {
  Table cp_v, cp_c;     // with cum (for h = h_ref + ∫_{T_ref}^{T} cp)
  Table M_gas;          // gas molar mass, kg/mol (read only if eta != 0)
  double h_ref_v, h_ref_c, T_ref, rho_v, rho_c, eta, p_amb, R_gas;
};

// The energy equation (1) per particle, given its conduction term (conduction()):
//     q = div(K grad T) + (h_g - hbar) drho/dt + mdot_g dh_g/dz + q_laser,
//     hbar = [rho_v h_v - (rho_c h_c + eta rho_g h_g)/(1+eta)] / [rho_v - (rho_c + eta rho_g)/(1+eta)],
//     rho_g = p M_g(T) / (R T),   h_phase = h_ref + ∫_{T_ref}^{T} cp_phase,
//     dT/dt = q / (rho cp)  (0 where hold[p]: prescribed-temperature or removed particles).
// dec null: no reactions (the decomposition and transpiration terms vanish); dhg_dz read with
// stride dhg_stride, and only where mdot != 0 (as hbar only where drho/dt != 0: the terms are 0
// elsewhere); q_laser may be null. Writes q and dTdt.
void energy_rate(std::int64_t n, const double* cond, const double* T, const double* rho, const double* cp,
                 const double* hg, const double* rho_dot, const double* mdot, const double* dhg_dz,
                 std::int64_t dhg_stride, const double* q_laser, const std::uint8_t* hold,
                 const Decomposition* dec, double* q, double* dTdt);

// The mixture properties of one stage (PHYSICS.md §3.2-3.4), per particle, one pass:
//     x_v = tau rho_v / rho = (rho - rho_c) rho_v / ((rho_v - rho_c) rho)  (rho_v / rho if rho_v = rho_c),
//     cp = x_v cp_v(T) + (1 - x_v) cp_c(T),  k_i likewise (i = 1..3),  h_g = h_g(T).
// Virgin particles (rho = rho_v): x_v = 1 exactly and the virgin tables alone. The tensor K
// is not stored: the loops that need it form it from the k_i (conduction, collocate).
// tables: cp_v, cp_c, k_v1..3, k_c1..3, h_g. Out: xv (n), cp (n), kp (n, 3), hg (n).
void mixture_properties(std::int64_t n, const double* T, const double* rho, double rho_v, double rho_c,
                        const Table* tables, double* xv, double* cp, double* kp, double* hg);

// Pyrolysis kinetics (§3.1), one Arrhenius reaction advanced exactly over dt at constant T:
//     d chi/dt = A T^n (1 - chi)^m exp(-E/(R T))  for T >= T_onset (else 0),   K = k(T) dt,
//     W = 1 - chi:  m = 1: W' = W e^{-K};  m > 1: W'^{m-1} = W^{m-1} / (1 + (m-1) K W^{m-1});
//                   m < 1: W'^{1-m} = max(W^{1-m} - (1-m) K, 0);   chi' = clamp(1 - W', chi, 1)
//                   (below T_onset: chi' = chi, exactly).
void advance_reaction(std::int64_t n, const double* chi, const double* T, double dt, double A, double E,
                      double m, double nexp, double T_onset, double R_gas, double* out);

// Conductivity tensor K = R diag(k_1, k_2, k_3) R^T on the body's axes (§3.4):
//     K_ab = sum_i Rd_ai Rd_bi k_i,   Rd (d x 3) the rows of R of the body's axes, kp (n, 3).
// out (n, d, d).
void conductivity_tensor(std::int64_t n, int d, const double* Rd, const double* kp, double* out);

// Divergence of K = R diag(k_1, k_2, k_3) R^T with R constant (§3.4):
//     (div K)_a = sum_i Rd_ai (sum_c Rd_ci  d k_i / d x_c),
// Rd (d x 3): the rows of R of the body's axes. The gradients of the k_i come as combinations
// of nb basis fields, grad k_i = sum_b C_ib grad F_b (C: 3 x nb; the k_i themselves with C = I,
// or e.g. the virgin fraction when the k_i are constant in each phase); G (n, m, d): gradients
// of m >= nb fields, the first nb the basis. out (n, d).
void divergence_of_K(std::int64_t n, int d, const double* Rd, const double* C, int nb, const double* G,
                     int m, double* out);

// Conduction  div(K grad T) = K : Hess T + (div K) . grad T   (§3.4)
// K = R diag(k) R^T per particle (as conductivity_tensor, formed here: Rd (d x 3), kp (n, 3));
// D (n, d + d(d+1)/2): the gradient then the Hessian in the order of eq. (12) (off-diagonal
// terms count twice); divK (n, d), row stride divK_stride (>= d).
void conduction(std::int64_t n, int d, const double* Rd, const double* kp, const double* D, const double* divK,
                std::int64_t divK_stride, double* out);

// Column integral to the back face (eqs. 2-3 / §4), trapezoidal rule: the live particles in
// column order o[0..m-1] (by column, z ascending), last[k] != 0 where o[k] ends its column;
//     F(o[k]) = F(o[k+1]) + (f(o[k]) + f(o[k+1])) (z(o[k+1]) - z(o[k])) / 2,  F(back) = 0,
// summed from each column's back end. out (n) is zeroed first (removed particles read 0).
void column_integral_to_back(std::int64_t m, const std::int64_t* o, const std::uint8_t* last, const double* z,
                             const double* f, std::int64_t n, double* out);

// Boundary collocation (PHYSICS.md §5): particle p = ids[r] carries c = counts[p] <= d flux
// slots with outward normals n_k (dirs (N, d, d), row k). Its derivatives are
//     D = D0 + sum_l gamma_l CW_l        (D0: with gamma = 0; CW (N, d, nc): constraint weights)
// and the flux conditions (K grad T) . n_k = q_k, k < c, give the c x c system
//     sum_l [n_k . K CW_l(grad)] gamma_l = q_k - n_k . K D0(grad)
// solved by Gaussian elimination with partial pivoting; K = R diag(k) R^T from Rd (d x 3) and
// kp (N, 3) as in conduction(). Writes gamma (m, d; zero beyond c) and adds the constraint
// terms to D's rows in place -- not to the mixed second derivatives of rows p with
// cross[p] = 0 (cross may be null: every row), which D leaves 0 (MsphOperator::apply).
void collocate(std::int64_t m, int d, int nc, const std::int64_t* ids, const std::int8_t* counts,
               const double* dirs, const double* Rd, const double* kp, const double* CW, const double* q,
               const std::uint8_t* cross, double* D, double* gamma);

}  // namespace msph
