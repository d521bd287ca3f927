#include "physics_terms.hpp"

#include <algorithm>
#include <cmath>
#include <utility>

#include "msph_operator.hpp"

namespace msph {

namespace {
// The segment k (0 .. m-2) holding x: T_k <= x < T_{k+1}, clamped to the first/last one.
inline int segment(const double* Tn, int m, double x) {
  if (m <= 16) {  // short tables (the usual): a linear scan
    int k = 0;
    while (k < m - 2 && x >= Tn[k + 1]) ++k;
    return k;
  }
  int k = static_cast<int>(std::upper_bound(Tn, Tn + m, x) - Tn) - 1;
  return std::clamp(k, 0, m - 2);
}

// P(x) of a Table (table_values): held at the end values beyond the nodes, NaN passed through.
inline double table_at(const Table& t, double x) {
  if (t.m == 1) [[likely]] return t.v[0];
  if (!(x > t.T[0])) return x == x ? t.v[0] : x;
  if (x >= t.T[t.m - 1]) return t.v[t.m - 1];
  const int k = segment(t.T, t.m, x);
  const double s = (t.v[k + 1] - t.v[k]) / (t.T[k + 1] - t.T[k]);
  return t.v[k] + s * (x - t.T[k]);
}

// ∫_{T_0}^{x} of a Table with cum (table_primitive); a constant: v x. NaN propagates.
inline double primitive_at(const Table& t, double x) {
  if (t.m == 1) return t.v[0] * x;
  const double xc = std::clamp(x, t.T[0], t.T[t.m - 1]);
  const int k = segment(t.T, t.m, xc);
  const double s = (t.v[k + 1] - t.v[k]) / (t.T[k + 1] - t.T[k]);
  const double dt = xc - t.T[k];
  const double inside = t.cum[k] + t.v[k] * dt + 0.5 * s * dt * dt;
  return inside + std::min(x - t.T[0], 0.0) * t.v[0] + std::max(x - t.T[t.m - 1], 0.0) * t.v[t.m - 1];
}

// K = R diag(k) R^T on the body's axes: M[a * d + b][i] = Rd_ai Rd_bi once, then per particle
//     K_ab = sum_i M[a * d + b][i] k_i.
struct TensorMap {
  double M[9][3];
  TensorMap(int d, const double* Rd) {
    for (int a = 0; a < d; ++a)
      for (int b = 0; b < d; ++b)
        for (int i = 0; i < 3; ++i) M[a * d + b][i] = Rd[a * 3 + i] * Rd[b * 3 + i];
  }
  inline void apply(int d, const double* k, double* K) const {
    for (int q = 0; q < d * d; ++q) K[q] = M[q][0] * k[0] + M[q][1] * k[1] + M[q][2] * k[2];
  }
};
}  // namespace

namespace {
void mixture_kernel(std::int64_t n, const double* T, const double* rho, double rho_v, double rho_c,
                    const Table* tables, double* xv, double* cp, double* kp, double* hg) {
  const double dv = rho_v - rho_c;
  const double scale = dv == 0.0 ? 0.0 : rho_v / dv;  // x_v = (rho - rho_c) rho_v / (dv rho)
  Table tab[9];
  std::copy(tables, tables + 9, tab);
#pragma omp parallel for schedule(static)
  for (std::int64_t p = 0; p < n; ++p) {
    const double Tp = T[p], r = rho[p];
    // virgin material (the usual): exactly x_v = 1 and no char terms
    const bool virgin = r == rho_v;
    const double x = virgin ? 1.0 : dv == 0.0 ? rho_v / r : (r - rho_c) * scale / r;
    xv[p] = x;
    const double y = 1.0 - x;
    double k[3];
    if (virgin) {
      cp[p] = table_at(tab[0], Tp);
      for (int i = 0; i < 3; ++i) k[i] = table_at(tab[2 + i], Tp);
    } else {
      cp[p] = x * table_at(tab[0], Tp) + y * table_at(tab[1], Tp);
      for (int i = 0; i < 3; ++i) k[i] = x * table_at(tab[2 + i], Tp) + y * table_at(tab[5 + i], Tp);
    }
    for (int i = 0; i < 3; ++i) kp[p * 3 + i] = k[i];
    hg[p] = table_at(tab[8], Tp);
  }
}
}  // namespace

void energy_rate(std::int64_t n, const double* cond, const double* T, const double* rho, const double* cp,
                 const double* hg, const double* rho_dot, const double* mdot, const double* dhg_dz,
                 std::int64_t dhg_stride, const double* q_laser, const std::uint8_t* hold,
                 const Decomposition* dec, double* q, double* dTdt) {
  double pv_ref = 0.0, pc_ref = 0.0;
  if (dec) {
    pv_ref = primitive_at(dec->cp_v, dec->T_ref);
    pc_ref = primitive_at(dec->cp_c, dec->T_ref);
  }
#pragma omp parallel for schedule(static)
  for (std::int64_t p = 0; p < n; ++p) {
    double qp = cond[p];
    // the decomposition terms where they are not 0: most particles neither react nor carry gas
    if (dec && rho_dot[p] != 0.0) {
      const Decomposition& m = *dec;
      const double Tp = T[p];
      const double hv = m.h_ref_v + (primitive_at(m.cp_v, Tp) - pv_ref);
      const double hc = m.h_ref_c + (primitive_at(m.cp_c, Tp) - pc_ref);
      double hbar;
      if (m.eta == 0.0) {
        hbar = (m.rho_v * hv - m.rho_c * hc) / (m.rho_v - m.rho_c);
      } else {
        const double rg = m.p_amb * table_at(m.M_gas, Tp) / (m.R_gas * Tp);
        const double e = m.eta;
        hbar = (m.rho_v * hv - (m.rho_c * hc + e * rg * hg[p]) / (1 + e)) / (m.rho_v - (m.rho_c + e * rg) / (1 + e));
      }
      qp += (hg[p] - hbar) * rho_dot[p];
    }
    if (dec && mdot[p] != 0.0) qp += mdot[p] * dhg_dz[p * dhg_stride];
    if (q_laser) qp += q_laser[p];
    q[p] = qp;
    dTdt[p] = hold[p] ? 0.0 : qp / (rho[p] * cp[p]);
  }
}

void mixture_properties(std::int64_t n, const double* T, const double* rho, double rho_v, double rho_c,
                        const Table* tables, double* xv, double* cp, double* kp, double* hg) {
  mixture_kernel(n, T, rho, rho_v, rho_c, tables, xv, cp, kp, hg);
}

void table_values(const double* Tn, const double* v, int m, const double* x, std::int64_t n, double* out) {
  const Table t{Tn, v, m};
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) out[i] = table_at(t, x[i]);
}

void table_primitive(const double* Tn, const double* v, const double* cum, int m, const double* x,
                     std::int64_t n, double* out) {
  const Table t{Tn, v, m, cum};
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) out[i] = primitive_at(t, x[i]);
}

void advance_reaction(std::int64_t n, const double* chi, const double* T, double dt, double A, double E,
                      double m, double nexp, double T_onset, double R_gas, double* out) {
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) {
    const double Ti = T[i];
    if (!(Ti >= T_onset)) {  // below the onset (most of the body): nothing reacts, chi unchanged
      out[i] = chi[i];
      continue;
    }
    const double K = A * std::exp(-E / (R_gas * Ti)) * (nexp != 0.0 ? std::pow(Ti, nexp) : 1.0) * dt;
    const double W = 1.0 - chi[i];
    double Wn;
    if (m == 1.0) {
      Wn = W * std::exp(-K);
    } else if (m > 1.0) {  // W^(1-m) grows without bound as W -> 0: work with W^(m-1)
      const double Wm1 = std::pow(W, m - 1.0);
      Wn = std::pow(Wm1 / (1.0 + (m - 1.0) * K * Wm1), 1.0 / (m - 1.0));
    } else {
      Wn = std::pow(std::max(std::pow(W, 1.0 - m) - (1.0 - m) * K, 0.0), 1.0 / (1.0 - m));
    }
    // clamp(1 - Wn, chi, 1), NaN (a NaN temperature) passed through as numpy.clip does
    const double c = 1.0 - Wn;
    out[i] = c != c ? c : std::min(std::max(c, chi[i]), 1.0);
  }
}

namespace {
template <int DD>
void conductivity_tensor_kernel(std::int64_t n, int d_rt, const double* Rd, const double* kp, double* out) {
  const int d = DD ? DD : d_rt;
  const TensorMap tm(d, Rd);
#pragma omp parallel for schedule(static)
  for (std::int64_t p = 0; p < n; ++p) tm.apply(d, kp + p * 3, out + p * d * d);
}
}  // namespace

void conductivity_tensor(std::int64_t n, int d, const double* Rd, const double* kp, double* out) {
  if (d == 3) conductivity_tensor_kernel<3>(n, d, Rd, kp, out);
  else conductivity_tensor_kernel<0>(n, d, Rd, kp, out);
}

namespace {
// DD, NB > 0: compile-time dimension and basis size (unrolled); 0: run-time.
template <int DD, int NB>
void divergence_of_K_kernel(std::int64_t n, int d_rt, const double* Rd, const double* C, int nb_rt,
                            const double* G, int m, double* out) {
  const int d = DD ? DD : d_rt, nb = NB ? NB : nb_rt;
#pragma omp parallel for schedule(static)
  for (std::int64_t p = 0; p < n; ++p) {
    const double* g = G + p * m * d;  // g[b * d + c] = d F_b / d x_c
    double proj[3];
    for (int i = 0; i < 3; ++i) {
      double s = 0.0;
      for (int c = 0; c < d; ++c) {
        double gk = 0.0;  // d k_i / d x_c
        for (int b = 0; b < nb; ++b) gk += C[i * nb + b] * g[b * d + c];
        s += Rd[c * 3 + i] * gk;
      }
      proj[i] = s;
    }
    for (int a = 0; a < d; ++a) {
      double s = 0.0;
      for (int i = 0; i < 3; ++i) s += Rd[a * 3 + i] * proj[i];
      out[p * d + a] = s;
    }
  }
}
}  // namespace

void divergence_of_K(std::int64_t n, int d, const double* Rd, const double* C, int nb, const double* G,
                     int m, double* out) {
  if (d == 3 && nb == 1) divergence_of_K_kernel<3, 1>(n, d, Rd, C, nb, G, m, out);
  else if (d == 3 && nb == 3) divergence_of_K_kernel<3, 3>(n, d, Rd, C, nb, G, m, out);
  else divergence_of_K_kernel<0, 0>(n, d, Rd, C, nb, G, m, out);
}

namespace {
template <int DD>
void conduction_kernel(std::int64_t n, int d_rt, const double* Rd, const double* kp, const double* D,
                       const double* divK, std::int64_t divK_stride, double* out) {
  const int d = DD ? DD : d_rt;
  const int nh = d * (d + 1) / 2, nd = d + nh;
  const TensorMap tm(d, Rd);
#pragma omp parallel for schedule(static)
  for (std::int64_t p = 0; p < n; ++p) {
    const double* Dp = D + p * nd;
    const double* dK = divK + p * divK_stride;
    double Kp[9];
    tm.apply(d, kp + p * 3, Kp);
    double s = 0.0;
    for (int a = 0; a < d; ++a) s += dK[a] * Dp[a];
    for (int q = 0; q < nh; ++q) {
      const auto [a, b] = hess_pair(d, q);
      s += (a == b ? 1.0 : 2.0) * Kp[a * d + b] * Dp[d + q];
    }
    out[p] = s;
  }
}
}  // namespace

void conduction(std::int64_t n, int d, const double* Rd, const double* kp, const double* D, const double* divK,
                std::int64_t divK_stride, double* out) {
  if (d == 3) conduction_kernel<3>(n, d, Rd, kp, D, divK, divK_stride, out);
  else conduction_kernel<0>(n, d, Rd, kp, D, divK, divK_stride, out);
}

void column_integral_to_back(std::int64_t m, const std::int64_t* o, const std::uint8_t* last, const double* z,
                             const double* f, std::int64_t n, double* out) {
  std::fill(out, out + n, 0.0);
  double S = 0.0;
  for (std::int64_t k = m - 1; k >= 0; --k) {
    if (last[k]) S = 0.0;
    else S += 0.5 * (f[o[k + 1]] + f[o[k]]) * (z[o[k + 1]] - z[o[k]]);
    out[o[k]] = S;
  }
}

void collocate(std::int64_t m, int d, int nc, const std::int64_t* ids, const std::int8_t* counts,
               const double* dirs, const double* Rd, const double* kp, const double* CW, const double* q,
               const std::uint8_t* cross, double* D, double* gamma) {
  const TensorMap tm(d, Rd);
#pragma omp parallel for schedule(static)
  for (std::int64_t r = 0; r < m; ++r) {
    const std::int64_t p = ids[r];
    const int c = counts[p];
    double Kp[9];
    tm.apply(d, kp + p * 3, Kp);
    const double* cw = CW + p * d * nc;
    double* Dp = D + p * nc;
    double A[3][4];  // [M | rhs]
    for (int k = 0; k < c; ++k) {
      const double* n = dirs + (p * d + k) * d;
      double nK[3];
      for (int b = 0; b < d; ++b) {
        double s = 0.0;
        for (int a = 0; a < d; ++a) s += n[a] * Kp[a * d + b];
        nK[b] = s;
      }
      double rhs = q[r * d + k];
      for (int b = 0; b < d; ++b) rhs -= nK[b] * Dp[b];
      for (int l = 0; l < c; ++l) {
        double s = 0.0;
        for (int b = 0; b < d; ++b) s += nK[b] * cw[l * nc + b];
        A[k][l] = s;
      }
      A[k][c] = rhs;
    }
    for (int col = 0; col < c; ++col) {  // forward elimination, partial pivoting
      int piv = col;
      for (int k = col + 1; k < c; ++k)
        if (std::abs(A[k][col]) > std::abs(A[piv][col])) piv = k;
      if (piv != col)
        for (int l = 0; l <= c; ++l) std::swap(A[col][l], A[piv][l]);
      for (int k = col + 1; k < c; ++k) {
        const double f = A[k][col] / A[col][col];
        for (int l = col; l <= c; ++l) A[k][l] -= f * A[col][l];
      }
    }
    double g[3] = {0.0, 0.0, 0.0};
    for (int k = c - 1; k >= 0; --k) {  // back substitution
      double s = A[k][c];
      for (int l = k + 1; l < c; ++l) s -= A[k][l] * g[l];
      g[k] = s / A[k][k];
    }
    for (int k = 0; k < d; ++k) gamma[r * d + k] = g[k];
    const int nq = cross == nullptr || cross[p] || d < 2 ? nc : 2 * d;  // as D's mixed terms
    for (int l = 0; l < c; ++l)
      for (int qq = 0; qq < nq; ++qq) Dp[qq] += g[l] * cw[l * nc + qq];
  }
}

}  // namespace msph
