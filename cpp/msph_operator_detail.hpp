// Internal to the MSPH operator's files (msph_operator.cpp, msph_lattice.cpp, msph_apply.cpp):
// what the apply kernels read of the shared lattice stencils.
#pragma once

#include <cstdint>

#include "msph_operator.hpp"

namespace msph {

struct MsphOperator::StencilView {
  const std::int32_t* of;  // stencil of each row (-1: own weights), null without stencils
  const double* w;
  const std::int64_t* start;
  const std::int32_t* npairs;
  const std::int64_t* pair_start;
  const std::int32_t* pairs;
  const std::int32_t* centre;
};

}  // namespace msph
