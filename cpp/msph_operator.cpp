// MSPH operators of a particle cloud (msph_operator.hpp): construction, constraints, the
// per-row Taylor systems (paper eqs. 10-14) and their assembly. Lattice stencils shared by
// rows are in msph_lattice.cpp, the apply kernels in msph_apply.cpp.
#include "msph_operator.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

#include "neighbours.hpp"

namespace msph {

namespace {

constexpr int kMaxSys = 10;  // 3-D: 1 + 3 + 6 unknowns

// In-place Gauss-Jordan inversion with partial pivoting of the m x m row-major matrix a.
// Returns false on a pivot below tol * max|a| (singular to working precision).
bool invert(double* a, int m, double* inv) {
  double amax = 0.0;
  for (int k = 0; k < m * m; ++k) amax = std::max(amax, std::abs(a[k]));
  const double tol = 1e-14 * amax;
  for (int r = 0; r < m; ++r)
    for (int c = 0; c < m; ++c) inv[r * m + c] = r == c ? 1.0 : 0.0;
  for (int col = 0; col < m; ++col) {
    int piv = col;
    for (int r = col + 1; r < m; ++r)
      if (std::abs(a[r * m + col]) > std::abs(a[piv * m + col])) piv = r;
    if (!(std::abs(a[piv * m + col]) > tol)) return false;
    if (piv != col)
      for (int c = 0; c < m; ++c) {
        std::swap(a[piv * m + c], a[col * m + c]);
        std::swap(inv[piv * m + c], inv[col * m + c]);
      }
    const double p = 1.0 / a[col * m + col];
    for (int c = 0; c < m; ++c) {
      a[col * m + c] *= p;
      inv[col * m + c] *= p;
    }
    for (int r = 0; r < m; ++r) {
      if (r == col) continue;
      const double f = a[r * m + col];
      if (f == 0.0) continue;
      for (int c = 0; c < m; ++c) {
        a[r * m + c] -= f * a[col * m + c];
        inv[r * m + c] -= f * inv[col * m + c];
      }
    }
  }
  return true;
}

double norm1(const double* a, int m) {
  double best = 0.0;
  for (int c = 0; c < m; ++c) {
    double s = 0.0;
    for (int r = 0; r < m; ++r) s += std::abs(a[r * m + c]);
    best = std::max(best, s);
  }
  return best;
}

// Frame Q (rows): the c constraint directions, completed by orthonormal directions spanning
// their orthogonal complement. Returns false if the directions are (nearly) dependent.
bool build_frame(const double* dirs, int c, int d, double* Q) {
  double U[9];  // orthonormal basis of what is spanned so far
  int nu = 0;
  auto residual = [&](const double* v, double* out) {
    for (int a = 0; a < d; ++a) out[a] = v[a];
    for (int k = 0; k < nu; ++k) {
      double dot = 0.0;
      for (int a = 0; a < d; ++a) dot += out[a] * U[k * d + a];
      for (int a = 0; a < d; ++a) out[a] -= dot * U[k * d + a];
    }
    double nrm = 0.0;
    for (int a = 0; a < d; ++a) nrm += out[a] * out[a];
    return std::sqrt(nrm);
  };
  double res[3];
  for (int k = 0; k < c; ++k) {
    for (int a = 0; a < d; ++a) Q[k * d + a] = dirs[k * d + a];
    const double nrm = residual(dirs + k * d, res);
    if (nrm < 1e-6) return false;
    for (int a = 0; a < d; ++a) U[nu * d + a] = res[a] / nrm;
    ++nu;
  }
  for (int k = c; k < d; ++k) {  // greedy: the coordinate axis farthest from the span
    double best = -1.0, bestv[3] = {0, 0, 0};
    for (int e = 0; e < d; ++e) {
      double ax[3] = {0, 0, 0};
      ax[e] = 1.0;
      const double nrm = residual(ax, res);
      if (nrm > best) {
        best = nrm;
        for (int a = 0; a < d; ++a) bestv[a] = res[a] / nrm;
      }
    }
    for (int a = 0; a < d; ++a) Q[k * d + a] = U[nu * d + a] = bestv[a];
    ++nu;
  }
  return true;
}

}  // namespace

MsphOperator::MsphOperator(const double* points, const double* volumes, std::int64_t n, int dim,
                           double h, Kernel kernel, bool gradient_only)
    : n_(n), dim_(dim), h_(h), kernel_(kernel) {
  if (dim < 1 || dim > 3) throw std::invalid_argument("dim must be 1, 2 or 3");
  if (!(h > 0.0) || !std::isfinite(h)) throw std::invalid_argument("h must be positive and finite");
  nh_ = dim * (dim + 1) / 2;
  ncomp_ = dim + nh_;
  nsys_ = 1 + ncomp_;
  nstore_ = gradient_only ? dim : ncomp_;
  x_.assign(points, points + n * dim);
  vol_.assign(volumes, volumes + n);
  alive_.assign(n, 1);
  halo_.assign(n, 0);
  ncon_.assign(n, 0);
  cdir_.assign(n * dim * dim, 0.0);
  cw_.assign(n * dim * nstore_, 0.0);
  status_.assign(n, static_cast<std::int8_t>(Status::Ok));
  cond_.assign(n, 0.0);
}

void MsphOperator::set_constraints(std::int64_t i, int count, const double* dirs) {
  if (i < 0 || i >= n_) throw std::out_of_range("particle id out of range");
  if (count < 0 || count > dim_) throw std::invalid_argument("constraint count must be 0..dim");
  ncon_[i] = static_cast<std::int8_t>(count);
  double* out = &cdir_[i * dim_ * dim_];
  std::fill(out, out + dim_ * dim_, 0.0);
  for (int k = 0; k < count; ++k) {
    double nrm = 0.0;
    for (int a = 0; a < dim_; ++a) nrm += dirs[k * dim_ + a] * dirs[k * dim_ + a];
    nrm = std::sqrt(nrm);
    if (!(nrm > 0.0) || !std::isfinite(nrm))
      throw std::invalid_argument("constraint direction must be a finite non-zero vector");
    for (int a = 0; a < dim_; ++a) out[k * dim_ + a] = dirs[k * dim_ + a] / nrm;
  }
}

void MsphOperator::set_removed(const std::int32_t* ids, std::int64_t m) {
  for (std::int64_t k = 0; k < m; ++k) {
    if (ids[k] < 0 || ids[k] >= n_) throw std::out_of_range("particle id out of range");
    alive_[ids[k]] = 0;
    status_[ids[k]] = static_cast<std::int8_t>(Status::Removed);
  }
}

void MsphOperator::set_halo(const std::int32_t* ids, std::int64_t m) {
  for (std::int64_t k = 0; k < m; ++k)
    if (ids[k] < 0 || ids[k] >= n_) throw std::out_of_range("particle id out of range");
  for (std::int64_t k = 0; k < m; ++k) halo_[ids[k]] = 1;
}

void MsphOperator::build() {
  NeighbourLists nl = cell_list_neighbours(x_.data(), n_, dim_, support(kernel_) * h_, alive_.data());
  row_start_ = std::move(nl.offsets);
  nbr_ = std::move(nl.indices);
  row_len_.resize(n_);
  for (std::int64_t i = 0; i < n_; ++i)
    row_len_[i] = static_cast<std::int32_t>(row_start_[i + 1] - row_start_[i]);
  w_.assign(nbr_.size() * nstore_, 0.0);
#pragma omp parallel for schedule(dynamic, 256)
  for (std::int64_t i = 0; i < n_; ++i) assemble(i);
  if (!spacing_.empty()) {
    std::vector<std::int32_t> all(n_);
    for (std::int64_t i = 0; i < n_; ++i) all[i] = static_cast<std::int32_t>(i);
    classify(all.data(), n_);
  }
}

void MsphOperator::reassemble(const std::int32_t* ids, std::int64_t m) {
  for (std::int64_t k = 0; k < m; ++k)
    if (ids[k] < 0 || ids[k] >= n_) throw std::out_of_range("particle id out of range");
#pragma omp parallel for schedule(dynamic, 64)
  for (std::int64_t k = 0; k < m; ++k) assemble(ids[k]);
  classify(ids, m);
}

std::vector<std::int32_t> MsphOperator::neighbourhood(const std::int32_t* ids, std::int64_t m) const {
  if (row_start_.empty()) throw std::logic_error("build() first");
  std::vector<std::int32_t> out;
  for (std::int64_t k = 0; k < m; ++k) {
    const std::int32_t i = ids[k];
    if (i < 0 || i >= n_) throw std::out_of_range("particle id out of range");
    // symmetric relation: the particles that see i are i's own neighbours
    for (std::int64_t s = row_start_[i]; s < row_start_[i] + row_len_[i]; ++s)
      if (alive_[nbr_[s]]) out.push_back(nbr_[s]);
  }
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::vector<std::int32_t> MsphOperator::set_volumes(const std::int32_t* ids, const double* volumes,
                                                   std::int64_t m) {
  if (row_start_.empty()) throw std::logic_error("build() first");
  for (std::int64_t k = 0; k < m; ++k) {
    const std::int32_t i = ids[k];
    if (i < 0 || i >= n_) throw std::out_of_range("particle id out of range");
    if (!(volumes[k] > 0.0) || !std::isfinite(volumes[k]))
      throw std::invalid_argument("volumes must be positive and finite");
    vol_[i] = volumes[k];
  }
  const std::vector<std::int32_t> affected = neighbourhood(ids, m);
  reassemble(affected.data(), static_cast<std::int64_t>(affected.size()));
  return affected;
}

std::vector<std::int32_t> MsphOperator::remove(const std::int32_t* ids, std::int64_t m) {
  if (row_start_.empty()) throw std::logic_error("build() first");
  for (std::int64_t k = 0; k < m; ++k)
    if (ids[k] < 0 || ids[k] >= n_) throw std::out_of_range("particle id out of range");
  // The neighbour relation is symmetric: the particles that lose a neighbour are exactly the
  // live neighbours of the removed ones.
  std::vector<std::int32_t> removed;
  for (std::int64_t k = 0; k < m; ++k)
    if (alive_[ids[k]]) {
      alive_[ids[k]] = 0;
      removed.push_back(ids[k]);
    }
  const std::vector<std::int32_t> affected =
      neighbourhood(removed.data(), static_cast<std::int64_t>(removed.size()));
  for (std::int32_t r : removed) {
    row_len_[r] = 0;
    status_[r] = static_cast<std::int8_t>(Status::Removed);
    cond_[r] = 0.0;
  }
  const auto na = static_cast<std::int64_t>(affected.size());
#pragma omp parallel for schedule(dynamic, 64)
  for (std::int64_t k = 0; k < na; ++k) {
    const std::int64_t i = affected[k];
    // Drop dead neighbours, keeping the id order (the new set is the old one minus the
    // removed particles, since nothing moves).
    std::int64_t out = row_start_[i];
    for (std::int64_t s = row_start_[i]; s < row_start_[i] + row_len_[i]; ++s)
      if (alive_[nbr_[s]]) nbr_[out++] = nbr_[s];
    row_len_[i] = static_cast<std::int32_t>(out - row_start_[i]);
    assemble(i);
  }
  classify(affected.data(), na);
  for (std::int32_t r : removed)
    if (!stencil_of_.empty()) stencil_of_[r] = -1;
  return affected;
}

void MsphOperator::assemble(std::int64_t i) {
  const int d = dim_;
  const std::int64_t start = row_start_[i], len = row_len_[i];
  if (!alive_[i]) {
    status_[i] = static_cast<std::int8_t>(Status::Removed);
    return;
  }
  if (halo_[i]) {  // a ghost: its owner solves its system
    std::fill(&w_[start * nstore_], &w_[(start + len) * nstore_], 0.0);
    std::fill(&cw_[i * d * nstore_], &cw_[(i + 1) * d * nstore_], 0.0);
    status_[i] = static_cast<std::int8_t>(Status::Ok);
    cond_[i] = 0.0;
    return;
  }
  std::vector<double> dx(len * d), vols(len);
  const double* xi = &x_[i * d];
  for (std::int64_t s = 0; s < len; ++s) {
    const std::int32_t j = nbr_[start + s];
    for (int a = 0; a < d; ++a) dx[s * d + a] = x_[j * d + a] - xi[a];
    vols[s] = vol_[j];
  }
  solve_weights(len, dx.data(), vols.data(), ncon_[i], &cdir_[i * d * d], &w_[start * nstore_],
                &cw_[i * d * nstore_], status_[i], cond_[i]);
}

void MsphOperator::solve_weights(std::int64_t len, const double* dxs, const double* vols, int c,
                                 const double* dirs, double* wrow, double* cw,
                                 std::int8_t& status, double& cond) const {
  const int d = dim_, M = nsys_, nc = nstore_;
  std::fill(wrow, wrow + len * nc, 0.0);
  std::fill(cw, cw + d * nc, 0.0);
  const int msys = M - c;
  if (len < msys) {
    status = static_cast<std::int8_t>(Status::TooFewNeighbours);
    cond = std::numeric_limits<double>::infinity();
    return;
  }
  double Q[9], Qcopy[9], Qi[9];
  if (!build_frame(dirs, c, d, Q)) {
    status = static_cast<std::int8_t>(Status::BadConstraints);
    cond = std::numeric_limits<double>::infinity();
    return;
  }
  std::copy(Q, Q + d * d, Qcopy);
  invert(Qcopy, d, Qi);  // Q has orthonormal complement rows and independent m_k: invertible

  // Kept unknowns (and Phi rows): the value, the unknown gradient components, the Hessian.
  int K[kMaxSys];
  {
    int k = 0;
    K[k++] = 0;
    for (int a = c; a < d; ++a) K[k++] = 1 + a;
    for (int p = 0; p < nh_; ++p) K[k++] = 1 + d + p;
  }
  const double h = h_, ih = 1.0 / h_, ih2 = ih * ih;

  // Phi_I (rows scaled by h^order) and Theta_J (columns scaled by h^-order) for neighbour s,
  // the gradient parts in the frame Q. The scaling makes B dimensionless (condition number).
  auto phi_theta = [&](std::int64_t s, double* phi, double* theta) {
    const double* dx = dxs + s * d;
    double r2 = 0.0;
    for (int a = 0; a < d; ++a) r2 += dx[a] * dx[a];
    const KernelValue kv = evaluate(kernel_, d, std::sqrt(r2), h);
    phi[0] = kv.w;
    theta[0] = 1.0;
    for (int a = 0; a < d; ++a) {
      double gq = 0.0, tq = 0.0;
      for (int b = 0; b < d; ++b) {
        gq += Q[a * d + b] * kv.dw_r * dx[b];  // (Q grad W)_a
        tq += Qi[b * d + a] * dx[b];           // (Q^-T dx)_a
      }
      phi[1 + a] = gq * h;
      theta[1 + a] = tq * ih;
    }
    const double radial = r2 > 0.0 ? (kv.d2w - kv.dw_r) / r2 : 0.0;
    for (int p = 0; p < nh_; ++p) {
      const auto [a, b] = hess_pair(d, p);
      const double hw = radial * dx[a] * dx[b] + (a == b ? kv.dw_r : 0.0);
      phi[1 + d + p] = hw * h * h;
      theta[1 + d + p] = (a == b ? 0.5 * dx[a] * dx[a] : dx[a] * dx[b]) * ih2;
    }
  };

  double B[kMaxSys * kMaxSys] = {};
  double phi[kMaxSys], theta[kMaxSys];
  for (std::int64_t s = 0; s < len; ++s) {
    phi_theta(s, phi, theta);
    const double vj = vols[s];
    for (int I = 0; I < M; ++I)
      for (int J = 0; J < M; ++J) B[I * M + J] += phi[I] * theta[J] * vj;
  }
  double Br[kMaxSys * kMaxSys], Binv[kMaxSys * kMaxSys];
  for (int I = 0; I < msys; ++I)
    for (int J = 0; J < msys; ++J) Br[I * msys + J] = B[K[I] * M + K[J]];
  const double bnorm = norm1(Br, msys);
  if (!invert(Br, msys, Binv)) {
    status = static_cast<std::int8_t>(Status::Singular);
    cond = std::numeric_limits<double>::infinity();
    return;
  }
  status = static_cast<std::int8_t>(Status::Ok);
  cond = bnorm * norm1(Binv, msys);

  // Scaled solution s (kept unknowns) -> global derivatives D (gradient[, Hessian]).
  auto to_global = [&](const double* sol, int known, double* D) {
    double u[3] = {0, 0, 0};  // gradient in the frame Q, unscaled
    if (known >= 0) u[known] = 1.0;
    for (int a = c; a < d; ++a) u[a] = sol[1 + (a - c)] * ih;
    for (int a = 0; a < d; ++a) {
      double g = 0.0;
      for (int b = 0; b < d; ++b) g += Qi[a * d + b] * u[b];
      D[a] = g;
    }
    if (nc > d)
      for (int p = 0; p < nh_; ++p) D[d + p] = sol[1 + (d - c) + p] * ih2;
  };

  double rhs[kMaxSys], sol[kMaxSys];
  for (std::int64_t s = 0; s < len; ++s) {
    phi_theta(s, phi, theta);
    for (int I = 0; I < msys; ++I) rhs[I] = phi[K[I]] * vols[s];
    for (int I = 0; I < msys; ++I) {
      double acc = 0.0;
      for (int J = 0; J < msys; ++J) acc += Binv[I * msys + J] * rhs[J];
      sol[I] = acc;
    }
    to_global(sol, -1, wrow + s * nc);
  }
  // Known derivative gamma_k: moves -B[:, k] gamma_k * h (scaled) to the right-hand side.
  for (int k = 0; k < c; ++k) {
    for (int I = 0; I < msys; ++I) rhs[I] = -B[K[I] * M + (1 + k)] * h;
    for (int I = 0; I < msys; ++I) {
      double acc = 0.0;
      for (int J = 0; J < msys; ++J) acc += Binv[I * msys + J] * rhs[J];
      sol[I] = acc;
    }
    to_global(sol, k, cw + k * nc);
  }
}

}  // namespace msph
