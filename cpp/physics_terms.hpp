// Per-particle terms of the energy equation (PHYSICS.md eq. 1, §3.4) and the property tables
// they read: plain loops over particles, one pass each, no allocation. The Python layer
// (msph.physics.properties, msph.physics.energy) owns the meaning and the checks; these are
// the numerics it calls.
#pragma once

#include <cstdint>
#include <vector>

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
  // the segments' slopes (v_{k+1} - v_k) / (T_{k+1} - T_k), m - 1 values (table_slopes), or
  // null: computed at each evaluation (the same division, the same values)
  const double* slope = nullptr;
};

// The slopes of a table's segments, as Table::slope reads them (empty for a constant).
std::vector<double> table_slopes(const Table& t);

// The phases' enthalpies and the gas for h-bar of eq. (1).
struct Decomposition {
  Table cp_v, cp_c;     // with cum (for h = h_ref + ∫_{T_ref}^{T} cp)
  Table M_gas;          // gas molar mass, kg/mol (read only if eta != 0)
  double h_ref_v, h_ref_c, T_ref, rho_v, rho_c, eta, p_amb, R_gas;
};

// The mixture properties of one stage (PHYSICS.md §3.2-3.4), per particle, one pass:
//     x_v = tau rho_v / rho = (rho - rho_c) rho_v / ((rho_v - rho_c) rho)  (rho_v / rho if rho_v = rho_c),
//     cp = x_v cp_v(T) + (1 - x_v) cp_c(T),  k_i likewise (i = 1..3),  h_g = h_g(T).
// Virgin particles (rho = rho_v): x_v = 1 exactly and the virgin tables alone. The tensor K
// is not stored (the conduction operator reads the k_i). A particle whose T and rho are
// those of the one before it, bit for bit, gets that one's values copied (the same numbers).
// tables: cp_v, cp_c, k_v1..3, k_c1..3, h_g. Out: xv (n), cp (n), kp (n, 3), hg (n); xv and cp
// may both be null: not computed (the core's stage reads only kp and hg).
void mixture_properties(std::int64_t n, const double* T, const double* rho, double rho_v, double rho_c,
                        const Table* tables, double* xv, double* cp, double* kp, double* hg);

// Pyrolysis kinetics (§3.1), one Arrhenius reaction advanced exactly over dt at constant T:
//     d chi/dt = A T^n (1 - chi)^m exp(-E/(R T))  for T >= T_onset (else 0),   K = k(T) dt,
//     W = 1 - chi:  m = 1: W' = W e^{-K};  m > 1: W'^{m-1} = W^{m-1} / (1 + (m-1) K W^{m-1});
//                   m < 1: W'^{1-m} = max(W^{1-m} - (1-m) K, 0);   chi' = clamp(1 - W', chi, 1)
//                   (below T_onset: chi' = chi, exactly). m = 2 and 3 without pow (W^2, sqrt).
void advance_reaction(std::int64_t n, const double* chi, const double* T, double dt, double A, double E,
                      double m, double nexp, double T_onset, double R_gas, double* out);

// Conductivity tensor K = R diag(k_1, k_2, k_3) R^T on the body's axes (§3.4):
//     K_ab = sum_i Rd_ai Rd_bi k_i,   Rd (d x 3) the rows of R of the body's axes, kp (n, 3).
// out (n, d, d).
void conductivity_tensor(std::int64_t n, int d, const double* Rd, const double* kp, double* out);


// The temperature of each particle from its energy density E = rho h(T, rho) (PHYSICS.md §7.1:
// the solver advances E, which makes the discrete energy balance exact), by Newton's method on
//     h(T) = x_v h_v(T) + (1 - x_v) h_c(T),   h_phase = h_ref + ∫_{T_ref}^{T} cp_phase,
//     dh/dT = x_v cp_v(T) + (1 - x_v) cp_c(T) > 0,
// x_v from rho as in mixture_properties, started from T (the previous temperature, updated
// in place) and safeguarded by bisection. cp being piecewise linear, h is one quadratic
// between the nodes around each iterate: where that quadratic's root lies between them, it is
// taken at once (the answer the iterations converge to, to round-off; usually from the first
// evaluation, since T moves little in a step). An energy below that of T -> 0 gives the (negative)
// Newton extrapolation from 0 K. Particles with skip[p] != 0 are left as they are.
// A particle whose E, rho and start T are those of the one before it, bit for bit, gets that
// one's answer without a solve (the same number: the solve is a function of the three).
// dec: cp_v, cp_c (with cum), h_ref_v, h_ref_c, T_ref, rho_v, rho_c. Returns the largest
// number of iterations a particle needed. T_start (may be null: T itself, in place): the
// start temperatures, read; T then receives the answers (the skipped particles' not written).
int temperature_from_energy(std::int64_t n, const double* E, const double* rho, const std::uint8_t* skip,
                            const Decomposition& dec, double* T, const double* T_start = nullptr);

// The enthalpy rho h(T, rho) per particle (J/m^3), the mixture rule of §3.2.
void energy_density(std::int64_t n, const double* T, const double* rho, const Decomposition& dec, double* E);

// Pyrolysis gas in flux form along each column (PHYSICS.md eqs. 2-3 and §7.1 "Gas"): the
// live particles in column order o[0..m-1] (by column, front first), last[k] != 0 where o[k]
// ends its column. The gas made in a particle, -drho/dt V (kg/s), flows toward the front; the
// face between a particle and the next deeper one carries F = the production deeper than it,
// with the enthalpy h_face of the gas there -- upwind (the deeper particle's h_g, first order
// in dx) or central (the mean of the two particles', second order):
//     Qg(p) = F_below h_face(below) - F_above h_face(above),   F_above = F_below - rho_dot(p) V(p);
// the face above a column's front is the surface, with the front's h_g. So the gas enthalpy
// that leaves a column, F_above(front) h_g(front) (out, per column in order), is what the
// column carried, and the sum of Qg over a column is minus it. mdot (n): F_above / A
// (kg m^-2 s^-1, the flux through the particle's front-side face; A the column's lateral area).
// Whole columns on each thread (the same operations as one thread's walk).
void gas_flux(std::int64_t m, const std::int64_t* o, const std::uint8_t* last, const double* rho_dot,
              const double* V, const double* A, const double* hg, bool central, double* Qg, double* mdot,
              double* out);

// Beer-Lambert absorption cell by cell down each column (§4, volume mode): a particle's cell
// is a slab of thickness V/A; it absorbs P = A I (1 - exp(-mu V/A)) of the intensity I that
// reaches it, the rest goes on: exactly what the beam loses in the body is absorbed. I starts
// at I_front[c] for column c (the absorbed intensity a I0, W/m^2). q (n): P / V (W/m^3);
// passed (per column): the intensity left at the back face.
void beer_lambert(std::int64_t m, const std::int64_t* o, const std::uint8_t* last, const double* mu,
                  const double* V, const double* A, const double* I_front, double* q, double* passed);

}  // namespace msph
