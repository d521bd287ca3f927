// Thin nanobind wrappers: shape checks happen in Python (msph.operators), numerics here.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>
#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "kernels.hpp"
#include "exact_sum.hpp"
#include "msph_operator.hpp"
#include "neighbours.hpp"
#include "physics_terms.hpp"
#include "bindings_util.hpp"
#include "reference_kernel.hpp"

namespace nb = nanobind;
using namespace msph;

using namespace msph_bind;

void bind_conduction(nb::module_& m);  // bindings_conduction.cpp

NB_MODULE(_core, m) {
  m.doc() = "msph C++ compute core (kernels, neighbour search, MSPH operators, conduction)";
  bind_conduction(m);

  nb::enum_<Kernel>(m, "Kernel")
      .value("cubic_spline", Kernel::CubicSpline)
      .value("wendland_c2", Kernel::WendlandC2)
      .value("quintic_spline", Kernel::QuinticSpline);

  m.def("set_num_threads", [](int n) { omp_set_num_threads(n); });
  m.def("get_max_threads", []() { return omp_get_max_threads(); });
  m.def("kernel_support", &support);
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
      "Non-overlapping partial sums whose exact sum is that of x (Shewchuk; math.fsum of them "
      "rounds the exact sum once).");
  m.def(
      "table_values",
      [](In1<double> Tn, In1<double> v, In1<double> x) {
        const int m = static_cast<int>(Tn.shape(0));
        if (m < 2 || v.shape(0) != Tn.shape(0)) throw std::invalid_argument("table: >= 2 nodes, one value each");
        double* out;
        auto res = empty<double>(x.shape(0), 0, &out);
        {
          nb::gil_scoped_release release;
          table_values(Tn.data(), v.data(), m, x.data(), static_cast<std::int64_t>(x.shape(0)), out);
        }
        return res;
      },
      "Piecewise-linear table at x, held at its end values beyond (like numpy.interp).");
  m.def(
      "table_primitive",
      [](In1<double> Tn, In1<double> v, In1<double> cum, In1<double> x) {
        const int m = static_cast<int>(Tn.shape(0));
        if (m < 2 || v.shape(0) != Tn.shape(0) || cum.shape(0) != Tn.shape(0))
          throw std::invalid_argument("table: >= 2 nodes, one value and one cumulative integral each");
        double* out;
        auto res = empty<double>(x.shape(0), 0, &out);
        {
          nb::gil_scoped_release release;
          table_primitive(Tn.data(), v.data(), cum.data(), m, x.data(), static_cast<std::int64_t>(x.shape(0)), out);
        }
        return res;
      },
      "Exact integral from the first node to x of the table (constant beyond its ends).");
  m.def(
      "mixture_properties",
      [](In1<double> T, In1<double> rho, double rho_v, double rho_c, std::vector<In1<double>> nodes,
         std::vector<In1<double>> values) {
        const std::size_t n = T.shape(0);
        if (rho.shape(0) != n || nodes.size() != 9 || values.size() != 9)
          throw std::invalid_argument("mixture_properties: T, rho (n); 9 tables");
        std::vector<Table> tabs(9);
        for (int k = 0; k < 9; ++k) {
          const std::size_t m = values[k].shape(0);
          if (m < 1 || (m > 1 && nodes[k].shape(0) != m)) throw std::invalid_argument("mixture_properties: table sizes");
          tabs[k] = Table{nodes[k].data(), values[k].data(), static_cast<int>(m)};
        }
        double *xv, *cp, *kp, *hg;
        auto rx = empty<double>(n, 0, &xv);
        auto rc = empty<double>(n, 0, &cp);
        auto rk = empty<double>(n, 3, &kp);
        auto rh = empty<double>(n, 0, &hg);
        {
          nb::gil_scoped_release release;
          mixture_properties(static_cast<std::int64_t>(n), T.data(), rho.data(), rho_v, rho_c, tabs.data(), xv,
                             cp, kp, hg);
        }
        return nb::make_tuple(rx, rc, rk, rh);
      },
      "x_v, cp, principal k and h_g of the mixture per particle, one pass.");
  m.def(
      "advance_reaction",
      [](In1<double> chi, In1<double> T, double dt, double A, double E, double m, double nexp, double T_onset,
         double R_gas) {
        const std::size_t n = T.shape(0);
        if (chi.shape(0) != n) throw std::invalid_argument("advance_reaction: chi and T differ in length");
        double* out;
        auto res = empty<double>(n, 0, &out);
        {
          nb::gil_scoped_release release;
          advance_reaction(static_cast<std::int64_t>(n), chi.data(), T.data(), dt, A, E, m, nexp, T_onset, R_gas, out);
        }
        return res;
      },
      "Exact update of one Arrhenius reaction's advancement over dt at constant T.");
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
  m.def(
      "conductivity_tensor",
      [](In2<double> Rd, In2<double> kp) {
        const std::size_t n = kp.shape(0), d = Rd.shape(0);
        if (d < 1 || d > 3 || Rd.shape(1) != 3 || kp.shape(1) != 3)
          throw std::invalid_argument("conductivity_tensor: Rd (d, 3), kp (n, 3)");
        double* out;
        auto res = empty<double>(n, d * d, &out);
        {
          nb::gil_scoped_release release;
          conductivity_tensor(static_cast<std::int64_t>(n), static_cast<int>(d), Rd.data(), kp.data(), out);
        }
        return res;
      },
      "K_ab = sum_i Rd_ai Rd_bi k_i per particle, (n, d*d).");
  // the enthalpy model of a material: 6 arrays (cp_v nodes, values, cum; cp_c likewise) and
  // 5 scalars (h_ref_v, h_ref_c, T_ref, rho_v, rho_c)
  auto enthalpy_model = [](const std::vector<In1<double>>& tables, In1<double> sc) {
    if (tables.size() != 6 || sc.shape(0) != 5) throw std::invalid_argument("enthalpy model: 6 table arrays, 5 scalars");
    auto tab = [&](int k) {
      const int mm = static_cast<int>(tables[k + 1].shape(0));
      if (mm < 1 || (mm > 1 && (tables[k].shape(0) != static_cast<std::size_t>(mm) ||
                                tables[k + 2].shape(0) != static_cast<std::size_t>(mm))))
        throw std::invalid_argument("enthalpy model: table sizes");
      return Table{tables[k].data(), tables[k + 1].data(), mm, tables[k + 2].data()};
    };
    Decomposition dec{};
    dec.cp_v = tab(0);
    dec.cp_c = tab(3);
    dec.h_ref_v = sc(0), dec.h_ref_c = sc(1), dec.T_ref = sc(2), dec.rho_v = sc(3), dec.rho_c = sc(4);
    return dec;
  };
  m.def(
      "energy_density",
      [enthalpy_model](In1<double> T, In1<double> rho, std::vector<In1<double>> tables, In1<double> sc) {
        const std::size_t n = T.shape(0);
        if (rho.shape(0) != n) throw std::invalid_argument("energy_density: T, rho (n)");
        const Decomposition dec = enthalpy_model(tables, sc);
        double* E;
        auto res = empty<double>(n, 0, &E);
        {
          nb::gil_scoped_release release;
          energy_density(static_cast<std::int64_t>(n), T.data(), rho.data(), dec, E);
        }
        return res;
      },
      "rho h(T, rho) per particle (J/m^3).");
  m.def(
      "temperature_from_energy",
      [enthalpy_model](In1<double> E, In1<double> rho, std::optional<In1<std::uint8_t>> skip,
                       std::vector<In1<double>> tables, In1<double> sc,
                       nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu> T) {
        const std::size_t n = E.shape(0);
        if (rho.shape(0) != n || T.shape(0) != n || (skip && skip->shape(0) != n))
          throw std::invalid_argument("temperature_from_energy: E, rho, T (n)");
        const Decomposition dec = enthalpy_model(tables, sc);
        int it;
        {
          nb::gil_scoped_release release;
          it = temperature_from_energy(static_cast<std::int64_t>(n), E.data(), rho.data(),
                                       skip ? skip->data() : nullptr, dec, T.data());
        }
        return it;
      },
      nb::arg("E"), nb::arg("rho"), nb::arg("skip").none(), nb::arg("tables"), nb::arg("scalars"), nb::arg("T"),
      "T from E = rho h(T, rho) by safeguarded Newton, T updated in place (the initial guess).");
  m.def(
      "gas_flux",
      [](In1<std::int64_t> o, In1<std::uint8_t> last, In1<double> rho_dot, In1<double> V, In1<double> A,
         In1<double> hg, std::int64_t ncols, bool central) {
        const std::size_t n = rho_dot.shape(0), mm = o.shape(0);
        if (last.shape(0) != mm || V.shape(0) != n || A.shape(0) != n || hg.shape(0) != n || mm > n)
          throw std::invalid_argument("gas_flux: shapes");
        for (std::size_t k = 0; k < mm; ++k)
          if (o(k) < 0 || static_cast<std::size_t>(o(k)) >= n) throw std::invalid_argument("gas_flux: ids");
        std::int64_t cols = 0;
        for (std::size_t k = 0; k < mm; ++k) cols += last(k) != 0;
        if (cols != ncols || (mm && !last(mm - 1))) throw std::invalid_argument("gas_flux: column ends");
        double *Qg, *md, *out;
        auto rq = empty<double>(n, 0, &Qg);
        auto rm = empty<double>(n, 0, &md);
        auto ro = empty<double>(static_cast<std::size_t>(ncols), 0, &out);
        std::fill(Qg, Qg + n, 0.0);
        std::fill(md, md + n, 0.0);
        {
          nb::gil_scoped_release release;
          gas_flux(static_cast<std::int64_t>(mm), o.data(), last.data(), rho_dot.data(), V.data(), A.data(), hg.data(),
                   central, Qg, md, out);
        }
        return nb::make_tuple(rq, rm, ro);
      },
      "Gas enthalpy exchanged per particle, mass flux, enthalpy leaving each column's front (W).");
  m.def(
      "beer_lambert",
      [](In1<std::int64_t> o, In1<std::uint8_t> last, In1<double> mu, In1<double> V, In1<double> A,
         In1<double> I_front) {
        const std::size_t n = mu.shape(0), mm = o.shape(0);
        if (last.shape(0) != mm || V.shape(0) != n || A.shape(0) != n || mm > n)
          throw std::invalid_argument("beer_lambert: shapes");
        for (std::size_t k = 0; k < mm; ++k)
          if (o(k) < 0 || static_cast<std::size_t>(o(k)) >= n) throw std::invalid_argument("beer_lambert: ids");
        std::size_t cols = 0;
        for (std::size_t k = 0; k < mm; ++k) cols += last(k) != 0;
        if (cols != I_front.shape(0) || (mm && !last(mm - 1))) throw std::invalid_argument("beer_lambert: columns");
        double *q, *passed;
        auto rq = empty<double>(n, 0, &q);
        auto rp = empty<double>(cols, 0, &passed);
        std::fill(q, q + n, 0.0);
        {
          nb::gil_scoped_release release;
          beer_lambert(static_cast<std::int64_t>(mm), o.data(), last.data(), mu.data(), V.data(), A.data(),
                       I_front.data(), q, passed);
        }
        return nb::make_tuple(rq, rp);
      },
      "Beer-Lambert absorption per cell down each column: q (W/m^3) and the intensity left at the back.");
  m.def("build_info", []() {
    nb::dict d;
    d["compiler"] = __VERSION__;
    d["cxx_standard"] = static_cast<long>(__cplusplus);
    d["openmp"] = static_cast<long>(_OPENMP);
    d["build_type"] = MSPH_BUILD_TYPE;
    d["flags"] = "-O3 -ffp-contract=off, no -ffast-math";
    return d;
  }, "Compiler, C++ standard, OpenMP version (yyyymm), build type and optimisation flags of the core.");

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
