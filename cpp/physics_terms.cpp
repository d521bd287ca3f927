#include "physics_terms.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

#include "bits.hpp"  // same_bits, v4d, v4l, load4
#include "msph_operator.hpp"
#include "parallel.hpp"  // parallel_for, parallel_region, threaded

namespace msph {

namespace {
// The segment k (0 .. m-2) holding x: T_k <= x < T_{k+1}, clamped to the first/last one.
inline __attribute__((always_inline)) int segment(const double* Tn, int m, double x) {
  if (m <= 16) {  // short tables (the usual): a linear scan
    int k = 0;
    while (k < m - 2 && x >= Tn[k + 1]) ++k;
    return k;
  }
  int k = static_cast<int>(std::upper_bound(Tn, Tn + m, x) - Tn) - 1;
  return std::clamp(k, 0, m - 2);
}

// The same segment from a guess k (the previous particle's or iteration's): kept if x lies in
// it as segment() defines it (T_k <= x < T_{k+1}, the first one open below, the last one
// above), else searched: the same k as segment() for every x.
inline __attribute__((always_inline)) int segment_near(const double* Tn, int m, double x, int k) {
  if (k >= 0 && k <= m - 2 && (k == 0 || x >= Tn[k]) && (k == m - 2 || x < Tn[k + 1])) return k;
  return segment(Tn, m, x);
}

// The slope of segment k (precomputed, or the same division now).
inline __attribute__((always_inline)) double slope(const Table& t, int k) {
  return t.slope ? t.slope[k] : (t.v[k + 1] - t.v[k]) / (t.T[k + 1] - t.T[k]);
}

// P(x) of a Table (table_values): held at the end values beyond the nodes, NaN passed through.
inline double table_at(const Table& t, double x) {
  if (t.m == 1) [[likely]] return t.v[0];
  if (!(x > t.T[0])) return x == x ? t.v[0] : x;
  if (x >= t.T[t.m - 1]) return t.v[t.m - 1];
  const int k = segment(t.T, t.m, x);
  const double s = slope(t, k);
  return t.v[k] + s * (x - t.T[k]);
}

// table_at with the segment of x given (k = segment(t.T, t.m, x) wherever it is read).
inline double table_at_segment(const Table& t, double x, int k) {
  if (t.m == 1) [[likely]] return t.v[0];
  if (!(x > t.T[0])) return x == x ? t.v[0] : x;
  if (x >= t.T[t.m - 1]) return t.v[t.m - 1];
  return t.v[k] + slope(t, k) * (x - t.T[k]);
}

// ∫_{T_0}^{x} of a Table with cum (table_primitive); a constant: v x. NaN propagates.
inline double primitive_at(const Table& t, double x) {
  if (t.m == 1) return t.v[0] * x;
  const double xc = std::clamp(x, t.T[0], t.T[t.m - 1]);
  const int k = segment(t.T, t.m, xc);
  const double s = slope(t, k);
  const double dt = xc - t.T[k];
  const double inside = t.cum[k] + t.v[k] * dt + 0.5 * s * dt * dt;
  return inside + std::min(x - t.T[0], 0.0) * t.v[0] + std::max(x - t.T[t.m - 1], 0.0) * t.v[t.m - 1];
}

// primitive_at and table_at of one table at one x, the segment searched once from the guess k
// (updated): the two functions' expressions, so the same values (inside the nodes the
// clamped x is x, and both read its segment).
inline void primitive_and_value(const Table& t, double x, int& k, double& prim, double& value) {
  if (t.m == 1) {
    prim = t.v[0] * x;
    value = t.v[0];
    return;
  }
  const double xc = std::clamp(x, t.T[0], t.T[t.m - 1]);
  k = segment_near(t.T, t.m, xc, k);
  const double s = slope(t, k);
  const double dt = xc - t.T[k];
  const double inside = t.cum[k] + t.v[k] * dt + 0.5 * s * dt * dt;
  prim = inside + std::min(x - t.T[0], 0.0) * t.v[0] + std::max(x - t.T[t.m - 1], 0.0) * t.v[t.m - 1];
  value = !(x > t.T[0]) ? (x == x ? t.v[0] : x) : x >= t.T[t.m - 1] ? t.v[t.m - 1] : t.v[k] + s * (x - t.T[k]);
}

// Which tables of a set share their nodes (the same m >= 2 nodes, bit for bit): rep[i] the
// first such table (i itself if none before it), so one segment search serves them all.
template <int N>
void shared_nodes(const Table* tab, int* rep) {
  for (int i = 0; i < N; ++i) {
    rep[i] = i;
    if (tab[i].m < 2) continue;
    for (int j = 0; j < i; ++j)
      if (tab[j].m == tab[i].m &&
          (tab[j].T == tab[i].T || std::equal(tab[i].T, tab[i].T + tab[i].m, tab[j].T))) {
        rep[i] = rep[j];
        break;
      }
  }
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
// A table's nodes T_k, T_{k+1}, values v_k and slopes s_k at the segments q[0..3] of four
// lanes, gathered in registers.
struct Nodes4 {
  v4d Tk, Tk1, vk, sk;
};
inline __attribute__((always_inline)) Nodes4 nodes4(const Table& t, const int* q) {
  return {v4d{t.T[q[0]], t.T[q[1]], t.T[q[2]], t.T[q[3]]},
          v4d{t.T[q[0] + 1], t.T[q[1] + 1], t.T[q[2] + 1], t.T[q[3] + 1]},
          v4d{t.v[q[0]], t.v[q[1]], t.v[q[2]], t.v[q[3]]},
          v4d{slope(t, q[0]), slope(t, q[1]), slope(t, q[2]), slope(t, q[3])}};
}
// table_at_segment at four x (lanes; m >= 2), from their segments' nodes: lane by lane the same
// operations (held at the end values beyond the nodes, NaN passed through)
inline __attribute__((always_inline)) v4d value4(const Table& t, v4d x, const Nodes4& q) {
  const v4l above = x > t.T[0], beyond = x >= t.T[t.m - 1];
  return above ? (beyond ? splat(t.v[t.m - 1]) : q.vk + q.sk * (x - q.Tk)) : x == x ? splat(t.v[0]) : x;
}
}  // namespace

namespace {
// The mixture rules at density r -- one particle (V = double) or four (V = v4d, a lane each) --
// each table's value at its T from P(i). kdup[i] >= 0: axis i has the tables of axis
// kdup[i] < i (virgin and char), so its k is that one. Full: x_v and cp too (else only the k
// and hg: xv and cp are not read). The same operations for one particle and for a lane.
template <bool Full, class V, class Get>
inline __attribute__((always_inline)) void mixture_rules(V r, double rho_v, double rho_c, double dv, double scale,
                                                         Get P, const int* kdup, V& x, V& cp, V& k0, V& k1, V& k2,
                                                         V& hg) {
  // virgin material (the usual): exactly x_v = 1 and no char terms (four virgin lanes: the
  // char tables not looked up, whose values every lane would leave out)
  const auto virgin = r == rho_v;
  const bool all_virgin = all_lanes(virgin);
  const V one = V{} + 1.0;
  x = virgin ? one : dv == 0.0 ? rho_v / r : (r - rho_c) * scale / r;
  const V y = 1.0 - x;
  if constexpr (Full) cp = all_virgin ? P(0) : virgin ? P(0) : x * P(0) + y * P(1);
  // k of axis i (kdup[1] is -1 or 0, kdup[2] -1, 0 or 1)
  auto k_of = [&](int i) __attribute__((always_inline)) {
    return all_virgin ? P(2 + i) : virgin ? P(2 + i) : x * P(2 + i) + y * P(5 + i);
  };
  k0 = k_of(0);
  k1 = kdup[1] == 0 ? k0 : k_of(1);
  k2 = kdup[2] == 0 ? k0 : kdup[2] == 1 ? k1 : k_of(2);
  hg = P(8);
}

// The mixture rules at particle p, stored. The k in scalars: an array of three stored one by
// one and read back two at a time stalls on the store forwarding.
template <bool Full, class Get>
inline void mixture_one(std::int64_t p, double r, double rho_v, double rho_c, double dv, double scale, Get P,
                        const int* kdup, double* xv, double* cp, double* kp, double* hg) {
  double x, c = 0.0, k0, k1, k2, h;
  mixture_rules<Full>(r, rho_v, rho_c, dv, scale, P, kdup, x, c, k0, k1, k2, h);
  if constexpr (Full) xv[p] = x, cp[p] = c;
  kp[p * 3] = k0;
  kp[p * 3 + 1] = k1;
  kp[p * 3 + 2] = k2;
  hg[p] = h;
}

template <bool Full>
MSPH_AVX2_CLONES
void mixture_kernel(std::int64_t n, const double* T, const double* rho, double rho_v, double rho_c,
                    const Table* tables, double* xv, double* cp, double* kp, double* hg) {
  const double dv = rho_v - rho_c;
  const double scale = dv == 0.0 ? 0.0 : rho_v / dv;  // x_v = (rho - rho_c) rho_v / (dv rho)
  Table tab[9];
  std::copy(tables, tables + 9, tab);
  int rep[9];  // tables on the same nodes share one segment search (TACOT: all but h_g)
  shared_nodes<9>(tab, rep);
  // the tables whose segment is searched: the representatives of the tables read (without
  // Full not cp_v and cp_c, whose own nodes -- GFRP's -- would be searched for nothing), not
  // constants
  int searched[9], ns = 0;
  bool shared = false;
  for (int i = 0; i < 9; ++i) {
    shared = shared || rep[i] != i;
    if ((!Full && i < 2) || tab[i].m < 2) continue;
    bool have = false;
    for (int q = 0; q < ns; ++q) have = have || searched[q] == rep[i];
    if (!have) searched[ns++] = rep[i];
  }
  // principal axes with the same tables (an isotropic phase: all three): k computed once
  auto same_table = [](const Table& a, const Table& b) {
    auto same = [&](const double* u, const double* v, int m) { return u == v || (u && v && std::equal(u, u + m, v)); };
    return a.m == b.m && same(a.T, b.T, a.m) && same(a.v, b.v, a.m) && same(a.slope, b.slope, a.m - 1);
  };
  int kdup[3] = {-1, -1, -1};
  for (int i = 1; i < 3; ++i)
    for (int j = 0; j < i && kdup[i] < 0; ++j)
      if (kdup[j] < 0 && same_table(tab[2 + i], tab[2 + j]) && same_table(tab[5 + i], tab[5 + j])) kdup[i] = j;
  // The properties are a function of (T, rho) alone: a particle with the same T and rho as
  // the one before it, bit for bit, gets that particle's values copied (the cold bulk of a
  // body, untouched by the heat yet, is one run of them), which are the values it would
  // compute (the segment guesses change only how fast a segment is found, never which).
  // Four particles at a time (a lane each: mixture_rules on vectors), four of a run copied.
  auto range = [&](std::int64_t lo, std::int64_t hi) __attribute__((always_inline)) {
    int seg[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};  // the last particle's segments: the guesses
    std::int64_t last = -2;                    // the last particle this thread computed
    auto copy = [&](std::int64_t p) __attribute__((always_inline)) {  // particle p-1's values
      if constexpr (Full) xv[p] = xv[p - 1], cp[p] = cp[p - 1];
      hg[p] = hg[p - 1];
      for (int i = 0; i < 3; ++i) kp[p * 3 + i] = kp[p * 3 - 3 + i];
    };
    auto one = [&](std::int64_t p) __attribute__((always_inline)) {
      const double Tp = T[p];
      if (last == p - 1 && same_bits(Tp, T[p - 1]) && same_bits(rho[p], rho[p - 1])) {
        copy(p);
        last = p;
        return;
      }
      last = p;
      if (!shared) {  // every table on its own nodes: each looked up directly
        mixture_one<Full>(p, rho[p], rho_v, rho_c, dv, scale, [&](int i) { return table_at(tab[i], Tp); }, kdup, xv,
                          cp, kp, hg);
        return;
      }
      for (int q = 0; q < ns; ++q) {
        const int i = searched[q];
        if (Tp > tab[i].T[0] && Tp < tab[i].T[tab[i].m - 1]) seg[i] = segment_near(tab[i].T, tab[i].m, Tp, seg[i]);
      }
      mixture_one<Full>(p, rho[p], rho_v, rho_c, dv, scale,
                        [&](int i) { return table_at_segment(tab[i], Tp, seg[rep[i]]); }, kdup, xv, cp, kp, hg);
    };
    auto four = [&](std::int64_t p) __attribute__((always_inline)) {
      const v4d T4 = load4<true>(T + p, 1), r4 = load4<true>(rho + p, 1);
      // each lane's segment of the searched tables (as one() finds them; shared nodes), or
      // of each table read (own nodes: segment(), as table_at); any valid one beyond the nodes
      int ks[9][4];
      if (shared)
        for (int q = 0; q < ns; ++q) {
          const int i = searched[q];
          for (int l = 0; l < 4; ++l) {
            if (T4[l] > tab[i].T[0] && T4[l] < tab[i].T[tab[i].m - 1])
              seg[i] = segment_near(tab[i].T, tab[i].m, T4[l], seg[i]);
            ks[i][l] = seg[i];
          }
        }
      auto P = [&](int i) __attribute__((always_inline)) {
        const Table& t = tab[i];
        if (t.m == 1) return splat(t.v[0]);
        int own[4];
        if (!shared)
          for (int l = 0; l < 4; ++l) own[l] = segment(t.T, t.m, T4[l]);
        return value4(t, T4, nodes4(t, shared ? ks[rep[i]] : own));
      };
      v4d x, c, k0, k1, k2, h;
      mixture_rules<Full>(r4, rho_v, rho_c, dv, scale, P, kdup, x, c, k0, k1, k2, h);
      if constexpr (Full) {
        std::memcpy(xv + p, &x, sizeof x);
        std::memcpy(cp + p, &c, sizeof c);
      }
      std::memcpy(hg + p, &h, sizeof h);
      for (int l = 0; l < 4; ++l) {
        kp[(p + l) * 3] = k0[l];
        kp[(p + l) * 3 + 1] = k1[l];
        kp[(p + l) * 3 + 2] = k2[l];
      }
      last = p + 3;
    };
    std::int64_t p = lo;
    for (; p + 4 <= hi; p += 4) {
      bool run = last == p - 1;
      for (int l = 0; l < 4 && run; ++l) run = same_bits(T[p + l], T[p - 1]) && same_bits(rho[p + l], rho[p - 1]);
      if (run) {
        for (int l = 0; l < 4; ++l) copy(p + l);
        last = p + 3;
        continue;
      }
      four(p);
    }
    for (; p < hi; ++p) one(p);
  };
  if (threaded(n)) {
#pragma omp parallel
    {
      std::int64_t lo, hi;
      thread_range(n, lo, hi);
      range(lo, hi);
    }
  } else {
    range(0, n);
  }
}
}  // namespace

void mixture_properties(std::int64_t n, const double* T, const double* rho, double rho_v, double rho_c,
                        const Table* tables, double* xv, double* cp, double* kp, double* hg) {
  if (xv && cp) mixture_kernel<true>(n, T, rho, rho_v, rho_c, tables, xv, cp, kp, hg);
  else mixture_kernel<false>(n, T, rho, rho_v, rho_c, tables, nullptr, nullptr, kp, hg);
}

void table_values(const double* Tn, const double* v, int m, const double* x, std::int64_t n, double* out) {
  const Table t{Tn, v, m};
  parallel_for(n, [&](std::int64_t i) { out[i] = table_at(t, x[i]); });
}

std::vector<double> table_slopes(const Table& t) {
  std::vector<double> s;
  for (int k = 0; k + 1 < t.m; ++k) s.push_back((t.v[k + 1] - t.v[k]) / (t.T[k + 1] - t.T[k]));
  return s;
}

void table_primitive(const double* Tn, const double* v, const double* cum, int m, const double* x,
                     std::int64_t n, double* out) {
  const Table t{Tn, v, m, cum};
  parallel_for(n, [&](std::int64_t i) { out[i] = primitive_at(t, x[i]); });
}

void advance_reaction(std::int64_t n, const double* chi, const double* T, double dt, double A, double E,
                      double m, double nexp, double T_onset, double R_gas, double* out) {
  parallel_for(n, [&](std::int64_t i) {
    const double Ti = T[i];
    if (!(Ti >= T_onset)) {  // below the onset (most of the body): nothing reacts, chi unchanged
      out[i] = chi[i];
      return;
    }
    const double K = A * std::exp(-E / (R_gas * Ti)) * (nexp != 0.0 ? std::pow(Ti, nexp) : 1.0) * dt;
    const double W = 1.0 - chi[i];
    double Wn;
    if (m == 1.0) {
      Wn = W * std::exp(-K);
    } else if (m == 2.0) {  // the m > 1 formula below, without its powers
      Wn = W / (1.0 + K * W);
    } else if (m == 3.0) {  // (TACOT's order) W^2 and the square root for the powers 2 and 1/2
      const double Wm1 = W * W;
      Wn = std::sqrt(Wm1 / (1.0 + 2.0 * K * Wm1));
    } else if (m > 1.0) {  // W^(1-m) grows without bound as W -> 0: work with W^(m-1)
      const double Wm1 = std::pow(W, m - 1.0);
      Wn = std::pow(Wm1 / (1.0 + (m - 1.0) * K * Wm1), 1.0 / (m - 1.0));
    } else {
      Wn = std::pow(std::max(std::pow(W, 1.0 - m) - (1.0 - m) * K, 0.0), 1.0 / (1.0 - m));
    }
    // clamp(1 - Wn, chi, 1), NaN (a NaN temperature) passed through as numpy.clip does
    const double c = 1.0 - Wn;
    out[i] = c != c ? c : std::min(std::max(c, chi[i]), 1.0);
  });
}

namespace {
template <int DD>
void conductivity_tensor_kernel(std::int64_t n, int d_rt, const double* Rd, const double* kp, double* out) {
  const int d = DD ? DD : d_rt;
  const TensorMap tm(d, Rd);
  parallel_for(n, [&](std::int64_t p) { tm.apply(d, kp + p * 3, out + p * d * d); });
}
}  // namespace

void conductivity_tensor(std::int64_t n, int d, const double* Rd, const double* kp, double* out) {
  if (d == 3) conductivity_tensor_kernel<3>(n, d, Rd, kp, out);
  else conductivity_tensor_kernel<0>(n, d, Rd, kp, out);
}


namespace {
// The piece of a Table's primitive that holds x (segment k from primitive_and_value): the
// interval [a, b] on which  ∫ P  is one quadratic, and its curvature s = P' there (0 beyond the
// end nodes and for a constant, where P is held).
inline void piece(const Table& t, double x, int k, double& a, double& b, double& s) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  if (t.m == 1) {
    a = -inf, b = inf, s = 0.0;
  } else if (!(x > t.T[0])) {
    a = -inf, b = t.T[0], s = 0.0;
  } else if (x >= t.T[t.m - 1]) {
    a = t.T[t.m - 1], b = inf, s = 0.0;
  } else {
    a = t.T[k], b = t.T[k + 1], s = slope(t, k);
  }
}

// One table at four x (lanes), the segments searched from the guess k (updated lane after
// lane): primitive_and_value's prim and value, and piece's [a, b] and s, lane by lane the same
// operations on the same values (the lanes' node values gathered in registers).
inline __attribute__((always_inline)) void table4(const Table& t, v4d x, int& k, v4d& prim, v4d& value, v4d& a,
                                                  v4d& b, v4d& s) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  const v4d zero = {0.0, 0.0, 0.0, 0.0};
  if (t.m == 1) {
    prim = t.v[0] * x;
    value = splat(t.v[0]);
    a = splat(-inf), b = splat(inf), s = zero;
    return;
  }
  const double T0 = t.T[0], Tm = t.T[t.m - 1], v0 = t.v[0], vm = t.v[t.m - 1];
  const v4d xc = x < T0 ? splat(T0) : Tm < x ? splat(Tm) : x;  // std::clamp(x, T0, Tm)
  int q[4];
  for (int l = 0; l < 4; ++l) q[l] = k = segment_near(t.T, t.m, xc[l], k);
  const Nodes4 nd = nodes4(t, q);
  const v4d ck = {t.cum[q[0]], t.cum[q[1]], t.cum[q[2]], t.cum[q[3]]};
  const v4d dt = xc - nd.Tk;
  const v4d inside = ck + nd.vk * dt + 0.5 * nd.sk * dt * dt;
  const v4d d0 = x - T0, d1 = x - Tm;
  prim = inside + (zero < d0 ? zero : d0) * v0 + (d1 < 0.0 ? zero : d1) * vm;  // min(d0, 0), max(d1, 0)
  value = value4(t, x, nd);
  const v4l above = x > T0, beyond = x >= Tm;
  a = above ? (beyond ? splat(Tm) : nd.Tk) : splat(-inf);
  b = above ? (beyond ? splat(inf) : nd.Tk1) : splat(T0);
  s = above ? (beyond ? zero : nd.sk) : zero;
}

struct Mixture {  // h and cp of the mixture at one particle (virgin fraction x)
  const Decomposition& m;
  double x, pv_ref, pc_ref;
  int kv = 0, kc = 0;  // the segments of the last evaluation: the guesses of the next (any
                       // guess gives the same segment, a good one saves the search)
  __attribute__((always_inline)) void eval(double T, double& h, double& cp) {
    double pv, cv;
    primitive_and_value(m.cp_v, T, kv, pv, cv);
    const double hv = m.h_ref_v + (pv - pv_ref);
    if (x == 1.0) {
      h = hv;
      cp = cv;
      return;
    }
    double pc, cc;
    primitive_and_value(m.cp_c, T, kc, pc, cc);
    const double hc = m.h_ref_c + (pc - pc_ref);
    h = x * hv + (1.0 - x) * hc;
    cp = x * cv + (1.0 - x) * cc;
  }
  // after eval(T): the interval [a, b] around T on which h is one quadratic, and its dcp/dT
  __attribute__((always_inline)) void quadratic(double T, double& a, double& b, double& s) const {
    piece(m.cp_v, T, kv, a, b, s);
    if (x == 1.0) return;
    double ac, bc, sc;
    piece(m.cp_c, T, kc, ac, bc, sc);
    a = std::max(a, ac), b = std::min(b, bc);
    s = x * s + (1.0 - x) * sc;
  }
};
inline double virgin_fraction(const Decomposition& m, double r) {
  const double dv = m.rho_v - m.rho_c;
  if (r == m.rho_v) return 1.0;
  return dv == 0.0 ? m.rho_v / r : (r - m.rho_c) * (m.rho_v / dv) / r;
}
}  // namespace

MSPH_AVX2_CLONES
int temperature_from_energy(std::int64_t n, const double* E, const double* rho, const std::uint8_t* skip,
                            const Decomposition& dec, double* T, const double* T_start) {
  const double* const Ts = T_start ? T_start : T;  // the start temperatures (read before T[p] is written)
  const double pv_ref = primitive_at(dec.cp_v, dec.T_ref), pc_ref = primitive_at(dec.cp_c, dec.T_ref);
  int worst = 0;
  // most: the most iterations so far; kv, kc: the segments the last particle ended in
  auto solve = [&](std::int64_t p, int& most, int& kv, int& kc) __attribute__((always_inline)) {
    Mixture mix{dec, virgin_fraction(dec, rho[p]), pv_ref, pc_ref, kv, kc};
    const double e = E[p] / rho[p];
    double t = Ts[p], lo = 0.0, hi = std::numeric_limits<double>::infinity();
    int it = 0;
    for (; it < 100; ++it) {
      double h, cp;
      mix.eval(t, h, cp);
      const double r = h - e;
      if (r == 0.0) break;
      if (r > 0.0) hi = std::min(hi, t);
      else lo = std::max(lo, t);
      // h is one quadratic on [a, b] (cp piecewise linear): h(t + d) = h + cp d + s d^2 / 2.
      // Its root nearest t, d = -2 r / (cp + sqrt(cp^2 - 2 s r)) (no cancellation), is the
      // answer if it lies in [a, b]: the Newton iterations would converge to it (to round-off).
      double a, b, s;
      mix.quadratic(t, a, b, s);
      const double disc = cp * cp - 2.0 * s * r;
      if (cp > 0.0 && disc >= 0.0) {
        const double tq = t - 2.0 * r / (cp + std::sqrt(disc));
        if (tq >= a && tq <= b && tq >= lo && tq <= hi && tq > 0.0) {
          t = tq;
          break;
        }
      }
      double tn = t - r / cp;
      if (!(cp > 0.0) || !(tn >= lo && tn <= hi) || !(tn > 0.0))  // outside the bracket: bisect
        tn = std::isfinite(hi) ? 0.5 * (lo + hi) : 2.0 * std::max(t, 1.0);
      const bool done = std::abs(tn - t) <= 1e-13 * std::abs(t);
      t = tn;
      if (done) break;
    }
    if (!std::isfinite(e)) t = e;  // a NaN/inf energy: passed on (the blow-up check sees it)
    if (hi < 1e-3) {  // no temperature > 0 has this energy: the Newton step from near 0 K,
      double h, cp;   // negative, so that the blow-up check names it
      mix.eval(1e-3, h, cp);
      t = 1e-3 - (h - e) / cp;
    }
    T[p] = t;
    most = std::max(most, it + 1);
    kv = mix.kv, kc = mix.kc;
  };
  // solve's first iteration for four particles at once (the usual end of a solve: r = 0 or the
  // quadratic's root accepted) as one vector of four lanes: the same operations on the same
  // values as solve, lane by lane (table4, then the root). end[l] where that iteration ends
  // the solve, with its T in tn[l]; the other lanes are solved by solve itself from their start.
  constexpr double inf = std::numeric_limits<double>::infinity();
  const v4d zero = {0.0, 0.0, 0.0, 0.0}, one = {1.0, 1.0, 1.0, 1.0}, vinf = splat(inf);
  const double dvf = dec.rho_v - dec.rho_c, svf = dvf == 0.0 ? 0.0 : dec.rho_v / dvf;
  auto first4 = [&](const double* Eb, const double* rb, const v4d T4, v4d& tn, v4l& end, int& kv, int& kc)
      __attribute__((always_inline)) {
    const v4d r4 = load4<true>(rb, 1), E4 = load4<true>(Eb, 1);
    // virgin_fraction, Mixture::eval and Mixture::quadratic at T4
    const v4d x = r4 == dec.rho_v ? one : dvf == 0.0 ? dec.rho_v / r4 : (r4 - dec.rho_c) * svf / r4;
    const v4d e = E4 / r4;
    v4d pv, cv, a, b, s, pc = zero, cc = zero, ac = zero, bc = zero, sc = zero;
    table4(dec.cp_v, T4, kv, pv, cv, a, b, s);
    // (x == 1: the virgin tables alone, as Mixture has it; four virgin lanes -- the cool part
    // of a body -- leave the char table out altogether)
    const v4l pure = x == 1.0;
    if (!all_lanes(pure)) table4(dec.cp_c, T4, kc, pc, cc, ac, bc, sc);
    const v4d hv = dec.h_ref_v + (pv - pv_ref), hc = dec.h_ref_c + (pc - pc_ref), y = 1.0 - x;
    const v4d h = pure ? hv : x * hv + y * hc, cp = pure ? cv : x * cv + y * cc;
    a = pure ? a : a < ac ? ac : a;  // std::max(a, ac)
    b = pure ? b : bc < b ? bc : b;  // std::min(b, bc)
    s = pure ? s : x * s + y * sc;
    // solve's first iteration from here: the bracket, and the quadratic's root
    const v4d r = h - e;
    const v4l pos = r > 0.0;
    const v4d lo = pos ? zero : zero < T4 ? T4 : zero, hi = pos ? (T4 < inf ? T4 : vinf) : vinf;
    const v4d disc = cp * cp - 2.0 * s * r;
    const v4d d = disc >= 0.0 ? disc : zero;
    const v4d sq = {std::sqrt(d[0]), std::sqrt(d[1]), std::sqrt(d[2]), std::sqrt(d[3])};
    const v4d tq = T4 - 2.0 * r / (cp + sq);
    const v4l root = (cp > 0.0) & (disc >= 0.0) & (tq >= a) & (tq <= b) & (tq >= lo) & (tq <= hi) & (tq > 0.0);
    // (solve's checks after its loop: a finite energy, and hi >= 1e-3 so no extrapolation)
    end = ((e - e) == 0.0) & ((r == 0.0) | (root & ~(hi < 1e-3)));
    tn = r != 0.0 ? tq : T4;
  };
  // T is a function of (E, rho, the start T) alone: a particle whose three inputs are those of
  // the one before it on this thread, bit for bit, gets its result (the cold bulk of a body,
  // untouched by the heat yet, is one run of them), which is what its own solve would give.
  struct Memo {
    double E, rho, T0, T;
    bool ok = false;
    int kv = 0, kc = 0;  // (the segment guesses, carried from particle to particle)
  };
  auto visit = [&](std::int64_t p, int& most, Memo& m) __attribute__((always_inline)) {
    if (skip && skip[p]) return;
    const double Ep = E[p], rp = rho[p], T0 = Ts[p];
    if (m.ok && same_bits(Ep, m.E) && same_bits(rp, m.rho) && same_bits(T0, m.T0)) {
      T[p] = m.T;  // (its iterations are counted in most already)
      return;
    }
    solve(p, most, m.kv, m.kc);
    m.E = Ep, m.rho = rp, m.T0 = T0, m.T = T[p], m.ok = true;
  };
  // particles lo .. hi-1, four at a time where none is skipped: all four the memo's (a run of
  // equal inputs), or first4, its answers stored at once and the lanes it did not finish solved
  // later (a few in a thousand: the groups' loop stays short and straight, and one group's
  // divisions and square root overlap the next's; each solve reads only its own particle's
  // inputs and start, still in place); the rest one by one
  auto range = [&](std::int64_t lo, std::int64_t hi, int& most) __attribute__((always_inline)) {
    Memo m;
    std::int64_t later[64];
    int nl = 0;
    auto solve_later = [&] __attribute__((always_inline)) {
      for (int q = 0; q < nl; ++q) solve(later[q], most, m.kv, m.kc);
      nl = 0;
    };
    std::int64_t p = lo;
    for (; p + 4 <= hi; p += 4) {
      if (skip && (skip[p] | skip[p + 1] | skip[p + 2] | skip[p + 3])) {
        for (int l = 0; l < 4; ++l) visit(p + l, most, m);
        continue;
      }
      bool run = m.ok;
      for (int l = 0; l < 4 && run; ++l)
        run = same_bits(E[p + l], m.E) && same_bits(rho[p + l], m.rho) && same_bits(Ts[p + l], m.T0);
      if (run) {
        for (int l = 0; l < 4; ++l) T[p + l] = m.T;
        continue;
      }
      const v4d T4 = load4<true>(Ts + p, 1);
      v4d tn;
      v4l end;
      first4(E + p, rho + p, T4, tn, end, m.kv, m.kc);
      const v4d out = end ? tn : T4;  // (a lane left for later keeps its start)
      std::memcpy(T + p, &out, sizeof out);
      most = std::max(most, 1);
      if (!(end[0] & end[1] & end[2] & end[3])) [[unlikely]] {
        for (int l = 0; l < 4; ++l)
          if (!end[l]) later[nl++] = p + l;
        if (nl > 60) solve_later();
        m.ok = false;  // (lane 3's answer may not be known yet)
        continue;
      }
      m.E = E[p + 3], m.rho = rho[p + 3], m.T0 = T4[3], m.T = tn[3], m.ok = true;
    }
    solve_later();
    for (; p < hi; ++p) visit(p, most, m);
  };
  if (threaded(n)) {
#pragma omp parallel reduction(max : worst)
    {
      std::int64_t lo, hi;
      thread_range(n, lo, hi);
      range(lo, hi, worst);
    }
  } else {
    range(0, n, worst);
  }
  return worst;
}

void energy_density(std::int64_t n, const double* T, const double* rho, const Decomposition& dec, double* E) {
  const double pv_ref = primitive_at(dec.cp_v, dec.T_ref), pc_ref = primitive_at(dec.cp_c, dec.T_ref);
  parallel_for(n, [&](std::int64_t p) {
    Mixture mix{dec, virgin_fraction(dec, rho[p]), pv_ref, pc_ref};
    double h, cp;
    mix.eval(T[p], h, cp);
    E[p] = rho[p] * h;
  });
}

void gas_flux(std::int64_t m, const std::int64_t* o, const std::uint8_t* last, const double* rho_dot,
              const double* V, const double* A, const double* hg, bool central, double* Qg, double* mdot,
              double* out) {
  // whole columns on each thread: its share of the entries, both ends moved on to a column's
  // front (the entry after a back end), each column walked from the back as on one thread
  parallel_region(threaded(m), [=] {
    std::int64_t lo, hi;
    thread_range(m, lo, hi);
    auto front_from = [=](std::int64_t k) {  // the first column front at or after k (or m)
      while (k > 0 && k < m && !last[k - 1]) ++k;
      return k;
    };
    lo = front_from(lo), hi = front_from(hi);
    std::int64_t col = 0;  // the columns before hi
    for (std::int64_t k = 0; k < hi; ++k) col += last[k];
    double F = 0.0;  // through the face below the current particle
    for (std::int64_t k = hi - 1; k >= lo; --k) {
      const std::int64_t p = o[k];
      if (last[k]) {  // the back end of a new column (walking from the back)
        F = 0.0;
        --col;
      }
      const bool front = k == 0 || last[k - 1];
      // the enthalpy the gas carries through the face below p and the one above it
      const double h_below = last[k] ? 0.0 : central ? 0.5 * (hg[p] + hg[o[k + 1]]) : hg[o[k + 1]];
      const double h_above = front || !central ? hg[p] : 0.5 * (hg[o[k - 1]] + hg[p]);
      const double below = F * h_below;
      F -= rho_dot[p] * V[p];
      Qg[p] = below - F * h_above;
      mdot[p] = F / A[p];
      if (front) out[col] = F * h_above;
    }
  });
}

void beer_lambert(std::int64_t m, const std::int64_t* o, const std::uint8_t* last, const double* mu,
                  const double* V, const double* A, const double* I_front, double* q, double* passed) {
  std::int64_t col = 0;
  double I = m ? I_front[0] : 0.0;
  for (std::int64_t k = 0; k < m; ++k) {
    const std::int64_t p = o[k];
    const double tr = std::exp(-mu[p] * V[p] / A[p]);
    const double P = A[p] * I * (1.0 - tr);
    q[p] = P / V[p];
    I *= tr;
    if (last[k]) {
      passed[col] = I;
      ++col;
      if (k + 1 < m) I = I_front[col];
    }
  }
}

}  // namespace msph
