// Bindings of the whole-step stage (stage.hpp): the Python layer (msph.solver.stage) gives it
// the material, the geometry, the boundary's slots and the state; shape checks here.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "bindings_util.hpp"
#include "stage.hpp"

namespace nb = nanobind;
using namespace msph;
using namespace msph_bind;

namespace {
template <class T>
std::vector<T> vec(const In1<T>& a) {
  return std::vector<T>(a.data(), a.data() + a.shape(0));
}
// Tables given as three lists (nodes, values, primitives at the nodes; a constant: one value).
std::vector<OwnedTable> tables(const std::vector<In1<double>>& nodes, const std::vector<In1<double>>& values,
                               const std::vector<In1<double>>& cums = {}) {
  if (nodes.size() != values.size() || (!cums.empty() && cums.size() != values.size()))
    throw std::invalid_argument("stage: tables as (nodes, values[, primitives])");
  std::vector<OwnedTable> out;
  for (std::size_t q = 0; q < values.size(); ++q)
    out.emplace_back(vec(nodes[q]), vec(values[q]),
                     !cums.empty() && values[q].shape(0) > 1 ? vec(cums[q]) : std::vector<double>{});
  return out;
}
using Vec = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Mat = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
}  // namespace

void bind_stage(nb::module_& m) {
  nb::class_<Stepper>(m, "Stepper")
      .def(nb::init<const LatticeConduction&, std::int64_t, bool>(), nb::arg("cond"), nb::arg("reactions"),
           nb::arg("heun"), nb::keep_alive<1, 2>())
      .def("set_material",
           [](Stepper& s, std::vector<In1<double>> nodes, std::vector<In1<double>> values,
              std::vector<In1<double>> cums, In1<double> scalars, In2<double> reactions, double R_gas) {
             // tables: the 9 of mixture_properties, then cp_v, cp_c (with primitives), eps_v, eps_c
             auto t = tables(nodes, values, cums);
             if (t.size() != 13 || scalars.shape(0) != 5 || reactions.shape(1) != 6)
               throw std::invalid_argument("set_material: 13 tables, 5 scalars, reactions (nr, 6)");
             std::vector<Reaction> rs;
             for (std::size_t r = 0; r < reactions.shape(0); ++r)
               rs.push_back(Reaction{reactions(r, 0), reactions(r, 1), reactions(r, 2), reactions(r, 3),
                                     reactions(r, 4), reactions(r, 5)});
             std::vector<OwnedTable> props(t.begin(), t.begin() + 9);
             s.set_material(std::move(props), t[9], t[10], scalars.data(), t[11], t[12], std::move(rs), R_gas);
           })
      .def("set_geometry",
           [](Stepper& s, In1<double> vol, In1<double> area, In1<std::uint8_t> dirichlet, In1<std::uint8_t> alive,
              In1<std::uint8_t> owned, In1<std::int64_t> o, In1<std::uint8_t> last, std::int64_t ncols, std::int64_t n) {
             if (vol.shape(0) != static_cast<std::size_t>(n) || area.shape(0) != vol.shape(0) ||
                 dirichlet.shape(0) != vol.shape(0) || alive.shape(0) != vol.shape(0) ||
                 owned.shape(0) != vol.shape(0) || last.shape(0) != o.shape(0))
               throw std::invalid_argument("set_geometry: vol, area, dirichlet, alive, owned (n); o, last (m)");
             for (std::size_t k = 0; k < o.shape(0); ++k)
               if (o(k) < 0 || o(k) >= n) throw std::invalid_argument("set_geometry: column ids");
             s.set_geometry(vol.data(), area.data(), dirichlet.data(), alive.data(), owned.data(), o.data(),
                            last.data(), static_cast<std::int64_t>(o.shape(0)), ncols);
           })
      .def("set_laser",
           [](Stepper& s, int mode, std::vector<In1<double>> nodes, std::vector<In1<double>> values) {
             auto t = tables(nodes, values);
             if (t.size() != 4) throw std::invalid_argument("set_laser: absorptance and extinction, virgin and char");
             s.set_laser(mode, t[0], t[1], t[2], t[3]);
           })
      .def("set_ablation",
           [](Stepper& s, double T_abl, double tau_max, double L, In1<double> cut, In1<std::uint8_t> has_next) {
             s.set_ablation(T_abl, tau_max, L, vec(cut), vec(has_next));
           })
      .def("set_dirichlet",
           [](Stepper& s, std::vector<In1<double>> fn, std::vector<In1<double>> fv, std::vector<std::uint8_t> has,
              std::vector<In1<std::int64_t>> ids, std::vector<In1<double>> gn, std::vector<In1<double>> gv) {
             std::vector<std::vector<std::int64_t>> g;
             for (const auto& a : ids) g.push_back(vec(a));
             s.set_dirichlet(tables(fn, fv), std::move(has), std::move(g), tables(gn, gv));
           })
      .def("set_slots",
           [](Stepper& s, In1<std::int64_t> particle, In1<std::int64_t> face, In1<double> area, In1<double> h_conv,
              In1<double> T_inf, In1<std::uint8_t> radiation, In2<std::int64_t> targets, std::vector<In1<double>> fn,
              std::vector<In1<double>> fv, std::vector<std::uint8_t> has_flux, std::vector<In2<double>> fractions,
              std::vector<int> kaxis, double sigma) {
             std::vector<std::vector<double>> fr;
             std::vector<int> rows;
             for (const auto& f : fractions) {
               fr.emplace_back(f.data(), f.data() + f.shape(0) * f.shape(1));
               rows.push_back(static_cast<int>(f.shape(0)));
             }
             const int R = static_cast<int>(targets.shape(1));
             s.set_slots(vec(particle), vec(face), vec(area), vec(h_conv), vec(T_inf), vec(radiation),
                         std::vector<std::int64_t>(targets.data(), targets.data() + targets.shape(0) * R), R,
                         tables(fn, fv), std::move(has_flux), std::move(fr), std::move(rows),
                         std::move(kaxis), sigma);
           })
      .def("run",
           [](Stepper& s, std::int64_t steps, double dt, double t_last, bool stop, double lo, double hi, Vec T, Vec E,
              Mat chi, Vec mdot, Vec rho, Vec ledger, double t, std::int64_t step_index, std::optional<In2<double>> I0,
              Vec q_laser, std::optional<In1<std::uint8_t>> clamped, std::optional<Vec> e_abl,
              std::optional<nb::callable> exchange, std::optional<nb::callable> reduce) {
             const std::size_t n = T.shape(0);
             if (E.shape(0) != n || mdot.shape(0) != n || rho.shape(0) != n || chi.shape(1) != n ||
                 ledger.shape(0) != 4 || q_laser.shape(0) != n || (clamped && clamped->shape(0) != n) ||
                 (e_abl && e_abl->shape(0) != n))
               throw std::invalid_argument("run: T, E, mdot, rho, q_laser, clamped, e_abl (n); chi (nr, n); ledger (4)");
             if (I0 && (static_cast<std::int64_t>(I0->shape(1)) != s.front_count() ||
                        static_cast<std::int64_t>(I0->shape(0)) < steps * (s.heun() ? 2 : 1)))
               throw std::invalid_argument("run: I0, a row per stage of every step");
             // an MPI run: the Python layer's exchange(list of arrays) and reduce(list of term
             // arrays, maxima) -> (sums, maxima), called with the GIL (views of the core's buffers)
             Collectives col;
             if (exchange.has_value() != reduce.has_value())
               throw std::invalid_argument("run: exchange and reduce, both or neither");
             if (exchange) {
               col.exchange = [&](std::vector<double*> arrays) {
                 nb::gil_scoped_acquire gil;
                 nb::list views;
                 for (double* a : arrays)  // views, not copies: the exchange writes the ghosts
                   views.append(nb::cast(Out<double>(a, {n}, nb::handle()), nb::rv_policy::reference));
                 (*exchange)(views);
               };
               col.reduce = [&](const std::vector<const std::vector<double>*>& lists, double* mx, int nmx,
                                double* sums) {
                 nb::gil_scoped_acquire gil;
                 nb::list terms;
                 for (const auto* v : lists)
                   terms.append(nb::cast(Out<double>(const_cast<double*>(v->data()), {v->size()}, nb::handle()),
                                         nb::rv_policy::reference));
                 nb::tuple r = nb::cast<nb::tuple>((*reduce)(
                     terms, nb::cast(Out<double>(mx, {static_cast<std::size_t>(nmx)}, nb::handle()),
                                     nb::rv_policy::reference)));
                 nb::sequence got = nb::cast<nb::sequence>(r[0]);
                 for (std::size_t q = 0; q < lists.size(); ++q) sums[q] = nb::cast<double>(got[q]);
                 nb::sequence m = nb::cast<nb::sequence>(r[1]);
                 for (int q = 0; q < nmx; ++q) mx[q] = nb::cast<double>(m[q]);
               };
             }
             StepperResult r;
             {
               nb::gil_scoped_release release;
               r = s.run(steps, dt, t_last, stop, lo, hi, T.data(), E.data(), chi.data(), mdot.data(), rho.data(),
                         ledger.data(), t, step_index, I0 ? I0->data() : nullptr, q_laser.data(),
                         clamped ? clamped->data() : nullptr, e_abl ? e_abl->data() : nullptr,
                         exchange ? &col : nullptr);
             }
             return nb::make_tuple(r.done, r.status, r.bad, r.T_bad, r.hottest, r.Tmax, r.Tmin, t, step_index);
           },
           "Up to `steps` steps in place; (done, status, bad, T_bad, hottest, Tmax, Tmin, t, step_index).");
}
