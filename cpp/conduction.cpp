// Conduction in flux form, the assembly (see conduction.hpp): the lattice paths of the stencil
// offsets, the walks that fold a row's stencil at box faces, column fronts and crater walls, the
// raw and final terms of a row (two views where folds are not mirror symmetric), the shared term
// classes, build() and the local update() after ablation. What runs every stage (support
// minima, path means, the exchanges) is in conduction_apply.cpp.
#include "conduction.hpp"

#include "parallel.hpp"  // parallel_for, parallel_region, threaded (and omp.h)

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <numeric>
#include <stdexcept>
#include <tuple>

namespace msph {

namespace {

// A term's partner: a particle (window index, or relative to the row), or a prescribed face
// temperature, coded kCoupling - face.
constexpr std::int64_t kCoupling = -(std::int64_t{1} << 50);
inline bool is_pair(std::int64_t j) { return j > kCoupling; }

std::uint64_t bits(double x) {
  std::uint64_t u;
  std::memcpy(&u, &x, sizeof u);
  return u;
}

// Cells crossed by the segment 0 -> o of the unit lattice (node-centred cells: the cell of a
// point is its nearest node) and the fraction of the segment in each, as exact rationals
// num / den: the breakpoints are s = (2m + 1) / (2 |o_a|). Both rows of a pair then compute
// the same double for the same length (one correctly rounded division of equal rationals),
// however the segment is split by folds.
// The segment is also split where it crosses the centre plane of a cell along z (the node
// planes, s = m / |o_z|), so that each piece lies in the front half of its cell (smaller z,
// half = -1), in the back half (1), or in the centre plane (0: o_z = 0); the cells and their
// total lengths are the same as without these breaks.
void segment_cells(int d, const std::int32_t* o, std::vector<std::array<std::int32_t, 3>>& cells,
                   std::vector<std::int64_t>& num, std::vector<std::int8_t>& half, std::int64_t& den) {
  den = 2;
  for (int a = 0; a < d; ++a)
    if (o[a] != 0) den = std::lcm(den, std::int64_t{2} * std::abs(o[a]));
  std::vector<std::int64_t> br{0, den};
  for (int a = 0; a < d; ++a) {
    const std::int64_t n = std::abs(o[a]);
    for (std::int64_t m = 0; m < n; ++m) br.push_back((2 * m + 1) * (den / (2 * n)));
  }
  const std::int64_t nz = std::abs(o[d - 1]);
  for (std::int64_t m = 1; m < nz; ++m) br.push_back(m * (den / nz));
  std::sort(br.begin(), br.end());
  br.erase(std::unique(br.begin(), br.end()), br.end());
  cells.clear();
  num.clear();
  half.clear();
  for (std::size_t k = 0; k + 1 < br.size(); ++k) {
    std::array<std::int32_t, 3> c{0, 0, 0};
    for (int a = 0; a < d; ++a) {  // nearest node to the interval's midpoint (never a tie)
      const std::int64_t twice = (br[k] + br[k + 1]) * o[a];  // 2 den x coordinate
      c[a] = static_cast<std::int32_t>(std::floor(static_cast<double>(twice) / (2.0 * den) + 0.5));
    }
    const std::int64_t twice_z = (br[k] + br[k + 1]) * o[d - 1] - 2 * den * c[d - 1];
    cells.push_back(c);
    num.push_back(br[k + 1] - br[k]);
    half.push_back(static_cast<std::int8_t>(twice_z < 0 ? -1 : (twice_z > 0 ? 1 : 0)));
  }
}

}  // namespace

LatticeConduction::LatticeConduction(int d, const std::int64_t* gshape, const std::int64_t* wlo,
                                     const std::int64_t* wshape, const double* spacing,
                                     const std::int32_t* offsets, const double* weights, int n_off,
                                     const std::int8_t* face_odd, double cap)
    : d_(d), n_off_(n_off), cap_(cap) {
  if (d < 1 || d > 3) throw std::invalid_argument("dimension must be 1, 2 or 3");
  n_ = 1;
  for (int a = 0; a < 3; ++a) {
    gshape_[a] = wlo_[a] = 0;
    wshape_[a] = 1;
    spacing_[a] = 1.0;
    reach_[a] = 0;
  }
  for (int a = 0; a < d; ++a) {
    gshape_[a] = gshape[a];
    wlo_[a] = wlo[a];
    wshape_[a] = wshape[a];
    spacing_[a] = spacing[a];
    if (wshape[a] < 1 || wlo[a] < 0 || wlo[a] + wshape[a] > gshape[a])
      throw std::invalid_argument("window outside the lattice");
    n_ *= wshape[a];
  }
  if (wlo_[d - 1] != 0 || wshape_[d - 1] != gshape_[d - 1])
    throw std::invalid_argument("a window holds whole columns (all of z)");
  stride_[d - 1] = 1;
  for (int a = d - 2; a >= 0; --a) stride_[a] = stride_[a + 1] * wshape_[a + 1];
  for (int f = 0; f < 6; ++f) odd_[f] = f < 2 * d ? face_odd[f] : 0;
  off_.assign(offsets, offsets + static_cast<std::ptrdiff_t>(n_off) * d);
  w_.assign(weights, weights + static_cast<std::ptrdiff_t>(n_off) * 3);
  wmask_.resize(static_cast<std::size_t>(n_off) * 3);
  for (int k = 0; k < n_off; ++k) {
    for (int a = 0; a < d; ++a) reach_[a] = std::max(reach_[a], std::abs(off_[k * d + a]));
    for (int a = 0; a < 3; ++a) wmask_[k * 3 + a] = w_[k * 3 + a] != 0.0;
    for (int a = 0; a < 3; ++a) read_[a] = read_[a] || wmask_[k * 3 + a];
  }
  // the transposed window (apply's general blocks across columns): the last two axes swapped,
  // the second last contiguous; wide enough along both (more than 4 reaches: a term's cells
  // and partner lie within a reach of its row, so a relative offset has one decomposition)
  if (d >= 2) {
    const int p = d - 2, z = d - 1;
    for (int a = 0; a < p; ++a) tstride_[a] = stride_[a];
    tstride_[p] = 1;
    tstride_[z] = wshape_[p];
    across_ = wshape_[p] > 4 * reach_[p] && wshape_[z] > 4 * reach_[z];
  }
  rank_classes();
  // paths of the offsets' segments (cells and exact lengths)
  path_start_.push_back(0);
  std::vector<std::array<std::int32_t, 3>> cells;
  std::vector<std::int64_t> num;
  std::vector<std::int8_t> half;
  for (int k = 0; k < n_off; ++k) {
    std::int64_t den;
    segment_cells(d, &off_[k * d], cells, num, half, den);
    for (std::size_t s = 0; s < cells.size(); ++s) {
      for (int c = 0; c < d; ++c) path_cell_.push_back(cells[s][c]);
      path_num_.push_back(num[s]);
      path_half_.push_back(half[s]);
    }
    path_den_.push_back(den);
    path_start_.push_back(static_cast<std::int32_t>(path_num_.size()));
  }
  std::int64_t ncols = 1;
  for (int a = 0; a < d - 1; ++a) ncols *= gshape_[a];
  fronts_.assign(ncols, 0);
  dirichlet_.assign(n_, 0);
  vol_.assign(n_, 1.0);
  active_.assign(n_, 1);
  live_.assign(n_, 1);
  assembled_.assign(n_, 0);
  averaged_.assign(n_, 0);
  row_class_.assign(n_, -1);
  cls_start_.push_back(0);
}

// A relative window offset as the relative offset in the transposed window: its lattice
// offset (dx, dy, dz), each |d_a| < wshape_a / 2 (across_), read from it by remainders
// centred on 0, then dotted with the transposed strides.
std::int64_t LatticeConduction::transposed_offset(std::int64_t rel) const {
  std::int64_t delta[3] = {0, 0, 0};
  for (int a = d_ - 1; a > 0; --a) {
    const std::int64_t m = wshape_[a];
    std::int64_t r = ((rel % m) + m) % m;
    if (2 * r > m) r -= m;
    delta[a] = r;
    rel = (rel - r) / m;
  }
  delta[0] = rel;
  std::int64_t out = 0;
  for (int a = 0; a < d_; ++a) out += delta[a] * tstride_[a];
  return out;
}
std::int64_t LatticeConduction::transposed_index(std::int64_t i) const {
  std::int64_t out = 0;
  for (int a = d_ - 1; a >= 0; --a) {
    out += (i % wshape_[a]) * tstride_[a];
    i /= wshape_[a];
  }
  return out;
}

void LatticeConduction::set_fronts(const std::int32_t* fronts) {
  std::copy(fronts, fronts + fronts_.size(), fronts_.begin());
  for (std::int64_t i = 0; i < n_; ++i) {
    std::int64_t g[3] = {0, 0, 0}, r = i;
    for (int a = d_ - 1; a >= 0; --a) {
      g[a] = wlo_[a] + r % wshape_[a];
      r /= wshape_[a];
    }
    live_[i] = inside(g);
  }
}
void LatticeConduction::set_dirichlet(const std::uint8_t* dirichlet) {
  std::copy(dirichlet, dirichlet + n_, dirichlet_.begin());
}
void LatticeConduction::set_volumes(const double* volumes) { std::copy(volumes, volumes + n_, vol_.begin()); }
void LatticeConduction::set_active(const std::uint8_t* active) { std::copy(active, active + n_, active_.begin()); }

void LatticeConduction::use_halves() {
  if (!t_dj_.empty()) throw std::logic_error("conduction: use_halves() before build()");
  halves_ = true;
  k_lo_.assign(n_ * 3, 0.0);
  split_.assign(n_, 0);
  rc_.assign(n_, 0.0);
}

void LatticeConduction::set_halves(const double* k_lo, const std::uint8_t* split, const double* Rc) {
  if (!halves_) throw std::logic_error("conduction: set_halves() needs use_halves() before build()");
  std::copy(k_lo, k_lo + n_ * 3, k_lo_.begin());
  std::copy(split, split + n_, split_.begin());
  std::copy(Rc, Rc + n_, rc_.begin());
}

void LatticeConduction::set_stretch(const double* f_lo, const double* f_hi) {
  if (!halves_) throw std::logic_error("conduction: set_stretch() needs use_halves()");
  stretch_ = true;
  f_lo_.assign(f_lo, f_lo + n_ * 3);
  f_hi_.assign(f_hi, f_hi + n_ * 3);
  rf_lo_.resize(n_ * 3);
  rf_hi_.resize(n_ * 3);
  rf_on_.resize(n_ * 3);
  for (std::int64_t q = 0; q < n_ * 3; ++q) {
    rf_lo_[q] = 1.0 / f_lo_[q];
    rf_hi_[q] = 1.0 / f_hi_[q];
    rf_on_[q] = 2.0 / (f_lo_[q] + f_hi_[q]);  // a part in the centre plane: the mean of the halves
  }
  mm_in_.clear();  // row_minima starts afresh (its kmin changes meaning)
}

void LatticeConduction::use_mixed(const double* w12) {
  if (!t_dj_.empty()) throw std::logic_error("conduction: use_mixed() before build()");
  mixed_ = true;
  w12_.assign(w12, w12 + n_off_);
  rank_classes();
  k12_.assign(n_, 0.0);
  k12lo_.assign(n_, 0.0);
}

void LatticeConduction::set_mixed(const double* k12, const double* k12_lo) {
  if (!mixed_) throw std::logic_error("conduction: set_mixed() needs use_mixed() before build()");
  std::copy(k12, k12 + n_, k12_.begin());
  std::copy(k12_lo, k12_lo + n_, k12lo_.begin());
}

std::tuple<std::uint64_t, std::uint64_t, std::uint64_t, std::uint64_t> LatticeConduction::wclass_bits(
    std::int32_t k) const {
  return std::make_tuple(bits(w_[k * 3]), bits(w_[k * 3 + 1]), bits(w_[k * 3 + 2]),
                         mixed_ ? bits(w12_[k]) : std::uint64_t{0});
}

// Each offset's weight class as its rank among the distinct classes, in the order of
// wclass_bits (the canonical order of a row's terms): after the weights, and again when
// use_mixed adds w12.
void LatticeConduction::rank_classes() {
  std::vector<std::tuple<std::uint64_t, std::uint64_t, std::uint64_t, std::uint64_t>> classes;
  for (int k = 0; k < n_off_; ++k) classes.push_back(wclass_bits(k));
  std::sort(classes.begin(), classes.end());
  classes.erase(std::unique(classes.begin(), classes.end()), classes.end());
  wrank_.resize(n_off_);
  for (int k = 0; k < n_off_; ++k)
    wrank_[k] = static_cast<std::int32_t>(std::lower_bound(classes.begin(), classes.end(), wclass_bits(k)) -
                                          classes.begin());
}

std::int64_t LatticeConduction::window_index(const std::int64_t* gp) const {
  std::int64_t idx = 0;
  for (int a = 0; a < d_; ++a) {
    const std::int64_t l = gp[a] - wlo_[a];
    if (l < 0 || l >= wshape_[a]) return -1;
    idx += l * stride_[a];
  }
  return idx;
}

bool LatticeConduction::inside(const std::int64_t* q) const {
  const int z = d_ - 1;
  std::int64_t col = 0;
  for (int a = 0; a < z; ++a) {
    if (q[a] < 0 || q[a] >= gshape_[a]) return false;
    col = col * gshape_[a] + q[a];
  }
  return q[z] >= fronts_[col] && q[z] < gshape_[z];
}

// Walk the segment from row i (global node g) to g + o through the cells it crosses; where it
// leaves the body, mirror the rest of it back in through the face it left by, and go on.
// The faces: a box face (the plane through the face nodes: node-centred, their cells are
// half cells), the top of a particle column (the plane through its front node, which keeps
// half its cell) and the side of a column next to an ablated one (the plane between the two
// columns: the wall of the crater, adiabatic). Leaving through an edge or a corner mirrors
// through every face involved; box faces are folded first (see below). A face with a prescribed temperature (odd) flips the sign of
// the image's weight and adds a coupling with the face value, T(p) = 2 T_face - T(p').
// Returns false if the walk cannot be folded into the body.
bool LatticeConduction::walk(const std::int64_t* g, int k, std::int64_t* image, double* sign,
                             std::vector<std::pair<int, double>>& couplings,
                             std::vector<std::tuple<std::int64_t, std::int64_t, int>>& cells) const {
  const int d = d_, z = d - 1;
  // current mirror map x -> s_a x + t_a per axis
  std::int64_t s[3] = {1, 1, 1}, t[3] = {0, 0, 0};
  double sg = 1.0;
  std::int64_t prev[3] = {g[0], g[1], g[2]};
  couplings.clear();
  cells.clear();
  for (std::int32_t c = path_start_[k]; c < path_start_[k + 1]; ++c) {
    std::int64_t m[3] = {0, 0, 0};
    for (int a = 0; a < d; ++a) m[a] = s[a] * (g[a] + path_cell_[c * d + a]) + t[a];
    for (int it = 0; !inside(m); ++it) {
      if (it > 8) return false;
      // box faces first: an adiabatic box face is a symmetry plane, so what lies beyond it is
      // the mirror image of the body, and the column tops and crater walls met after it are
      // those of the image (a quarter domain then folds exactly as the full one does)
      bool boxed = false;
      for (int a = 0; a < d; ++a) {
        if (m[a] >= 0 && m[a] < gshape_[a]) continue;
        const int face = 2 * a + (m[a] < 0 ? 0 : 1);
        if (odd_[face]) {
          couplings.push_back({face, 2.0 * sg});
          sg = -sg;
        }
        const std::int64_t twice_plane = m[a] < 0 ? 0 : 2 * (gshape_[a] - 1);
        s[a] = -s[a];
        t[a] = twice_plane - t[a];
        m[a] = twice_plane - m[a];
        boxed = true;
      }
      if (boxed) continue;
      // the axes along which m differs from prev; mirror through those whose one-axis step
      // from prev leaves the body (all of them if none does: a convex edge or corner)
      bool leave[3] = {false, false, false}, any = false;
      for (int a = 0; a < d; ++a) {
        if (m[a] == prev[a]) continue;
        std::int64_t q[3] = {prev[0], prev[1], prev[2]};
        q[a] = m[a];
        leave[a] = !inside(q);
        any = any || leave[a];
      }
      if (!any)
        for (int a = 0; a < d; ++a) leave[a] = m[a] != prev[a];
      bool moved = false;
      for (int a = 0; a < d; ++a) {
        if (!leave[a]) continue;
        const std::int64_t step = m[a] > prev[a] ? 1 : -1;
        // the plane: through prev (a box face or a column top: node-centred), or between
        // prev and its neighbour (the wall of an ablated column)
        std::int64_t q[3] = {prev[0], prev[1], prev[2]};
        q[a] = prev[a] + step;
        const bool box = q[a] < 0 || q[a] >= gshape_[a];
        std::int64_t twice_plane;  // 2 x the plane's coordinate
        if (box || a == z) {
          twice_plane = 2 * prev[a];
          if (box) {
            const int face = 2 * a + (step < 0 ? 0 : 1);
            if (odd_[face]) {
              couplings.push_back({face, 2.0 * sg});
              sg = -sg;
            }
          }
        } else {
          twice_plane = 2 * prev[a] + step;
        }
        // compose: x -> twice_plane - (s x + t)
        s[a] = -s[a];
        t[a] = twice_plane - t[a];
        m[a] = twice_plane - m[a];
        moved = true;
      }
      if (!moved) return false;
    }
    // the half of the image cell: a fold through a z plane swaps front and back
    cells.push_back({window_index(m), path_num_[c], path_half_[c] * static_cast<int>(s[z])});
    if (std::get<0>(cells.back()) < 0) return false;
    for (int a = 0; a < d; ++a) prev[a] = m[a];
  }
  for (int a = 0; a < d; ++a) image[a] = prev[a];
  *sign = sg;
  return true;
}

// A row is assembled if everything its final terms depend on lies in the window: its own
// stencil and its partners' (twice the reach), laterally inside the window or beyond the
// lattice's faces (folds bring it back). An owned particle always is (the ghost window is
// twice the reach plus one wide); ghosts near the window's edge are not (their rows are
// their owner's, and an incomplete row must not stand for others with the same key).
bool LatticeConduction::complete(std::int64_t i) const {
  std::int64_t r = i;
  std::int64_t g[3] = {0, 0, 0};
  for (int a = d_ - 1; a >= 0; --a) {
    g[a] = wlo_[a] + r % wshape_[a];
    r /= wshape_[a];
  }
  for (int a = 0; a < d_ - 1; ++a) {
    const std::int64_t reach = 2 * reach_[a];
    if (wlo_[a] > 0 && g[a] - reach < wlo_[a]) return false;
    if (wlo_[a] + wshape_[a] < gshape_[a] && g[a] + reach >= wlo_[a] + wshape_[a]) return false;
  }
  return true;
}

// The terms of row i: for each stencil offset the (folded) partner, the cells of the pair's
// folded segment (merged, sorted) with their lengths, and the scale V_i (times the sign of an
// odd fold); a coupling term per odd face crossed. Terms with the same partner, weights and
// path are merged (their scales add).
std::vector<LatticeConduction::Raw> LatticeConduction::raw_terms(std::int64_t i) const {
  const int d = d_;
  std::int64_t g[3] = {0, 0, 0}, p[3] = {0, 0, 0};
  std::int64_t r = i;
  for (int a = d - 1; a >= 0; --a) {
    g[a] = wlo_[a] + r % wshape_[a];
    r /= wshape_[a];
  }
  std::vector<Raw> out;
  std::vector<std::pair<int, double>> couplings;
  std::vector<std::tuple<std::int64_t, std::int64_t, int>> cells;
  for (int k = 0; k < n_off_; ++k) {
    double sign = 1.0;
    if (!walk(g, k, p, &sign, couplings, cells)) continue;
    const std::int64_t j = window_index(p);
    if (j < 0) throw std::logic_error("conduction: a stencil image outside the window");
    std::sort(cells.begin(), cells.end());
    Raw t{j, k, {}, {}, {}, {}, {}, vol_[i] * sign};
    const double den = static_cast<double>(path_den_[k]);
    t.cells.reserve(cells.size());
    t.alpha.reserve(cells.size());
    for (std::size_t s = 0; s < cells.size();) {  // merge repeated cells (folded segments)
      std::int64_t a = 0, part[3] = {0, 0, 0};  // front half, centre plane, back half
      std::size_t e = s;
      for (; e < cells.size() && std::get<0>(cells[e]) == std::get<0>(cells[s]); ++e) {
        a += std::get<1>(cells[e]);
        part[std::get<2>(cells[e]) + 1] += std::get<1>(cells[e]);
      }
      t.cells.push_back(std::get<0>(cells[s]));
      t.alpha.push_back(static_cast<double>(a) / den);
      if (halves_) {  // (read only in halves mode)
        t.lo.push_back(static_cast<double>(part[0]) / den);
        t.on.push_back(static_cast<double>(part[1]) / den);
        t.hi.push_back(static_cast<double>(part[2]) / den);
      }
      s = e;
    }
    if (couplings.empty()) {
      if (j != i) out.push_back(std::move(t));  // a self image exchanges nothing
      continue;
    }
    if (j != i) out.push_back(t);
    for (const auto& [face, c] : couplings) {
      Raw u = t;
      u.j = kCoupling - face;
      u.scale = vol_[i] * c;
      out.push_back(std::move(u));
    }
  }
  // canonical order and merging of equal terms
  auto key = [&](const Raw& t) {
    return std::make_pair(t.j, wrank_[t.k]);
  };
  std::sort(out.begin(), out.end(), [&](const Raw& x, const Raw& y) {
    if (key(x) != key(y)) return key(x) < key(y);
    if (x.cells != y.cells) return x.cells < y.cells;
    auto less = [](double u, double v) { return bits(u) < bits(v); };
    if (!halves_ || !std::equal(x.alpha.begin(), x.alpha.end(), y.alpha.begin(), y.alpha.end(),
                                [](double u, double v) { return bits(u) == bits(v); }))
      return std::lexicographical_compare(x.alpha.begin(), x.alpha.end(), y.alpha.begin(), y.alpha.end(), less);
    return std::lexicographical_compare(x.lo.begin(), x.lo.end(), y.lo.begin(), y.lo.end(), less);
  });
  auto same_halves = [&](const Raw& m, const Raw& t) {
    auto eq = [](double u, double v) { return bits(u) == bits(v); };
    return !halves_ || (std::equal(m.lo.begin(), m.lo.end(), t.lo.begin(), t.lo.end(), eq) &&
                        std::equal(m.hi.begin(), m.hi.end(), t.hi.begin(), t.hi.end(), eq));
  };
  std::vector<Raw> merged;
  merged.reserve(out.size());
  for (Raw& t : out) {
    if (!merged.empty()) {
      Raw& m = merged.back();
      if (key(m) == key(t) && m.cells == t.cells && m.alpha.size() == t.alpha.size() &&
          std::equal(m.alpha.begin(), m.alpha.end(), t.alpha.begin(),
                     [](double u, double v) { return bits(u) == bits(v); }) && same_halves(m, t)) {
        m.scale += t.scale;
        continue;
      }
    }
    merged.push_back(std::move(t));
  }
  std::vector<Raw> kept;
  kept.reserve(merged.size());
  for (Raw& t : merged)
    if (t.scale != 0.0) kept.push_back(std::move(t));
  return kept;
}

// The shared term list of row i, found or added: terms relative to the row (partners and
// cells as offsets from i).
std::int32_t LatticeConduction::intern(std::int64_t i, const std::vector<Final>& terms) {
  std::vector<std::int64_t> key;
  key.reserve(terms.size() * 12);
  for (const Final& f : terms) {
    const Raw& t = *f.raw;
    key.push_back(f.j);
    key.push_back(t.k);
    key.push_back(is_pair(f.j) && dirichlet_[i + f.j]);
    key.push_back(static_cast<std::int64_t>(bits(t.scale)));
    key.push_back(f.view);
    key.push_back(f.group);
    key.push_back(static_cast<std::int64_t>(t.cells.size()));
    for (std::size_t s = 0; s < t.cells.size(); ++s) {
      key.push_back(t.cells[s] + f.shift);
      key.push_back(static_cast<std::int64_t>(bits(t.alpha[s])));
      if (halves_) {
        key.push_back(static_cast<std::int64_t>(bits(t.lo[s])));
        key.push_back(static_cast<std::int64_t>(bits(t.hi[s])));
      }
    }
  }
  auto it = cls_index_.find(key);
  if (it != cls_index_.end()) return it->second;
  const std::int32_t c = static_cast<std::int32_t>(cls_start_.size()) - 1;
  bool dir = false;
  const std::size_t first = t_dj_.size();
  for (std::size_t u = 0; u < terms.size(); ++u) {
    const Final& f = terms[u];
    const Raw& t = *f.raw;
    const bool to_dir = !is_pair(f.j) || dirichlet_[i + f.j];
    dir = dir || to_dir;
    t_dj_.push_back(is_pair(f.j) ? f.j : 0);
    t_k_.push_back(t.k);
    t_kind_.push_back(static_cast<std::int8_t>(is_pair(f.j) ? -1 : kCoupling - f.j));
    t_dir_.push_back(to_dir);
    t_scale_.push_back(t.scale);
    t_view_.push_back(static_cast<std::int8_t>(f.view));
    t_gend_.push_back(f.view != 0 && (u + 1 == terms.size() || terms[u + 1].group != f.group));
    for (int a = 0; a < 3; ++a) t_cw_.push_back(t.scale * w_[t.k * 3 + a]);
    if (mixed_) t_cw12_.push_back(t.scale * w12_[t.k]);
    t_pstart_.push_back(static_cast<std::int64_t>(t_pcell_.size()));
    // (the transposed offsets hold for every row of the class; checked on this one -- a
    // mismatch, never expected, leaves the blocks across columns strided)
    auto transposed = [&](std::int64_t rel) {
      const std::int64_t o = transposed_offset(rel);
      if (transposed_index(i + rel) - transposed_index(i) != o) across_ = false;
      return o;
    };
    if (across_) t_djT_.push_back(is_pair(f.j) ? transposed(f.j) : 0);
    for (std::size_t s = 0; s < t.cells.size(); ++s) {
      if (across_) t_pcellT_.push_back(transposed(t.cells[s] + f.shift));
      t_pcell_.push_back(t.cells[s] + f.shift);
      t_palpha_.push_back(t.alpha[s]);
      if (halves_) {
        t_plo_.push_back(t.lo[s]);
        t_phi_.push_back(t.hi[s]);
        t_pon_.push_back(t.on[s]);
      }
    }
  }
  // a view group's uniform-field coefficients: each component the larger view's (k_a > 0
  // factors out), all of it on the group's first term
  for (std::size_t u = first; u < t_dj_.size();) {
    if (t_view_[u] == 0) {
      ++u;
      continue;
    }
    std::size_t e = u;
    double cv[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
    for (;; ++e) {
      for (int a = 0; a < 3; ++a) cv[t_view_[e]][a] += t_cw_[e * 3 + a];
      if (t_gend_[e]) break;
    }
    for (std::size_t q = u; q <= e; ++q)
      for (int a = 0; a < 3; ++a) t_cw_[q * 3 + a] = q == u ? std::max(cv[1][a], cv[2][a]) : 0.0;
    u = e + 1;
  }
  t_pstart_.push_back(static_cast<std::int64_t>(t_pcell_.size()));
  // t_pstart_ holds one entry per term plus a sentinel per class: the path of term t is
  // [t_pstart_[t + c], t_pstart_[t + c + 1]) for a term of class c
  cls_start_.push_back(static_cast<std::int64_t>(t_dj_.size()));
  cls_dir_.push_back(dir);
  bool views = false;
  for (const Final& f : terms) views = views || f.view != 0;
  cls_views_.push_back(views);
  // the cells the class reads (partners and path cells, relative), for the row bounds
  std::vector<std::int64_t> cells{0};
  for (const Final& f : terms) {
    if (is_pair(f.j)) cells.push_back(f.j);
    for (std::int64_t cell : f.raw->cells) cells.push_back(cell + f.shift);
  }
  std::sort(cells.begin(), cells.end());
  cells.erase(std::unique(cells.begin(), cells.end()), cells.end());
  c_cells_.insert(c_cells_.end(), cells.begin(), cells.end());
  c_cell_start_.push_back(static_cast<std::int64_t>(c_cells_.size()));
  cls_index_.emplace(std::move(key), c);
  return c;
}

// What a row's final terms depend on, within twice the stencil's reach (its own walks and its
// partners'): the distances to the box faces and the fronts of the columns around it
// relative to its depth, each clamped where more makes no difference. Rows with equal keys
// have the same terms relative to themselves (the box interior, a face away from edges, ...),
// so each key is assembled once.
std::vector<std::int64_t> LatticeConduction::local_key(std::int64_t i, int times) const {
  const int d = d_, z = d - 1;
  std::int64_t g[3] = {0, 0, 0};
  std::int64_t r = i;
  for (int a = d - 1; a >= 0; --a) {
    g[a] = wlo_[a] + r % wshape_[a];
    r /= wshape_[a];
  }
  std::vector<std::int64_t> key;
  std::int64_t W[3] = {0, 0, 0};
  for (int a = 0; a < d; ++a) {
    W[a] = times * reach_[a];
    key.push_back(std::min<std::int64_t>(g[a], W[a] + 1));
    key.push_back(std::min<std::int64_t>(gshape_[a] - 1 - g[a], W[a] + 1));
  }
  const std::int64_t far = W[z] + 1;
  std::int64_t idx[3] = {0, 0, 0};
  for (int a = 0; a < z; ++a) idx[a] = -W[a];
  while (true) {
    bool in = true;
    std::int64_t col = 0;
    for (int a = 0; a < z; ++a) {
      const std::int64_t c = g[a] + idx[a];
      in = in && c >= 0 && c < gshape_[a];
      col = col * gshape_[a] + (in ? c : 0);
    }
    key.push_back(in ? std::clamp<std::int64_t>(fronts_[col] - g[z], -far, far) : (std::int64_t{1} << 40));
    int a = z - 1;
    while (a >= 0 && idx[a] == W[a]) {
      idx[a] = -W[a];
      --a;
    }
    if (a < 0) break;
    ++idx[a];
  }
  return key;
}

// The raw terms of row i relative to it, from the table of raw terms by local key (rows with
// equal keys within the stencil's reach have equal relative terms).
const std::vector<LatticeConduction::Raw>& LatticeConduction::raw_from(const RawMemo& memo, std::int64_t i) const {
  const std::int32_t id = memo.key_of[i];
  if (id < 0) throw std::logic_error("conduction: a row missing from the raw-term table");
  return memo.terms[id];
}

// The final terms of row i relative to it: its raw terms, and where the two rows of a pair
// see it differently (a fold on one side only) both views, whose principal components apply
// takes the larger of (per view group). avg: set if some pair has two views.
std::vector<LatticeConduction::Final> LatticeConduction::final_terms(std::int64_t i, const RawMemo& memo,
                                                                   bool& avg) const {
  const std::vector<Raw>& mine = raw_from(memo, i);
  std::vector<Final> result;
  result.reserve(mine.size());
  avg = false;
  // a pair's terms of one weight class (one stencil offset up to the lattice's symmetries)
  auto wclass = [&](const Raw& t) {
    return wrank_[t.k];
  };
  auto same_w = [&](const Raw& a, const Raw& b) { return wclass(a) == wclass(b); };
  auto mirror = [&](const Raw& a, const Raw& b, std::int64_t dj) {  // b: the partner's term of a
    bool eq = same_w(a, b) && bits(a.scale) == bits(b.scale) && a.cells.size() == b.cells.size();
    for (std::size_t q = 0; q < a.cells.size() && eq; ++q)
      eq = a.cells[q] == b.cells[q] + dj && bits(a.alpha[q]) == bits(b.alpha[q]) &&
           (!halves_ || (bits(a.lo[q]) == bits(b.lo[q]) && bits(a.hi[q]) == bits(b.hi[q])));
    return eq;
  };
  int group = 0;
  std::size_t s = 0;
  while (s < mine.size()) {
    std::size_t e = s;
    while (e < mine.size() && mine[e].j == mine[s].j) ++e;
    const std::int64_t dj = mine[s].j;
    const std::vector<Raw>* theirs = nullptr;
    std::vector<std::size_t> back;  // j's terms toward i (in j's canonical order: by class)
    if (is_pair(dj) && dj != 0 && !dirichlet_[i + dj]) {
      theirs = &raw_from(memo, i + dj);
      for (std::size_t u = 0; u < theirs->size(); ++u)
        if ((*theirs)[u].j == -dj) back.push_back(u);
    }
    // Views are compared per weight class (one stencil offset up to mirror images): the terms
    // of a class both rows have are the images of one pair of the unfolded lattice (a particle
    // on a symmetry plane reaches a partner and its mirror image with the same class), so a
    // quarter domain compares what the full domain compares. The classes only one row has
    // (its folds changed them) are compared together, as one group.
    std::vector<std::pair<std::size_t, std::size_t>> mine_cls, their_cls;  // [begin, end) runs
    for (std::size_t u = s; u < e;) {
      std::size_t v = u;
      while (v < e && same_w(mine[v], mine[u])) ++v;
      mine_cls.push_back({u, v});
      u = v;
    }
    for (std::size_t u = 0; u < back.size();) {
      std::size_t v = u;
      while (v < back.size() && same_w((*theirs)[back[v]], (*theirs)[back[u]])) ++v;
      their_cls.push_back({u, v});
      u = v;
    }
    std::vector<std::size_t> rest_mine, rest_theirs;  // indices into mine / back
    std::vector<std::uint8_t> their_used(their_cls.size(), 0);
    auto add_views = [&](const std::vector<std::size_t>& mv, const std::vector<std::size_t>& tv) {
      avg = true;
      ++group;
      for (std::size_t u : mv) result.push_back({&mine[u], mine[u].j, 0, 1, group});
      for (std::size_t u : tv) result.push_back({&(*theirs)[back[u]], dj, dj, 2, group});
    };
    for (const auto& [m0, m1] : mine_cls) {
      std::size_t c = 0;
      while (c < their_cls.size() && !same_w(mine[m0], (*theirs)[back[their_cls[c].first]])) ++c;
      if (!theirs || c == their_cls.size()) {
        if (!theirs) {  // a coupling, or a partner that is held or the row itself: one view
          for (std::size_t u = m0; u < m1; ++u) result.push_back({&mine[u], mine[u].j, 0, 0, 0});
        } else {
          for (std::size_t u = m0; u < m1; ++u) rest_mine.push_back(u);
        }
        continue;
      }
      their_used[c] = 1;
      const auto [b0, b1] = their_cls[c];
      bool symmetric = b1 - b0 == m1 - m0;
      for (std::size_t u = 0; u < m1 - m0 && symmetric; ++u) symmetric = mirror(mine[m0 + u], (*theirs)[back[b0 + u]], dj);
      if (symmetric) {
        for (std::size_t u = m0; u < m1; ++u) result.push_back({&mine[u], mine[u].j, 0, 0, 0});
        continue;
      }
      std::vector<std::size_t> mv, tv;
      for (std::size_t u = m0; u < m1; ++u) mv.push_back(u);
      for (std::size_t u = b0; u < b1; ++u) tv.push_back(u);
      add_views(mv, tv);
    }
    for (std::size_t c = 0; c < their_cls.size(); ++c)
      if (!their_used[c])
        for (std::size_t u = their_cls[c].first; u < their_cls[c].second; ++u) rest_theirs.push_back(u);
    if (!rest_mine.empty() || !rest_theirs.empty()) add_views(rest_mine, rest_theirs);
    s = e;
  }
  return result;
}

void LatticeConduction::assemble(const std::vector<std::int64_t>& rows) {
  const std::int64_t m = static_cast<std::int64_t>(rows.size());
  std::vector<std::vector<std::int64_t>> keys(m);
  parallel_for(m, [&](std::int64_t r) { keys[r] = local_key(rows[r], 2); });
  // one representative row per key (the first in row order)
  std::unordered_map<std::vector<std::int64_t>, std::int64_t, KeyHash> rep_of;
  std::vector<std::int64_t> rep(m), reps;
  for (std::int64_t r = 0; r < m; ++r) {
    auto [it, added] = rep_of.try_emplace(keys[r], static_cast<std::int64_t>(reps.size()));
    if (added) reps.push_back(r);
    rep[r] = it->second;
  }
  const std::int64_t nr = static_cast<std::int64_t>(reps.size());
  // raw terms of the representatives and their partners, once per narrow key
  RawMemo memo;
  memo.key_of.assign(n_, -1);
  {
    std::unordered_map<std::vector<std::int64_t>, std::int32_t, KeyHash> ids;
    std::vector<std::int64_t> first;  // a row of each narrow key
    auto note = [&](std::int64_t j) {
      if (memo.key_of[j] >= 0) return;
      auto [it, added] = ids.try_emplace(local_key(j, 1), static_cast<std::int32_t>(first.size()));
      if (added) first.push_back(j);
      memo.key_of[j] = it->second;
    };
    std::vector<std::vector<Raw>> found;  // raw terms already computed, per narrow key
    for (std::int64_t q = 0; q < nr; ++q) {
      const std::int64_t i = rows[reps[q]];
      note(i);
      std::vector<Raw> terms = raw_terms(i);
      for (const Raw& t : terms)
        if (is_pair(t.j) && !dirichlet_[t.j]) note(t.j);
      const std::size_t id = static_cast<std::size_t>(memo.key_of[i]);
      if (first[id] == i) {  // the key's own row: keep its terms for the table
        if (found.size() <= id) found.resize(id + 1);
        found[id] = std::move(terms);
      }
    }
    found.resize(first.size());
    memo.terms.resize(first.size());
#pragma omp parallel for schedule(dynamic, 8) if(first.size() > 64)
    for (std::size_t u = 0; u < first.size(); ++u) {
      const std::int64_t i = first[u];
      memo.terms[u] = found[u].empty() ? raw_terms(i) : std::move(found[u]);
      for (Raw& t : memo.terms[u]) {
        if (is_pair(t.j)) t.j -= i;
        for (std::int64_t& c : t.cells) c -= i;
      }
    }
  }
  std::vector<std::vector<Final>> terms(nr);
  std::vector<std::uint8_t> avg(nr, 0);
#pragma omp parallel for schedule(dynamic, 16) if(nr > 64)
  for (std::int64_t q = 0; q < nr; ++q) {
    bool a = false;
    terms[q] = final_terms(rows[reps[q]], memo, a);
    avg[q] = a;
  }
  std::vector<std::int32_t> cls(nr);
  for (std::int64_t q = 0; q < nr; ++q) cls[q] = intern(rows[reps[q]], terms[q]);  // serial, in row order
  for (std::int64_t r = 0; r < m; ++r) {
    const std::int64_t i = rows[r];
    row_class_[i] = cls[rep[r]];
    assembled_[i] = 1;
    averaged_[i] = avg[rep[r]];
  }
}

void LatticeConduction::build() {
  cls_start_.assign(1, 0);
  cls_dir_.clear();
  c_cell_start_.assign(1, 0);
  c_cells_.clear();
  t_dj_.clear();
  t_k_.clear();
  t_kind_.clear();
  t_dir_.clear();
  t_scale_.clear();
  t_cw_.clear();
  t_cw12_.clear();
  cls_views_.clear();
  t_view_.clear();
  t_gend_.clear();
  t_pstart_.clear();
  t_pcell_.clear();
  t_djT_.clear();
  t_pcellT_.clear();
  t_palpha_.clear();
  t_plo_.clear();
  t_phi_.clear();
  t_pon_.clear();
  cls_index_.clear();
  std::fill(assembled_.begin(), assembled_.end(), 0);
  std::fill(averaged_.begin(), averaged_.end(), 0);
  std::fill(row_class_.begin(), row_class_.end(), -1);
  std::vector<std::int64_t> rows;
  for (std::int64_t i = 0; i < n_; ++i) {
    if (dirichlet_[i]) continue;
    std::int64_t g[3] = {0, 0, 0};
    std::int64_t r = i;
    for (int a = d_ - 1; a >= 0; --a) {
      g[a] = wlo_[a] + r % wshape_[a];
      r /= wshape_[a];
    }
    if (inside(g) && complete(i)) rows.push_back(i);
  }
  assemble(rows);
}

std::vector<std::int32_t> LatticeConduction::update(const std::int32_t* columns, std::int64_t m) {
  // A front that moved changes the walks of the rows whose stencil reaches its column above
  // the new front plus the stencil's depth (lateral reach, depth <= front + reach), and the
  // averaged weights of their partners (once more the reach): those rows are re-assembled.
  const int z = d_ - 1;
  std::vector<std::uint8_t> near(n_, 0);
  std::int64_t zlimit = 0;
  for (std::int64_t c = 0; c < m; ++c) {
    std::int64_t gc[3] = {0, 0, 0}, r = columns[c];
    if (r < 0 || r >= static_cast<std::int64_t>(fronts_.size())) throw std::out_of_range("column out of range");
    zlimit = std::max<std::int64_t>(zlimit, fronts_[r]);
    for (int a = z - 1; a >= 0; --a) {
      gc[a] = r % gshape_[a];
      r /= gshape_[a];
    }
    std::int64_t lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0}, idx[3] = {0, 0, 0};
    bool empty = false;
    for (int a = 0; a < z; ++a) {
      lo[a] = std::max<std::int64_t>(wlo_[a], gc[a] - 2 * reach_[a]);
      hi[a] = std::min<std::int64_t>(wlo_[a] + wshape_[a] - 1, gc[a] + 2 * reach_[a]);
      empty = empty || lo[a] > hi[a];
      idx[a] = lo[a];
    }
    if (empty) continue;
    while (true) {  // every column of the lateral box [lo, hi]
      std::int64_t base = 0;
      for (int a = 0; a < z; ++a) base += (idx[a] - wlo_[a]) * stride_[a];
      near[base] = 1;  // marks the column (its first node)
      int a = z - 1;
      while (a >= 0 && idx[a] == hi[a]) {
        idx[a] = lo[a];
        --a;
      }
      if (a < 0) break;
      ++idx[a];
    }
  }
  zlimit = std::min<std::int64_t>(zlimit + 2 * reach_[z] + 1, wshape_[z] - 1);
  std::vector<std::int64_t> rows, out;
  for (std::int64_t base = 0; base < n_; base += wshape_[z]) {
    if (!near[base]) continue;
    for (std::int64_t zz = 0; zz <= zlimit; ++zz) {
      const std::int64_t i = base + zz;
      const bool was = assembled_[i];
      assembled_[i] = 0;
      row_class_[i] = -1;
      averaged_[i] = 0;
      if (dirichlet_[i]) continue;
      std::int64_t g[3] = {0, 0, 0};
      std::int64_t r = i;
      for (int a = d_ - 1; a >= 0; --a) {
        g[a] = wlo_[a] + r % wshape_[a];
        r /= wshape_[a];
      }
      if (!inside(g)) {
        if (was) out.push_back(i);
        continue;
      }
      if (complete(i)) rows.push_back(i);
    }
  }
  assemble(rows);
  out.insert(out.end(), rows.begin(), rows.end());
  std::sort(out.begin(), out.end());
  return std::vector<std::int32_t>(out.begin(), out.end());
}

}  // namespace msph
