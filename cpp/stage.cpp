#include "stage.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <utility>

#include "bits.hpp"  // v4d, v4l, load4, splat, MSPH_AVX2_CLONES
#include "exact_sum.hpp"
#include "parallel.hpp"  // parallel_for, threaded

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
  for (auto* v : {&hg_, &Q_, &QD_, &Qb_, &Qg_, &mdot_, &total_, &tmp_}) v->assign(n, 0.0);
  kp_.assign(3 * n, 0.0);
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
  drho_.clear();
  for (const Reaction& q : reactions_) drho_.push_back(q.drho);
  R_gas_ = R_gas;
}

void Stepper::set_geometry(const double* vol, const double* area, const std::uint8_t* dirichlet,
                           const std::uint8_t* alive, const std::uint8_t* owned, const std::int64_t* o,
                           const std::uint8_t* last, std::int64_t m, std::int64_t ncols) {
  vol_.assign(vol, vol + n_);
  area_.assign(area, area + n_);
  dirichlet_.assign(dirichlet, dirichlet + n_);
  alive_.assign(alive, alive + n_);
  owned_.assign(owned, owned + n_);
  hold_.resize(n_);
  dir_ids_.clear();
  hold_ids_.clear();
  for (std::int64_t i = 0; i < n_; ++i) {
    hold_[i] = dirichlet_[i] || !alive_[i];
    if (dirichlet_[i]) dir_ids_.push_back(i);
    if (hold_[i]) hold_ids_.push_back(i);
  }
  col_o_.assign(o, o + m);
  col_last_.assign(last, last + m);
  ncols_ = ncols;
  cols_out_.assign(static_cast<std::size_t>(ncols), 0.0);
  fronts_.clear();
  front_pos_.assign(n_, -1);
  for (std::int64_t k = 0; k < m; ++k)
    if (k == 0 || col_last_[k - 1]) {
      front_pos_[col_o_[k]] = static_cast<std::int64_t>(fronts_.size());
      fronts_.push_back(col_o_[k]);
    }
  if (static_cast<std::int64_t>(fronts_.size()) != ncols) throw std::invalid_argument("stage: column fronts");
  // the loops along the columns write only the live particles: the others read 0
  std::fill(Qg_.begin(), Qg_.end(), 0.0);
  std::fill(mdot_.begin(), mdot_.end(), 0.0);
  q_las_.assign(n_, 0.0);
  mdot_out_ = mdot_.data(), qlas_out_ = q_las_.data();
  mu_.assign(n_, 0.0);
  I_front_.assign(fronts_.size(), 0.0);
  passed_.assign(fronts_.size(), 0.0);
}

void Stepper::set_laser(int mode, OwnedTable a_v, OwnedTable a_c, OwnedTable mu_v, OwnedTable mu_c) {
  if (mode < 0 || mode > 2) throw std::invalid_argument("stage: laser mode 0 (none), 1 (surface), 2 (volume)");
  laser_ = mode;
  a_v_ = std::move(a_v), a_c_ = std::move(a_c), mu_v_ = std::move(mu_v), mu_c_ = std::move(mu_c);
}

void Stepper::set_ablation(double T_abl, double tau_max, double L, std::vector<double> cut,
                           std::vector<std::uint8_t> has_next) {
  if (cut.size() != static_cast<std::size_t>(n_) || has_next.size() != cut.size())
    throw std::invalid_argument("stage: cut volumes and has_next (n)");
  ablation_ = true;
  T_abl_ = T_abl, tau_max_ = tau_max, L_ = L;
  cut_ = std::move(cut), has_next_ = std::move(has_next);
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
  for (std::int64_t tg : targets)
    if (tg >= n_) throw std::invalid_argument("stage: a slot's target is not a particle");
  s_particle_ = std::move(particle), s_face_ = std::move(face), s_area_ = std::move(area);
  s_hconv_ = std::move(h_conv), s_Tinf_ = std::move(T_inf), s_rad_ = std::move(radiation);
  s_targets_ = std::move(targets), R_ = R;
  flux_ = std::move(flux), has_flux_ = std::move(has_flux);
  fractions_ = std::move(fractions), fraction_rows_ = std::move(fraction_rows), kaxis_ = std::move(kaxis);
  sigma_ = sigma;
  any_rad_ = std::any_of(s_rad_.begin(), s_rad_.end(), [](std::uint8_t r) { return r != 0; });
  for (auto* v : {&h_in_, &h_loss_, &net_, &given_}) v->assign(ns, 0.0);
  // Q_b is 0 except at the targets, which deposit clears: the old ones cleared here
  for (std::int64_t j : targets_) Qb_[j] = 0.0;
  targets_.clear();
  for (std::int64_t tg : s_targets_)
    if (tg >= 0 && !mark_[tg]) mark_[tg] = 1, targets_.push_back(tg);
  for (std::int64_t j : targets_) mark_[j] = 0;
}

namespace {
// rho = rho_v - sum_r drho_r chi_r, subtracted reaction by reaction (Material.density), at
// every particle, and where rho0 is given drho/dt = (rho - rho0) / dt:
// NR > 0 reactions known when compiled (the loop over them unrolled, the one over the
// particles vectorised: the same operations in the same order), else nr of them.
template <int NR>
void density_pass(std::int64_t n, std::int64_t nr_rt, double rho_v, const double* drho_in,
                  const double* __restrict chi, const double* __restrict rho0, double dt, double* __restrict rho,
                  double* __restrict rho_dot) {
  const std::int64_t nr = NR > 0 ? NR : nr_rt;
  double drho[NR > 0 ? NR : 1];
  if constexpr (NR > 0)
    for (int q = 0; q < NR; ++q) drho[q] = drho_in[q];
  auto at = [&](std::int64_t i) __attribute__((always_inline)) {
    double r = rho_v;
    for (std::int64_t q = 0; q < nr; ++q) r = r - (NR > 0 ? drho[q] : drho_in[q]) * chi[q * n + i];
    return r;
  };
  if (rho0)
    parallel_for(n, [=](std::int64_t i) {
      const double r = at(i);
      rho[i] = r;
      rho_dot[i] = (r - rho0[i]) / dt;
    });
  else
    parallel_for(n, [=](std::int64_t i) { rho[i] = at(i); });
}
}  // namespace

namespace {
// The blow-up check of a step over particles lo .. hi-1 (diagnostics._check_finite), on the
// live particles this rank owns: first, the lowest index whose T is not finite or outside
// (0, 1e5] K (kept if lower), and tmin, tmax, the range of their finite temperatures (folded
// into the given values with std::min and std::max). Four particles at a time, branch-free (a
// lane's extremes folded as std::max(h, x) = h < x ? x : h does); if some particle is bad,
// the first found again one by one.
MSPH_AVX2_CLONES
void check_range(std::int64_t lo, std::int64_t hi, const double* T, const std::uint8_t* alive,
                 const std::uint8_t* owned, std::int64_t& first, double& tmin, double& tmax) {
  auto checked = [&](std::int64_t q) { return alive[q] != 0 && owned[q] != 0; };
  auto bad = [](double x) { return !std::isfinite(x) || x <= 0.0 || x > 1.0e5; };
  const v4d zero = {0.0, 0.0, 0.0, 0.0};
  v4d vmax = splat(-std::numeric_limits<double>::infinity()), vmin = splat(std::numeric_limits<double>::infinity());
  v4l any_bad = {0, 0, 0, 0};
  std::int64_t i = lo;
  for (; i + 4 <= hi; i += 4) {
    const v4l m = {-std::int64_t{checked(i)}, -std::int64_t{checked(i + 1)}, -std::int64_t{checked(i + 2)},
                   -std::int64_t{checked(i + 3)}};
    const v4d x = load4<true>(T + i, 1);
    const v4l finite = (x - x) == zero;  // (inf - inf and NaN - NaN are NaN)
    any_bad |= m & ~(finite & (x > 0.0) & (x <= 1.0e5));
    const v4l use = m & finite;
    vmax = use & (vmax < x) ? x : vmax;
    vmin = use & (x < vmin) ? x : vmin;
  }
  for (int l = 0; l < 4; ++l) tmax = std::max(tmax, vmax[l]), tmin = std::min(tmin, vmin[l]);
  if (any_bad[0] | any_bad[1] | any_bad[2] | any_bad[3]) [[unlikely]]  // (a blow-up: its first particle)
    for (std::int64_t q = lo; q < i; ++q)
      if (checked(q) && bad(T[q])) {
        first = std::min(first, q);
        break;
      }
  for (; i < hi; ++i)
    if (checked(i)) {
      const double x = T[i];
      if (bad(x)) first = std::min(first, i);
      if (std::isfinite(x)) tmax = std::max(tmax, x), tmin = std::min(tmin, x);
    }
}}  // namespace

// rho (and with rho0 drho/dt = (rho - rho0) / dt from the state's rho0) in one pass
void Stepper::density_rate(const double* chi, const double* rho0, double dt, double* rho, double* rho_dot) const {
  const double* const drho = drho_.data();
  const double rv = dec_.rho_v;
  switch (nr_) {
    case 0: density_pass<0>(n_, 0, rv, drho, chi, rho0, dt, rho, rho_dot); break;
    case 1: density_pass<1>(n_, 1, rv, drho, chi, rho0, dt, rho, rho_dot); break;
    case 2: density_pass<2>(n_, 2, rv, drho, chi, rho0, dt, rho, rho_dot); break;
    case 3: density_pass<3>(n_, 3, rv, drho, chi, rho0, dt, rho, rho_dot); break;
    default: density_pass<0>(n_, nr_, rv, drho, chi, rho0, dt, rho, rho_dot);
  }
}

void Stepper::density(const double* chi, double* rho) const { density_rate(chi, nullptr, 0.0, rho, nullptr); }

// A reaction with the kinetics of an earlier one (A, E, m, n, T_onset: TACOT splits one
// decomposition into two such reactions by the gas they make) whose advancements are the same
// takes that one's result: the same function of the same values.
void Stepper::kinetics(const double* chi, const double* T, double dt, double* chi_out) const {
  const std::size_t bytes = static_cast<std::size_t>(n_) * sizeof(double);
  for (std::int64_t r = 0; r < nr_; ++r) {
    const Reaction& q = reactions_[r];
    std::int64_t same = -1;
    for (std::int64_t p = 0; p < r && same < 0; ++p) {
      const Reaction& o = reactions_[p];
      if (o.A == q.A && o.E == q.E && o.m == q.m && o.n == q.n && o.T_onset == q.T_onset &&
          std::memcmp(chi + p * n_, chi + r * n_, bytes) == 0)
        same = p;
    }
    if (same >= 0)
      std::memcpy(chi_out + r * n_, chi_out + same * n_, bytes);
    else
      advance_reaction(n_, chi + r * n_, T, dt, q.A, q.E, q.m, q.n, q.T_onset, R_gas_, chi_out + r * n_);
  }
}

// The net heat of every slot passed to its targets along the inward normal (Boundary.deposit):
// target m of a slot on axis a takes F_m = f[m, a] + sum_{b != a} (K_bb / K_aa) f[m, b] of it,
// the last live target the rest; each target's shares of one m summed in slot order, then
// added (numpy's bincount, then +=).
void Stepper::deposit(const double* kp) {
  for (std::int64_t j : targets_) Qb_[j] = 0.0;  // (0 elsewhere: set_slots)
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

// A property of the mixture, x_v P_v(T) + (1 - x_v) P_c(T) with x_v = tau rho_v / rho,
// tau = (rho - rho_c) / (rho_v - rho_c) (1 if they are equal): Material.mix as the Python
// stage evaluates emissivity, absorptance and extinction.
double Stepper::mixed(const OwnedTable& v, const OwnedTable& c, double T, double rho) const {
  const double rv = dec_.rho_v, rc = dec_.rho_c, dv = rv - rc;
  const double tau = dv == 0.0 ? 1.0 : (rho - rc) / dv;
  const double x = tau * rv / rho;
  return x * value_at(v, T) + (1.0 - x) * value_at(c, T);
}

// dE/dt of every particle and the surface powers of one stage at (T, rho, drho/dt, t):
// Simulation.rates, term by term; I0: the laser's intensity at the column fronts (or null).
void Stepper::rates(const double* T, const double* rho, const double* rho_dot, double t, const double* I0,
                    double* dEdt, Terms& out) {
  // (x_v and cp are not read here: not computed)
  mixture_properties(n_, T, rho, dec_.rho_v, dec_.rho_c, prop_views_.data(), nullptr, nullptr, kp_.data(), hg_.data());
  const double* kmin;  // (the operator's own buffers: not copied)
  const std::uint8_t* uniform;
  cond_.minima(kp_.data(), kmin, uniform);
  double Tface[6] = {0, 0, 0, 0, 0, 0};
  for (int f = 0; f < 2 * d_; ++f) Tface[f] = has_face_T_[f] ? value_at(face_T_[f], t) : 0.0;
  cond_.apply(T, kp_.data(), kmin, uniform, Tface, Q_.data(), QD_.data());
  // the laser (Simulation._laser): off unless some front receives a beam
  const std::size_t nf = fronts_.size();
  bool beam = false;
  if (laser_ && I0)
    for (std::size_t c = 0; c < nf && !beam; ++c) beam = I0[c] != 0.0;
  double* const q_las = qlas_out_;
  std::fill(q_las, q_las + n_, 0.0);
  out.laser.clear();
  const int front_face = 2 * (d_ - 1);
  if (beam && laser_ == 2) {  // Beer-Lambert from the fronts' absorbed a I0
    for (std::int64_t i = 0; i < n_; ++i) mu_[i] = mixed(mu_v_, mu_c_, T[i], rho[i]);
    for (std::size_t c = 0; c < nf; ++c) {
      const std::int64_t p = fronts_[c];
      I_front_[c] = mixed(a_v_, a_c_, T[p], rho[p]) * I0[c];
    }
    beer_lambert(static_cast<std::int64_t>(col_o_.size()), col_o_.data(), col_last_.data(), mu_.data(),
                 vol_.data(), area_.data(), I_front_.data(), q_las, passed_.data());
    for (std::int64_t i = 0; i < n_; ++i)
      if (alive_[i] && owned_[i]) out.laser.push_back(vol_[i] * q_las[i]);
  }
  // the flux faces: q_in A (q_in + a I0 on the front slots in surface mode) and
  // [h_c (T - T_inf) + eps sigma (T^4 - T_inf^4)] A per slot, eps of the mixture
  const std::size_t ns = s_particle_.size();
  const bool surface = beam && laser_ == 1;
  out.in.clear(), out.lost.clear();
  for (std::size_t s = 0; s < ns; ++s) {
    const std::int64_t p = s_particle_[s];
    const std::int64_t f = s_face_[s];
    double q_in = has_flux_[f] ? value_at(flux_[f], t) : 0.0;
    const double Tp = T[p];
    if (surface) {  // the slot's absorbed flux a I0 (W/m^2): a front slot's, else 0
      const double extra = f == front_face ? mixed(a_v_, a_c_, Tp, rho[p]) * I0[front_pos_[p]] : 0.0;
      q_in = q_in + extra;
      const double power = extra * s_area_[s];
      if (owned_[p]) out.laser.push_back(power);
      q_las[p] = vol_[p] > 0.0 ? power / vol_[p] : 0.0;
    }
    double loss = s_hconv_[s] * (Tp - s_Tinf_[s]);
    if (any_rad_) {
      double rad = 0.0;
      if (s_rad_[s]) {
        const double eps = mixed(eps_v_, eps_c_, Tp, rho[p]);
        const double T2 = Tp * Tp, Ti2 = s_Tinf_[s] * s_Tinf_[s];
        rad = eps * sigma_ * (T2 * T2 - Ti2 * Ti2);
      }
      loss = loss + rad;
    }
    h_in_[s] = q_in * s_area_[s];
    h_loss_[s] = loss * s_area_[s];
    net_[s] = h_in_[s] - h_loss_[s];
    if (owned_[p]) out.in.push_back(h_in_[s]), out.lost.push_back(h_loss_[s]);
  }
  deposit(kp_.data());
  // the pyrolysis gas along the columns (gas_flux, central)
  gas_flux(static_cast<std::int64_t>(col_o_.size()), col_o_.data(), col_last_.data(), rho_dot, vol_.data(),
           area_.data(), hg_.data(), true, Qg_.data(), mdot_out_, cols_out_.data());
  // dE/dt = (Q + Q_b + Q_g) / V, 0 on prescribed-temperature particles; what they exchange
  // (Q_D of the others, less what the other terms give them) is the prescribed faces' heat
  // (in volume mode + V q_laser)
  const bool volume = beam && laser_ == 2;
  out.volume = volume;
  {  // (through local pointers, without a branch: a vectorised loop; then 0 on the held
     // particles, whose volume may be 0)
    const double *const Q = Q_.data(), *const Qb = Qb_.data(), *const Qg = Qg_.data(), *const V = vol_.data();
    double *const total = total_.data(), *const rate = dEdt;
    if (volume) {
      parallel_for(n_, [=](std::int64_t i) {
        const double tot = Q[i] + Qb[i] + Qg[i] + V[i] * q_las[i];
        total[i] = tot;
        rate[i] = tot / V[i];
      });
    } else {
      parallel_for(n_, [=](std::int64_t i) {
        const double tot = Q[i] + Qb[i] + Qg[i];
        total[i] = tot;
        rate[i] = tot / V[i];
      });
    }
    for (std::int64_t i : hold_ids_) rate[i] = 0.0;
  }
  out.dir.clear();  // (zeros left out, the exact sum is the same: without prescribed
                    // temperatures every Q_D, which the operator knows)
  if (cond_.any_prescribed())
    for (std::int64_t i = 0; i < n_; ++i)
      if (QD_[i] != 0.0 && alive_[i] && owned_[i] && !dirichlet_[i]) out.dir.push_back(QD_[i]);
  for (std::int64_t i : dir_ids_)
    if (alive_[i] && owned_[i]) out.dir.push_back(-total_[i]);
  out.gas.clear();  // the enthalpy leaving the columns this rank owns
  for (std::size_t c = 0; c < fronts_.size(); ++c)
    if (owned_[fronts_[c]]) out.gas.push_back(cols_out_[c]);
}

// The surface powers of a stage from the exact sums of its terms (in, lost, gas, laser, dir).
Stepper::Powers Stepper::powers(const double* sums, bool volume) {
  Powers P{sums[0], sums[1], sums[2] - 0.0, sums[3], sums[4]};
  if (volume) P.in += P.laser;  // (surface mode: the laser is in the slots' q_in)
  return P;
}

// Simulation._energy_update: T_b(t_new) on the prescribed particles (their E from it, the
// change booked: returned), T from E (Newton from T_state) everywhere else.
void Stepper::energy_update(const double* E_state, const double* T_state, double* E_new, const double* rho_new,
                            double t_new, const double* e_abl, double* e_abl_new, double* T_out,
                            std::vector<double>& dterms) {
  // the skipped particles' T_out: T_state (the prescribed ones' then T_b, the held fronts'
  // T_abl); T from E writes the others', from T_state
  skip_.resize(n_);  // (ghosts take their owners' T: exchanged after the step)
  {  // (through local pointers: a store of a flag may alias the vectors' own)
    std::uint8_t* const skip = skip_.data();
    const std::uint8_t *const hold = hold_.data(), *const owned = owned_.data();
    const std::int64_t n = n_;
    for (std::int64_t i = 0; i < n; ++i) {
      skip[i] = hold[i] || !owned[i];
      if (skip[i]) T_out[i] = T_state[i];
    }
  }
  for (std::size_t g = 0; g < group_ids_.size(); ++g) {
    const double Tb = value_at(group_T_[g], t_new);
    for (std::int64_t i : group_ids_[g]) T_out[i] = Tb;
  }
  // the prescribed particles' energy change, this rank's (the ledger books it: dE_D)
  dterms.clear();
  const std::size_t nd = dir_ids_.size();
  if (nd) {
    Tg_.resize(nd), rg_.resize(nd), ED_.resize(nd);
    for (std::size_t q = 0; q < nd; ++q) Tg_[q] = T_out[dir_ids_[q]], rg_[q] = rho_new[dir_ids_[q]];
    energy_density(static_cast<std::int64_t>(nd), Tg_.data(), rg_.data(), dec_, ED_.data());
    for (std::size_t q = 0; q < nd; ++q) {
      const std::int64_t i = dir_ids_[q];
      if (owned_[i]) dterms.push_back(vol_[i] * (ED_[q] - E_state[i]));
      E_new[i] = ED_[q];
    }
  }
  // ablation fronts held at T_abl: what they receive beyond it goes to their account. The
  // accounts of the others stay as they are: e_abl_new holds them already (run copies the
  // accounts into every buffer at its start; within a run only the held fronts' change).
  if (ablation_ && clamped_)
    for (std::int64_t i = 0; i < n_; ++i) {
      // (most particles are not held: eight flags at a time skipped while all are clear)
      for (std::uint64_t w; i + 8 <= n_ && (std::memcpy(&w, clamped_ + i, 8), w == 0);) i += 8;
      if (i >= n_) break;
      if (!clamped_[i]) continue;
      if (!alive_[i]) {
        e_abl_new[i] = e_abl[i];
        continue;
      }
      double Ec;
      energy_density(1, &T_abl_, rho_new + i, dec_, &Ec);
      e_abl_new[i] = e_abl[i] + (E_new[i] - Ec);
      E_new[i] = Ec;
      T_out[i] = T_abl_;
      skip_[i] = 1;
    }
  temperature_from_energy(n_, E_new, rho_new, skip_.data(), dec_, T_out, T_state);
}

// Whether Simulation.ablate may change anything after this step: a live front (not
// prescribed) not held at T_abl that meets the criterion (T >= T_abl, tau <= tau_max), a held
// one whose account went negative, or one whose account may pay for its removal
// (removal_need; h = E / rho here against the Python stage's h, so within a margin far above
// their round-off: a false alarm only costs a call of ablate that does nothing).
bool Stepper::ablation_event(const double* T, const double* rho, const double* e_abl) const {
  if (!ablation_) return false;
  const double rv = dec_.rho_v, rc = dec_.rho_c, dv = rv - rc;
  for (std::int64_t p : fronts_) {
    if (dirichlet_[p] || !owned_[p]) continue;
    if (!clamped_[p]) {
      const double tau = dv == 0.0 ? 1.0 : (rho[p] - rc) / dv;
      if (T[p] >= T_abl_ && (std::isnan(tau_max_) || tau <= tau_max_)) return true;
      continue;
    }
    if (e_abl[p] < 0.0) return true;
    const std::int64_t q = std::min<std::int64_t>(p + 1, n_ - 1);
    const double V_cut = has_next_[p] ? vol_[q] - cut_[q] : 0.0;
    double E_abl, E_q;
    energy_density(1, &T_abl_, rho + q, dec_, &E_abl);
    energy_density(1, T + q, rho + q, dec_, &E_q);
    const double h_abl = E_abl / rho[q], h_q = E_q / rho[q];
    const double need = vol_[p] * rho[p] * L_ + V_cut * rho[q] * (h_abl - h_q + L_);
    const double scale = std::abs(vol_[p] * rho[p] * L_) + std::abs(V_cut * rho[q]) * (std::abs(h_abl) + std::abs(h_q) + L_);
    if (e_abl[p] * vol_[p] >= need - 1e-9 * scale) return true;
  }
  return false;
}

StepperResult Stepper::run(std::int64_t steps, double dt, double t_last, bool stop, double lo, double hi, double* T,
                           double* E, double* chi, double* mdot, double* rho, double* ledger, double& t,
                           std::int64_t& step_index, const double* I0, double* q_laser, const std::uint8_t* clamped,
                           double* e_abl, const Collectives* col) {
  const std::size_t n = static_cast<std::size_t>(n_), nc = static_cast<std::size_t>(nr_ * n_);
  const std::size_t nf = fronts_.size();
  if (ablation_ && (!clamped || !e_abl)) throw std::invalid_argument("stage: ablation needs clamped and e_abl");
  clamped_ = clamped;
  // the state in two sets of buffers: a step is computed into the other set and taken by
  // swapping the two (a rejected step leaves the state as it was); copied back at the end
  State* cur = &state_[0];
  State* nxt = &state_[1];
  for (State* st : {cur, nxt}) {
    st->T.resize(n), st->E.resize(n), st->chi.resize(nc), st->rho.resize(n), st->mdot.resize(n), st->qlas.resize(n);
    st->e_abl.resize(ablation_ ? n : 0);
    for (std::size_t i = 0; i < n; ++i)
      if (!alive_[i]) st->mdot[i] = 0.0;  // the gas flux writes the live particles only
  }
  std::copy(T, T + n, cur->T.begin());
  std::copy(E, E + n, cur->E.begin());
  std::copy(chi, chi + nc, cur->chi.begin());
  density(cur->chi.data(), cur->rho.data());  // the state's rho (then each step's)
  rho_dot_.resize(n), chi2_.resize(nc), dEdt1_.resize(n), dEdt2_.resize(n), T_1_.resize(n), rho2_.resize(n);
  e_scratch_.resize(ablation_ ? n : 0);
  if (ablation_)  // (in every buffer: energy_update writes the held fronts' accounts only)
    for (double* dst : {cur->e_abl.data(), nxt->e_abl.data(), e_scratch_.data()}) std::copy(e_abl, e_abl + n, dst);
  StepperResult res;
  auto copy_out = [&]() {  // the committed state into the caller's arrays
    if (res.done == 0) return;
    std::copy(cur->T.begin(), cur->T.end(), T);
    std::copy(cur->E.begin(), cur->E.end(), E);
    std::copy(cur->chi.begin(), cur->chi.end(), chi);
    std::copy(cur->mdot.begin(), cur->mdot.end(), mdot);
    std::copy(cur->rho.begin(), cur->rho.end(), rho);
    if (q_laser) std::copy(cur->qlas.begin(), cur->qlas.end(), q_laser);
    if (ablation_) std::copy(cur->e_abl.begin(), cur->e_abl.end(), e_abl);
  };
  for (std::int64_t k = 0; k < steps; ++k) {
    const double tk = t;
    const double t_next = tk + dt;
    const double *Tc = cur->T.data(), *Ec = cur->E.data(), *chic = cur->chi.data(), *rho0 = cur->rho.data();
    const double* ec = ablation_ ? cur->e_abl.data() : nullptr;
    double *T1 = nxt->T.data(), *E1 = nxt->E.data(), *chi1 = nxt->chi.data(), *rho1 = nxt->rho.data();
    double* e1 = ablation_ ? nxt->e_abl.data() : nullptr;
    mdot_out_ = nxt->mdot.data(), qlas_out_ = nxt->qlas.data();  // the last stage's fields
    // the laser's intensity at the fronts for this step's stages
    const double* I_1 = laser_ && I0 ? I0 + (heun_ ? 2 * k : k) * nf : nullptr;
    const double* I_2 = laser_ && I0 && heun_ ? I0 + (2 * k + 1) * nf : nullptr;
    kinetics(chic, Tc, dt, chi1);
    density_rate(chi1, rho0, dt, rho1, rho_dot_.data());
    rates(Tc, rho0, rho_dot_.data(), tk, I_1, dEdt1_.data(), terms_[0]);
    const double* d1 = dEdt1_.data();
    parallel_for(n_, [&](std::int64_t i) { E1[i] = Ec[i] + dt * d1[i]; });
    if (!heun_) {
      energy_update(Ec, Tc, E1, rho1, t_next, ec, e1, T1, dterms_);
    } else {
      energy_update(Ec, Tc, E1, rho1, t_next, ec, e_scratch_.data(), T_1_.data(), dterms_scratch_);
      if (col) col->exchange({T_1_.data()});  // the ghosts' T_1 from their owners
      kinetics(chic, T_1_.data(), dt, chi2_.data());
      density_rate(chi2_.data(), rho0, dt, rho2_.data(), rho_dot_.data());
      rates(T_1_.data(), rho1, rho_dot_.data(), t_next, I_2, dEdt2_.data(), terms_[1]);
      const double *c2 = chi2_.data(), *d2 = dEdt2_.data();
      const std::int64_t ncs = static_cast<std::int64_t>(nc);
      parallel_for(ncs, [&](std::int64_t q) { chi1[q] = 0.5 * (chi1[q] + c2[q]); });
      density(chi1, rho1);
      const double hdt = 0.5 * dt;
      parallel_for(n_, [&](std::int64_t i) { E1[i] = Ec[i] + hdt * (d1[i] + d2[i]); });
      energy_update(Ec, Tc, E1, rho1, t_next, ec, e1, T1, dterms_);
    }
    // the blow-up check (diagnostics._check_finite) on this rank's live particles, before the
    // step is taken; the range of their temperatures; whether an ablation front may change
    // (the lowest bad index, maxima and minima: the same whatever the threads)
    std::int64_t first = n_;
    double tmax = -std::numeric_limits<double>::infinity(), tmin = std::numeric_limits<double>::infinity();
    const std::uint8_t *const alive = alive_.data(), *const owned = owned_.data();
    if (threaded(n_)) {
#pragma omp parallel reduction(min : first, tmin) reduction(max : tmax)
      {
        std::int64_t lo_t, hi_t;
        thread_range(n_, lo_t, hi_t);
        check_range(lo_t, hi_t, T1, alive, owned, first, tmin, tmax);
      }
    } else {
      check_range(0, n_, T1, alive, owned, first, tmin, tmax);
    }
    const std::int64_t bad = first < n_ ? first : -1;
    const bool event = bad < 0 && ablation_event(T1, rho1, e1);
    // the exact sums of the stages' powers and dE_D, and the maxima, over every rank
    const int stages = heun_ ? 2 : 1;
    std::vector<const std::vector<double>*>& lists = lists_;
    lists.clear();
    for (int q = 0; q < stages; ++q)
      for (const auto* v : {&terms_[q].in, &terms_[q].lost, &terms_[q].gas, &terms_[q].laser, &terms_[q].dir})
        lists.push_back(v);
    lists.push_back(&dterms_);
    double mx[4] = {bad >= 0 ? 1.0 : -1.0, event ? 1.0 : -1.0, tmax, -tmin};
    double sums[11];
    if (col) {
      col->reduce(lists, mx, 4, sums);
    } else {
      for (std::size_t q = 0; q < lists.size(); ++q)
        sums[q] = exact_sum(lists[q]->data(), static_cast<std::int64_t>(lists[q]->size()));
    }
    if (mx[0] > 0.0) {  // some rank blew up: every rank stops (the first bad particle: Python's)
      res.status = 1, res.bad = bad, res.T_bad = bad >= 0 ? T1[bad] : 0.0, res.hottest = mx[2];
      copy_out();
      return res;
    }
    Powers P = powers(sums, terms_[0].volume);
    if (heun_) {
      const Powers P2 = powers(sums + 5, terms_[1].volume);
      P = Powers{0.5 * (P.in + P2.in), 0.5 * (P.lost + P2.lost), 0.5 * (P.gas + P2.gas), 0.5 * (P.laser + P2.laser),
                 0.5 * (P.dirichlet + P2.dirichlet)};
    }
    const double dE_D = sums[5 * stages];
    tmax = mx[2], tmin = -mx[3];
    std::swap(cur, nxt);  // commit
    const bool last_step = k == steps - 1 && !std::isnan(t_last);
    t = last_step ? t_last : (tk == static_cast<double>(step_index) * dt ? static_cast<double>(step_index + 1) * dt
                                                                         : tk + dt);
    ++step_index;
    ledger[0] += dt * (P.in + P.dirichlet) + dE_D;
    ledger[1] += dt * P.lost;
    ledger[2] += dt * P.gas;
    ledger[3] += dt * P.laser;
    ++res.done;
    res.Tmax = tmax, res.Tmin = tmin;
    if (col) {  // the ghosts take their owners' values
      if (ablation_) col->exchange({cur->T.data(), cur->e_abl.data()});
      else col->exchange({cur->T.data()});
    }
    if (mx[1] > 0.0) {  // an ablation front may change somewhere: Simulation.ablate acts
      res.status = 3;
      break;
    }
    if (stop && (tmax > hi || tmin < lo)) {
      res.status = 2;
      break;
    }
  }
  copy_out();
  return res;
}

}  // namespace msph
