// Bindings of the per-particle and per-column physics loops (physics_terms.hpp): property
// tables, mixture properties, kinetics, the conductivity tensor, the energy density and its
// inverse, the gas flux and Beer-Lambert absorption. Shape checks here, meaning in
// msph.physics.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "bindings_util.hpp"
#include "physics_terms.hpp"

namespace nb = nanobind;
using namespace msph;
using namespace msph_bind;

void bind_physics(nb::module_& m) {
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
         std::vector<In1<double>> values, bool full) {
        const std::size_t n = T.shape(0);
        if (rho.shape(0) != n || nodes.size() != 9 || values.size() != 9)
          throw std::invalid_argument("mixture_properties: T, rho (n); 9 tables");
        std::vector<Table> tabs(9);
        std::vector<std::vector<double>> slopes(9);  // (alive for the call)
        for (int k = 0; k < 9; ++k) {
          const std::size_t m = values[k].shape(0);
          if (m < 1 || (m > 1 && nodes[k].shape(0) != m)) throw std::invalid_argument("mixture_properties: table sizes");
          tabs[k] = Table{nodes[k].data(), values[k].data(), static_cast<int>(m)};
          slopes[k] = table_slopes(tabs[k]);
          tabs[k].slope = slopes[k].data();
        }
        double *xv, *cp, *kp, *hg;
        auto rx = empty<double>(full ? n : 0, 0, &xv);
        auto rc = empty<double>(full ? n : 0, 0, &cp);
        auto rk = empty<double>(n, 3, &kp);
        auto rh = empty<double>(n, 0, &hg);
        {
          nb::gil_scoped_release release;
          mixture_properties(static_cast<std::int64_t>(n), T.data(), rho.data(), rho_v, rho_c, tabs.data(),
                             full ? xv : nullptr, full ? cp : nullptr, kp, hg);
        }
        if (!full) return nb::make_tuple(nb::none(), nb::none(), rk, rh);
        return nb::make_tuple(rx, rc, rk, rh);
      },
      nb::arg("T"), nb::arg("rho"), nb::arg("rho_v"), nb::arg("rho_c"), nb::arg("nodes"), nb::arg("values"),
      nb::arg("full") = true,
      "x_v, cp, principal k and h_g of the mixture per particle, one pass (full = False: k and h_g\n"
      "alone, as the core's stage computes them; x_v and cp None).");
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
  // slopes: the tables' slopes (Table::slope), kept alive by the caller for the call
  auto enthalpy_model = [](const std::vector<In1<double>>& tables, In1<double> sc,
                           std::vector<std::vector<double>>& slopes) {
    if (tables.size() != 6 || sc.shape(0) != 5) throw std::invalid_argument("enthalpy model: 6 table arrays, 5 scalars");
    slopes.assign(2, {});
    auto tab = [&](int k) {
      const int mm = static_cast<int>(tables[k + 1].shape(0));
      if (mm < 1 || (mm > 1 && (tables[k].shape(0) != static_cast<std::size_t>(mm) ||
                                tables[k + 2].shape(0) != static_cast<std::size_t>(mm))))
        throw std::invalid_argument("enthalpy model: table sizes");
      Table t{tables[k].data(), tables[k + 1].data(), mm, tables[k + 2].data()};
      slopes[k / 3] = table_slopes(t);
      t.slope = slopes[k / 3].data();
      return t;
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
        std::vector<std::vector<double>> slopes;
        const Decomposition dec = enthalpy_model(tables, sc, slopes);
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
        std::vector<std::vector<double>> slopes;
        const Decomposition dec = enthalpy_model(tables, sc, slopes);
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
}
