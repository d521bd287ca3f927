// Exactly rounded sums, independent of the order and the grouping of the terms: the
// reductions of a run (energy ledger, mass loss, boundary powers) give the same bits on
// 1 or N MPI ranks and 1 or N threads.
//
// partials() is the error-free accumulation of Shewchuk (1997), the algorithm of Python's
// math.fsum: it returns non-overlapping doubles p_k whose exact sum is the exact sum of the
// input. A rank sends its few partials; math.fsum over everybody's partials then rounds the
// exact total once. Requires strict IEEE arithmetic (no -ffast-math).
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

namespace msph {

inline std::vector<double> exact_partials(const double* x, std::int64_t n) {
  std::vector<double> p;
  double naive = 0.0;
  for (std::int64_t k = 0; k < n; ++k) naive += x[k];
  if (!std::isfinite(naive)) return {naive};  // NaN/Inf (or overflow): nothing exact to keep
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

}  // namespace msph
