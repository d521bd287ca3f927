// Bitwise comparison of doubles, for the loops that skip work whose inputs did not change.
#pragma once

#include <bit>
#include <cstdint>

namespace msph {

// Whether a and b are the same double bit for bit (unlike ==: -0.0 differs from 0.0, and a
// NaN is the same as itself), so that a function of them gives the same result for both.
inline bool same_bits(double a, double b) { return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b); }

}  // namespace msph
