// Bitwise comparison of doubles, for the loops that skip work whose inputs did not change;
// four doubles as one vector, for the loops that do four rows or particles at once.
#pragma once

#include <bit>
#include <cstdint>
#include <cstring>

namespace msph {

// Whether a and b are the same double bit for bit (unlike ==: -0.0 differs from 0.0, and a
// NaN is the same as itself), so that a function of them gives the same result for both.
inline bool same_bits(double a, double b) { return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b); }

// A function compiled twice, for AVX2 and for the baseline, the first where the CPU has it
// (chosen at load time). x86-64 ELF targets only: elsewhere (aarch64, macOS) one build, whose
// vectors are the target's own (NEON: two halves); the same results either way.
#if defined(__x86_64__) && defined(__ELF__) && defined(__has_attribute)
#if __has_attribute(target_clones)
#define MSPH_AVX2_CLONES __attribute__((target_clones("avx2", "default")))
#endif
#endif
#ifndef MSPH_AVX2_CLONES
#define MSPH_AVX2_CLONES
#endif

// four values as one vector (GCC vector extensions: element-wise IEEE operations, AVX2 or two
// SSE2 halves; the same results as four scalar operations), and the lanes' masks of a
// comparison (-1 true, 0 false; m ? a : b selects lane by lane)
typedef double v4d __attribute__((vector_size(32)));
typedef std::int64_t v4l __attribute__((vector_size(32)));
// whether every lane of a mask is true (a scalar condition: itself), so that the work of the
// lanes it leaves out can be skipped when none is left
inline bool all_lanes(bool m) { return m; }
inline bool all_lanes(v4l m) { return m[0] && m[1] && m[2] && m[3]; }
// v in every lane (not 0 + v, which turns -0 into +0)
inline v4d splat(double v) { return v4d{v, v, v, v}; }
// the values of four rows s apart (s = 1: consecutive, one load)
template <bool Unit>
inline v4d load4(const double* p, std::int64_t s) {
  if constexpr (Unit) {
    v4d v;
    std::memcpy(&v, p, sizeof v);
    return v;
  } else {
    return v4d{p[0], p[s], p[2 * s], p[3 * s]};
  }
}

// Branch-free passes over doubles in vectors of two (the baseline x86-64's own width, which
// GCC lowers cleanly there; its loops over scalars compare in vectors but then sum one by one):
// whether a[e] == b[e] for every e < m (a NaN equal to nothing), and how many a[e] == v.
typedef double v2d __attribute__((vector_size(16)));
typedef std::int64_t v2l __attribute__((vector_size(16)));
inline bool all_equal(const double* a, const double* b, std::int64_t m) {
  v2l differ = {0, 0};
  std::int64_t e = 0;
  for (; e + 2 <= m; e += 2) {
    v2d x, y;
    std::memcpy(&x, a + e, sizeof x);
    std::memcpy(&y, b + e, sizeof y);
    differ |= x != y;
  }
  bool same = !(differ[0] | differ[1]);
  for (; e < m; ++e) same = same && a[e] == b[e];
  return same;
}
inline std::int64_t count_equal(const double* a, double v, std::int64_t m) {
  v2l count = {0, 0};
  const v2d vv = {v, v};
  std::int64_t e = 0;
  for (; e + 2 <= m; e += 2) {
    v2d x;
    std::memcpy(&x, a + e, sizeof x);
    count -= x == vv;  // (a true lane is -1)
  }
  std::int64_t c = count[0] + count[1];
  for (; e < m; ++e) c += a[e] == v;
  return c;
}

}  // namespace msph
