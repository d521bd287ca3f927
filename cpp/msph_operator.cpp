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

void MsphOperator::set_lattice(const double* spacing) {
  spacing_.assign(spacing, spacing + dim_);
  for (double sp : spacing_)
    if (!(sp > 0.0) || !std::isfinite(sp)) throw std::invalid_argument("lattice spacing must be positive");
  stencil_of_.assign(n_, -1);
}

void MsphOperator::classify(const std::int32_t* ids, std::int64_t m) {
  if (spacing_.empty()) return;
  const int d = dim_, nc = nstore_;
  std::vector<std::int64_t> key;
  std::vector<double> dx, vols, scratch_cw(d * nc);
  for (std::int64_t k = 0; k < m; ++k) {
    const std::int32_t i = ids[k];
    stencil_of_[i] = -1;
    if (!alive_[i] || halo_[i] || status_[i] != static_cast<std::int8_t>(Status::Ok)) continue;
    const std::int64_t start = row_start_[i], len = row_len_[i];
    key.assign(1, len);
    bool lattice = true;
    for (std::int64_t s = 0; s < len && lattice; ++s) {
      const std::int32_t j = nbr_[start + s];
      std::int64_t packed = 0;
      for (int a = 0; a < d; ++a) {
        const double q = (x_[j * d + a] - x_[i * d + a]) / spacing_[a];
        const double r = std::nearbyint(q);
        if (std::abs(q - r) > 1e-6 || std::abs(r) > 127) {
          lattice = false;
          break;
        }
        packed = packed * 256 + static_cast<std::int64_t>(r) + 128;
      }
      std::int64_t vbits;
      static_assert(sizeof(vbits) == sizeof(double));
      std::memcpy(&vbits, &vol_[j], sizeof(double));
      key.push_back(packed);
      key.push_back(vbits);
    }
    if (!lattice) continue;
    // constrained rows (boundary particles): their constraint directions are part of the key
    const int c = ncon_[i];
    const double* dirs = &cdir_[i * d * d];
    key.push_back(c);
    for (int q = 0; q < c * d; ++q) {
      std::int64_t bits;
      std::memcpy(&bits, &dirs[q], sizeof(double));
      key.push_back(bits);
    }
    auto it = st_index_.find(key);
    std::int32_t sid;
    if (it == st_index_.end()) {  // a new stencil: the Taylor system at the exact offsets
      dx.resize(len * d);
      vols.resize(len);
      for (std::int64_t s = 0; s < len; ++s) {
        std::int64_t packed = key[1 + 2 * s];
        for (int a = d - 1; a >= 0; --a) {
          dx[s * d + a] = static_cast<double>(packed % 256 - 128) * spacing_[a];
          packed /= 256;
        }
        std::memcpy(&vols[s], &key[2 + 2 * s], sizeof(double));
      }
      const std::int64_t at = static_cast<std::int64_t>(st_w_.size()) / nc;
      st_w_.resize((at + len) * nc);
      std::int8_t st;
      double cnd;
      solve_weights(len, dx.data(), vols.data(), c, dirs, &st_w_[at * nc], scratch_cw.data(), st, cnd);
      if (st != static_cast<std::int8_t>(Status::Ok)) {
        st_w_.resize(at * nc);
        continue;
      }
      st_cw_.insert(st_cw_.end(), scratch_cw.begin(), scratch_cw.end());
      sid = static_cast<std::int32_t>(st_len_.size());
      st_start_.push_back(at);
      st_len_.push_back(static_cast<std::int32_t>(len));
      st_index_.emplace(key, sid);
      pair_stencil(key, len, c, &st_w_[at * nc]);
    } else {
      sid = it->second;
    }
    stencil_of_[i] = sid;
    std::copy(&st_w_[st_start_[sid] * nc], &st_w_[(st_start_[sid] + len) * nc], &w_[start * nc]);
    std::copy(&st_cw_[sid * d * nc], &st_cw_[(sid + 1) * d * nc], &cw_[i * d * nc]);
  }
}

void MsphOperator::pair_stencil(const std::vector<std::int64_t>& key, std::int64_t len, int ncon,
                                double* w) {
  const int d = dim_, nc = nstore_;
  // key = [len, (packed offset, volume bits) per neighbour]; packed = sum_a (r_a + 128) 256^(d-1-a)
  auto mirror = [d](std::int64_t packed) {
    std::int64_t out = 0, scale = 1;
    for (int a = 0; a < d; ++a, packed /= 256, scale *= 256) out += (256 - packed % 256) * scale;
    return out;  // (-r + 128) = 256 - (r + 128) per axis
  };
  std::map<std::pair<std::int64_t, std::int64_t>, std::int32_t> where;
  for (std::int64_t s = 0; s < len; ++s) where.emplace(std::make_pair(key[1 + 2 * s], key[2 + 2 * s]), static_cast<std::int32_t>(s));
  std::vector<std::int32_t> pairs;
  std::int32_t centre = -1;
  for (std::int64_t s = 0; s < len; ++s) {
    auto it = where.find(std::make_pair(mirror(key[1 + 2 * s]), key[2 + 2 * s]));
    // not point-symmetric (or constrained: the parity of its weights does not hold): row by row
    if (it == where.end() || ncon > 0) {
      st_npairs_.push_back(-1);
      st_pair_start_.push_back(static_cast<std::int64_t>(st_pairs_.size()));
      st_centre_.push_back(-1);
      return;
    }
    const std::int32_t m = it->second;
    if (m == s) centre = m;
    else if (s < m) {
      pairs.push_back(static_cast<std::int32_t>(s));
      pairs.push_back(m);
    }
  }
  // exact parity: gradient components odd, Hessian components even under o -> -o
  for (std::size_t p = 0; p < pairs.size(); p += 2) {
    double* wa = w + pairs[p] * nc;
    double* wb = w + pairs[p + 1] * nc;
    for (int q = 0; q < nc; ++q) {
      const bool odd = q < d;
      const double v = odd ? 0.5 * (wa[q] - wb[q]) : 0.5 * (wa[q] + wb[q]);
      wa[q] = v;
      wb[q] = odd ? -v : v;
    }
  }
  if (centre >= 0)
    for (int q = 0; q < d; ++q) w[centre * nc + q] = 0.0;
  st_npairs_.push_back(static_cast<std::int32_t>(pairs.size() / 2));
  st_pair_start_.push_back(static_cast<std::int64_t>(st_pairs_.size()));
  st_pairs_.insert(st_pairs_.end(), pairs.begin(), pairs.end());
  st_centre_.push_back(centre);
}

struct MsphOperator::StencilView {
  const std::int32_t* of;  // stencil of each row (-1: own weights), null without stencils
  const double* w;
  const std::int64_t* start;
  const std::int32_t* npairs;
  const std::int64_t* pair_start;
  const std::int32_t* pairs;
  const std::int32_t* centre;
};

MsphOperator::StencilView MsphOperator::stencil_view() const {
  return {stencils(), st_w_.data(), st_start_.data(), st_npairs_.data(), st_pair_start_.data(),
          st_pairs_.data(), st_centre_.data()};
}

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
