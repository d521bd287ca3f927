// MSPH operators on a lattice (msph_operator.hpp): rows whose neighbourhood is the same up to
// a lattice translation share one stencil (classify, pair_stencil), solved once.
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


MsphOperator::StencilView MsphOperator::stencil_view() const {
  return {stencils(), st_w_.data(), st_start_.data(), st_npairs_.data(), st_pair_start_.data(),
          st_pairs_.data(), st_centre_.data()};
}

}  // namespace msph
