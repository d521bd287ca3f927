// Bindings of the kernels (kernels.hpp), the neighbour search (neighbours.hpp) and the MSPH
// operators of a particle cloud (msph_operator.hpp). Shape checks here, meaning in
// msph.numerics.kernels, msph.numerics.neighbours and msph.numerics.operators.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "bindings_util.hpp"
#include "kernels.hpp"
#include "msph_operator.hpp"
#include "neighbours.hpp"

namespace nb = nanobind;
using namespace msph;
using namespace msph_bind;

void bind_operators(nb::module_& m) {
  nb::enum_<Kernel>(m, "Kernel")
      .value("cubic_spline", Kernel::CubicSpline)
      .value("wendland_c2", Kernel::WendlandC2)
      .value("quintic_spline", Kernel::QuinticSpline);

  m.def("kernel_support", &support);
  m.def(
      "kernel_eval",
      [](Kernel k, int dim, In1<double> r, double h) {
        const std::size_t n = r.shape(0);
        double *w, *dw, *d2;
        auto W = empty<double>(n, 0, &w), DW = empty<double>(n, 0, &dw), D2 = empty<double>(n, 0, &d2);
        for (std::size_t i = 0; i < n; ++i) {
          const KernelValue v = evaluate(k, dim, r(i), h);
          w[i] = v.w;
          dw[i] = v.dw_r;
          d2[i] = v.d2w;
        }
        return nb::make_tuple(W, DW, D2);
      },
      "Kernel values W, W'/r and W'' at distances r.");

  m.def(
      "neighbours",
      [](In2<double> x, double radius) {
        NeighbourLists nl;
        {
          nb::gil_scoped_release release;
          nl = cell_list_neighbours(x.data(), x.shape(0), static_cast<int>(x.shape(1)), radius);
        }
        return nb::make_tuple(to_numpy(nl.offsets), to_numpy(nl.indices));
      },
      "Cell-linked-list neighbours (CSR offsets, indices sorted by id; self included).");

  nb::class_<MsphOperator>(m, "MsphOperator")
      .def(
          "__init__",
          [](MsphOperator* self, In2<double> x, In1<double> vol, double h, Kernel k, bool gradient_only) {
            new (self) MsphOperator(x.data(), vol.data(), x.shape(0), static_cast<int>(x.shape(1)), h, k,
                                    gradient_only);
          },
          nb::arg("points"), nb::arg("volumes"), nb::arg("h"), nb::arg("kernel"), nb::arg("gradient_only") = false)
      .def_prop_ro("dim", &MsphOperator::dim)
      .def_prop_ro("ncomp", &MsphOperator::ncomp)
      .def_prop_ro("gradient_only", &MsphOperator::gradient_only)
      .def_prop_ro("size", &MsphOperator::size)
      .def_prop_ro("h", &MsphOperator::h)
      .def_prop_ro("kernel", &MsphOperator::kernel)
      .def("set_constraints",
           [](MsphOperator& op, In1<std::int32_t> ids, In1<std::int8_t> counts, nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu> dirs) {
             for (std::size_t k = 0; k < ids.shape(0); ++k)
               op.set_constraints(ids(k), counts(k), dirs.data() + k * op.dim() * op.dim());
           })
      .def("set_removed", [](MsphOperator& op, In1<std::int32_t> ids) { op.set_removed(ids.data(), ids.shape(0)); })
      .def("set_halo", [](MsphOperator& op, In1<std::int32_t> ids) { op.set_halo(ids.data(), ids.shape(0)); })
      .def("halo", [](const MsphOperator& op) { return to_numpy(op.halo()); })
      .def("build", [](MsphOperator& op) {
        nb::gil_scoped_release release;
        op.build();
      })
      .def("reassemble", [](MsphOperator& op, In1<std::int32_t> ids) {
        nb::gil_scoped_release release;
        op.reassemble(ids.data(), ids.shape(0));
      })
      .def("set_volumes",
           [](MsphOperator& op, In1<std::int32_t> ids, In1<double> vols) {
             if (ids.shape(0) != vols.shape(0)) throw std::invalid_argument("ids and volumes differ in length");
             std::vector<std::int32_t> affected;
             {
               nb::gil_scoped_release release;
               affected = op.set_volumes(ids.data(), vols.data(), ids.shape(0));
             }
             return to_numpy(affected);
           })
      .def("neighbourhood",
           [](const MsphOperator& op, In1<std::int32_t> ids) {
             return to_numpy(op.neighbourhood(ids.data(), ids.shape(0)));
           })
      .def("remove",
           [](MsphOperator& op, In1<std::int32_t> ids) {
             std::vector<std::int32_t> affected;
             {
               nb::gil_scoped_release release;
               affected = op.remove(ids.data(), ids.shape(0));
             }
             return to_numpy(affected);
           })
      .def(
          "apply",
          [](const MsphOperator& op, In1<double> f, std::optional<In2<double>> gamma,
             std::optional<In1<std::uint8_t>> cross) {
            if (cross && cross->shape(0) != static_cast<std::size_t>(op.size()))
              throw std::invalid_argument("apply: cross needs one flag per particle");
            double* out;
            auto res = empty<double>(op.size(), op.ncomp(), &out);
            {
              nb::gil_scoped_release release;
              op.apply(f.data(), gamma ? gamma->data() : nullptr, out, cross ? cross->data() : nullptr);
            }
            return res;
          },
          nb::arg("f"), nb::arg("gamma").none(), nb::arg("cross").none() = nb::none())
      .def("same_rows", &MsphOperator::same_rows, nb::arg("g"))
      .def(
          "apply_fused",
          [](const MsphOperator& op, In1<double> f, const MsphOperator& g, In2<double> F) {
            if (f.shape(0) != static_cast<std::size_t>(op.size()) || F.shape(0) != static_cast<std::size_t>(op.size()))
              throw std::invalid_argument("apply_fused: one value per particle");
            const int m = static_cast<int>(F.shape(1));
            if (m < 1 || m > 8) throw std::invalid_argument("apply_fused: 1 to 8 fields");
            if (g.size() != op.size() || g.dim() != op.dim()) throw std::invalid_argument("apply_fused: operators differ");
            double *D, *G;
            auto resD = empty<double>(op.size(), op.ncomp(), &D);
            auto resG = empty<double>(op.size(), static_cast<std::int64_t>(m) * op.dim(), &G);
            {
              nb::gil_scoped_release release;
              op.apply_fused(f.data(), g, F.data(), m, D, G);
            }
            return nb::make_tuple(resD, resG);
          },
          nb::arg("f"), nb::arg("g"), nb::arg("F"))
      .def(
          "apply_gradients",
          [](const MsphOperator& op, In2<double> F, std::optional<In1<std::int64_t>> rows) {
            if (F.shape(0) != static_cast<std::size_t>(op.size())) throw std::invalid_argument("F: one row per particle");
            const int m = static_cast<int>(F.shape(1));
            const std::int64_t nr = rows ? static_cast<std::int64_t>(rows->shape(0)) : op.size();
            if (rows)
              for (std::int64_t r = 0; r < nr; ++r)
                if ((*rows)(r) < 0 || (*rows)(r) >= op.size()) throw std::invalid_argument("rows: particle ids");
            double* out;
            auto res = empty<double>(nr, static_cast<std::int64_t>(m) * op.dim(), &out);
            {
              nb::gil_scoped_release release;
              op.apply_gradients(F.data(), m, out, rows ? rows->data() : nullptr, nr);
            }
            return res;
          },
          nb::arg("F"), nb::arg("rows").none() = nb::none())
      .def(
          "apply_laplacian",
          [](const MsphOperator& op, In1<double> f, std::optional<In2<double>> gamma) {
            double* out;
            auto res = empty<double>(op.size(), 0, &out);
            {
              nb::gil_scoped_release release;
              op.apply_laplacian(f.data(), gamma ? gamma->data() : nullptr, out);
            }
            return res;
          },
          nb::arg("f"), nb::arg("gamma").none())
      .def("set_lattice", [](MsphOperator& op, In1<double> spacing) {
             if (spacing.shape(0) != static_cast<std::size_t>(op.dim()))
               throw std::invalid_argument("spacing: one value per axis");
             op.set_lattice(spacing.data());
           })
      .def("stencil_count", &MsphOperator::stencil_count)
      .def("stencil_of", [](const MsphOperator& op) { return to_numpy(op.stencil_of()); })
      .def("row_len", [](const MsphOperator& op) { return to_numpy(op.row_len()); })
      .def("status", [](const MsphOperator& op) { return to_numpy(op.status()); })
      .def("condition", [](const MsphOperator& op) { return to_numpy(op.condition()); })
      .def("alive", [](const MsphOperator& op) { return to_numpy(op.alive()); })
      .def("constraint_count", [](const MsphOperator& op) { return to_numpy(op.constraint_count()); })
      .def("constraint_weights",
           [](const MsphOperator& op) {
             const auto& cw = op.constraint_weights();
             return to_numpy(cw.data(), cw.size(),
                             {static_cast<std::size_t>(op.size()), static_cast<std::size_t>(op.dim()),
                              static_cast<std::size_t>(op.ncomp())});
           })
      .def("storage_bytes", &MsphOperator::storage_bytes)
      .def(
          "csr",
          [](const MsphOperator& op) {
            // Compacted CSR of the live rows: indptr (n + 1), indices, weights (nnz x ncomp).
            const auto& len = op.row_len();
            const auto& start = op.row_start();
            const std::size_t n = op.size(), nc = op.ncomp();
            std::vector<std::int64_t> indptr(n + 1, 0);
            for (std::size_t i = 0; i < n; ++i) indptr[i + 1] = indptr[i] + len[i];
            std::vector<std::int32_t> idx(indptr[n]);
            std::vector<double> w(indptr[n] * nc);
            for (std::size_t i = 0; i < n; ++i)
              for (std::int64_t s = 0; s < len[i]; ++s) {
                idx[indptr[i] + s] = op.indices()[start[i] + s];
                for (std::size_t q = 0; q < nc; ++q) w[(indptr[i] + s) * nc + q] = op.weights()[(start[i] + s) * nc + q];
              }
            return nb::make_tuple(to_numpy(indptr), to_numpy(idx),
                                  to_numpy(w.data(), w.size(), {static_cast<std::size_t>(indptr[n]), nc}));
          });
}
