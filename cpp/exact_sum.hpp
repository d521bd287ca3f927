// Exactly rounded sums, independent of the order and the grouping of the terms: the
// reductions of a run (energy ledger, mass loss, boundary powers) give the same bits on
// 1 or N MPI ranks and 1 or N threads.
//
// exact_partials() returns a few doubles whose exact sum is the exact sum of the input. A
// rank sends its partials; math.fsum over everybody's partials then rounds the exact total
// once (fsum is exact for any list of finite doubles), so the result does not depend on how
// the partials represent the sum.
//
// The accumulation is a fixed-point superaccumulator: every finite double is an integer
// mantissa M < 2^53 times 2^(s - 1074) with 0 <= s <= 2045, so it is added exactly as the
// integer M * 2^s into 32-bit digits held in int64 limbs (three limbs per term, no rounding
// anywhere). The limbs are normalised to balanced digits in [-2^31, 2^31) before they could
// overflow (every 2^30 terms) and at the end; each nonzero digit d_q, times 2^(32 q - 1074),
// is then an exact double (|d_q| <= 2^31 and the scale is a power of two inside the range
// whenever the total is), one partial. About 2 ns per term, against 10-15 ns for Shewchuk's
// error-free transformations (the algorithm of math.fsum) used before: the same results, bit
// for bit, because both are exact. Requires strict IEEE arithmetic (no -ffast-math).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <utility>
#include <vector>

namespace msph {

namespace exact_sum_detail {

constexpr int kLimbs = 68;  // 32 * 68 = 2176 bits > 2045 + 53 + 31 + carry room

// Balanced digits: each limb in [-2^31, 2^31), the carry moved up (the top limb keeps it).
inline void normalise(std::int64_t* limb) {
  for (int q = 0; q < kLimbs - 1; ++q) {
    const std::int64_t v = limb[q];
    const std::int64_t carry = (v + (std::int64_t{1} << 31)) >> 32;  // floor division
    limb[q] = v - carry * (std::int64_t{1} << 32);
    limb[q + 1] += carry;
  }
}

}  // namespace exact_sum_detail

// Shewchuk's error-free accumulation (non-overlapping partials): the fallback for totals
// within a digit of the overflow threshold, where a digit times its scale would not be finite.
inline std::vector<double> exact_partials_shewchuk(const double* x, std::int64_t n) {
  std::vector<double> p;
  for (std::int64_t k = 0; k < n; ++k) {
    double v = x[k];
    std::size_t m = 0;
    for (double y : p) {
      if (std::fabs(v) < std::fabs(y)) std::swap(v, y);
      const double hi = v + y;
      const double lo = y - (hi - v);  // two-sum: hi + lo == v + y exactly
      if (lo != 0.0) p[m++] = lo;
      v = hi;
    }
    p.resize(m);
    p.push_back(v);
  }
  return p;
}

inline std::vector<double> exact_partials(const double* x, std::int64_t n) {
  using namespace exact_sum_detail;
  std::int64_t limb[kLimbs] = {};
  std::int64_t since = 0;
  for (std::int64_t k = 0; k < n; ++k) {
    std::uint64_t u;
    std::memcpy(&u, &x[k], sizeof u);
    const int e = static_cast<int>((u >> 52) & 0x7FF);
    std::uint64_t m = u & ((std::uint64_t{1} << 52) - 1);
    if (e == 0x7FF) {  // NaN or Inf: nothing exact to keep, the plain sum says which
      double naive = 0.0;
      for (std::int64_t j = 0; j < n; ++j) naive += x[j];
      return {naive};
    }
    if (e == 0 && m == 0) continue;  // +-0
    int s = 0;  // x = +-m * 2^(s - 1074)
    if (e != 0) {
      m |= std::uint64_t{1} << 52;
      s = e - 1;
    }
    const int q = s >> 5, r = s & 31;
    const unsigned __int128 v = static_cast<unsigned __int128>(m) << r;  // < 2^84: three digits
    const std::int64_t d0 = static_cast<std::int64_t>(static_cast<std::uint64_t>(v) & 0xFFFFFFFFu);
    const std::int64_t d1 = static_cast<std::int64_t>(static_cast<std::uint64_t>(v >> 32) & 0xFFFFFFFFu);
    const std::int64_t d2 = static_cast<std::int64_t>(static_cast<std::uint64_t>(v >> 64));
    if (u >> 63) {
      limb[q] -= d0;
      limb[q + 1] -= d1;
      limb[q + 2] -= d2;
    } else {
      limb[q] += d0;
      limb[q + 1] += d1;
      limb[q + 2] += d2;
    }
    if (++since == (std::int64_t{1} << 30)) {  // |limb| < 2^62 + 2^31: no overflow yet
      normalise(limb);
      since = 0;
    }
  }
  normalise(limb);
  std::vector<double> p;
  for (int q = kLimbs - 1; q >= 0; --q) {
    if (limb[q] == 0) continue;
    const double d = std::ldexp(static_cast<double>(limb[q]), 32 * q - 1074);
    if (!std::isfinite(d)) {  // within a digit of overflow, or beyond it
      double naive = 0.0;
      for (std::int64_t j = 0; j < n; ++j) naive += x[j];
      if (!std::isfinite(naive)) return {naive};
      return exact_partials_shewchuk(x, n);
    }
    p.push_back(d);
  }
  return p;
}

// The exactly rounded sum of x (round-half-even of the exact sum): its partials summed by the
// final loop of CPython's math.fsum (Shewchuk's msum over the few partials, then from the top
// with the half-even correction), so the result is bitwise math.fsum(exact_partials(x)). A NaN
// or Inf among the terms, or an overflowing total: the plain sum (as Comm.sum does).
inline double exact_sum(const double* x, std::int64_t n) {
  const std::vector<double> digits = exact_partials(x, n);
  if (digits.size() == 1 && !std::isfinite(digits[0])) return digits[0];
  // increasing magnitude (exact_partials lists them from the top)
  std::vector<double> in(digits.rbegin(), digits.rend());
  const std::vector<double> p0 = exact_partials_shewchuk(in.data(), static_cast<std::int64_t>(in.size()));
  std::vector<double> p;
  for (double v : p0)
    if (v != 0.0) p.push_back(v);
  std::size_t n_p = p.size();
  double hi = 0.0, lo = 0.0;
  if (n_p > 0) {
    hi = p[--n_p];
    while (n_p > 0) {
      const double xx = hi;
      const double y = p[--n_p];
      hi = xx + y;
      const double yr = hi - xx;
      lo = y - yr;
      if (lo != 0.0) break;
    }
    if (n_p > 0 && ((lo < 0.0 && p[n_p - 1] < 0.0) || (lo > 0.0 && p[n_p - 1] > 0.0))) {
      const double y = lo * 2.0;
      const double xx = hi + y;
      const double yr = xx - hi;
      if (y == yr) hi = xx;
    }
  }
  return hi;
}

}  // namespace msph
