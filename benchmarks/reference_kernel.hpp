// See reference_kernel.cpp.
#pragma once

#include <cstdint>

namespace msph {

// Tpad: the field on the lattice with `pad` border nodes per side, C order (last axis fastest);
// shape: the unpadded nodes per axis (3); offsets: m flat offsets into Tpad; w: m x 6 weights;
// out: (shape[0] shape[1] shape[2]) x 6.
void reference_pass(const double* Tpad, const std::int64_t* shape, int pad, const std::int64_t* offsets,
                    const double* w, int m, double* out);

}  // namespace msph
