// The core module: thin nanobind wrappers (shape checks here, meaning in the Python layer),
// one file per area: bindings_operators.cpp (kernels, neighbours, MSPH operators),
// bindings_conduction.cpp (the conduction operator), bindings_physics.cpp (the per-particle
// and per-column physics loops), bindings_stage.cpp (the whole step in one call); here threads, exact sums, the reference kernel, build info.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>
#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "exact_sum.hpp"
#include "bindings_util.hpp"
#include "reference_kernel.hpp"

namespace nb = nanobind;
using namespace msph;

using namespace msph_bind;

void bind_conduction(nb::module_& m);  // bindings_conduction.cpp
void bind_operators(nb::module_& m);   // bindings_operators.cpp
void bind_physics(nb::module_& m);     // bindings_physics.cpp
void bind_stage(nb::module_& m);       // bindings_stage.cpp

NB_MODULE(_core, m) {
  m.doc() = "msph C++ compute core (kernels, neighbour search, MSPH operators, conduction)";
  bind_operators(m);
  bind_conduction(m);
  bind_physics(m);
  bind_stage(m);

  m.def("set_num_threads", [](int n) { omp_set_num_threads(n); });
  m.def("get_max_threads", []() { return omp_get_max_threads(); });
  m.def(
      "exact_partials",
      [](In1<double> x) {
        std::vector<double> p;
        {
          nb::gil_scoped_release release;
          p = exact_partials(x.data(), static_cast<std::int64_t>(x.shape(0)));
        }
        return to_numpy(p);
      },
      "A few partial sums whose exact sum is that of x (a fixed-point superaccumulator; math.fsum of them "
      "rounds the exact sum once).");
  m.def(
      "exact_sums",
      [](std::vector<In1<double>> xs) {
        std::vector<double> out(xs.size());
        {
          nb::gil_scoped_release release;
          for (std::size_t q = 0; q < xs.size(); ++q)
            out[q] = exact_sum(xs[q].data(), static_cast<std::int64_t>(xs[q].shape(0)));
        }
        return out;
      },
      "The exactly rounded sum of each array (bitwise math.fsum of its terms; the plain sum if "
      "one is NaN or Inf or the total overflows).");
  m.def(
      "reference_pass",
      [](In1<double> Tpad, std::int64_t n0, std::int64_t n1, std::int64_t n2, int pad, In1<std::int64_t> offsets,
         In2<double> w) {
        const std::size_t m = offsets.shape(0);
        if (n0 < 1 || n1 < 1 || n2 < 1 || pad < 0 || w.shape(0) != m || w.shape(1) != 6 ||
            Tpad.shape(0) != static_cast<std::size_t>((n0 + 2 * pad) * (n1 + 2 * pad) * (n2 + 2 * pad)))
          throw std::invalid_argument("reference_pass: Tpad ((n0+2p)(n1+2p)(n2+2p)), offsets (m), w (m, 6)");
        const std::int64_t shape[3] = {n0, n1, n2};
        double* out;
        auto res = empty<double>(static_cast<std::size_t>(n0 * n1 * n2), 6, &out);
        {
          nb::gil_scoped_release release;
          reference_pass(Tpad.data(), shape, pad, offsets.data(), w.data(), static_cast<int>(m), out);
        }
        return res;
      },
      "The reference kernel of msph bench paper (benchmarks/reference_kernel.cpp): six weighted "
      "sums of a shared stencil over every row, one plain scalar pass.");
  m.def("build_info", []() {
    nb::dict d;
    d["compiler"] = __VERSION__;
    d["cxx_standard"] = static_cast<long>(__cplusplus);
    d["openmp"] = static_cast<long>(_OPENMP);
    d["build_type"] = MSPH_BUILD_TYPE;
    d["flags"] = "-O3 -ffp-contract=off, no -ffast-math";
    return d;
  }, "Compiler, C++ standard, OpenMP version (yyyymm), build type and optimisation flags of the core.");

}
