// Conduction in flux form, the part that runs every stage (see conduction.hpp): the support
// minima of k per row, the path means and capped components of every term, the exchanges
// Q_ij = G_ij (T_j - T_i) of the assembled rows, the Gershgorin rate bound and the assembled
// matrix. The assembly (walks, folds, term classes) is in conduction.cpp.
#include "conduction.hpp"

#include "bits.hpp"      // same_bits, v4d, v4l, load4
#include "parallel.hpp"  // parallel_for, parallel_region, threaded (and omp.h)

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

namespace msph {
namespace {
// dst[e] = min (Min) or max of dst[e] and src[e], e < m: one vectorised pass
template <bool Min, class V>
inline void extreme_into(V* dst, const V* src, std::int64_t m) {
  for (std::int64_t e = 0; e < m; ++e) dst[e] = Min ? std::min(dst[e], src[e]) : std::max(dst[e], src[e]);
}
// dst[e] = min (Min) or max of a[e] and b[e], e < m: extreme_into(dst, b, m) on a copy of a
template <bool Min, class V>
inline void extreme_of(V* dst, const V* a, const V* b, std::int64_t m) {
  for (std::int64_t e = 0; e < m; ++e) dst[e] = Min ? std::min(a[e], b[e]) : std::max(a[e], b[e]);
}

// Sliding minimum (Min) or maximum of f (prod(shape) x nc values of type V, a box of d axes,
// the last contiguous) over [x - r_a, x + r_a] along every axis in turn: the box of
// half-widths r around each node, cut at the box. Each pass reads f and writes g (then
// swapped), over slabs [outer][x][inner] with the inner index contiguous: a slab's result is
// its copy, then the extreme with the slab shifted by dy and by -dy along x for dy = 1..r_a,
// each one pass over contiguous values (the copy and the first shift in one pass; the same
// operations in the same order, which matters only for a NaN: min and max are exact).
// from (optional): the values to filter, left unchanged; f is then their filtered copy (the
// first pass reads them instead of f: no copy of them into f first).
// (compiled for AVX2 and for the baseline, as the kernels: four doubles a vector, not two)
template <bool Min, class V>
MSPH_AVX2_CLONES
void sliding_extremes(std::vector<V>& f, std::vector<V>& g, int d, const std::int64_t* shape, const std::int64_t* r,
                      int nc, const std::vector<V>* from = nullptr) {
  std::int64_t stride[3] = {1, 1, 1}, total = 1;
  for (int a = d - 1; a >= 0; --a) {
    stride[a] = total;
    total *= shape[a];
  }
  if (from) f.resize(from->size());
  g.resize(f.size());
  const V* first = from ? from->data() : nullptr;  // the first pass's input, if not f
  for (int a = 0; a < d; ++a) {
    if (r[a] == 0 || shape[a] == 1) continue;
    const std::int64_t n = shape[a], inner = stride[a] * nc, outer = total / (n * stride[a]);
    const std::int64_t ra = std::min<std::int64_t>(r[a], n - 1);
    const V* src = first ? first : f.data();
    first = nullptr;
    V* dst = g.data();
    parallel_for(outer, [&](std::int64_t o) {
      const V* S = src + o * n * inner;
      V* D = dst + o * n * inner;
      // dy = 1 (ra >= 1): the copy with x <- x + 1 (the last x: the copy), then x <- x - 1
      const std::int64_t m1 = (n - 1) * inner;
      extreme_of<Min>(D, S, S + inner, m1);
      std::copy(S + m1, S + n * inner, D + m1);
      for (std::int64_t dy = 1; dy <= ra; ++dy) {
        const std::int64_t sh = dy * inner, m = (n - dy) * inner;
        if (dy > 1) extreme_into<Min>(D, S + sh, m);  // x <- x + dy
        extreme_into<Min>(D + sh, S, m);              // x <- x - dy
      }
    }, total);
    f.swap(g);
  }
  if (first) std::copy(from->begin(), from->end(), f.begin());  // (no pass: the values themselves)
}
}  // namespace

// sliding_extremes of doubles: sign = 1 the minimum, -1 the maximum (the second buffer kept
// between calls: no allocation)
void LatticeConduction::box_filter(std::vector<double>& f, const std::int64_t* shape, const std::int64_t* r,
                                   double sign, int nc, const std::vector<double>* from) const {
  if (sign > 0) sliding_extremes<true>(f, mm_tmp_, d_, shape, r, nc, from);
  else sliding_extremes<false>(f, mm_tmp_, d_, shape, r, nc, from);
}

namespace {
// The coordinates of a walk over a box of d axes in storage order (the last axis fastest),
// advanced with carries: no division per element.
struct BoxWalk {
  int d;
  std::int64_t shape[3];
  std::int64_t x[3] = {0, 0, 0};
  void start(std::int64_t i) {  // at element i
    for (int a = d - 1; a >= 0; --a) {
      x[a] = i % shape[a];
      i /= shape[a];
    }
  }
  void next() {
    for (int a = d - 1; a >= 0; --a) {
      if (++x[a] < shape[a]) return;
      x[a] = 0;
    }
  }
};
// This thread's contiguous share [lo, hi) of a walk over the box (total elements), and the
// walk started at lo.
inline BoxWalk box_share(int d, const std::int64_t* shape, std::int64_t total, std::int64_t& lo, std::int64_t& hi) {
  thread_range(total, lo, hi);
  BoxWalk w{d, {shape[0], shape[1], shape[2]}};
  w.start(lo);
  return w;
}
}  // namespace

namespace {
// A walk's run along the box's last axis from its position: the elements up to the end of the
// line or to hi (element i of the walk at the position), and the walk moved past them.
inline std::int64_t run_length(const BoxWalk& w, std::int64_t i, std::int64_t hi) {
  return std::min(hi - i, w.shape[w.d - 1] - w.x[w.d - 1]);
}
inline void skip_run(BoxWalk& w, std::int64_t len) {
  w.x[w.d - 1] += len - 1;
  w.next();
}

// The bounding box (box coordinates, per axis) of cells met along a walk's runs: add(w, j0, j1)
// joins cells j0 .. j1 of the run at w's position (one line along the last axis).
struct BoundingBox {
  int d;
  std::int64_t lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
  bool any = false;
  void add(const BoxWalk& w, std::int64_t j0, std::int64_t j1) {
    for (int a = 0; a < d; ++a) {
      const std::int64_t gl = a == d - 1 ? w.x[a] + j0 : w.x[a], gh = a == d - 1 ? w.x[a] + j1 : w.x[a];
      lo[a] = any ? std::min(lo[a], gl) : gl;
      hi[a] = any ? std::max(hi[a], gh) : gh;
    }
    any = true;
  }
};

// minima_scan on a run of cells i0 .. i0 + len - 1 of a body without half cells or turned
// plies: the input (k, inf where removed) of the NC axes ax compared with the last call's and
// stored; c0, c1: the first and last changed cell of the run (offsets from i0), c0 < 0 if none.
template <int NC>
inline void scan_run(const double* __restrict k, const std::uint8_t* __restrict live, double* __restrict in,
                     bool first, const int* ax, std::int64_t i0, std::int64_t len, std::int64_t& c0,
                     std::int64_t& c1) {
  const double inf = std::numeric_limits<double>::infinity();
  if (NC == 3 && !first) {
    // all three axes of a run of live cells (the usual): the run's 3 len values compared in
    // one branch-free pass; none changed (late in a run, most lines), or the first and last
    // changed cells found from either end (the cells between them need no comparison): the
    // values stored as the loop below would store them
    if (std::memchr(live + i0, 0, static_cast<std::size_t>(len)) == nullptr) {  // (no removed cell)
      const double* const kr = k + i0 * 3;
      double* const ir = in + i0 * 3;
      const std::int64_t m = 3 * len;
      if (!all_equal(ir, kr, m)) {
        auto same = [&](std::int64_t j) {  // (a NaN: changed)
          return ir[3 * j] == kr[3 * j] && ir[3 * j + 1] == kr[3 * j + 1] && ir[3 * j + 2] == kr[3 * j + 2];
        };
        c0 = 0;
        while (same(c0)) ++c0;  // (some cell differs: both loops stop inside the run)
        c1 = len - 1;
        while (same(c1)) --c1;
      }
      std::copy(kr, kr + m, ir);
      return;
    }
  }
  int a[NC];
  for (int u = 0; u < NC; ++u) a[u] = ax[u];
  for (std::int64_t j = 0; j < len; ++j) {
    const std::int64_t i = i0 + j;
    const bool lv = live[i];
    bool changed = first;
    for (int u = 0; u < NC; ++u) {
      const double v = lv ? k[i * 3 + a[u]] : inf;
      changed = changed | !(in[i * 3 + a[u]] == v);  // (a NaN k: "changed" every time)
      in[i * 3 + a[u]] = v;
    }
    if (changed) {
      c0 = c0 < 0 ? j : c0;
      c1 = j;
    }
  }
}
}  // namespace

// row_minima's three passes. Each is a member function called on every thread of a region (or
// once, on all cells, for a small body), its inputs passed by value: GCC compiles these loops
// as lambdas over the caller's locals up to 40 % slower (the change scan on the paper case's
// 64,000 cells: 0.39 against 0.28 ms). Each walks its range of the box by runs along the last
// axis (consecutive cells; the coordinates and window index once per run).

// Pass 1, this thread's range of cells: the input (k, inf where removed) compared bitwise with
// the last call's and stored; the bounding box of the cells whose input changed, joined into
// lo_c/hi_c/any.
void LatticeConduction::minima_scan(const double* k, bool first, const int* ax, int nc, std::int64_t* lo_c,
                                    std::int64_t* hi_c, bool* any) const {
  const double inf = std::numeric_limits<double>::infinity();
  std::int64_t lo, hi;
  BoxWalk cell = box_share(d_, wshape_, n_, lo, hi);  // the coordinates of cell i
  BoundingBox changed{d_};  // this thread's changed cells
  const bool plain = !halves_ && !mixed_;
  for (std::int64_t i0 = lo; i0 < hi;) {
    const std::int64_t len = run_length(cell, i0, hi);
    std::int64_t c0 = -1, c1 = -1;  // the run's first and last changed cell
    if (plain && nc == 3) {
      scan_run<3>(k, live_.data(), mm_in_.data(), first, ax, i0, len, c0, c1);
    } else if (plain && nc == 2) {
      scan_run<2>(k, live_.data(), mm_in_.data(), first, ax, i0, len, c0, c1);
    } else if (plain && nc == 1) {
      scan_run<1>(k, live_.data(), mm_in_.data(), first, ax, i0, len, c0, c1);
    } else {
      for (std::int64_t j = 0; j < len; ++j) {
        const std::int64_t i = i0 + j;
        bool changed = first;
        for (int u = 0; u < nc; ++u) {
          const int a = ax[u];
          const double v = live_[i] ? k[i * 3 + a] : inf;
          // bitwise comparison (a NaN k is "changed" every time, never equal to itself)
          changed = changed || !(mm_in_[i * 3 + a] == v);
          mm_in_[i * 3 + a] = v;
          if (halves_) {  // a split cell's front half (the others: their k)
            const double u = !live_[i] ? inf : (split_[i] ? k_lo_[i * 3 + a] : k[i * 3 + a]);
            changed = changed || !(mm_lo_in_[i * 3 + a] == u);
            mm_lo_in_[i * 3 + a] = u;
          }
        }
        if (mixed_) {  // K_12 of both halves (a cell that is not split: its own twice)
          const double u[2] = {live_[i] ? k12_[i] : inf,
                               !live_[i] ? inf : (halves_ && split_[i] ? k12lo_[i] : k12_[i])};
          for (int h = 0; h < 2; ++h) {
            changed = changed || !(mm_in12_[i * 2 + h] == u[h]);
            mm_in12_[i * 2 + h] = u[h];
          }
        }
        if (changed) {
          c0 = c0 < 0 ? j : c0;
          c1 = j;
        }
      }
    }
    if (c0 >= 0) changed.add(cell, c0, c1);  // the run's changed cells: one line, c0 .. c1
    skip_run(cell, len);
    i0 += len;
  }
#pragma omp critical(msph_row_minima_box)
  if (changed.any) {
    for (int a = 0; a < d_; ++a) {
      lo_c[a] = *any ? std::min(lo_c[a], changed.lo[a]) : changed.lo[a];
      hi_c[a] = *any ? std::max(hi_c[a], changed.hi[a]) : changed.hi[a];
    }
    *any = true;
  }
}

// The window index of box coordinates x.
inline std::int64_t LatticeConduction::MinimaBox::window(const std::int64_t* x, int d, const std::int64_t* stride) const {
  std::int64_t w = 0;
  for (int a = 0; a < d; ++a) w += (ilo[a] + x[a]) * stride[a];
  return w;
}

// Pass 2, this thread's range of the box: the filters' inputs (lo: k, hi: k or -inf where
// removed; lp: the physical k of both halves, graded layers; m12: K_12's smallest and -largest).
// Along a run the window index grows by one (the window's last axis is contiguous).
void LatticeConduction::minima_fill(const MinimaBox& b, double* lo, double* hi, double* lp, double* m12) const {
  const double inf = std::numeric_limits<double>::infinity();
  std::int64_t l0, l1;
  BoxWalk fill = box_share(d_, b.shape, b.size, l0, l1);
  const int nc = b.nc;
  const bool plain = !halves_ && !stretch_ && !mixed_;
  for (std::int64_t r0 = l0; r0 < l1;) {
    const std::int64_t len = run_length(fill, r0, l1);
    const std::int64_t w0 = b.window(fill.x, d_, stride_);
    if (plain) {  // (no halves, graded layers or turned plies)
      const double* in = mm_in_.data();
      const std::uint8_t* live = live_.data();
      for (std::int64_t j = 0; j < len; ++j) {
        const std::int64_t l = r0 + j, w = w0 + j;
        for (int u = 0; u < nc; ++u) {
          const double v = in[w * 3 + b.ax[u]];
          lo[l * nc + u] = v;
          hi[l * nc + u] = live[w] ? v : -inf;
        }
      }
    } else {
      for (std::int64_t j = 0; j < len; ++j) {
        const std::int64_t l = r0 + j, w = w0 + j;
        for (int u = 0; u < nc; ++u) {
          const int a = b.ax[u];  // (all three with halves, stretch or mixed plies: u = a)
          lo[l * nc + u] = mm_in_[w * 3 + a];
          hi[l * nc + u] = live_[w] ? mm_in_[w * 3 + a] : -inf;
          if (halves_ && live_[w]) {  // both halves of a split cell: never the row's k alone
            lo[l * nc + u] = std::min(lo[l * nc + u], mm_lo_in_[w * 3 + a]);
            hi[l * nc + u] = std::max(hi[l * nc + u], mm_lo_in_[w * 3 + a]);
          }
          if (stretch_) {
            lp[l * 3 + a] = live_[w] ? std::min(mm_in_[w * 3 + a] * rf_hi_[w * 3 + a],
                                                mm_lo_in_[w * 3 + a] * rf_lo_[w * 3 + a])
                                     : inf;
            // a contact plane in the cell: along z it conducts like a cell of k in series with
            // it over one spacing (the paths that cross it are that weak; the cap must know)
            if (a == 2 && live_[w] && split_[w] && rc_[w] > 0.0)
              lp[l * 3 + a] = 1.0 / (1.0 / lp[l * 3 + a] + rc_[w] * f_hi_[w * 3 + a] / spacing_[d_ - 1]);
          }
        }
        if (mixed_) {  // removed cells: inf in both (never the smallest, never the largest)
          const double u = mm_in12_[w * 2], v = mm_in12_[w * 2 + 1];
          m12[l * 3] = std::min(u, v);
          m12[l * 3 + 1] = live_[w] ? -std::max(u, v) : inf;
          m12[l * 3 + 2] = 0.0;
        }
      }
    }
    skip_run(fill, len);
    r0 += len;
  }
}

// Pass 3, this thread's range of the box, the rows that can change (olo..ohi): kmin and
// uniform from the filtered lo, hi, lo2 (twice the reach), lp and m12 (part all); kmin and the
// kept "same" flags from lo and hi (part same); uniform from those flags and lo2 (part flags).
void LatticeConduction::minima_out(const MinimaBox& b, const double* k, const double* lo, const double* hi,
                                   const double* lo2, const double* lp, const double* m12, MinimaPart part) const {
  const double cap = 1.0 + cap_;
  std::int64_t l0, l1;
  BoxWalk out = box_share(d_, b.shape, b.size, l0, l1);
  const int nc = b.nc, z = d_ - 1;
  // (the members read in the loop as locals: a store to uniform, unsigned char, may alias
  // anything, and would make the compiler reload them after every row)
  const bool stretch = stretch_, mixed = mixed_;
  double* const kmin = mm_kmin_.data();
  std::uint8_t* const uni = mm_uni_.data();
  std::uint8_t* const kept = mm_same_.data();
  const double* const k12 = k12_.data();
  const int ax[3] = {b.ax[0], b.ax[1], b.ax[2]};
  for (std::int64_t r0 = l0; r0 < l1;) {
    const std::int64_t len = run_length(out, r0, l1);
    bool in = true;  // the run's line among the rows that can change, and its part that is
    for (int a = 0; a < z; ++a) {
      const std::int64_t x = b.ilo[a] + out.x[a];
      in = in && x >= b.olo[a] && x <= b.ohi[a];
    }
    const std::int64_t x0 = b.ilo[z] + out.x[z];  // the run's first cell along the last axis
    const std::int64_t j0 = in ? std::max<std::int64_t>(0, b.olo[z] - x0) : len;
    const std::int64_t j1 = in ? std::min<std::int64_t>(len, b.ohi[z] - x0 + 1) : len;
    const std::int64_t w0 = b.window(out.x, d_, stride_);
    if (part == MinimaPart::flags) {  // (no stretch or turned plies)
      for (std::int64_t j = j0; j < j1; ++j) {
        const std::int64_t l = r0 + j, w = w0 + j;
        bool smooth = true;
        for (int u = 0; u < nc; ++u) smooth = smooth && cap * lo2[l * nc + u] >= k[w * 3 + ax[u]];
        uni[w] = kept[w] ? (smooth ? 2 : 1) : 0;
      }
      skip_run(out, len);
      r0 += len;
      continue;
    }
    for (std::int64_t j = j0; j < j1; ++j) {
      const std::int64_t l = r0 + j, w = w0 + j;
      bool same = true, smooth = true;
      for (int u = 0; u < nc; ++u) {
        const int a = ax[u];
        const double ka = k[w * 3 + a];
        kmin[w * 3 + a] = stretch ? lp[l * 3 + a] : lo[l * nc + u];
        same = same && lo[l * nc + u] == ka && hi[l * nc + u] == ka;
        if (part == MinimaPart::all) smooth = smooth && cap * lo2[l * nc + u] >= ka;
      }
      if (mixed) same = same && m12[l * 3] == k12[w] && -m12[l * 3 + 1] == k12[w];
      // 1: every cell read has the row's k (path means are k); 2: and no cap acts on it
      if (part == MinimaPart::all) uni[w] = same ? (smooth ? 2 : 1) : 0;
      else kept[w] = same;
    }
    skip_run(out, len);
    r0 += len;
  }
}

// The input of the partners' minima over the box b (this thread's range): the minima over the
// reach kept in kmin (every row's, those of the box's rows that changed just recomputed).
void LatticeConduction::minima_lo2_fill(const MinimaBox& b, double* lo2) const {
  std::int64_t l0, l1;
  BoxWalk fill = box_share(d_, b.shape, b.size, l0, l1);
  const int nc = b.nc;
  const double* const kmin = mm_kmin_.data();
  for (std::int64_t r0 = l0; r0 < l1;) {
    const std::int64_t len = run_length(fill, r0, l1);
    const std::int64_t w0 = b.window(fill.x, d_, stride_);
    if (nc == 3) {  // all three axes: the run's values as they lie
      std::copy(kmin + w0 * 3, kmin + (w0 + len) * 3, lo2 + r0 * 3);
    } else {
      for (std::int64_t j = 0; j < len; ++j)
        for (int u = 0; u < nc; ++u) lo2[(r0 + j) * nc + u] = kmin[(w0 + j) * 3 + b.ax[u]];
    }
    skip_run(fill, len);
    r0 += len;
  }
}

void LatticeConduction::row_minima(const double* k, double* kmin, std::uint8_t* uniform) const {
  const double* km;
  const std::uint8_t* uni;
  minima(k, km, uni);
  std::copy(km, km + n_ * 3, kmin);
  if (uniform) std::copy(uni, uni + n_, uniform);
}

void LatticeConduction::minima(const double* k, const double*& kmin, const std::uint8_t*& uniform) const {
  // kmin: the smallest k of each principal axis over the box of the stencil's reach r around a
  // row (which holds every cell the row reads); removed particles left out. uniform: every
  // cell of that box has the row's k (1), and moreover (2) (1 + cap) x the smallest k over the
  // box of twice the reach (the partners' kmin) is at least the row's k: no cap can act.
  //
  // Incremental: the results of the last call are kept with its input (k, inf where removed).
  // Only rows within 2r of a cell whose input changed can change: they are recomputed by the
  // same filters on the bounding box of the changed cells grown by 4r (cut at the window), so
  // the results are those of a full computation, exactly (min, max and comparisons only).
  //
  // The principal axes compared: those some term weighs (a 1-D body: one; the others' kmin
  // stays NaN, never read), all three in layered, graded and mixed-ply bodies.
  MinimaBox b{{0, 0, 0}, {0, 0, 0}, {0, 0, 0}, {1, 1, 1}, 1, 0, {0, 0, 0}};
  const bool compact = !halves_ && !stretch_ && !mixed_ && (read_[0] || read_[1] || read_[2]);
  for (int a = 0; a < 3; ++a)
    if (!compact || read_[a]) b.ax[b.nc++] = a;
  std::int64_t lo_c[3] = {0, 0, 0}, hi_c[3] = {0, 0, 0};  // bounding box of the changed cells
  bool any = false;
  const bool first = mm_in_.empty();
  if (first) {
    mm_in_.assign(n_ * 3, 0.0);
    mm_kmin_.assign(n_ * 3, 0.0);
    for (std::int64_t i = 0; i < n_; ++i)
      for (int a = 0; a < 3; ++a)
        if (compact && !read_[a]) mm_kmin_[i * 3 + a] = std::numeric_limits<double>::quiet_NaN();
    mm_uni_.assign(n_, 0);
    if (halves_) mm_lo_in_.assign(n_ * 3, 0.0);
    if (mixed_) mm_in12_.assign(n_ * 2, 0.0);
  }
  // each thread a contiguous range of cells, its own bounding box; the boxes joined
  parallel_region(threaded(n_), [&] { minima_scan(k, first, b.ax, b.nc, lo_c, hi_c, &any); });
  kmin = mm_kmin_.data();
  uniform = mm_uni_.data();
  if (!any) return;
  const std::int64_t r1[3] = {reach_[0], reach_[1], reach_[2]};
  // the changed box B grown by g reaches (cut at the window): inputs (ilo, shape, size)
  auto grown = [&](int g, MinimaBox& m) {
    m.size = 1;
    for (int a = 0; a < d_; ++a) {
      m.ilo[a] = std::max<std::int64_t>(0, lo_c[a] - g * reach_[a]);
      m.shape[a] = std::min<std::int64_t>(wshape_[a] - 1, hi_c[a] + g * reach_[a]) - m.ilo[a] + 1;
      m.size *= m.shape[a];
    }
  };
  auto rows = [&](int g, MinimaBox& m) {  // rows olo..ohi: B grown by g reaches
    for (int a = 0; a < d_; ++a) {
      m.olo[a] = std::max<std::int64_t>(0, lo_c[a] - g * reach_[a]);
      m.ohi[a] = std::min<std::int64_t>(wshape_[a] - 1, hi_c[a] + g * reach_[a]);
    }
  };
  if (!stretch_ && !mixed_) {
    // In two boxes, each as small as its results need: kmin and "same" (every live cell of a
    // row's box has its k) change only on rows within r of a changed cell (B + r) and read
    // the cells within r of those (B + 2r); the flag "smooth" (the partners' minima, over 2r)
    // changes on rows within 2r (B + 2r) and reads the minima over r within r of them
    // (B + 3r): kmin there, every row's, is kept (those in B + r just recomputed). The
    // filters over a box give, on the rows at least r inside it (or at the window's edge), the
    // same operations in the same order as over the whole window: the results of a full
    // computation, exactly (one box of B + 4r for all three filters did the same work on more
    // cells).
    if (mm_same_.size() != static_cast<std::size_t>(n_)) mm_same_.assign(n_, 0);
    MinimaBox b1 = b;
    grown(2, b1);
    rows(1, b1);
    std::vector<double>& lo = mm_lo_;
    std::vector<double>& hi = mm_hi_;
    lo.resize(b1.size * b1.nc);
    hi.resize(b1.size * b1.nc);
    parallel_region(threaded(b1.size), [&] { minima_fill(b1, lo.data(), hi.data(), nullptr, nullptr); });
    box_filter(lo, b1.shape, r1, 1.0, b1.nc);
    box_filter(hi, b1.shape, r1, -1.0, b1.nc);
    parallel_region(threaded(b1.size), [&] {
      minima_out(b1, k, lo.data(), hi.data(), nullptr, nullptr, nullptr, MinimaPart::same);
    });
    MinimaBox b2 = b;
    grown(3, b2);
    rows(2, b2);
    std::vector<double>& lo2 = mm_lo2_;
    lo2.resize(b2.size * b2.nc);
    parallel_region(threaded(b2.size), [&] { minima_lo2_fill(b2, lo2.data()); });
    box_filter(lo2, b2.shape, r1, 1.0, b2.nc);
    parallel_region(threaded(b2.size), [&] {
      minima_out(b2, k, nullptr, nullptr, lo2.data(), nullptr, nullptr, MinimaPart::flags);
    });
    return;
  }
  // (graded layers, turned plies) one box: rows that can change, the changed box grown by 2r;
  // their inputs: grown by 4r
  grown(4, b);
  rows(2, b);
  const std::int64_t region = b.size;
  // the filters' buffers, kept between calls (resized, not re-allocated and cleared)
  std::vector<double>& lo = mm_lo_;
  std::vector<double>& hi = mm_hi_;
  lo.resize(region * b.nc);
  hi.resize(region * b.nc);
  std::vector<double>& lp = mm_lp_;  // graded layers: the physical k (k / f) of both halves, for kmin
  if (stretch_) lp.resize(region * 3);
  std::vector<double>& m12 = mm_m12_;  // mixed plies: (smallest, -largest, 0) K_12 of both halves
  if (mixed_) m12.resize(region * 3);
  // (both passes over the box: each thread a contiguous range)
  parallel_region(threaded(region), [&] { minima_fill(b, lo.data(), hi.data(), lp.data(), m12.data()); });
  box_filter(lo, b.shape, r1, 1.0, b.nc);
  box_filter(hi, b.shape, r1, -1.0, b.nc);
  // over twice the reach (the partners' minima): lo's minima over the reach, once more
  std::vector<double>& lo2 = mm_lo2_;
  box_filter(lo2, b.shape, r1, 1.0, b.nc, &lo);
  if (stretch_) box_filter(lp, b.shape, r1, 1.0);
  if (mixed_) box_filter(m12, b.shape, r1, 1.0);
  parallel_region(threaded(region), [&] {
    minima_out(b, k, lo.data(), hi.data(), lo2.data(), lp.data(), m12.data());
  });
}

namespace {
// 1/k per cell and principal axis (n x 3), for the path means (a vectorised pass: cheaper than
// comparing each k with the last call's to skip the unchanged, measured on the paper case).
void reciprocals(const double* k, std::int64_t n, std::vector<double>& rk) {
  rk.resize(n * 3);
  parallel_for(n * 3, [&](std::int64_t q) { rk[q] = 1.0 / k[q]; }, n);
}
}  // namespace

// The principal components g_a = W'_a kh_a of term t (row i, class c): kh_a the path mean (k_a
// itself on a flat row), capped where W'_a < 0.
inline void LatticeConduction::components(std::int64_t t, std::int32_t c, std::int64_t i, const double* k,
                                          const double* rk, const double* kmin, bool flat, double cap,
                                          double* ga) const {
  const std::int32_t kk = t_k_[t];
  const std::int64_t j = t_kind_[t] >= 0 ? i : i + t_dj_[t];
  const std::int64_t p0 = t_pstart_[t + c], np = t_pstart_[t + c + 1] - p0;
  // the path means of the three principal conductivities, in one walk over the path's cells
  // (per axis: exactly k_a where every cell of the path has the same k_a -- the usual case, no
  // conductivity change along the pair -- else the harmonic mean 1 / sum_c alpha_c / k_a(c),
  // rk = 1/k computed once per call of apply)
  double kh[3] = {k[i * 3], k[i * 3 + 1], k[i * 3 + 2]};
  // graded layers: the path mean of the factors f alone (the cap's scale; 1 without grading)
  double F[3] = {1.0, 1.0, 1.0};
  // only a component with W'_a < 0 reads F (the cap): the other terms skip its path mean
  const bool capped = stretch_ && ((wmask_[kk * 3] && w_[kk * 3] < 0.0) || (wmask_[kk * 3 + 1] && w_[kk * 3 + 1] < 0.0) ||
                                   (wmask_[kk * 3 + 2] && w_[kk * 3 + 2] < 0.0));
  if (capped)
    for (int a = 0; a < 3; ++a) F[a] = f_hi_[i * 3 + a];
  if (!flat) {
    const std::int64_t* cells = &t_pcell_[p0];
    const double* alpha = &t_palpha_[p0];
    const double* k0 = k + (i + cells[0]) * 3;
    bool same[3] = {true, true, true};
    for (std::int64_t q = 1; q < np; ++q) {
      const double* kq = k + (i + cells[q]) * 3;
      for (int a = 0; a < 3; ++a) same[a] = same[a] && kq[a] == k0[a];
    }
    for (int a = 0; a < 3; ++a) kh[a] = k0[a];
    bool split = false;  // a particle on an interface among the path's cells (layered bodies)
    if (halves_)
      for (std::int64_t q = 0; q < np && !split; ++q) split = split_[i + cells[q]] != 0;
    // (no split cell on the path: its cells, the row's included, have the row's f -- a change
    // of f, of layer or of stretch, lies at a split cell -- so F stays the row's own)
    if (split) {
      // by half cells: the front half (lo) with k_lo, the back half with k, a part in the
      // centre plane with their mean (side by side); through the front half the path crosses
      // the contact plane, which adds Rc / L_z to the z component (the third principal axis)
      const double* plo = &t_plo_[p0];
      const double* phi = &t_phi_[p0];
      const double* pon = &t_pon_[p0];
      const double Lz = std::abs(off_[kk * d_ + d_ - 1]) * spacing_[d_ - 1];
      double R[3] = {0.0, 0.0, 0.0}, RF[3] = {0.0, 0.0, 0.0};
      for (std::int64_t q = 0; q < np; ++q) {
        const std::int64_t ci = i + cells[q];
        const double* r = rk + ci * 3;
        if (capped)
          for (int a = 0; a < 3; ++a)
            RF[a] += split_[ci] ? plo[q] * rf_lo_[ci * 3 + a] + phi[q] * rf_hi_[ci * 3 + a] +
                                      pon[q] * rf_on_[ci * 3 + a]
                                : alpha[q] * rf_hi_[ci * 3 + a];
        if (!split_[ci]) {
          for (int a = 0; a < 3; ++a) R[a] += alpha[q] * r[a];
          continue;
        }
        const double* rl = rk_lo_.data() + ci * 3;
        for (int a = 0; a < 3; ++a)
          R[a] += plo[q] * rl[a] + phi[q] * r[a] + pon[q] * 2.0 / (k_lo_[ci * 3 + a] + k[ci * 3 + a]);
        if (plo[q] > 0.0 && Lz > 0.0) R[2] += rc_[ci] / Lz;
      }
      for (int a = 0; a < 3; ++a) kh[a] = 1.0 / R[a];
      if (capped)
        for (int a = 0; a < 3; ++a) F[a] = 1.0 / RF[a];
    } else if (!(same[0] && same[1] && same[2])) {
      double R[3] = {0.0, 0.0, 0.0};
      for (std::int64_t q = 0; q < np; ++q) {
        const double* r = rk + (i + cells[q]) * 3;
        for (int a = 0; a < 3; ++a) R[a] += alpha[q] * r[a];
      }
      for (int a = 0; a < 3; ++a)
        if (!same[a]) kh[a] = 1.0 / R[a];
    }
  }
  for (int a = 0; a < 3; ++a) {
    ga[a] = 0.0;
    if (!wmask_[kk * 3 + a]) continue;
    const double wa = w_[kk * 3 + a];
    double kha = kh[a];
    if (wa < 0.0) kha = std::min(kha, cap * std::min(kmin[i * 3 + a], kmin[j * 3 + a]) * F[a]);
    ga[a] = wa * kha;
  }
  if (mixed_) ga[3] = w12_[kk] != 0.0 ? w12_[kk] * mixed_mean(t, c, i, k, rk, flat) : 0.0;
}

// Mixed plies: the path mean of K_12 of term t (see use_mixed in the header): K_12 of the
// row on a flat row or where every cell of the path has the same (K_11, K_22, K_12) in both
// halves; else A_12 sqrt(H_11 H_22 / (A_11 A_22)), the means by half cells at split cells
// (rk = 1/k of apply, rk_lo_ of the front halves).
double LatticeConduction::mixed_mean(std::int64_t t, std::int32_t c, std::int64_t i, const double* k,
                                     const double* rk, bool flat) const {
  if (flat) return k12_[i];
  const std::int64_t p0 = t_pstart_[t + c], np = t_pstart_[t + c + 1] - p0;
  const std::int64_t* cells = &t_pcell_[p0];
  const double* alpha = &t_palpha_[p0];
  const std::int64_t c0 = i + cells[0];
  bool same = true;  // every cell (both halves) has the first cell's K_11, K_22, K_12
  double A12 = 0.0, A[2] = {0.0, 0.0}, R[2] = {0.0, 0.0};
  for (std::int64_t q = 0; q < np; ++q) {
    const std::int64_t ci = i + cells[q];
    same = same && k12_[ci] == k12_[c0] && k[ci * 3] == k[c0 * 3] && k[ci * 3 + 1] == k[c0 * 3 + 1];
    if (!(halves_ && split_[ci])) {
      A12 += alpha[q] * k12_[ci];
      for (int a = 0; a < 2; ++a) {
        A[a] += alpha[q] * k[ci * 3 + a];
        R[a] += alpha[q] * rk[ci * 3 + a];
      }
      continue;
    }
    same = same && k12lo_[ci] == k12_[ci] && k_lo_[ci * 3] == k[ci * 3] && k_lo_[ci * 3 + 1] == k[ci * 3 + 1];
    const double lo = t_plo_[p0 + q], hi = t_phi_[p0 + q], on = t_pon_[p0 + q];
    A12 += lo * k12lo_[ci] + hi * k12_[ci] + on * 0.5 * (k12lo_[ci] + k12_[ci]);
    for (int a = 0; a < 2; ++a) {
      const double kl = k_lo_[ci * 3 + a], kb = k[ci * 3 + a];
      A[a] += lo * kl + hi * kb + on * 0.5 * (kl + kb);
      R[a] += lo * rk_lo_[ci * 3 + a] + hi * rk[ci * 3 + a] + on * 2.0 / (kl + kb);
    }
  }
  if (same) return k12_[c0];
  return A12 * std::sqrt(1.0 / (R[0] * R[1] * A[0] * A[1]));
}

// The conductance of term t from its principal components ga (W'_a times the pair's k_a):
// scale (ga_0 + ga_1 + ga_2); for the two views of a pair that is not mirror symmetric (see the
// header) the views are summed over their group and, at the group's last term, the larger view
// is taken per axis. Returns false for a term inside a view group that is still open.
inline bool LatticeConduction::term_conductance(std::int64_t t, double scale, const double* ga,
                                                double (&view)[3][4], double& g) const {
  const int nc = ncomp();  // mixed plies: the fourth component K_12 w12 (no change without)
  if (t_view_[t] == 0) {
    g = mixed_ ? scale * (ga[0] + ga[1] + ga[2] + ga[3]) : scale * (ga[0] + ga[1] + ga[2]);
    return true;
  }
  for (int a = 0; a < nc; ++a) view[t_view_[t]][a] += scale * ga[a];
  if (!t_gend_[t]) return false;
  g = 0.0;
  for (int a = 0; a < nc; ++a) {
    g += std::max(view[1][a], view[2][a]);
    view[1][a] = view[2][a] = 0.0;
  }
  return true;
}

// The term list of class c for the blocks and the rows alone (a term u of the class is term
// cls_start_[c] + u; the relative partners and cells those of the window).
struct GeneralTerms {
  std::int64_t nt;               // terms of the class
  const std::int64_t* dj;        // relative partner (the window's offset, or the transposed window's)
  const std::int32_t* off;       // offset index (its weights W'_a, mask W'_a != 0)
  const double* scale;
  const std::int64_t* pstart;    // path of term u: [pstart[u], pstart[u + 1])
  const std::int64_t* pcell;     // relative cells (likewise)
  const double* palpha;
  const double* w;
  const std::uint8_t* wmask;
  const std::int8_t* view;   // 0, or the view (1, 2) of a pair that is not mirror symmetric
  const std::uint8_t* gend;  // the last term of a view group
  bool views;                // some term has a view (else the view sums are never read)
  // turned plies (null without; they come with layers, whose flat rows the blocks leave out):
  // per offset 2 W'_12; per cell K_12 of the back and front halves, from the first row
  const double* w12;
  const double* k12;
  const double* k12lo;
};
GeneralTerms LatticeConduction::class_terms(std::int32_t c) const {
  const std::int64_t t0 = cls_start_[c];
  return GeneralTerms{cls_start_[c + 1] - t0, t_dj_.data() + t0, t_k_.data() + t0, t_scale_.data() + t0,
                      t_pstart_.data() + t0 + c, t_pcell_.data(), t_palpha_.data(), w_.data(), wmask_.data(),
                      t_view_.data() + t0, t_gend_.data() + t0, cls_views_[c] != 0,
                      nullptr, nullptr, nullptr};
}

namespace {
// A cell's three principal values (n x 3 storage) as lanes 0-2 of a vector, lane 3 zero.
inline v4d load3(const double* p) { return v4d{p[0], p[1], p[2], 0.0}; }

// apply_row's terms of row i (class terms g) in a body without half cells, turned plies or
// grading -- there the rows done alone: the crater's walls and floor, each with a term list of
// its own -- the three principal axes as lanes 0-2 of one vector: per term u (coupling: kind
// >= 0, a face temperature Tface[kind] as partner; dir: a prescribed-temperature partner)
//     kh_a = k_a(i) on a flat row; else k_a(c_0) where every cell c_q of the path has it,
//            else 1 / sum_q alpha_q / k_a(c_q)              (rk = 1/k)
//     kh_a <- min(kh_a, (1 + cap) min(kmin_a(i), kmin_a(j)))  where W'_a < 0
//     g = scale (W'_0 kh_0 + W'_1 kh_1 + W'_2 kh_2), or for two views the larger view per axis
//         of the group's summed components,
//     Q += g (T_j - T_i), QD += the same for prescribed partners;
// the operations of components, term_conductance and apply_row, lane by lane in their order,
// so the results are bitwise theirs (compiled for AVX2 and for the baseline).
MSPH_AVX2_CLONES
void row_sums(const GeneralTerms& g, const std::int8_t* kind, const std::uint8_t* dir, std::int64_t i,
              const double* T, const double* Tface, const double* k, const double* rk, const double* kmin, bool flat,
              double cap, double& Q, double& QD) {
  const v4d zero = {0.0, 0.0, 0.0, 0.0}, one = {1.0, 1.0, 1.0, 1.0};
  const double Ti = T[i];
  const v4d ki = load3(k + i * 3), kmi = load3(kmin + i * 3);
  v4d vw[3] = {zero, zero, zero};  // a view group's components per view (1, 2)
  double q = 0.0, qd = 0.0;
  for (std::int64_t u = 0; u < g.nt; ++u) {
    const bool coupling = kind[u] >= 0;
    const std::int64_t j = coupling ? i : i + g.dj[u];
    v4d kh = ki;
    if (!flat) {
      const std::int64_t p0 = g.pstart[u], np = g.pstart[u + 1] - p0;
      const std::int64_t* cells = g.pcell + p0;
      const double* alpha = g.palpha + p0;
      const v4d k0 = load3(k + (i + cells[0]) * 3);
      v4l same = {-1, -1, -1, -1};
      for (std::int64_t p = 1; p < np; ++p) same &= load3(k + (i + cells[p]) * 3) == k0;
      kh = k0;
      if (!(same[0] && same[1] && same[2])) {
        v4d R = zero;
        for (std::int64_t p = 0; p < np; ++p) R += alpha[p] * load3(rk + (i + cells[p]) * 3);
        kh = same ? k0 : one / R;
      }
    }
    const std::int32_t kk = g.off[u];
    const double* w = g.w + kk * 3;
    const std::uint8_t* m = g.wmask + kk * 3;
    const v4d wv = {w[0], w[1], w[2], 0.0};
    const v4l on = {m[0] ? -1 : 0, m[1] ? -1 : 0, m[2] ? -1 : 0, 0};
    const v4l neg = on & (wv < 0.0);
    if (neg[0] | neg[1] | neg[2]) {  // std::min(kh, cap std::min(kmin_i, kmin_j))
      const v4d kj = load3(kmin + j * 3);
      const v4d lim = cap * (kj < kmi ? kj : kmi);
      kh = neg & (lim < kh) ? lim : kh;
    }
    const v4d ga = on ? wv * kh : zero;
    const double sc = g.scale[u];
    double e;
    if (g.view[u] == 0) {
      e = sc * (ga[0] + ga[1] + ga[2]);
    } else {
      vw[g.view[u]] += sc * ga;
      if (!g.gend[u]) continue;
      const v4d mx = vw[1] < vw[2] ? vw[2] : vw[1];  // std::max(view 1, view 2)
      e = 0.0;
      for (int a = 0; a < 3; ++a) e += mx[a];
      vw[1] = vw[2] = zero;
    }
    const double dT = (coupling ? Tface[kind[u]] : T[j]) - Ti;
    const double x = e * dT;
    q += x;
    if (dir[u]) qd += x;
  }
  Q = q;
  QD = qd;
}
}  // namespace

// One row of apply (see there).
inline void LatticeConduction::apply_row(std::int64_t i, const double* T, const double* k, const double* rk,
                                         const double* kmin,
                                         const std::uint8_t* uniform, const double* Tface, double* Q,
                                         double* QD) const {
  const double cap = 1.0 + cap_;
  const std::int32_t c = active_[i] ? row_class_[i] : -1;
  double q = 0.0, qd = 0.0;
  if (c >= 0) {
    const double Ti = T[i];
    const double* ki = k + i * 3;
    // every cell the row reads has the row's k (the usual case away from a front or a
    // temperature-dependent k): each path mean is k itself, only the cap can act
    const bool flat = uniform && uniform[i];
    if (uniform && uniform[i] == 2 && !(mixed_ && cls_views_[c])) {
      // no path mean and no cap: K_ij : W = k_i . W' for every term, three weighted sums (and
      // with turned plies a fourth, K_12 sum_t scale w12 (T_j - T_i); not for a class with two
      // views, whose larger view depends on the sign of K_12)
      double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, d0 = 0.0, d1 = 0.0, d2 = 0.0, d3 = 0.0;
      if (!cls_dir_[c] && !mixed_) {  // the usual row: pairs with evolving particles only
        for (std::int64_t t = cls_start_[c]; t < cls_start_[c + 1]; ++t) {
          const double dT = T[i + t_dj_[t]] - Ti;
          const double* cw = &t_cw_[t * 3];
          s0 += cw[0] * dT;
          s1 += cw[1] * dT;
          s2 += cw[2] * dT;
        }
        Q[i] = ki[0] * s0 + ki[1] * s1 + ki[2] * s2;
        QD[i] = 0.0;
        return;
      }
      for (std::int64_t t = cls_start_[c]; t < cls_start_[c + 1]; ++t) {
        const double dT = (t_kind_[t] >= 0 ? Tface[t_kind_[t]] : T[i + t_dj_[t]]) - Ti;
        const double* cw = &t_cw_[t * 3];
        s0 += cw[0] * dT;
        s1 += cw[1] * dT;
        s2 += cw[2] * dT;
        if (mixed_) s3 += t_cw12_[t] * dT;
        if (t_dir_[t]) {
          d0 += cw[0] * dT;
          d1 += cw[1] * dT;
          d2 += cw[2] * dT;
          if (mixed_) d3 += t_cw12_[t] * dT;
        }
      }
      Q[i] = ki[0] * s0 + ki[1] * s1 + ki[2] * s2;
      QD[i] = ki[0] * d0 + ki[1] * d1 + ki[2] * d2;
      if (mixed_) {
        Q[i] += k12_[i] * s3;
        QD[i] += k12_[i] * d3;
      }
      return;
    }
    if (!halves_ && !mixed_ && !stretch_) {  // the three axes at once (row_sums)
      const std::int64_t t0 = cls_start_[c];
      row_sums(class_terms(c), t_kind_.data() + t0, t_dir_.data() + t0, i, T, Tface, k, rk, kmin, flat, cap, Q[i],
               QD[i]);
      return;
    }
    double view[3][4] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};  // a view group's components
    for (std::int64_t t = cls_start_[c]; t < cls_start_[c + 1]; ++t) {
      const bool coupling = t_kind_[t] >= 0;
      const std::int64_t j = coupling ? i : i + t_dj_[t];
      double ga[4];
      components(t, c, i, k, rk, kmin, flat, cap, ga);
      double g;
      if (!term_conductance(t, t_scale_[t], ga, view, g)) continue;
      const double dT = (coupling ? Tface[t_kind_[t]] : T[j]) - Ti;
      const double e = g * dT;
      q += e;
      if (t_dir_[t]) qd += e;
    }
  }
  Q[i] = q;
  QD[i] = qd;
}

namespace {
constexpr std::int64_t kBlock = 8;  // rows per block (also blocks of kBlock / 2)
// (v4d, v4l, load4: bits.hpp)
// apply's interior blocks: B = 4 NV rows with one term list (nt terms: relative partner dj,
// weights cw = scale W'_a) and k uniform over each row's reach, row l at l s from the first
// (consecutive rows, Unit: s = 1, or rows at one place in consecutive columns along an axis):
//     Q_l = k_l . sum_t cw_t (T_{l + dj_t} - T_l)      (three sums, one per principal axis),
// with turned plies (Mixed) + K_12,l sum_t cw12_t (T_{l + dj_t} - T_l), cw12 = scale w12.
// Rows innermost (vectorised); each row's operations and their order are those of apply_row,
// so the results are bitwise the same. Compiled for AVX2 and for the baseline, the CPU picks
// at run time (no FMA contraction either way: -ffp-contract=off).
template <int NV, bool Unit, bool Mixed>
inline __attribute__((always_inline)) void block_kernel(const double* Ti, const std::int64_t* dj, const double* cw,
                                                        const double* cw12, std::int64_t nt, const double* k,
                                                        const double* k12, std::int64_t s, double* Q) {
  const v4d zero = {0.0, 0.0, 0.0, 0.0};
  v4d s0[NV], s1[NV], s2[NV], s3[NV];
  for (int v = 0; v < NV; ++v) s0[v] = s1[v] = s2[v] = s3[v] = zero;
  for (std::int64_t t = 0; t < nt; ++t) {
    const double* Tj = Ti + dj[t];
    const double c0 = cw[t * 3], c1 = cw[t * 3 + 1], c2 = cw[t * 3 + 2];
    for (int v = 0; v < NV; ++v) {
      const v4d dT = load4<Unit>(Tj + 4 * v * s, s) - load4<Unit>(Ti + 4 * v * s, s);
      s0[v] += c0 * dT;
      s1[v] += c1 * dT;
      s2[v] += c2 * dT;
      if constexpr (Mixed) s3[v] += cw12[t] * dT;
    }
  }
  for (int v = 0; v < NV; ++v)
    for (int m = 0; m < 4; ++m) {
      const double* kl = k + (4 * v + m) * s * 3;
      double q = kl[0] * s0[v][m] + kl[1] * s1[v][m] + kl[2] * s2[v][m];
      if constexpr (Mixed) q += k12[(4 * v + m) * s] * s3[v][m];
      Q[(4 * v + m) * s] = q;
    }
}
template <bool Mixed>
inline __attribute__((always_inline)) void block_dispatch(int B, const double* Ti, const std::int64_t* dj,
                                                          const double* cw, const double* cw12, std::int64_t nt,
                                                          const double* k, const double* k12, std::int64_t s,
                                                          double* Q) {
  static_assert(kBlock == 8);
  if (s == 1) {
    if (B == kBlock)
      block_kernel<2, true, Mixed>(Ti, dj, cw, cw12, nt, k, k12, 1, Q);
    else
      block_kernel<1, true, Mixed>(Ti, dj, cw, cw12, nt, k, k12, 1, Q);
  } else {
    if (B == kBlock)
      block_kernel<2, false, Mixed>(Ti, dj, cw, cw12, nt, k, k12, s, Q);
    else
      block_kernel<1, false, Mixed>(Ti, dj, cw, cw12, nt, k, k12, s, Q);
  }
}
// cw12, k12: null without turned plies
MSPH_AVX2_CLONES
void block_sums(int B, const double* Ti, const std::int64_t* dj, const double* cw, const double* cw12,
                std::int64_t nt, const double* k, const double* k12, std::int64_t s, double* Q) {
  if (cw12)
    block_dispatch<true>(B, Ti, dj, cw, cw12, nt, k, k12, s, Q);
  else
    block_dispatch<false>(B, Ti, dj, cw, cw12, nt, k, k12, s, Q);
}

// apply's general blocks: B rows with one term list whose reach does not have their own k
// throughout (uniform < 2: near a change of k, or everywhere a temperature-dependent k has been
// heated; in a layered body uniform 0 only), and a class with no couplings and no
// prescribed-temperature partners. Per term t and row l:
//     kh_a = k_a(c_0) if every cell c_q of the pair's path has k_a(c_0), else the harmonic mean
//            1 / sum_q alpha_q / k_a(c_q)   (rk = 1/k; a flat row's cells all have its own k);
//            in a layered body, where the path meets a split cell, by half cells (path_sums):
//            R_a = sum_q [split c_q ? lo_q / k_lo,a + hi_q / k_a + on_q 2 / (k_lo,a + k_a)
//                  (+ Rc / L_z along z where lo_q > 0) : alpha_q / k_a],  kh_a = 1 / R_a
//     kh_a <- min(kh_a, (1 + cap) min(kmin_a(l), kmin_a(l + dj)) F_a)   where W'_a < 0
//            (F_a: 1; graded layers: f_a of the row, or its path mean by half cells)
//     turned plies: the fourth component w12 K_12 with K_12's path mean (mixed_mean): the
//            first cell's K_12 where every cell (both halves) has the same K_11, K_22, K_12,
//            else A_12 sqrt(1 / (R_11 R_22 A_11 A_22)) (flat rows: row by row)
//     Q_l += scale (W'_0 kh_0 + W'_1 kh_1 + W'_2 kh_2 [+ w12 K_12]) (T_{l + dj} - T_l),
// or, for the two views of a pair that is not mirror symmetric, the larger view per axis of
// the group's summed components (term_conductance).
// Rows innermost (vectorised; the term's own quantities -- its path, weights and signs -- are
// read once for the B rows); k, 1/k and kmin by axis (ks: a-major copies, axis a at ks + a n),
// so that consecutive rows read consecutive values (the half-cell data: n x 3, read four rows
// at a time) -- or the same copies and T in the transposed window (ksT: rows across columns
// consecutive, dj and the cells as offsets there); every row's operations and their order
// are those of apply_row (path_sums by selects instead of branches, components,
// term_conductance), so the results are bitwise the same.
struct GeneralHalves {  // layered bodies: the half cells (n x 3 unless noted), from the block's first row
  const double* k_lo;      // the front halves' k and 1/k
  const double* rk_lo;
  const std::uint8_t* split;  // per cell
  const double* rc;           // per cell: the contact resistance at a split cell's centre plane
  const double* f_hi;      // graded layers (null without): f of the back halves, 1/f of both, 2 / (f_lo + f_hi)
  const double* rf_lo;
  const double* rf_hi;
  const double* rf_on;
  const double* plo;       // per path entry (indexed like pcell): the parts of alpha
  const double* phi;
  const double* pon;
  const std::int32_t* offsets;  // the stencil's offsets (n_off x d): L_z = |o_z| dz
  int d;
  double dz;
};
inline v4l lanes_split(const std::uint8_t* p, std::int64_t s) {  // -1 where the cell is split
  return v4l{p[0] ? -1 : 0, p[s] ? -1 : 0, p[2 * s] ? -1 : 0, p[3 * s] ? -1 : 0};
}
// B = 4 NV rows, row l at l s from the first in T, k, rk, kmin and the term's cells (Unit:
// s = 1), at l qs in Q; Halves: a layered body (h)
template <int NV, bool Unit, bool Halves, bool Mixed>
inline __attribute__((always_inline)) void general_kernel(const GeneralTerms& g, const GeneralHalves* h,
                                                          const double* T, const double* k, const double* rk,
                                                          const double* kmin, std::int64_t n, std::int64_t s,
                                                          double cap, double* Q, std::int64_t qs) {
  const v4d one = {1.0, 1.0, 1.0, 1.0}, zero = {0.0, 0.0, 0.0, 0.0};
  const v4l none = {0, 0, 0, 0};
  constexpr int nc = Mixed ? 4 : 3;  // the components of a term (turned plies: K_12 w12)
  v4d acc[NV], vw[3][4][NV];  // vw: a view group's components per view (1, 2) and component
  for (int v = 0; v < NV; ++v) acc[v] = zero;
  // (zeroed only for a class with views: GCC clears the whole array with rep stos, whose
  // start costs more than a block of rows in 1-D)
  if (g.views)
    for (int e = 1; e < 3; ++e)
      for (int a = 0; a < nc; ++a)
        for (int v = 0; v < NV; ++v) vw[e][a][v] = zero;
  for (std::int64_t u = 0; u < g.nt; ++u) {
    const std::int64_t p0 = g.pstart[u], np = g.pstart[u + 1] - p0, dj = g.dj[u];
    const std::int64_t* cells = g.pcell + p0;
    const double* alpha = g.palpha + p0;
    const std::int32_t kk = g.off[u];
    // layered: whether the path meets a split cell (per row), L_z, whether the cap reads F
    v4l psplit[NV];
    for (int v = 0; v < NV; ++v) psplit[v] = none;
    double Lz = 0.0;
    bool capped = false, anysplit = false;  // anysplit: some row's path meets a split cell
    if constexpr (Halves) {
      for (std::int64_t q = 0; q < np; ++q)
        for (int v = 0; v < NV; ++v) psplit[v] |= lanes_split(h->split + cells[q] + 4 * v * s, s);
      for (int v = 0; v < NV; ++v) anysplit = anysplit || (psplit[v][0] | psplit[v][1] | psplit[v][2] | psplit[v][3]);
      Lz = std::abs(h->offsets[kk * h->d + h->d - 1]) * h->dz;
      capped = h->f_hi && ((g.wmask[kk * 3] && g.w[kk * 3] < 0.0) || (g.wmask[kk * 3 + 1] && g.w[kk * 3 + 1] < 0.0) ||
                           (g.wmask[kk * 3 + 2] && g.w[kk * 3 + 2] < 0.0));
    }
    v4d ga[4][NV], Rxy[2][NV];  // Rxy: the in-plane sums of 1/k (the K_12 path mean reads them)
    for (int a = 0; a < 3; ++a) {
      // an axis with W'_a = 0 adds nothing (ga_a = 0 below whatever its path mean): its path
      // is not walked (1-D and 2-D bodies: the principal axes across the body), unless the
      // K_12 path mean reads its sums
      if (!g.wmask[kk * 3 + a] && !(Mixed && a < 2)) {
        for (int v = 0; v < NV; ++v) ga[a][v] = zero;
        continue;
      }
      const double* ka = k + a * n;
      const double* rka = rk + a * n;
      v4d k0[NV], R[NV], RF[NV];
      v4l same[NV];
      for (int v = 0; v < NV; ++v) {
        k0[v] = load4<Unit>(ka + cells[0] + 4 * v * s, s);
        same[v] = v4l{-1, -1, -1, -1};
        R[v] = RF[v] = zero;
      }
      for (std::int64_t q = 1; q < np; ++q)
        for (int v = 0; v < NV; ++v) same[v] &= load4<Unit>(ka + cells[q] + 4 * v * s, s) == k0[v];
      // every row's path has one k and no split cell (the edges of a region where k varies:
      // most paths of its rows): each path mean is k0, the sums of 1/k and their quotient not
      // needed (unless the K_12 mean reads the in-plane sums)
      bool flat_paths = !(Mixed && a < 2);
      for (int v = 0; v < NV && flat_paths; ++v) {
        const v4l f = same[v] & ~psplit[v];
        flat_paths = f[0] && f[1] && f[2] && f[3];
      }
      for (std::int64_t q = 0; q < np && !flat_paths; ++q)
        for (int v = 0; v < NV; ++v) {
          const std::int64_t c = cells[q] + 4 * v * s;
          const v4d r = load4<Unit>(rka + c, s);
          if constexpr (Halves) {
            // no split cell on these rows' paths (F is then the row's own: RF is not read), or
            // not at this cell: the plain sum
            const v4l sp = anysplit ? lanes_split(h->split + c, s) : none;
            if (!(sp[0] | sp[1] | sp[2] | sp[3])) {
              R[v] += alpha[q] * r;
              if (capped && anysplit) RF[v] += alpha[q] * load4<false>(h->rf_hi + c * 3 + a, 3 * s);
              continue;
            }
            const double plo = h->plo[p0 + q], phi = h->phi[p0 + q], pon = h->pon[p0 + q];
            const v4d rl = load4<false>(h->rk_lo + c * 3 + a, 3 * s), kl = load4<false>(h->k_lo + c * 3 + a, 3 * s);
            const v4d kb = load4<Unit>(ka + c, s);
            // (no part in the centre plane, pon = 0: its term 0 / (k_lo + k) = +0 adds nothing
            // to the non-negative sum, and its division is skipped)
            const v4d halves = pon != 0.0 ? plo * rl + phi * r + pon * 2.0 / (kl + kb) : plo * rl + phi * r;
            R[v] += sp ? halves : alpha[q] * r;
            if (a == 2 && plo > 0.0 && Lz > 0.0) {  // through the front half: the contact plane
              const v4d rc = load4<Unit>(h->rc + c, s);
              R[v] += sp ? rc / Lz : zero;
            }
            if (capped) {
              const v4d fh = load4<false>(h->rf_hi + c * 3 + a, 3 * s);
              const v4d parts = plo * load4<false>(h->rf_lo + c * 3 + a, 3 * s) + phi * fh +
                                pon * load4<false>(h->rf_on + c * 3 + a, 3 * s);
              RF[v] += sp ? parts : alpha[q] * fh;
            }
          } else {
            R[v] += alpha[q] * r;
          }
        }
      if (a < 2)
        for (int v = 0; v < NV; ++v) Rxy[a][v] = R[v];
      const double wa = g.w[kk * 3 + a];
      const bool neg = wa < 0.0, on = g.wmask[kk * 3 + a];
      for (int v = 0; v < NV; ++v) {
        // the path mean: k_a itself where the path's cells agree and none is split
        v4d kh = flat_paths ? k0[v] : (same[v] & ~psplit[v]) ? k0[v] : one / R[v];
        if (neg) {  // std::min(kh, cap std::min(kmin_i, kmin_j) F)
          const v4d ki = load4<Unit>(kmin + a * n + 4 * v * s, s), kj = load4<Unit>(kmin + a * n + dj + 4 * v * s, s);
          v4d lim = cap * (kj < ki ? kj : ki);
          if constexpr (Halves) {
            v4d F = one;
            if (capped) F = psplit[v] ? one / RF[v] : load4<false>(h->f_hi + 4 * v * s * 3 + a, 3 * s);
            lim = lim * F;
          }
          kh = lim < kh ? lim : kh;
        }
        ga[a][v] = on ? wa * kh : zero;
      }
    }
    if constexpr (Mixed) {  // ga_3 = w12 times the path mean of K_12 (mixed_mean)
      const double w12 = g.w12[kk];
      for (int v = 0; v < NV; ++v) {
        if (w12 == 0.0) {
          ga[3][v] = zero;
          continue;
        }
        const double* kx = k;
        const double* ky = k + n;
        const std::int64_t c0 = cells[0] + 4 * v * s;
        const v4d m0 = load4<Unit>(g.k12 + c0, s), x0 = load4<Unit>(kx + c0, s), y0 = load4<Unit>(ky + c0, s);
        v4l msame = v4l{-1, -1, -1, -1};  // every cell (both halves) has the first's K_11, K_22, K_12
        v4d A12 = zero, Ax = zero, Ay = zero;
        for (std::int64_t q = 0; q < np; ++q) {
          const std::int64_t c = cells[q] + 4 * v * s;
          const v4d m = load4<Unit>(g.k12 + c, s), x = load4<Unit>(kx + c, s), y = load4<Unit>(ky + c, s);
          msame &= (m == m0) & (x == x0) & (y == y0);
          v4l sp = none;
          if constexpr (Halves) sp = anysplit ? lanes_split(h->split + c, s) : none;
          if (!(sp[0] | sp[1] | sp[2] | sp[3])) {
            A12 += alpha[q] * m;
            Ax += alpha[q] * x;
            Ay += alpha[q] * y;
            continue;
          }
          if constexpr (Halves) {  // by half cells (lo: the front half)
            const double lo = h->plo[p0 + q], hi = h->phi[p0 + q], on = h->pon[p0 + q];
            const v4d ml = load4<Unit>(g.k12lo + c, s);
            const v4d xl = load4<false>(h->k_lo + c * 3, 3 * s), yl = load4<false>(h->k_lo + c * 3 + 1, 3 * s);
            msame &= ~sp | ((ml == m) & (xl == x) & (yl == y));
            A12 += sp ? lo * ml + hi * m + on * 0.5 * (ml + m) : alpha[q] * m;
            Ax += sp ? lo * xl + hi * x + on * 0.5 * (xl + x) : alpha[q] * x;
            Ay += sp ? lo * yl + hi * y + on * 0.5 * (yl + y) : alpha[q] * y;
          }
        }
        // A_12 sqrt(H_11 H_22 / (A_11 A_22)) = A_12 sqrt(1 / (R_11 R_22 A_11 A_22))
        const v4d prod = Rxy[0][v] * Rxy[1][v] * Ax * Ay;
        v4d mean;
        for (int l = 0; l < 4; ++l) mean[l] = A12[l] * std::sqrt(1.0 / prod[l]);
        mean = msame ? m0 : mean;
        ga[3][v] = w12 * mean;
      }
    }
    const double sc = g.scale[u];
    const int view = g.view[u];
    if (view == 0) {
      for (int v = 0; v < NV; ++v) {
        const v4d gs = Mixed ? ga[0][v] + ga[1][v] + ga[2][v] + ga[3][v] : ga[0][v] + ga[1][v] + ga[2][v];
        acc[v] += sc * gs * (load4<Unit>(T + dj + 4 * v * s, s) - load4<Unit>(T + 4 * v * s, s));
      }
      continue;
    }
    // two views of a pair (term_conductance): summed over the group, the larger per component
    for (int a = 0; a < nc; ++a)
      for (int v = 0; v < NV; ++v) vw[view][a][v] += sc * ga[a][v];
    if (!g.gend[u]) continue;
    for (int v = 0; v < NV; ++v) {
      v4d gv = zero;
      for (int a = 0; a < nc; ++a) {
        gv += vw[1][a][v] < vw[2][a][v] ? vw[2][a][v] : vw[1][a][v];  // std::max(view 1, view 2)
        vw[1][a][v] = vw[2][a][v] = zero;
      }
      acc[v] += gv * (load4<Unit>(T + dj + 4 * v * s, s) - load4<Unit>(T + 4 * v * s, s));
    }
  }
  for (int v = 0; v < NV; ++v)
    for (int m = 0; m < 4; ++m) Q[(4 * v + m) * qs] = acc[v][m];
}
template <bool Halves, bool Mixed>
inline __attribute__((always_inline)) void general_dispatch(int B, const GeneralTerms& g, const GeneralHalves* h,
                                                            const double* T, const double* k, const double* rk,
                                                            const double* kmin, std::int64_t n, std::int64_t s,
                                                            double cap, double* Q, std::int64_t qs) {
  static_assert(kBlock == 8);
  if (s == 1) {
    if (B == kBlock)
      general_kernel<2, true, Halves, Mixed>(g, h, T, k, rk, kmin, n, 1, cap, Q, qs);
    else
      general_kernel<1, true, Halves, Mixed>(g, h, T, k, rk, kmin, n, 1, cap, Q, qs);
  } else {
    if (B == kBlock)
      general_kernel<2, false, Halves, Mixed>(g, h, T, k, rk, kmin, n, s, cap, Q, qs);
    else
      general_kernel<1, false, Halves, Mixed>(g, h, T, k, rk, kmin, n, s, cap, Q, qs);
  }
}
// h: null without layers; g.w12: null without turned plies
MSPH_AVX2_CLONES
void general_sums(int B, const GeneralTerms& g, const GeneralHalves* h, const double* T, const double* k,
                  const double* rk, const double* kmin, std::int64_t n, std::int64_t s, double cap, double* Q,
                  std::int64_t qs) {
  if (h) {
    if (g.w12)
      general_dispatch<true, true>(B, g, h, T, k, rk, kmin, n, s, cap, Q, qs);
    else
      general_dispatch<true, false>(B, g, h, T, k, rk, kmin, n, s, cap, Q, qs);
  } else {
    if (g.w12)
      general_dispatch<false, true>(B, g, h, T, k, rk, kmin, n, s, cap, Q, qs);
    else
      general_dispatch<false, false>(B, g, h, T, k, rk, kmin, n, s, cap, Q, qs);
  }
}
}  // namespace

// The cold bulk: where the heat has not arrived yet, bit for bit, a row and every cell it reads
// have one temperature, and every exchange of an interior block, cw_t (T_j - T_i), is a zero
// (+0 or -0: their sums from +0 are +0, and k times them +0), so its Q is +0 without its sums.
// The flag of a cell: live with T == T_c, T_c the window's last cell's (the far end of the
// depth axis, usually the last to be reached; any T_c is exact, a cold one finds rows); a row's
// flag: the minimum of them over the box of the stencil's reach around it, which holds every
// cell the row reads (as for the support minima). Null when too few cells are cold to repay
// the filter (fewer than one in 16).
const std::uint8_t* LatticeConduction::cold_rows(const double* T) const {
  const double Tc = T[n_ - 1];
  if (!std::isfinite(Tc)) return nullptr;
  const std::uint8_t* const live = live_.data();
  // the cells with T == T_c counted first, which every cold cell is (T_c finite), in a
  // branch-free pass (count_equal), so that once the heat has reached the far end -- late in
  // a run -- no flag is written
  if (count_equal(T, Tc, n_) * 16 < n_) return nullptr;
  std::int64_t count = 0;
  cold_.resize(n_);
  std::uint8_t* const u = cold_.data();
  for (std::int64_t i = 0; i < n_; ++i) {
    u[i] = live[i] && same_bits(T[i], Tc);
    count += u[i];
  }
  if (count * 16 < n_) return nullptr;
  const std::int64_t r[3] = {reach_[0], reach_[1], reach_[2]};
  sliding_extremes<true>(cold_, cold_tmp_, d_, wshape_, r, 1);
  return cold_.data();
}

// Q_i = sum_j Q_ij (+ couplings), QD_i its part with prescribed temperatures (see the header).
// Each thread takes a contiguous range of rows. Blocks of kBlock (or kBlock / 2) rows of one
// class with no prescribed temperatures -- consecutive rows of a column, or else rows at the
// same depth in the next columns (near a face across z, where the classes change with depth),
// or else in 3-D in the next columns along the first axis (where that face meets one across
// the second axis); the rest of a run in a block that overlaps the one before it -- go to
// block_sums where they need no path means (uniform == 2: the interior of a body; with
// turned plies not in a class with two views, whose larger view depends on the sign of K_12) and
// to general_sums where they do (uniform < 2; in a layered body uniform 0); the other rows to
// apply_row. All give every row the same operations in the same order, so the results do not
// depend on the threads or on which rows were blocked.
void LatticeConduction::apply(const double* T, const double* k, const double* kmin, const std::uint8_t* uniform,
                              const double* Tface, double* Q, double* QD) const {
  // 1/k for the path means (a buffer kept between calls: no allocation per step), only if a
  // row needs them: one whose reach does not have its own k everywhere (uniform 0). Only the
  // rows with uniform < 2 read 1/k (uniform 0) or the copies by axis of the general blocks
  // (0 and 1), at cells of their reach: both are computed in the bounding box of those rows
  // grown by the reach (rlo .. rhi per axis; the whole window without uniform), and nowhere
  // else (a cell outside it is not read in this call; its entries wait for a call that does).
  std::int64_t varying = 0, flat = 0;  // rows whose reach does not have their k (0), or does (1)
  std::int64_t rlo[3] = {0, 0, 0}, rhi[3] = {wshape_[0] - 1, d_ > 1 ? wshape_[1] - 1 : 0, d_ > 2 ? wshape_[2] - 1 : 0};
  if (uniform) {
    BoundingBox reading{d_};
    BoxWalk w{d_, {wshape_[0], wshape_[1], wshape_[2]}};  // (at cell 0)
    for (std::int64_t i0 = 0; i0 < n_;) {  // by lines along the last axis
      const std::int64_t len = run_length(w, i0, n_);
      std::int64_t j0 = -1, j1 = -1;  // the line's first and last such row
      // (most lines have none: a branch-free pass over uniform alone finds them)
      const std::uint8_t* const ul = uniform + i0;
      int low = 0;
      for (std::int64_t j = 0; j < len; ++j) low |= ul[j] < 2;
      for (std::int64_t j = 0; j < len && low; ++j) {
        const std::int64_t i = i0 + j;
        if (active_[i] && row_class_[i] >= 0 && uniform[i] < 2) {
          varying += uniform[i] == 0;
          flat += uniform[i] == 1;
          j0 = j0 < 0 ? j : j0;
          j1 = j;
        }
      }
      if (j0 >= 0) reading.add(w, j0, j1);
      skip_run(w, len);
      i0 += len;
    }
    for (int a = 0; a < d_ && reading.any; ++a) {
      rlo[a] = std::max<std::int64_t>(0, reading.lo[a] - reach_[a]);
      rhi[a] = std::min<std::int64_t>(wshape_[a] - 1, reading.hi[a] + reach_[a]);
    }
  }
  const bool means = uniform == nullptr || varying > 0;
  const double* rk = rk_.data();
  auto eligible = [&](std::int64_t i, std::int32_t c) {  // a row of an interior block of class c
    return active_[i] && row_class_[i] == c && uniform[i] == 2;
  };
  // a row of a general block of class c (path means: only once 1/k is computed; not for a
  // few such rows scattered over a large box, which would not repay the copies of k, 1/k and
  // kmin by axis there: at least one row in 64 of the box's cells)
  // (turned plies only in layered bodies: a flat row's K_12 mean is not in the blocks)
  std::int64_t box_cells = 1;
  for (int a = 0; a < d_; ++a) box_cells *= rhi[a] - rlo[a] + 1;
  const bool general = means && uniform && (!mixed_ || halves_) && (varying + flat) * 64 >= box_cells;
  // (a layered body: rows whose reach varies only; a flat row's path through a split cell
  // keeps its own k, which the blocks do not read)
  const std::uint8_t general_below = halves_ ? 1 : 2;
  // the general blocks read copies in the transposed window (ksT_: k, 1/k, kmin by axis and
  // T, where rows across columns are consecutive) instead of ks_ (where rows along a column
  // are) when the last call did more of them across columns than along (near a face across
  // z, whose term lists change with depth -- the laser's face -- and next to such blocks,
  // which take the rows of the next columns first), and the window allows it (across_); not
  // in a layered body or with turned plies, whose half-cell data they read in place. The same
  // operations either way, in the same order: only the loads differ.
  const bool across = general && across_ && !halves_ && !mixed_ && blocks_[1] > blocks_[0];
  blocks_[0] = blocks_[1] = 0;
  blocks_[2] = across;
  auto eligible_general = [&](std::int64_t i, std::int32_t c) {
    return active_[i] && row_class_[i] == c && uniform[i] < general_below;
  };
  const double cap = 1.0 + cap_;
  if (means) {
    // per line of the box: 1/k (a vectorised pass), and for the general blocks the a-major
    // copies of k, 1/k and kmin by axis
    rk_.resize(n_ * 3);
    if (halves_) rk_lo_.resize(n_ * 3);
    if (general && !across) ks_.resize(n_ * 9);  // (outside the box: not read in this call)
    if (across) ksT_.resize(n_ * 10);
    rk = rk_.data();
    double* const rkw = rk_.data();
    double* const rklo = halves_ ? rk_lo_.data() : nullptr;
    const double* const klo = halves_ ? k_lo_.data() : nullptr;
    double* const kt = general && !across ? ks_.data() : nullptr;
    double* const ktT = across ? ksT_.data() : nullptr;
    const std::int64_t n = n_, z = d_ - 1;
    const std::int64_t len = rhi[z] - rlo[z] + 1;
    std::int64_t lines = 1, ext[3] = {1, 1, 1};
    for (int a = 0; a < z; ++a) lines *= ext[a] = rhi[a] - rlo[a] + 1;
    const std::int64_t s0 = stride_[0], s1 = d_ > 1 ? stride_[1] : 0;
    const std::int64_t e1 = ext[1];
    const std::int64_t lo0 = rlo[0], lo1 = rlo[1], loz = rlo[z];
    const std::int64_t ts0 = tstride_[0], tz = tstride_[z];  // (the transposed window)
    // the principal axes whose 1/k and copies are read: those some term weighs (a 1-D or 2-D
    // body: the axes along it), all three with half cells or turned plies (whose path means
    // read them all); the others' entries are left as they are (apply_row sums them into
    // path means it does not use)
    int axes[3] = {0, 1, 2}, na = 0;
    for (int a = 0; a < 3; ++a)
      if (read_[a] || halves_ || mixed_) axes[na++] = a;
    const bool every_axis = na == 3;
    parallel_for(lines, [=](std::int64_t ln) {
      // the line's first cell: coordinates (lo0 + ln / e1, lo1 + ln % e1) before the last axis
      std::int64_t q0 = loz;
      if (z == 1) q0 += (lo0 + ln) * s0;
      if (z == 2) q0 += (lo0 + ln / e1) * s0 + (lo1 + ln % e1) * s1;
      const std::int64_t q1 = q0 + len;
      if (every_axis) {
        for (std::int64_t e = q0 * 3; e < q1 * 3; ++e) rkw[e] = 1.0 / k[e];
      } else {
        for (std::int64_t q = q0; q < q1; ++q)
          for (int u = 0; u < na; ++u) rkw[q * 3 + axes[u]] = 1.0 / k[q * 3 + axes[u]];
      }
      if (rklo)
        for (std::int64_t e = q0 * 3; e < q1 * 3; ++e) rklo[e] = 1.0 / klo[e];
      if (kt)
        for (int u = 0; u < na; ++u) {  // (written whatever they held: no branch per cell)
          const int a = axes[u];
          double *const ka = kt + a * n, *const ra = kt + (3 + a) * n, *const ma = kt + (6 + a) * n;
          for (std::int64_t q = q0; q < q1; ++q) {
            ka[q] = k[q * 3 + a];
            ra[q] = rkw[q * 3 + a];
            ma[q] = kmin[q * 3 + a];
          }
        }
    }, lines * len);
    if (ktT) {
      // the same and T in the transposed window (where the lines' cells are tz apart), by
      // tiles of up to 8 lines next to each other across columns (consecutive there), depth by
      // depth: a depth's 8 values are contiguous in each copy, and the lines' cells stay in
      // the cache from one depth to the next. A row of tiles: the lines at one x in 3-D (along
      // y, s1 apart), all of them in 2-D (along x, s0 apart).
      const std::int64_t per = z == 2 ? e1 : ext[0], tiles = (per + 7) / 8, dq = z == 2 ? s1 : s0;
      parallel_for((z == 2 ? ext[0] : 1) * tiles, [=](std::int64_t tl) {
        const std::int64_t r = tl / tiles, l0 = (tl % tiles) * 8, m = std::min<std::int64_t>(per - l0, 8);
        const std::int64_t q0 = z == 2 ? (lo0 + r) * s0 + (lo1 + l0) * s1 + loz : (lo0 + l0) * s0 + loz;
        const std::int64_t t0 = (z == 2 ? (lo0 + r) * ts0 + lo1 + l0 : lo0 + l0) + loz * tz;
        double* const Ta = ktT + 9 * n;
        for (std::int64_t e = 0; e < len; ++e) {
          const std::int64_t qe = q0 + e, te = t0 + e * tz;
          for (int u = 0; u < na; ++u) {
            const int a = axes[u];
            double *const ka = ktT + a * n + te, *const ra = ktT + (3 + a) * n + te, *const ma = ktT + (6 + a) * n + te;
            for (std::int64_t l = 0; l < m; ++l) {
              const std::int64_t q = qe + l * dq;
              ka[l] = k[q * 3 + a];
              ra[l] = rkw[q * 3 + a];
              ma[l] = kmin[q * 3 + a];
            }
          }
          for (std::int64_t l = 0; l < m; ++l) Ta[te + l] = T[qe + l * dq];
        }
      }, lines * len);
    }
  }
  const std::uint8_t* const cold = uniform ? cold_rows(T) : nullptr;  // (interior blocks need uniform)
  done_.resize(n_);  // the rows that blocks across columns took (kept between calls)
  // (the region's inputs captured by value, held in registers: parallel.hpp)
  parallel_region(threaded(n_), [=, this] {
    std::int64_t lo, hi;
    thread_range(n_, lo, hi);
    // blocks across columns (rows s apart: the same depth, the next columns) take rows ahead
    // of the loop; done marks them
    const std::int64_t s = d_ >= 2 ? stride_[d_ - 2] : 0;
    const std::int64_t s_first = d_ == 3 ? stride_[0] : 0;  // (the next columns along the first axis)
    std::uint8_t* done = s > 0 ? done_.data() : nullptr;  // (this thread clears its own range)
    if (done) std::fill(done + lo, done + hi, std::uint8_t{0});
    auto free_row = [&](std::int64_t r) { return !done || !done[r]; };
    std::int64_t along = 0, across_columns = 0;  // this thread's general blocks (blocks_)
    auto general_block = [&](std::int64_t i, std::int32_t c, std::int64_t B, std::int64_t step) {
      const std::int64_t t0 = cls_start_[c];
      GeneralTerms g = class_terms(c);
      if (mixed_) g.w12 = w12_.data(), g.k12 = k12_.data() + i, g.k12lo = k12lo_.data() + i;
      GeneralHalves hv{};
      if (halves_) {
        hv = GeneralHalves{k_lo_.data() + i * 3, rk_lo_.data() + i * 3, split_.data() + i, rc_.data() + i,
                           stretch_ ? f_hi_.data() + i * 3 : nullptr, stretch_ ? rf_lo_.data() + i * 3 : nullptr,
                           stretch_ ? rf_hi_.data() + i * 3 : nullptr, stretch_ ? rf_on_.data() + i * 3 : nullptr,
                           t_plo_.data(), t_phi_.data(), t_pon_.data(), off_.data(), d_, spacing_[d_ - 1]};
      }
      for (std::int64_t l = 0; l < B; ++l) QD[i + l * step] = 0.0;
      ++(step == s ? across_columns : along);
      if (across) {  // rows s apart: consecutive in the transposed copies; along a column tz apart
        const std::int64_t it = transposed_index(i);
        const std::int64_t ts = step == 1 ? tstride_[d_ - 1] : step == s ? 1 : tstride_[0];
        const double* const kT = ksT_.data();
        g.dj = t_djT_.data() + t0;
        g.pcell = t_pcellT_.data();
        general_sums(static_cast<int>(B), g, nullptr, kT + 9 * n_ + it, kT + it, kT + 3 * n_ + it, kT + 6 * n_ + it,
                     n_, ts, cap, Q + i, step);
        return;
      }
      general_sums(static_cast<int>(B), g, halves_ ? &hv : nullptr, T + i, ks_.data() + i, ks_.data() + 3 * n_ + i,
                   ks_.data() + 6 * n_ + i, n_, step, cap, Q + i, step);
    };
    for (std::int64_t i = lo; i < hi;) {
      if (!free_row(i)) {
        ++i;
        continue;
      }
      const std::int32_t c = uniform && active_[i] ? row_class_[i] : -1;
      // the kind of block row i can start: interior (three sums), general (path means), none
      // (turned plies: not a class with two views, whose larger view depends on the sign of K_12)
      const bool interior = c >= 0 && !cls_dir_[c] && !(mixed_ && cls_views_[c]) && uniform[i] == 2;
      const bool general_row = c >= 0 && general && !cls_dir_[c] && uniform[i] < general_below;
      auto fits = [&](std::int64_t r) {
        return r < hi && free_row(r) && (interior ? eligible(r, c) : eligible_general(r, c));
      };
      // the run of rows that fit, L of them step apart: along the column; else at the same
      // depth in the next columns (rows near a face across z, whose lists change with depth);
      // else, in 3-D, at the same place in the next columns along the first axis (the edges
      // where a face across z meets one across the second axis). All of it is done in blocks
      // of kBlock, then kBlock / 2, and for the last rows one of kBlock / 2 that ends at the
      // run's end (overlapping the block before it: those rows computed twice, the same
      // numbers), so that no row of a run of kBlock / 2 or more is left alone.
      std::int64_t L = 0, step = 1;
      if (interior || general_row) {
        for (const std::int64_t st : {std::int64_t{1}, s, s_first}) {
          if (st <= 0) continue;
          L = 1;  // (row i fits)
          while (fits(i + L * st)) ++L;
          if (L >= kBlock / 2) {
            step = st;
            break;
          }
          L = 0;
        }
      }
      if (L == 0) {
        apply_row(i, T, k, rk, kmin, uniform, Tface, Q, QD);
        ++i;
        continue;
      }
      auto block = [&](std::int64_t r0, std::int64_t B) {  // B rows from r0, step apart
        bool all_cold = interior && cold;  // an interior block in the cold bulk: Q = +0 (cold_rows)
        for (std::int64_t l = 0; l < B && all_cold; ++l) all_cold = cold[r0 + l * step] != 0;
        if (all_cold) {
          for (std::int64_t l = 0; l < B; ++l) Q[r0 + l * step] = 0.0, QD[r0 + l * step] = 0.0;
        } else if (interior) {
          block_sums(static_cast<int>(B), T + r0, t_dj_.data() + cls_start_[c], t_cw_.data() + cls_start_[c] * 3,
                     mixed_ ? t_cw12_.data() + cls_start_[c] : nullptr, cls_start_[c + 1] - cls_start_[c],
                     k + r0 * 3, mixed_ ? k12_.data() + r0 : nullptr, step, Q + r0);
          for (std::int64_t l = 0; l < B; ++l) QD[r0 + l * step] = 0.0;
        } else {
          general_block(r0, c, B, step);
        }
      };
      std::int64_t q = 0;  // the run's rows done so far
      for (; q + kBlock <= L; q += kBlock) block(i + q * step, kBlock);
      if (L - q >= kBlock / 2) {
        block(i + q * step, kBlock / 2);
        q += kBlock / 2;
      }
      if (q < L) block(i + (L - kBlock / 2) * step, kBlock / 2);
      if (step == 1) {
        i += L;
        continue;
      }
      for (std::int64_t l = 1; l < L; ++l) done[i + l * step] = 1;
      ++i;
    }
    if (along) {
#pragma omp atomic
      blocks_[0] += along;
    }
    if (across_columns) {
#pragma omp atomic
      blocks_[1] += across_columns;
    }
  });
}

void LatticeConduction::positive_rate(const double* kmax_all, std::int64_t stride, double* out) const {
  parallel_for(n_, [&](std::int64_t i) {
    const std::int32_t c = row_class_[i];
    const double* kmax = kmax_all + i * stride;
    double s = 0.0;
    if (c >= 0) {
      double view[3][4] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};
      for (std::int64_t t = cls_start_[c]; t < cls_start_[c + 1]; ++t) {
        double ga[4];
        for (int a = 0; a < 3; ++a) ga[a] = std::abs(t_scale_[t]) * std::max(w_[t_k_[t] * 3 + a], 0.0) * kmax[a];
        if (mixed_) ga[3] = std::abs(t_scale_[t]) * std::abs(w12_[t_k_[t]]) * kmax[3];
        double g;  // ga already holds |scale|
        if (term_conductance(t, 1.0, ga, view, g)) s += g;
      }
      s /= vol_[i];
    }
    out[i] = s;
  });
}

void LatticeConduction::matrix(const double* k, const double* kmin, std::vector<std::int64_t>& rows,
                               std::vector<std::int64_t>& cols, std::vector<double>& vals) const {
  const double cap = 1.0 + cap_;
  std::vector<double> rk;
  reciprocals(k, n_, rk);
  if (halves_) reciprocals(k_lo_.data(), n_, rk_lo_);
  for (std::int64_t i = 0; i < n_; ++i) {
    const std::int32_t c = row_class_[i];
    if (c < 0) continue;
    double diag = 0.0;
    double view[3][4] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};
    for (std::int64_t t = cls_start_[c]; t < cls_start_[c + 1]; ++t) {
      const bool coupling = t_kind_[t] >= 0;
      const std::int64_t j = coupling ? i : i + t_dj_[t];
      double ga[4];
      components(t, c, i, k, rk.data(), kmin, false, cap, ga);
      double e;
      if (!term_conductance(t, t_scale_[t], ga, view, e)) continue;
      diag -= e;
      if (!coupling) {
        rows.push_back(i);
        cols.push_back(j);
        vals.push_back(e);
      }
    }
    rows.push_back(i);
    cols.push_back(i);
    vals.push_back(diag);
  }
}

std::vector<std::tuple<std::int64_t, std::int32_t, double, std::vector<std::int64_t>, std::vector<double>>>
LatticeConduction::debug_terms(std::int64_t i) const {
  std::vector<std::tuple<std::int64_t, std::int32_t, double, std::vector<std::int64_t>, std::vector<double>>> out;
  for (const Raw& t : raw_terms(i)) out.emplace_back(t.j, t.k, t.scale, t.cells, t.alpha);
  return out;
}

std::size_t LatticeConduction::storage_bytes() const {
  return t_dj_.size() * (8 + 4 + 1 + 1 + 8 + 8) + t_pcell_.size() * (8 + 8) + (t_djT_.size() + t_pcellT_.size()) * 8 +
         row_class_.size() * 4 +
         assembled_.size() * 2 + fronts_.size() * 4 + dirichlet_.size() + vol_.size() * 8;
}

}  // namespace msph
