// Applying MSPH operators (msph_operator.hpp): derivative, gradient, fused and Laplacian
// kernels over the rows, with per-row or shared-stencil weights.
#include "msph_operator.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "msph_operator_detail.hpp"
#include "neighbours.hpp"

namespace msph {

namespace {
using StencilView = MsphOperator::StencilView;

// The weights a row is applied with: its lattice stencil's (identical numbers, kept in cache)
// or its own.
inline const double* row_weights(std::int64_t i, std::int64_t start, int nc, const double* w_all,
                                 const StencilView& sv) {
  if (sv.of != nullptr && sv.of[i] >= 0) return sv.w + sv.start[sv.of[i]] * nc;
  return w_all + start * nc;
}

// The row's point-symmetric stencil, or -1.
inline std::int32_t symmetric_stencil(std::int64_t i, const StencilView& sv) {
  if (sv.of == nullptr || sv.of[i] < 0 || sv.npairs[sv.of[i]] < 0) return -1;
  return sv.of[i];
}

// D_i = sum_j w_ij f_j + sum_k cw_ik gamma_ik  (eq. 11 solved: gradient and Hessian of f at x_i,
// plus the prescribed directional derivatives of its constraints). NC, DD > 0: compile-time
// width and dimension (unrolled, accumulators in registers).
// A row on a point-symmetric stencil sums its mirror pairs once (see pair_stencil):
//     D_q += w_q(o) [f(x+o) - f(x-o)]  (gradient, q < d),   w_q(o) [f(x+o) + f(x-o)]  (Hessian).
// The row sums without constraints, added to acc (the per-row bodies of the kernels below):
// NQ (> 0 at compile time, else nq_rt): only the first NQ components (the gradient and the
// diagonal of the Hessian with NQ = 2d: the mixed terms come last, eq. 12).
template <int NC, int DD, int NQ = NC>
inline void derivative_row(std::int64_t len, const std::int32_t* nb, const double* wi, std::int32_t sym,
                           const StencilView& sv, const double* f, int nc_rt, int d_rt, double* acc,
                           int nq_rt = 0) {
  const int nc = NC ? NC : nc_rt, d = DD ? DD : d_rt;
  const int nq = NQ ? NQ : (nq_rt ? nq_rt : nc);
  if (sym >= 0) {
    const std::int32_t* pr = sv.pairs + sv.pair_start[sym];
    for (std::int32_t p = 0; p < sv.npairs[sym]; ++p) {
      const std::int32_t sa = pr[2 * p], sb = pr[2 * p + 1];
      const double fa = f[nb[sa]], fb = f[nb[sb]];
      const double odd = fa - fb, even = fa + fb;
      const double* w = wi + sa * nc;
      for (int q = 0; q < d; ++q) acc[q] += w[q] * odd;
      for (int q = d; q < nq; ++q) acc[q] += w[q] * even;
    }
    if (const std::int32_t c = sv.centre[sym]; c >= 0) {
      const double fc = f[nb[c]];
      const double* w = wi + c * nc;
      for (int q = d; q < nq; ++q) acc[q] += w[q] * fc;  // its gradient weights are 0
    }
  } else {
    for (std::int64_t s = 0; s < len; ++s) {
      const double fj = f[nb[s]];
      const double* w = wi + s * nc;
      for (int q = 0; q < nq; ++q) acc[q] += w[q] * fj;
    }
  }
}

// grad f_c(x_i) = sum_j w_ij f_c(x_j) for c < m, a = 0..d-1 (the gradient rows of the weights,
// nc per neighbour); on a point-symmetric stencil  sum over mirror pairs of w(o) [f_c(x+o) - f_c(x-o)]
// (the centre's gradient weights are 0). M, D > 0: compile-time sizes.
template <int M, int D>
inline void gradient_row(std::int64_t len, const std::int32_t* nb, const double* wi, std::int32_t sym,
                         const StencilView& sv, const double* F, int m_rt, int d_rt, int nc, double* acc) {
  const int m = M ? M : m_rt, d = D ? D : d_rt;
  if (sym >= 0) {
    const std::int32_t* pr = sv.pairs + sv.pair_start[sym];
    for (std::int32_t p = 0; p < sv.npairs[sym]; ++p) {
      const double* fa = F + static_cast<std::int64_t>(nb[pr[2 * p]]) * m;
      const double* fb = F + static_cast<std::int64_t>(nb[pr[2 * p + 1]]) * m;
      const double* w = wi + pr[2 * p] * nc;
      for (int c = 0; c < m; ++c) {
        const double df = fa[c] - fb[c];
        for (int a = 0; a < d; ++a) acc[c * d + a] += w[a] * df;
      }
    }
  } else {
    for (std::int64_t s = 0; s < len; ++s) {
      const double* fj = F + static_cast<std::int64_t>(nb[s]) * m;
      const double* w = wi + s * nc;
      for (int c = 0; c < m; ++c)
        for (int a = 0; a < d; ++a) acc[c * d + a] += w[a] * fj[c];
    }
  }
}

// cross (null: every row): the rows where the mixed second derivatives are computed; the
// others get the gradient and the diagonal of the Hessian, and 0 for the mixed terms.
template <int NC, int DD>
void apply_kernel(std::int64_t n, int nc_rt, int d_rt, const std::uint8_t* alive, const std::uint8_t* halo,
                  const std::int64_t* row_start, const std::int32_t* row_len, const std::int32_t* nbr,
                  const double* w_all, const std::int8_t* ncon, const double* cw_all,
                  const StencilView sv, const double* f, const double* gamma, const std::uint8_t* cross,
                  double* out) {
  const int nc = NC ? NC : nc_rt, d = DD ? DD : d_rt;
  const double nan = std::numeric_limits<double>::quiet_NaN();
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) {
    double* o = out + i * nc;
    if (!alive[i] || halo[i]) {  // removed: NaN; a ghost: computed by its owner
      for (int q = 0; q < nc; ++q) o[q] = alive[i] ? 0.0 : nan;
      continue;
    }
    double acc[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
    const std::int64_t start = row_start[i];
    const double* wi = row_weights(i, start, nc, w_all, sv);
    const std::int32_t sym = symmetric_stencil(i, sv);
    const bool all = cross == nullptr || cross[i] || d < 2 || nc != d + d * (d + 1) / 2;
    const std::int32_t len = row_len[i];
    if (all) derivative_row<NC, DD>(len, nbr + start, wi, sym, sv, f, nc, d, acc);
    else if constexpr (NC == 9 && DD == 3) derivative_row<9, 3, 6>(len, nbr + start, wi, sym, sv, f, nc, d, acc);
    else derivative_row<NC, DD, 0>(len, nbr + start, wi, sym, sv, f, nc, d, acc, 2 * d);
    const int nq = all ? nc : 2 * d;
    if (gamma != nullptr)
      for (int k = 0; k < ncon[i]; ++k) {
        const double gk = gamma[i * d + k];
        const double* cw = cw_all + (i * d + k) * nc;
        for (int q = 0; q < nq; ++q) acc[q] += cw[q] * gk;
      }
    for (int q = 0; q < nc; ++q) o[q] = acc[q];
  }
}
}  // namespace

void MsphOperator::apply(const double* f, const double* gamma, double* out, const std::uint8_t* cross) const {
  const StencilView sv = stencil_view();
  auto run = [&](auto kernel) {
    kernel(n_, nstore_, dim_, alive_.data(), halo_.data(), row_start_.data(), row_len_.data(), nbr_.data(),
           w_.data(), ncon_.data(), cw_.data(), sv, f, gamma, cross, out);
  };
  if (dim_ == 3 && nstore_ == 9) run(apply_kernel<9, 3>);
  else if (dim_ == 3 && nstore_ == 3) run(apply_kernel<3, 3>);
  else run(apply_kernel<0, 0>);
}

namespace {
// rows: the particles to compute (output row r for particle rows[r]), null for all n.
template <int M, int D>
void gradients_kernel(std::int64_t n, int m_rt, int d_rt, int nc, const std::uint8_t* alive,
                      const std::uint8_t* halo,
                      const std::int64_t* row_start, const std::int32_t* row_len,
                      const std::int32_t* nbr, const double* w_all, const StencilView sv,
                      const double* F, const std::int64_t* rows, double* out) {
  const int m = M ? M : m_rt, d = D ? D : d_rt;
  const double nan = std::numeric_limits<double>::quiet_NaN();
#pragma omp parallel for schedule(static)
  for (std::int64_t r = 0; r < n; ++r) {
    const std::int64_t i = rows ? rows[r] : r;
    double* o = out + r * m * d;
    if (!alive[i] || halo[i]) {
      for (int q = 0; q < m * d; ++q) o[q] = alive[i] ? 0.0 : nan;
      continue;
    }
    double acc[8 * 3] = {};
    const std::int64_t start = row_start[i];
    gradient_row<M, D>(row_len[i], nbr + start, row_weights(i, start, nc, w_all, sv), symmetric_stencil(i, sv),
                       sv, F, m, d, nc, acc);
    for (int q = 0; q < m * d; ++q) o[q] = acc[q];
  }
}

// One pass for apply() of f with the 3-D full operator (9 stored components, no gamma) and the
// gradients of M fields F with g (a gradient-only operator on the same neighbour rows): each
// neighbour index read once for both. Per output the sums are those of the separate kernels,
// term for term: the same bits.
template <int M>
void fused_kernel(std::int64_t n, const std::uint8_t* alive, const std::uint8_t* halo,
                  const std::int64_t* row_start, const std::int32_t* row_len, const std::int32_t* nbr,
                  const double* wD_all, const StencilView svD, const double* wG_all, const StencilView svG,
                  const double* f, const double* F, double* D, double* G) {
  constexpr int nc = 9, d = 3, ng = 3;
  const double nan = std::numeric_limits<double>::quiet_NaN();
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) {
    double* oD = D + i * nc;
    double* oG = G + i * M * d;
    if (!alive[i] || halo[i]) {
      for (int q = 0; q < nc; ++q) oD[q] = alive[i] ? 0.0 : nan;
      for (int q = 0; q < M * d; ++q) oG[q] = alive[i] ? 0.0 : nan;
      continue;
    }
    double accD[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
    double accG[M * 3] = {};
    const std::int64_t start = row_start[i], len = row_len[i];
    const std::int32_t* nb = nbr + start;
    const double* wD = row_weights(i, start, nc, wD_all, svD);
    const double* wG = row_weights(i, start, ng, wG_all, svG);
    const std::int32_t sD = symmetric_stencil(i, svD), sG = symmetric_stencil(i, svG);
    const bool same_pairs = sD >= 0 && sG >= 0 && svD.npairs[sD] == svG.npairs[sG] &&
                            std::equal(svD.pairs + svD.pair_start[sD],
                                       svD.pairs + svD.pair_start[sD] + 2 * svD.npairs[sD],
                                       svG.pairs + svG.pair_start[sG]);
    if (same_pairs) {
      const std::int32_t* pr = svD.pairs + svD.pair_start[sD];
      for (std::int32_t p = 0; p < svD.npairs[sD]; ++p) {
        const std::int32_t sa = pr[2 * p], sb = pr[2 * p + 1];
        const std::int32_t ja = nb[sa], jb = nb[sb];
        const double fa = f[ja], fb = f[jb];
        const double odd = fa - fb, even = fa + fb;
        const double* w = wD + sa * nc;
        for (int q = 0; q < d; ++q) accD[q] += w[q] * odd;
        for (int q = d; q < nc; ++q) accD[q] += w[q] * even;
        const double* Fa = F + static_cast<std::int64_t>(ja) * M;
        const double* Fb = F + static_cast<std::int64_t>(jb) * M;
        const double* v = wG + sa * ng;
        for (int c = 0; c < M; ++c) {
          const double df = Fa[c] - Fb[c];
          for (int a = 0; a < d; ++a) accG[c * d + a] += v[a] * df;
        }
      }
      if (const std::int32_t c = svD.centre[sD]; c >= 0) {
        const double fc = f[nb[c]];
        const double* w = wD + c * nc;
        for (int q = d; q < nc; ++q) accD[q] += w[q] * fc;
      }
    } else if (sD < 0 && sG < 0) {
      for (std::int64_t s = 0; s < len; ++s) {
        const std::int32_t j = nb[s];
        const double fj = f[j];
        const double* w = wD + s * nc;
        for (int q = 0; q < nc; ++q) accD[q] += w[q] * fj;
        const double* Fj = F + static_cast<std::int64_t>(j) * M;
        const double* v = wG + s * ng;
        for (int c = 0; c < M; ++c)
          for (int a = 0; a < d; ++a) accG[c * d + a] += v[a] * Fj[c];
      }
    } else {  // one symmetric, the other not: row by row, as the separate kernels
      derivative_row<9, 3>(len, nb, wD, sD, svD, f, nc, d, accD);
      gradient_row<M, 3>(len, nb, wG, sG, svG, F, M, d, ng, accG);
    }
    for (int q = 0; q < nc; ++q) oD[q] = accD[q];
    for (int q = 0; q < M * d; ++q) oG[q] = accG[q];
  }
}
}  // namespace

void MsphOperator::apply_gradients(const double* F, int m, double* out, const std::int64_t* rows,
                                   std::int64_t nrows) const {
  if (m < 1 || m > 8) throw std::invalid_argument("apply_gradients: 1 to 8 fields");
  const std::uint8_t* al = alive_.data();
  const StencilView sv = stencil_view();
  auto run = [&](auto kernel) {
    kernel(rows ? nrows : n_, m, dim_, nstore_, al, halo_.data(), row_start_.data(), row_len_.data(), nbr_.data(),
           w_.data(), sv, F, rows, out);
  };
  if (dim_ == 3 && m == 2) run(gradients_kernel<2, 3>);
  else if (dim_ == 3 && m == 4) run(gradients_kernel<4, 3>);
  else if (dim_ == 3 && m == 1) run(gradients_kernel<1, 3>);
  else run(gradients_kernel<0, 0>);
}

bool MsphOperator::same_rows(const MsphOperator& g) const {
  return g.n_ == n_ && g.dim_ == dim_ && g.row_start_ == row_start_ && g.row_len_ == row_len_ &&
         g.nbr_ == nbr_ && g.alive_ == alive_ && g.halo_ == halo_;
}

void MsphOperator::apply_fused(const double* f, const MsphOperator& g, const double* F, int m, double* D,
                               double* G) const {
  if (g.nstore_ != g.dim_) throw std::invalid_argument("apply_fused: g must be a gradient-only operator");
  if (dim_ == 3 && nstore_ == 9 && (m == 1 || m == 2 || m == 4)) {
    auto run = [&](auto kernel) {
      kernel(n_, alive_.data(), halo_.data(), row_start_.data(), row_len_.data(), nbr_.data(), w_.data(),
             stencil_view(), g.w_.data(), g.stencil_view(), f, F, D, G);
    };
    if (m == 2) run(fused_kernel<2>);
    else if (m == 1) run(fused_kernel<1>);
    else run(fused_kernel<4>);
    return;
  }
  apply(f, nullptr, D);  // other sizes: the two passes
  g.apply_gradients(F, m, G);
}

void MsphOperator::apply_laplacian(const double* f, const double* gamma, double* out) const {
  if (nstore_ == dim_) throw std::logic_error("gradient-only operator has no Laplacian");
  const int nc = nstore_, d = dim_;
  const StencilView sv = stencil_view();
  const double nan = std::numeric_limits<double>::quiet_NaN();
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n_; ++i) {
    if (!alive_[i] || halo_[i]) {
      out[i] = alive_[i] ? 0.0 : nan;
      continue;
    }
    double acc = 0.0;
    const std::int64_t start = row_start_[i];
    const double* wi = row_weights(i, start, nc, w_.data(), sv);
    for (std::int64_t s = 0; s < row_len_[i]; ++s) {
      const double* w = wi + s * nc + d;
      double lw = 0.0;
      for (int a = 0; a < d; ++a) lw += w[a];  // xx + yy + zz
      acc += lw * f[nbr_[start + s]];
    }
    if (gamma != nullptr)
      for (int k = 0; k < ncon_[i]; ++k) {
        const double* cw = &cw_[(i * d + k) * nc + d];
        double lw = 0.0;
        for (int a = 0; a < d; ++a) lw += cw[a];
        acc += lw * gamma[i * d + k];
      }
    out[i] = acc;
  }
}

std::size_t MsphOperator::storage_bytes() const {
  return nbr_.size() * sizeof(std::int32_t) + w_.size() * sizeof(double) +
         row_start_.size() * sizeof(std::int64_t) + row_len_.size() * sizeof(std::int32_t) +
         cw_.size() * sizeof(double) + cdir_.size() * sizeof(double) + ncon_.size() +
         status_.size() + cond_.size() * sizeof(double) + alive_.size() + halo_.size() +
         x_.size() * sizeof(double) + vol_.size() * sizeof(double) +
         stencil_of_.size() * sizeof(std::int32_t) + (st_w_.size() + st_cw_.size()) * sizeof(double) +
         (st_npairs_.size() + st_pairs_.size() + st_centre_.size()) * sizeof(std::int32_t) +
         st_pair_start_.size() * sizeof(std::int64_t);
}

}  // namespace msph
