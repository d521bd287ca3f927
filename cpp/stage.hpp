// The whole time step in the core: kinetics, mixture properties, conduction, the heat of the
// flux faces and the laser, the gas along the columns, the energy update and T from E with the
// ablation fronts held at T_abl, the ledger's exact sums and the blow-up check, for a run of
// steps in one call (PHYSICS.md §7.1, eq. 1 in conservative form; the same step as
// msph.solver.Simulation.step).
//
// It composes the loops the Python stage calls one by one (physics_terms.hpp, the conduction
// operator) in the same order, on the same values, with the same elementwise arithmetic
// (-ffp-contract=off), so its results are those of the Python stage bit for bit
// (tests/test_stage.py runs both).
//
// What it covers is decided by the Python layer (msph.solver.stage.unsupported; everything
// else takes the Python stage): one material on a uniform lattice whose principal axes lie
// along the body's, eta = 0, on any number of MPI ranks (the halo exchanges and reductions
// stay the Python layer's, called back: Collectives), with the laser (its intensity at the
// column fronts given per stage by the Python layer) and ablation -- but not the ablation
// criterion's actions: a run of steps stops after a step where a front may reach the
// criterion, fall back or be removed, and Simulation.ablate acts in Python.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "conduction.hpp"
#include "physics_terms.hpp"

namespace msph {

// A property table the stage owns (nodes, values, primitive at the nodes, slopes): m == 1 a
// constant (Table's convention).
struct OwnedTable {
  std::vector<double> T, v, cum, slope;
  OwnedTable() = default;
  OwnedTable(std::vector<double> nodes, std::vector<double> values, std::vector<double> primitive);
  Table view() const;
};

// One Arrhenius reaction (PHYSICS.md §3.1) and its share of the density change.
struct Reaction {
  double drho, A, E, m, n, T_onset;
};

// What the stage needs from the ranks of an MPI run (the Python layer's communication; the
// core has no MPI): exchange(arrays) gives the ghosts of each per-particle array their
// owners' values; reduce(lists, mx, nmx, sums) the exactly rounded sum over every rank of the
// terms in each list (sums[q] for lists[q]) and the element-wise maximum of mx (in place).
struct Collectives {
  std::function<void(std::vector<double*>)> exchange;
  std::function<void(const std::vector<const std::vector<double>*>&, double*, int, double*)> reduce;
};

// What one call of Stepper::run did.
struct StepperResult {
  std::int64_t done = 0;   // steps completed (and committed)
  int status = 0;          // 0: all steps; 1: the next step blew up (not committed); 2: stopped
                           // after a step whose temperatures left [lo, hi]; 3: stopped after a
                           // step where an ablation front may change (Simulation.ablate to act)
  std::int64_t bad = -1;   // status 1: the first particle out of 0 < T <= 1e5 K
  double T_bad = 0.0;      // its temperature
  double hottest = 0.0;    // the highest finite temperature of that (rejected) state
  double Tmax = 0.0, Tmin = 0.0;  // of the last committed state (the live particles)
};

class Stepper {
 public:
  // cond: the conduction operator (assembled; its n particles are the stage's), nr reactions;
  // heun: the RK2 scheme (else forward Euler).
  Stepper(const LatticeConduction& cond, std::int64_t nr, bool heun);

  // The material: props[9] (cp_v, cp_c, k_v1..3, k_c1..3, h_g: mixture_properties' order),
  // the enthalpy model (cp_v and cp_c with primitives; h_ref_v, h_ref_c, T_ref, rho_v,
  // rho_c), the emissivities of the two phases, the reactions, R.
  void set_material(std::vector<OwnedTable> props, OwnedTable cp_v, OwnedTable cp_c, const double* scalars,
                    OwnedTable eps_v, OwnedTable eps_c, std::vector<Reaction> reactions, double R_gas);
  // vol: cell volumes (m^3; per m or m^2 in 2-D/1-D); area: lateral area of each particle's
  // column; dirichlet: prescribed-temperature particles; the columns (order o, last: o[k]
  // ends its column, ncols columns) as msph.physics.columns holds them.
  // alive: the particles not removed by ablation; owned: those this rank computes (the
  // others are ghosts: their values come from their owners, Collectives::exchange).
  void set_geometry(const double* vol, const double* area, const std::uint8_t* dirichlet, const std::uint8_t* alive,
                    const std::uint8_t* owned, const std::int64_t* o, const std::uint8_t* last, std::int64_t m,
                    std::int64_t ncols);
  // The laser (PHYSICS.md §4): mode 1 surface (the absorbed a I0 through the front slots),
  // 2 volume (Beer-Lambert down the columns); the absorptance and extinction of the phases.
  void set_laser(int mode, OwnedTable a_v, OwnedTable a_c, OwnedTable mu_v, OwnedTable mu_c);
  // Ablation (PHYSICS.md §6): T_abl, tau_max (NaN: none), L; per particle the volume it keeps
  // as a front (cut) and whether a particle lies behind it in its column (has_next).
  void set_ablation(double T_abl, double tau_max, double L, std::vector<double> cut,
                    std::vector<std::uint8_t> has_next);
  // Prescribed temperatures: per face (2d) T_b(t) or none (has 0); per group its particles
  // and T_b(t) (msph.physics.boundary: a particle on two such faces takes the first's).
  void set_dirichlet(std::vector<OwnedTable> face_T, std::vector<std::uint8_t> has_face_T,
                     std::vector<std::vector<std::int64_t>> group_ids, std::vector<OwnedTable> group_T);
  // The flux faces' slots (msph.physics.boundary.Boundary.slots): particle, face, area,
  // h_conv, T_inf, radiation, targets (ns x R, -1 past the last); per face (2d) its flux q_in(t)
  // or none; per axis the face fractions (R_a x d, fraction_rows R_a); sigma: the
  // Stefan-Boltzmann constant; kaxis[b]: the principal axis along body
  // axis b (the body's axes are principal axes: K_bb = k_kaxis[b] exactly).
  void set_slots(std::vector<std::int64_t> particle, std::vector<std::int64_t> face, std::vector<double> area,
                 std::vector<double> h_conv, std::vector<double> T_inf, std::vector<std::uint8_t> radiation,
                 std::vector<std::int64_t> targets, int R, std::vector<OwnedTable> flux,
                 std::vector<std::uint8_t> has_flux, std::vector<std::vector<double>> fractions,
                 std::vector<int> fraction_rows, std::vector<int> kaxis, double sigma);

  // Up to `steps` steps of dt from the state (T, E, chi (nr x n), updated in place, with mdot
  // and rho of the last committed step written), the clock t after step_index steps, the ledger
  // (E_in, E_lost, E_gas, E_laser) likewise. The last step ends at t_last if t_last is not NaN
  // (a run's shorter last step), else the clock reads (k + 1) dt after k steps of this dt.
  // stop: stop after a step whose live temperatures leave [lo, hi]. With a laser, I0 holds
  // the intensity at the column fronts (in their order) for every stage of every step (Euler
  // one row per step, Heun two: at t and t + dt), and q_laser (n) the absorbed power density
  // of the last stage. With ablation: clamped (n) the fronts held at T_abl, e_abl (n) their
  // accounts (updated). col: the ranks of an MPI run (null: one rank).
  StepperResult run(std::int64_t steps, double dt, double t_last, bool stop, double lo, double hi, double* T,
                    double* E, double* chi, double* mdot, double* rho, double* ledger, double& t,
                    std::int64_t& step_index, const double* I0, double* q_laser, const std::uint8_t* clamped,
                    double* e_abl, const Collectives* col = nullptr);

  std::int64_t front_count() const { return static_cast<std::int64_t>(fronts_.size()); }
  bool heun() const { return heun_; }

 private:
  struct Powers {  // the surface powers of a stage (W): in, lost, gas, laser, prescribed
    double in, lost, gas, laser, dirichlet;
  };
  void density(const double* chi, double* rho) const;
  // rho, and drho/dt = (rho - rho0) / dt unless rho0 is null (rho_dot then unused)
  void density_rate(const double* chi, const double* rho0, double dt, double* rho, double* rho_dot) const;
  void kinetics(const double* chi, const double* T, double dt, double* chi_out) const;
  struct Terms {  // this rank's terms of a stage's surface powers (their exact sums: Powers)
    std::vector<double> in, lost, gas, laser, dir;
    bool volume = false;  // the laser absorbed in the volume this stage
  };
  void rates(const double* T, const double* rho, const double* rho_dot, double t, const double* I0, double* dEdt,
             Terms& out);
  static Powers powers(const double* sums, bool volume);
  void deposit(const double* kp);
  double mixed(const OwnedTable& v, const OwnedTable& c, double T, double rho) const;
  void energy_update(const double* E_state, const double* T_state, double* E_new, const double* rho_new,
                     double t_new, const double* e_abl, double* e_abl_new, double* T_out, std::vector<double>& dterms);
  bool ablation_event(const double* T, const double* rho, const double* e_abl) const;

  const LatticeConduction& cond_;
  std::int64_t n_, nr_;
  int d_;
  bool heun_;
  // material
  std::vector<OwnedTable> props_;
  std::vector<Table> prop_views_;
  OwnedTable cp_v_, cp_c_, eps_v_, eps_c_;
  Decomposition dec_{};
  std::vector<Reaction> reactions_;
  std::vector<double> drho_;  // the reactions' drho
  double R_gas_ = 0.0;
  // geometry
  std::vector<double> vol_, area_;
  std::vector<std::uint8_t> dirichlet_, alive_, hold_, owned_;  // hold: not advanced (prescribed, removed)
  std::vector<std::int64_t> hold_ids_;  // the held particles
  std::vector<std::int64_t> dir_ids_;  // the prescribed-temperature particles, ascending
  std::vector<std::int64_t> col_o_, fronts_, front_pos_;  // fronts_ in column order; front_pos_: index or -1
  std::vector<std::uint8_t> col_last_;
  std::int64_t ncols_ = 0;
  std::vector<OwnedTable> face_T_, group_T_;
  std::vector<std::uint8_t> has_face_T_;
  std::vector<std::vector<std::int64_t>> group_ids_;
  // slots
  std::vector<std::int64_t> s_particle_, s_face_, s_targets_;
  std::vector<double> s_area_, s_hconv_, s_Tinf_;
  std::vector<std::uint8_t> s_rad_;
  bool any_rad_ = false;
  double sigma_ = 0.0;  // Stefan-Boltzmann constant, W/(m^2 K^4) (msph.physics.material)
  int R_ = 1;
  std::vector<OwnedTable> flux_;
  std::vector<std::uint8_t> has_flux_;
  std::vector<std::vector<double>> fractions_;
  std::vector<int> fraction_rows_, kaxis_;
  // laser
  int laser_ = 0;
  OwnedTable a_v_, a_c_, mu_v_, mu_c_;
  std::vector<double> q_las_, mu_, I_front_, passed_;
  // ablation
  bool ablation_ = false;
  double T_abl_ = 0.0, tau_max_ = 0.0, L_ = 0.0;
  std::vector<double> cut_;
  std::vector<std::uint8_t> has_next_;
  const std::uint8_t* clamped_ = nullptr;  // of the current run
  // the state of a run of steps, twice (the step computed into one, then swapped)
  struct State {
    std::vector<double> T, E, chi, e_abl, rho, mdot, qlas;
  };
  State state_[2];
  double* mdot_out_ = nullptr;  // where rates() writes the gas flux and the laser's power density
  double* qlas_out_ = nullptr;
  std::vector<double> rho_dot_, chi2_, dEdt1_, dEdt2_, T_1_, rho2_, e_scratch_;
  Terms terms_[2];                                 // of the (one or two) stages of a step
  std::vector<double> dterms_, dterms_scratch_;    // of dE_D
  std::vector<const std::vector<double>*> lists_;  // the term lists of a step's reduction
  // scratch (kept between calls)
  std::vector<double> kp_, hg_, Q_, QD_, Qb_, Qg_, mdot_, total_, cols_out_;
  std::vector<std::uint8_t> mark_, skip_;
  std::vector<double> h_in_, h_loss_, net_, given_, tmp_, ED_, Tg_, rg_;
  std::vector<std::int64_t> touched_;
  std::vector<std::int64_t> targets_;  // the slots' targets, each once (Q_b is 0 elsewhere)
};

}  // namespace msph
