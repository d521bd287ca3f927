// MSPH corrected-derivative operators (PHYSICS.md §7, paper eqs. 4-14).
//
// For particle i with neighbours j (itself included) MSPH solves the Taylor system
//     B F = T,   B_IJ = sum_j Phi_I(x_j) Theta_J(x_j) V_j   (11),   T_I = sum_j f_j Phi_I V_j   (13)
// with Phi = [W, grad W, Hess W] and Theta = [1, dx, dx dx^T terms] (10), F the value, the
// gradient and the Hessian of f at x_i (12). The particles do not move, so
//     F_i = B_i^{-1} sum_j Phi_ij V_j f_j
// is a fixed linear map of the neighbour values: its weights are computed once per particle
// and reused for every field and every step (rebuilt only where ablation changes a
// neighbour set or a boundary status).
//
// Boundary constraints (PHYSICS.md §5): a particle may carry up to `dim` directions m_k along
// which the directional derivative is *given* (gamma_k = m_k . grad f, e.g. from a flux
// condition). The gradient unknowns are then written in a frame whose first axes are the m_k
// (Theta's gradient columns and Phi's gradient rows rotated), the known ones move to the
// right-hand side and the matching Phi rows are dropped. The result is again linear:
//     D_i = sum_j w_ij f_j + sum_k c_ik gamma_ik,
// D = [grad f (global frame), Hess f (xx, yy, zz, xy, yz, xz)], stored per neighbour (w) and
// per constraint (c).
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <vector>

#include "kernels.hpp"

namespace msph {

// Index pairs (a, b) of the second-derivative unknowns, in the paper's order (eq. 12).
inline constexpr std::array<std::array<int, 2>, 6> kPairs3{{{0, 0}, {1, 1}, {2, 2}, {0, 1}, {1, 2}, {0, 2}}};
inline constexpr std::array<std::array<int, 2>, 3> kPairs2{{{0, 0}, {1, 1}, {0, 1}}};
inline constexpr std::array<std::array<int, 2>, 1> kPairs1{{{0, 0}}};

inline std::array<int, 2> hess_pair(int dim, int p) {
  return dim == 3 ? kPairs3[p] : dim == 2 ? kPairs2[p] : kPairs1[p];
}

enum class Status : std::int8_t {
  Ok = 0,
  TooFewNeighbours = 1,  // fewer neighbours than unknowns of the Taylor system
  Singular = 2,          // a zero pivot in the LU factorisation of B
  BadConstraints = 3,    // constraint directions (nearly) linearly dependent
  Removed = 4,           // particle removed (ablated)
};

class MsphOperator {
 public:
  // points: n x dim (row-major), volumes: n. Copies its inputs. With gradient_only the full
  // Taylor system is still solved but only the gradient weights are stored (and applied).
  MsphOperator(const double* points, const double* volumes, std::int64_t n, int dim, double h,
               Kernel kernel, bool gradient_only = false);

  int dim() const { return dim_; }
  int ncomp() const { return nstore_; }  // stored: dim gradient [+ dim(dim+1)/2 Hessian]
  bool gradient_only() const { return nstore_ == dim_; }
  std::int64_t size() const { return n_; }
  double h() const { return h_; }
  Kernel kernel() const { return kernel_; }

  // Sets the constraint directions of particle i (count rows of a dim x dim row-major array,
  // normalised here). Takes effect at the next build() / reassemble().
  void set_constraints(std::int64_t i, int count, const double* dirs);

  // Marks particles removed before build() (a full rebuild on a subset, ids unchanged).
  void set_removed(const std::int32_t* ids, std::int64_t m);
  // Marks halo (ghost) particles before build(): copies of another MPI rank's particles,
  // present as neighbours of this rank's own particles. Their neighbour lists are kept (the
  // symmetric relation finds the rows a volume change or a removal affects) but their Taylor
  // systems are not solved: their rows are computed by their owner, and apply() writes 0 there.
  void set_halo(const std::int32_t* ids, std::int64_t m);
  const std::vector<std::uint8_t>& halo() const { return halo_; }
  // Lattice stencils (optional, before build()): on a regular lattice of this spacing most
  // particles' neighbourhoods are translates of each other. A particle whose neighbours all
  // sit at integer lattice offsets gets the weights of its *stencil*: the Taylor system solved
  // once for the exact offsets (offset * spacing), the neighbours' volumes and the particle's
  // constraint directions (boundary particles), which identify the stencil. Its stored weights are replaced by the stencil's (they
  // differ from its own by round-off only), and apply() reads the stencil's weights -- a few
  // kB that stay in cache -- instead of its row: far less memory traffic. The choice depends
  // only on the particle's own neighbourhood, so it is the same after a local update as after
  // a full rebuild.
  void set_lattice(const double* spacing);
  std::int64_t stencil_count() const { return static_cast<std::int64_t>(st_len_.size()); }
  const std::vector<std::int32_t>& stencil_of() const { return stencil_of_; }
  // Neighbour search and assembly of every live particle.
  void build();
  // Re-assembles the listed particles (after a change of their constraints).
  void reassemble(const std::int32_t* ids, std::int64_t m);
  // Changes particle volumes (a surface exposed by ablation keeps only the part of its cell
  // inside the body) and re-assembles every live particle that has one of them as a
  // neighbour (V_j enters B, eq. 11); returns those ids (sorted).
  std::vector<std::int32_t> set_volumes(const std::int32_t* ids, const double* volumes, std::int64_t m);
  // Removes particles; recomputes the neighbour lists and weights of exactly the particles
  // whose neighbour set changed; returns those ids (sorted).
  std::vector<std::int32_t> remove(const std::int32_t* ids, std::int64_t m);
  // The live particles that have one of ids (live or removed) as a neighbour, sorted: the
  // union of their neighbour lists (the relation is symmetric; ids themselves included).
  // Removed particles have no list: ask before removing them.
  std::vector<std::int32_t> neighbourhood(const std::int32_t* ids, std::int64_t m) const;

  // out (n x ncomp()) = D for the field f (n). gamma (n x dim, may be null = all zero) holds the
  // constraint values of each particle in the order of its directions. Removed rows are NaN.
  // cross (n, may be null = all): the rows whose mixed second derivatives (xy, yz, xz: the
  // last components) are computed; elsewhere they are 0 -- for a conductivity without cross
  // terms, which does not use them (2-D and 3-D full operators; a third less arithmetic).
  void apply(const double* f, const double* gamma, double* out, const std::uint8_t* cross = nullptr) const;
  // The gradients of m fields at once (no constraints): F (n x m, row-major), out (n x m x dim).
  // One pass over the neighbour lists reads each weight once for all m fields; per field the
  // sums are those of apply() in the same order, so the results are bitwise identical.
  // rows (optional): only these particles, out (nrows x m x dim).
  void apply_gradients(const double* F, int m, double* out, const std::int64_t* rows = nullptr,
                       std::int64_t nrows = 0) const;
  // apply(f) (no gamma) with this operator and apply_gradients(F, m) with g in one pass over the
  // neighbour rows, the same bits as the two calls. g: a gradient-only operator whose rows are
  // this operator's (same_rows(g): checked by the caller after every build or update).
  void apply_fused(const double* f, const MsphOperator& g, const double* F, int m, double* D, double* G) const;
  bool same_rows(const MsphOperator& g) const;
  // out (n) = trace of the Hessian (the Laplacian).
  void apply_laplacian(const double* f, const double* gamma, double* out) const;

  // Read access for Python and diagnostics.
  const std::vector<std::int32_t>& row_len() const { return row_len_; }
  const std::vector<std::int64_t>& row_start() const { return row_start_; }
  const std::vector<std::int32_t>& indices() const { return nbr_; }
  const std::vector<double>& weights() const { return w_; }
  const std::vector<double>& constraint_weights() const { return cw_; }
  const std::vector<std::int8_t>& constraint_count() const { return ncon_; }
  const std::vector<double>& constraint_dirs() const { return cdir_; }
  const std::vector<std::int8_t>& status() const { return status_; }
  const std::vector<double>& condition() const { return cond_; }
  const std::vector<std::uint8_t>& alive() const { return alive_; }
  std::size_t storage_bytes() const;
  struct StencilView;  // what the apply kernels read of the stencils

 private:
  StencilView stencil_view() const;
  void assemble(std::int64_t i);
  const std::int32_t* stencils() const { return stencil_of_.empty() ? nullptr : stencil_of_.data(); }

  // Weights of a Taylor system: neighbour offsets dx (len x dim), volumes, constraint
  // directions (c rows); writes wrow (len x nstore), cw (dim x nstore), status and cond.
  void solve_weights(std::int64_t len, const double* dx, const double* vols, int c,
                     const double* dirs, double* wrow, double* cw, std::int8_t& status,
                     double& cond) const;
  // Serial: stencil lookup/creation for the listed rows (after their assembly).
  void classify(const std::int32_t* ids, std::int64_t m);

  std::int64_t n_;
  int dim_, nh_, ncomp_, nsys_, nstore_;
  double h_;
  Kernel kernel_;
  std::vector<double> x_, vol_;
  std::vector<std::uint8_t> alive_;
  std::vector<std::uint8_t> halo_;  // 1: ghost row, not assembled (set_halo)
  // Neighbour rows: row i occupies [row_start_[i], row_start_[i] + row_len_[i]); rows only
  // shrink (ablation removes particles), so the capacity of the first build is kept.
  std::vector<std::int64_t> row_start_;
  std::vector<std::int32_t> row_len_;
  std::vector<std::int32_t> nbr_;
  std::vector<double> w_;  // (capacity x nstore)
  std::vector<std::int8_t> ncon_;
  std::vector<double> cdir_;  // n x dim x dim
  std::vector<double> cw_;    // n x dim x nstore
  std::vector<std::int8_t> status_;
  std::vector<double> cond_;  // 1-norm condition number of the (scaled) Taylor system
  // lattice stencils (empty spacing_: off)
  std::vector<double> spacing_;
  std::vector<std::int32_t> stencil_of_;  // n, -1: own weights
  std::vector<double> st_w_;              // concatenated stencil weights (len x nstore each)
  std::vector<std::int64_t> st_start_;    // start of stencil k in st_w_ (in neighbours)
  std::vector<std::int32_t> st_len_;
  std::vector<double> st_cw_;  // constraint weights (dim x nstore) per stencil
  std::map<std::vector<std::int64_t>, std::int32_t> st_index_;  // key -> stencil id
  // Point-symmetric stencils (every offset o has its mirror -o with the same volume; the
  // interior of a lattice): their weights are made exactly odd (gradient) / even (Hessian)
  // under o -> -o, w(-o) = -/+ w(o), and apply() sums each mirror pair once:
  //     w(o) f(x+o) + w(-o) f(x-o) = w(o) [f(x+o) -/+ f(x-o)],
  // half the multiplications and weight loads of the row.
  std::vector<std::int32_t> st_npairs_;      // per stencil; -1: not point-symmetric
  std::vector<std::int64_t> st_pair_start_;  // start of its pairs in st_pairs_
  std::vector<std::int32_t> st_pairs_;       // (s, mirror of s) row positions, s < mirror
  std::vector<std::int32_t> st_centre_;      // row position of the zero offset, -1 none
  // Finds the mirror pairs of a new stencil (offsets packed as in its key), symmetrises its
  // weights w (len x nstore) and records the pairs; leaves it unpaired if not symmetric.
  void pair_stencil(const std::vector<std::int64_t>& key, std::int64_t len, int ncon, double* w);
};

}  // namespace msph
