#include "stage.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

#include "exact_sum.hpp"

namespace msph {

OwnedTable::OwnedTable(std::vector<double> nodes, std::vector<double> values, std::vector<double> primitive)
    : T(std::move(nodes)), v(std::move(values)), cum(std::move(primitive)) {
  if (v.empty() || (v.size() > 1 && (T.size() != v.size() || (!cum.empty() && cum.size() != v.size()))))
    throw std::invalid_argument("stage: a table needs one value per node (or one value: a constant)");
  slope = table_slopes(view());
}

Table OwnedTable::view() const {
  Table t{T.data(), v.data(), static_cast<int>(v.size()), cum.empty() ? nullptr : cum.data()};
  t.slope = slope.empty() ? nullptr : slope.data();
  return t;
}

namespace {
// P(x) of one table at one point: the core's table_values (constant: its value).
double value_at(const OwnedTable& t, double x) {
  if (t.v.size() == 1) return t.v[0];
  double out;
  table_values(t.T.data(), t.v.data(), static_cast<int>(t.v.size()), &x, 1, &out);
  return out;
}
}  // namespace

Stepper::Stepper(const LatticeConduction& cond, std::int64_t nr, bool heun)
    : cond_(cond), n_(cond.size()), nr_(nr), d_(cond.dim()), heun_(heun) {
  const std::size_t n = static_cast<std::size_t>(n_);
  for (auto* v : {&xv_, &cp_, &hg_, &Q_, &QD_, &Qb_, &Qg_, &mdot_, &total_, &tmp_}) v->assign(n, 0.0);
  kp_.assign(3 * n, 0.0);
  kmin_.assign(3 * n, 0.0);
  uniform_.assign(n, 0);
  mark_.assign(n, 0);
}

void Stepper::set_material(std::vector<OwnedTable> props, OwnedTable cp_v, OwnedTable cp_c, const double* sc,
                           OwnedTable eps_v, OwnedTable eps_c, std::vector<Reaction> reactions, double R_gas) {
  if (props.size() != 9) throw std::invalid_argument("stage: 9 property tables");
  if (static_cast<std::int64_t>(reactions.size()) != nr_) throw std::invalid_argument("stage: reactions");
  props_ = std::move(props);
  prop_views_.clear();
  for (const auto& p : props_) prop_views_.push_back(p.view());
  cp_v_ = std::move(cp_v), cp_c_ = std::move(cp_c), eps_v_ = std::move(eps_v), eps_c_ = std::move(eps_c);
  dec_ = Decomposition{};
  dec_.cp_v = cp_v_.view();
  dec_.cp_c = cp_c_.view();
  dec_.h_ref_v = sc[0], dec_.h_ref_c = sc[1], dec_.T_ref = sc[2], dec_.rho_v = sc[3], dec_.rho_c = sc[4];
  reactions_ = std::move(reactions);
  R_gas_ = R_gas;
}

void Stepper::set_geometry(const double* vol, const double* area, const std::uint8_t* dirichlet,
                           const std::int64_t* o, const std::uint8_t* last, std::int64_t m, std::int64_t ncols) {
  vol_.assign(vol, vol + n_);
  area_.assign(area, area + n_);
  dirichlet_.assign(dirichlet, dirichlet + n_);
  dir_ids_.clear();
  for (std::int64_t i = 0; i < n_; ++i)
    if (dirichlet_[i]) dir_ids_.push_back(i);
  col_o_.assign(o, o + m);
  col_last_.assign(last, last + m);
  ncols_ = ncols;
  cols_out_.assign(static_cast<std::size_t>(ncols), 0.0);
}

void Stepper::set_dirichlet(std::vector<OwnedTable> face_T, std::vector<std::uint8_t> has_face_T,
                            std::vector<std::vector<std::int64_t>> group_ids, std::vector<OwnedTable> group_T) {
  if (face_T.size() != static_cast<std::size_t>(2 * d_) || has_face_T.size() != face_T.size() ||
      group_ids.size() != group_T.size())
    throw std::invalid_argument("stage: one face temperature per face, one per group");
  face_T_ = std::move(face_T), has_face_T_ = std::move(has_face_T);
  group_ids_ = std::move(group_ids), group_T_ = std::move(group_T);
}

void Stepper::set_slots(std::vector<std::int64_t> particle, std::vector<std::int64_t> face, std::vector<double> area,
                        std::vector<double> h_conv, std::vector<double> T_inf, std::vector<std::uint8_t> radiation,
                        std::vector<std::int64_t> targets, int R, std::vector<OwnedTable> flux,
                        std::vector<std::uint8_t> has_flux, std::vector<std::vector<double>> fractions,
                        std::vector<int> fraction_rows, std::vector<int> kaxis, double sigma) {
  const std::size_t ns = particle.size();
  if (face.size() != ns || area.size() != ns || h_conv.size() != ns || T_inf.size() != ns ||
      radiation.size() != ns || targets.size() != ns * static_cast<std::size_t>(R) || R < 1 ||
      flux.size() != static_cast<std::size_t>(2 * d_) || has_flux.size() != flux.size() ||
      fractions.size() != static_cast<std::size_t>(d_) || fraction_rows.size() != fractions.size() ||
      kaxis.size() != fractions.size())
    throw std::invalid_argument("stage: slot arrays");
  s_particle_ = std::move(particle), s_face_ = std::move(face), s_area_ = std::move(area);
  s_hconv_ = std::move(h_conv), s_Tinf_ = std::move(T_inf), s_rad_ = std::move(radiation);
  s_targets_ = std::move(targets), R_ = R;
  flux_ = std::move(flux), has_flux_ = std::move(has_flux);
  fractions_ = std::move(fractions), fraction_rows_ = std::move(fraction_rows), kaxis_ = std::move(kaxis);
  sigma_ = sigma;
  any_rad_ = std::any_of(s_rad_.begin(), s_rad_.end(), [](std::uint8_t r) { return r != 0; });
  for (auto* v : {&h_in_, &h_loss_, &net_, &given_}) v->assign(ns, 0.0);
}

// rho = rho_v - sum_r drho_r chi_r, subtracted reaction by reaction (Material.density).
void Stepper::density(const double* chi, double* rho) const {
  const double rv = dec_.rho_v;
  for (std::int64_t i = 0; i < n_; ++i) rho[i] = rv;
  for (std::int64_t r = 0; r < nr_; ++r) {
    const double dr = reactions_[r].drho;
    const double* c = chi + r * n_;
    for (std::int64_t i = 0; i < n_; ++i) rho[i] = rho[i] - dr * c[i];
  }
}

// Each reaction advanced exactly over dt at T (advance_reaction, PHYSICS.md §3.1).
void Stepper::kinetics(const double* chi, const double* T, double dt, double* chi_out) const {
  for (std::int64_t r = 0; r < nr_; ++r) {
    const Reaction& q = reactions_[r];
    advance_reaction(n_, chi + r * n_, T, dt, q.A, q.E, q.m, q.n, q.T_onset, R_gas_, chi_out + r * n_);
  }
}

// The net heat of every slot passed to its targets along the inward normal (Boundary.deposit):
// target m of a slot on axis a takes F_m = f[m, a] + sum_{b != a} (K_bb / K_aa) f[m, b] of it,
// the last live target the rest; each target's shares of one m summed in slot order, then
// added (numpy's bincount, then +=).
void Stepper::deposit(const double* kp) {
  std::fill(Qb_.begin(), Qb_.end(), 0.0);
  const std::size_t ns = s_particle_.size();
  if (ns == 0) return;
  std::fill(given_.begin(), given_.end(), 0.0);
  for (int m = 0; m < R_; ++m) {
    touched_.clear();
    for (std::size_t s = 0; s < ns; ++s) {
      const std::int64_t tg = s_targets_[s * R_ + m];
      if (tg < 0) continue;  // share 0
      const int a = static_cast<int>(s_face_[s] / 2);
      const double* kq = kp + 3 * s_particle_[s];
      double F = 0.0;
      if (m < fraction_rows_[a]) {
        const double* f = fractions_[a].data() + m * d_;
        F = f[a];
        for (int b = 0; b < d_; ++b)
          if (b != a) F = F + kq[kaxis_[b]] / kq[kaxis_[a]] * f[b];
      }
      const bool last = m + 1 >= R_ || s_targets_[s * R_ + std::min(m + 1, R_ - 1)] < 0;
      const double share = last ? net_[s] - given_[s] : F * net_[s];
      given_[s] = given_[s] + share;
      if (!mark_[tg]) mark_[tg] = 1, touched_.push_back(tg);
      tmp_[tg] += share;
    }
    for (std::int64_t j : touched_) {
      Qb_[j] = Qb_[j] + tmp_[j];
      tmp_[j] = 0.0;
      mark_[j] = 0;
    }
  }
}

// dE/dt of every particle and the surface powers of one stage at (T, rho, drho/dt, t):
// Simulation.rates, term by term.
Stepper::Powers Stepper::rates(const double* T, const double* rho, const double* rho_dot, double t, double* dEdt) {
  mixture_properties(n_, T, rho, dec_.rho_v, dec_.rho_c, prop_views_.data(), xv_.data(), cp_.data(), kp_.data(),
                     hg_.data());
  cond_.row_minima(kp_.data(), kmin_.data(), uniform_.data());
  double Tface[6] = {0, 0, 0, 0, 0, 0};
  for (int f = 0; f < 2 * d_; ++f) Tface[f] = has_face_T_[f] ? value_at(face_T_[f], t) : 0.0;
  cond_.apply(T, kp_.data(), kmin_.data(), uniform_.data(), Tface, Q_.data(), QD_.data());
  // the flux faces: q_in A and [h_c (T - T_inf) + eps sigma (T^4 - T_inf^4)] A per slot, with
  // eps = x_v eps_v(T) + (1 - x_v) eps_c(T), x_v = ((rho - rho_c) / (rho_v - rho_c)) rho_v / rho
  const std::size_t ns = s_particle_.size();
  const double rv = dec_.rho_v, rc = dec_.rho_c, dv = rv - rc;
  for (std::size_t s = 0; s < ns; ++s) {
    const std::int64_t p = s_particle_[s];
    const std::int64_t f = s_face_[s];
    const double q_in = has_flux_[f] ? value_at(flux_[f], t) : 0.0;
    const double Tp = T[p];
    double loss = s_hconv_[s] * (Tp - s_Tinf_[s]);
    if (any_rad_) {
      double rad = 0.0;
      if (s_rad_[s]) {
        const double tau = dv == 0.0 ? 1.0 : (rho[p] - rc) / dv;
        const double x = tau * rv / rho[p];
        const double e_v = value_at(eps_v_, Tp), e_c = value_at(eps_c_, Tp);
        const double eps = x * e_v + (1.0 - x) * e_c;
        const double T2 = Tp * Tp, Ti2 = s_Tinf_[s] * s_Tinf_[s];
        rad = eps * sigma_ * (T2 * T2 - Ti2 * Ti2);
      }
      loss = loss + rad;
    }
    h_in_[s] = q_in * s_area_[s];
    h_loss_[s] = loss * s_area_[s];
    net_[s] = h_in_[s] - h_loss_[s];
  }
  deposit(kp_.data());
  // the pyrolysis gas along the columns (gas_flux, central)
  gas_flux(static_cast<std::int64_t>(col_o_.size()), col_o_.data(), col_last_.data(), rho_dot, vol_.data(),
           area_.data(), hg_.data(), true, Qg_.data(), mdot_.data(), cols_out_.data());
  // dE/dt = (Q + Q_b + Q_g) / V, 0 on prescribed-temperature particles; what they exchange
  // (Q_D of the others, less what the other terms give them) is the prescribed faces' heat
  terms_.clear();
  for (std::int64_t i = 0; i < n_; ++i) {
    const double tot = Q_[i] + Qb_[i] + Qg_[i];
    total_[i] = tot;
    dEdt[i] = dirichlet_[i] ? 0.0 : tot / vol_[i];
    if (!dirichlet_[i]) terms_.push_back(QD_[i]);
  }
  for (std::int64_t i : dir_ids_) terms_.push_back(-total_[i]);
  Powers P;
  P.in = exact_sum(h_in_.data(), static_cast<std::int64_t>(ns));
  P.lost = exact_sum(h_loss_.data(), static_cast<std::int64_t>(ns));
  P.gas = exact_sum(cols_out_.data(), ncols_) - 0.0;
  P.laser = 0.0;
  P.dirichlet = exact_sum(terms_.data(), static_cast<std::int64_t>(terms_.size()));
  return P;
}

// Simulation._energy_update: T_b(t_new) on the prescribed particles (their E from it, the
// change booked: returned), T from E (Newton from T_state) everywhere else.
double Stepper::energy_update(const double* E_state, const double* T_state, double* E_new, const double* rho_new,
                              double t_new, double* T_out) {
  std::copy(T_state, T_state + n_, T_out);
  for (std::size_t g = 0; g < group_ids_.size(); ++g) {
    const double Tb = value_at(group_T_[g], t_new);
    for (std::int64_t i : group_ids_[g]) T_out[i] = Tb;
  }
  double dE_D = 0.0;
  const std::size_t nd = dir_ids_.size();
  if (nd) {
    Tg_.resize(nd), rg_.resize(nd), ED_.resize(nd);
    for (std::size_t q = 0; q < nd; ++q) Tg_[q] = T_out[dir_ids_[q]], rg_[q] = rho_new[dir_ids_[q]];
    energy_density(static_cast<std::int64_t>(nd), Tg_.data(), rg_.data(), dec_, ED_.data());
    terms_.resize(nd);
    for (std::size_t q = 0; q < nd; ++q) {
      const std::int64_t i = dir_ids_[q];
      terms_[q] = vol_[i] * (ED_[q] - E_state[i]);
      E_new[i] = ED_[q];
    }
    dE_D = exact_sum(terms_.data(), static_cast<std::int64_t>(nd));
  }
  temperature_from_energy(n_, E_new, rho_new, dirichlet_.data(), dec_, T_out);
  return dE_D;
}

StepperResult Stepper::run(std::int64_t steps, double dt, double t_last, bool stop, double lo, double hi, double* T,
                           double* E, double* chi, double* mdot, double* rho, double* ledger, double& t,
                           std::int64_t& step_index) {
  const std::size_t n = static_cast<std::size_t>(n_), nc = static_cast<std::size_t>(nr_ * n_);
  std::vector<double> rho0(n), rho1(n), rho_dot(n), chi1(nc), chi2(nc), dEdt1(n), dEdt2(n), E1(n), T1(n), T_1(n),
      rho2(n), mdot1(n);
  StepperResult res;
  for (std::int64_t k = 0; k < steps; ++k) {
    const double tk = t;
    const double t_next = tk + dt;
    density(chi, rho0.data());  // the state's rho
    kinetics(chi, T, dt, chi1.data());
    density(chi1.data(), rho1.data());
    for (std::size_t i = 0; i < n; ++i) rho_dot[i] = (rho1[i] - rho0[i]) / dt;
    Powers P = rates(T, rho0.data(), rho_dot.data(), tk, dEdt1.data());
    double dE_D;
    if (!heun_) {
      for (std::size_t i = 0; i < n; ++i) E1[i] = E[i] + dt * dEdt1[i];
      dE_D = energy_update(E, T, E1.data(), rho1.data(), t_next, T1.data());
      std::copy(mdot_.begin(), mdot_.end(), mdot1.begin());
    } else {
      for (std::size_t i = 0; i < n; ++i) E1[i] = E[i] + dt * dEdt1[i];
      energy_update(E, T, E1.data(), rho1.data(), t_next, T_1.data());
      kinetics(chi, T_1.data(), dt, chi2.data());
      density(chi2.data(), rho2.data());
      for (std::size_t i = 0; i < n; ++i) rho_dot[i] = (rho2[i] - rho0[i]) / dt;
      const Powers P2 = rates(T_1.data(), rho1.data(), rho_dot.data(), t_next, dEdt2.data());
      std::copy(mdot_.begin(), mdot_.end(), mdot1.begin());
      for (std::size_t q = 0; q < nc; ++q) chi1[q] = 0.5 * (chi1[q] + chi2[q]);
      density(chi1.data(), rho1.data());
      const double hdt = 0.5 * dt;
      for (std::size_t i = 0; i < n; ++i) E1[i] = E[i] + hdt * (dEdt1[i] + dEdt2[i]);
      dE_D = energy_update(E, T, E1.data(), rho1.data(), t_next, T1.data());
      P = Powers{0.5 * (P.in + P2.in), 0.5 * (P.lost + P2.lost), 0.5 * (P.gas + P2.gas), 0.5 * (P.laser + P2.laser),
                 0.5 * (P.dirichlet + P2.dirichlet)};
    }
    // the blow-up check (diagnostics._check_finite) before the step is taken
    std::int64_t bad = -1;
    for (std::size_t i = 0; i < n && bad < 0; ++i)
      if (!std::isfinite(T1[i]) || T1[i] <= 0.0 || T1[i] > 1.0e5) bad = static_cast<std::int64_t>(i);
    if (bad >= 0) {
      double hot = -std::numeric_limits<double>::infinity();
      for (std::size_t i = 0; i < n; ++i)
        if (std::isfinite(T1[i])) hot = std::max(hot, T1[i]);
      res.status = 1, res.bad = bad, res.T_bad = T1[bad], res.hottest = hot;
      return res;
    }
    // commit
    std::copy(T1.begin(), T1.end(), T);
    std::copy(E1.begin(), E1.end(), E);
    std::copy(chi1.begin(), chi1.end(), chi);
    std::copy(mdot1.begin(), mdot1.end(), mdot);
    std::copy(rho1.begin(), rho1.end(), rho);
    const bool last_step = k == steps - 1 && !std::isnan(t_last);
    t = last_step ? t_last : (tk == static_cast<double>(step_index) * dt ? static_cast<double>(step_index + 1) * dt
                                                                         : tk + dt);
    ++step_index;
    ledger[0] += dt * (P.in + P.dirichlet) + dE_D;
    ledger[1] += dt * P.lost;
    ledger[2] += dt * P.gas;
    ledger[3] += dt * P.laser;
    ++res.done;
    double tmax = -std::numeric_limits<double>::infinity(), tmin = std::numeric_limits<double>::infinity();
    for (std::size_t i = 0; i < n; ++i) tmax = std::max(tmax, T[i]), tmin = std::min(tmin, T[i]);
    res.Tmax = tmax, res.Tmin = tmin;
    if (stop && (tmax > hi || tmin < lo)) {
      res.status = 2;
      return res;
    }
  }
  return res;
}

}  // namespace msph
