// The reference kernel of `msph bench paper` (issue 15): one plain scalar pass of a shared
// lattice stencil, the unit in which a step's cost is stated ("a step costs N reference
// passes"), measured on the same machine in the same run, so the ratio does not depend on how
// fast or how busy the machine is.
//
// For every row i of an n0 x n1 x n2 lattice (all n0 n1 n2 rows; the field is stored with a
// border of `pad` nodes so that no row needs a branch), six weighted sums over the stencil's
// m off-centre points o:
//     out[i][c] = sum_o w[o][c] (T[i + o] - T[i]),   c = 0..5
// (the six independent components of a second-derivative weight tensor, as MSPH's Hessian
// rows have). One thread, compiled with the core's flags (-O3, no -ffast-math, no FMA
// contraction), no SIMD intrinsics: what a straightforward C implementation of the paper's
// per-particle loop would do with a stencil shared by every row.
#include "reference_kernel.hpp"

namespace msph {

void reference_pass(const double* Tpad, const std::int64_t* shape, int pad, const std::int64_t* offsets,
                    const double* w, int m, double* out) {
  const std::int64_t n0 = shape[0], n1 = shape[1], n2 = shape[2];
  const std::int64_t s1 = n2 + 2 * pad, s0 = (n1 + 2 * pad) * s1;
  std::int64_t row = 0;
  for (std::int64_t a = 0; a < n0; ++a)
    for (std::int64_t b = 0; b < n1; ++b)
      for (std::int64_t c = 0; c < n2; ++c, ++row) {
        const std::int64_t centre = (a + pad) * s0 + (b + pad) * s1 + (c + pad);
        const double Ti = Tpad[centre];
        double acc[6] = {0, 0, 0, 0, 0, 0};
        for (int o = 0; o < m; ++o) {
          const double d = Tpad[centre + offsets[o]] - Ti;
          for (int k = 0; k < 6; ++k) acc[k] += w[6 * o + k] * d;
        }
        for (int k = 0; k < 6; ++k) out[6 * row + k] = acc[k];
      }
}

}  // namespace msph
