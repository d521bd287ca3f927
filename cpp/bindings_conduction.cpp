// Bindings of the conduction operator (conduction.hpp); shape checks here, meaning in
// msph.numerics.conduction.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cstdint>
#include <stdexcept>
#include <vector>

#include "bindings_util.hpp"
#include "conduction.hpp"

namespace nb = nanobind;
using namespace msph;
using namespace msph_bind;

namespace {
void need(bool ok, const char* what) {
  if (!ok) throw std::invalid_argument(what);
}
}  // namespace

void bind_conduction(nb::module_& m) {
  nb::class_<LatticeConduction>(m, "LatticeConduction")
      .def(
          "__init__",
          [](LatticeConduction* self, In1<std::int64_t> gshape, In1<std::int64_t> wlo, In1<std::int64_t> wshape,
             In1<double> spacing, In2<std::int32_t> offsets, In2<double> weights, In1<std::int8_t> face_odd,
             double cap) {
            const std::size_t d = gshape.shape(0);
            need(d >= 1 && d <= 3 && wlo.shape(0) == d && wshape.shape(0) == d && spacing.shape(0) == d,
                 "LatticeConduction: gshape, wlo, wshape, spacing: one value per axis");
            need(offsets.shape(1) == d && weights.shape(0) == offsets.shape(0) && weights.shape(1) == 3,
                 "LatticeConduction: offsets (n, d), weights (n, 3)");
            need(face_odd.shape(0) == 2 * d, "LatticeConduction: face_odd: 2 d values");
            need(cap >= 0.0, "LatticeConduction: cap >= 0");
            new (self) LatticeConduction(static_cast<int>(d), gshape.data(), wlo.data(), wshape.data(), spacing.data(),
                                         offsets.data(), weights.data(), static_cast<int>(offsets.shape(0)),
                                         face_odd.data(), cap);
          },
          nb::arg("gshape"), nb::arg("wlo"), nb::arg("wshape"), nb::arg("spacing"), nb::arg("offsets"),
          nb::arg("weights"), nb::arg("face_odd"), nb::arg("cap"))
      .def_prop_ro("dim", &LatticeConduction::dim)
      .def_prop_ro("size", &LatticeConduction::size)
      .def("set_fronts",
           [](LatticeConduction& c, In1<std::int32_t> fronts) { c.set_fronts(fronts.data()); })
      .def("set_dirichlet",
           [](LatticeConduction& c, In1<std::uint8_t> mask) {
             need(mask.shape(0) == static_cast<std::size_t>(c.size()), "set_dirichlet: one flag per particle");
             c.set_dirichlet(mask.data());
           })
      .def("set_volumes",
           [](LatticeConduction& c, In1<double> v) {
             need(v.shape(0) == static_cast<std::size_t>(c.size()), "set_volumes: one volume per particle");
             c.set_volumes(v.data());
           })
      .def("set_active",
           [](LatticeConduction& c, In1<std::uint8_t> mask) {
             need(mask.shape(0) == static_cast<std::size_t>(c.size()), "set_active: one flag per particle");
             c.set_active(mask.data());
           })
      .def("use_halves", [](LatticeConduction& c) { c.use_halves(); },
           "Layered bodies: path means by half cells along z (call before build).")
      .def("set_halves",
           [](LatticeConduction& c, In2<double> k_lo, In1<std::uint8_t> split, In1<double> rc) {
             const auto n = static_cast<std::size_t>(c.size());
             need(k_lo.shape(0) == n && k_lo.shape(1) == 3 && split.shape(0) == n && rc.shape(0) == n,
                  "set_halves: k_lo (N, 3), split (N,), Rc (N,)");
             c.set_halves(k_lo.data(), split.data(), rc.data());
           },
           "Per stage: the front halves' conductivities, the split cells, the contact resistances.")
      .def("set_stretch",
           [](LatticeConduction& c, In2<double> f_lo, In2<double> f_hi) {
             const auto n = static_cast<std::size_t>(c.size());
             need(f_lo.shape(0) == n && f_lo.shape(1) == 3 && f_hi.shape(0) == n && f_hi.shape(1) == 3,
                  "set_stretch: f_lo, f_hi (N, 3)");
             c.set_stretch(f_lo.data(), f_hi.data());
           },
           "Graded layers: the static factors of each half cell's conductivities (the cap acts on k / f).")
      .def("use_mixed",
           [](LatticeConduction& c, In1<double> w12) {
             need(w12.shape(0) == static_cast<std::size_t>(c.offset_count()), "use_mixed: w12: one weight per offset");
             c.use_mixed(w12.data());
           },
           "Plies at angles other than quarter turns: the offsets' K_12 weights 2 W'_12 (before build).")
      .def("set_mixed",
           [](LatticeConduction& c, In1<double> k12, In1<double> k12_lo) {
             const auto n = static_cast<std::size_t>(c.size());
             need(k12.shape(0) == n && k12_lo.shape(0) == n, "set_mixed: k12, k12_lo (N,)");
             c.set_mixed(k12.data(), k12_lo.data());
           },
           "Per stage: K_12 of every cell (back half) and of the front halves.")
      .def_prop_ro("mixed", &LatticeConduction::mixed)
      .def("build", [](LatticeConduction& c) {
        nb::gil_scoped_release release;
        c.build();
      })
      .def("update",
           [](LatticeConduction& c, In1<std::int32_t> columns) {
             std::vector<std::int32_t> rows;
             {
               nb::gil_scoped_release release;
               rows = c.update(columns.data(), static_cast<std::int64_t>(columns.shape(0)));
             }
             return to_numpy(rows);
           })
      .def("read_axes",
           [](const LatticeConduction& c) { return nb::make_tuple(c.read_axis(0), c.read_axis(1), c.read_axis(2)); })
      .def("row_minima",
           [](const LatticeConduction& c, In2<double> k) {
             need(k.shape(0) == static_cast<std::size_t>(c.size()) && k.shape(1) == 3, "row_minima: k (n, 3)");
             double* out;
             std::uint8_t* uni;
             auto res = empty<double>(c.size(), 3, &out);
             auto ru = empty<std::uint8_t>(c.size(), 0, &uni);
             {
               nb::gil_scoped_release release;
               c.row_minima(k.data(), out, uni);
             }
             return nb::make_tuple(res, ru);
           })
      .def("apply",
           [](const LatticeConduction& c, In1<double> T, In2<double> k, In2<double> kmin, In1<std::uint8_t> uniform,
              In1<double> Tface) {
             const std::size_t n = c.size();
             need(T.shape(0) == n && k.shape(0) == n && k.shape(1) == 3 && kmin.shape(0) == n && kmin.shape(1) == 3 &&
                      uniform.shape(0) == n,
                  "apply: T, uniform (n), k and kmin (n, 3)");
             need(Tface.shape(0) == static_cast<std::size_t>(2 * c.dim()), "apply: Tface: one value per face");
             double *Q, *QD;
             auto rq = empty<double>(n, 0, &Q);
             auto rd = empty<double>(n, 0, &QD);
             {
               nb::gil_scoped_release release;
               c.apply(T.data(), k.data(), kmin.data(), uniform.data(), Tface.data(), Q, QD);
             }
             return nb::make_tuple(rq, rd);
           })
      .def("positive_rate",
           [](const LatticeConduction& c, In1<double> kmax) {
             need(kmax.shape(0) == static_cast<std::size_t>(c.mixed() ? 4 : 3),
                  "positive_rate: kmax (3; 4 with mixed plies: a bound on |K_12| last)");
             double* out;
             auto res = empty<double>(c.size(), 0, &out);
             c.positive_rate(kmax.data(), 0, out);
             return res;
           })
      .def("positive_rate_rows",
           [](const LatticeConduction& c, In2<double> kmax) {
             const std::size_t nc = c.mixed() ? 4 : 3;
             need(kmax.shape(0) == c.size() && kmax.shape(1) == nc,
                  "positive_rate_rows: kmax (n, 3; 4 with mixed plies)");
             double* out;
             auto res = empty<double>(c.size(), 0, &out);
             c.positive_rate(kmax.data(), static_cast<std::int64_t>(nc), out);
             return res;
           })
      .def("matrix",
           [](const LatticeConduction& c, In2<double> k, In2<double> kmin) {
             const std::size_t n = c.size();
             need(k.shape(0) == n && k.shape(1) == 3 && kmin.shape(0) == n && kmin.shape(1) == 3,
                  "matrix: k and kmin (n, 3)");
             std::vector<std::int64_t> r, col;
             std::vector<double> v;
             c.matrix(k.data(), kmin.data(), r, col, v);
             return nb::make_tuple(to_numpy(r), to_numpy(col), to_numpy(v));
           })
      .def("assembled", [](const LatticeConduction& c) { return to_numpy(c.assembled()); })
      .def("averaged", [](const LatticeConduction& c) { return to_numpy(c.averaged()); })
      .def("row_class", [](const LatticeConduction& c) { return to_numpy(c.row_class()); })
      .def_prop_ro("class_count", &LatticeConduction::class_count)
      .def_prop_ro("term_count", &LatticeConduction::term_count)
      .def("storage_bytes", &LatticeConduction::storage_bytes)
      .def("general_blocks", &LatticeConduction::general_blocks)
      .def("debug_terms", &LatticeConduction::debug_terms);
}
