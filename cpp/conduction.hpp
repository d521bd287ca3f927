// Conduction in flux form on a particle lattice (PHYSICS.md §7.1): pairwise antisymmetric
// exchanges built from the interior MSPH second-derivative stencil.
//
// For the interior of a regular lattice MSPH gives, for constant K, the stencil
//     K : Hess T (x_i) = sum_o (K : W(o)) (T(x_i + o) - T(x_i))        (W(o): d x d, 1/m^2)
// (the weights of the constant and linear terms vanish: the stencil reproduces quadratics).
// Multiplied by the particle volume V_i this is a sum of pair exchanges
//     V_i rho_i cp_i dT_i/dt = sum_j Q_ij,   Q_ij = G_ij (T_j - T_i),   G_ij = V W(o_ij) : K_ij,
// symmetric on the lattice (W(-o) = W(o)), so what leaves i enters j exactly.
//
// Boundaries (box faces and the fronts left by ablation) are handled by folding the stencil:
// a stencil point p outside the body is mirrored into the body through the face plane it
// crossed -- the lateral box faces, and along z the front of its own particle column or the
// back face -- and its weight goes to the pair (i, image of p). On a plane face the fold is
// the mirror extension of the field: it keeps the pairs symmetric and, with the heat that
// crosses the face deposited near it (see msph.numerics.conduction), reproduces quadratic fields
// exactly. A face with a prescribed temperature T_b folds oddly: T(p) = 2 T_b - T(image), so
// the row also exchanges with the face value T_b ("couplings"). Where folds are not mirror
// symmetric (column fronts at different depths, a crater; plies whose principal axes are not
// along a face), each principal component of the pair weight is the larger of what the two rows
// see, G_ij,a = max(G^(i)_ij,a, G^(j)_ji,a): symmetric, hence conservative, and never less
// diffusive than either view (the average has growing modes with rotated plies at faces; the
// larger view had none in any case tried). The views are compared per weight class (one
// stencil offset up to mirror images): a particle on a symmetry plane reaches a partner and
// its mirror image through terms of one class, so a quarter domain takes the same maxima as
// the full domain (tests/test_ablation_columns.py: equal to round-off, crater included).
// Walks fold through box faces before column tops and crater walls, for the same reason: an
// adiabatic box face is a symmetry plane, what lies beyond it is the body's mirror image.
//
// Pair conductances (jumps): for each principal axis a of the material (common rotation R),
// the harmonic mean of k_a along the pair's segment through the lattice cells it crosses,
//     kh_a = 1 / sum_c alpha_c / k_a(c),   sum_c alpha_c = 1,
// so a layered body in steady state (series resistances) is reproduced exactly (with layers
// whose interfaces lie on particle planes, by half cells: use_halves below); then
// K_ij : W = sum_a kh_a W'_a with W'_a = (R^T W R)_aa (plies turned by other than quarter
// turns add K'_12 w12, w12 = 2 (R^T W R)_12, with its own path mean: use_mixed below). MSPH
// weights are not all positive; a
// component with W'_a < 0 takes at most (1 + cap) times the smallest k_a in the supports of
// i and j. Without the cap, thin layers or rough conductivity fields give the assembled
// operator growing modes (measured); with it no growing mode was found for any conductivity
// field tried, and smooth fields (a contrast below 1 + cap within a support) are not touched.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <unordered_map>
#include <tuple>
#include <utility>
#include <vector>

namespace msph {

// A hash of the integer keys of the assembly (term lists, local surroundings): FNV-1a over
// the values (lookups only; nothing depends on an order of the table).
struct KeyHash {
  std::size_t operator()(const std::vector<std::int64_t>& key) const noexcept {
    std::uint64_t h = 1469598103934665603ull;
    for (std::int64_t v : key) {
      h ^= static_cast<std::uint64_t>(v);
      h *= 1099511628211ull;
    }
    return static_cast<std::size_t>(h ^ (h >> 29));
  }
};

struct GeneralTerms;  // a class's term list, as the blocks read it (conduction_apply.cpp)

class LatticeConduction {
 public:
  // d: dimension; gshape: global lattice nodes per axis (depth last); wlo, wshape: this
  // window's first global node and nodes per axis (all of z); spacing: m per axis.
  // offsets (n_off x d) and weights (n_off x 3, W'_a of each offset in 1/m^2): the interior
  // stencil without its centre. face_odd (2d: axis-major, min side first): 1 for a face with
  // a prescribed temperature (odd fold), 0 otherwise. cap: see the header comment.
  LatticeConduction(int d, const std::int64_t* gshape, const std::int64_t* wlo, const std::int64_t* wshape,
                    const double* spacing, const std::int32_t* offsets, const double* weights, int n_off,
                    const std::int8_t* face_odd, double cap);

  int dim() const { return d_; }
  std::int64_t size() const { return n_; }
  // Geometry: the z index of the first live node of every global column (gshape[d-1]: empty);
  // the particles held at a prescribed temperature (window); volumes (window).
  void set_fronts(const std::int32_t* fronts);
  void set_dirichlet(const std::uint8_t* dirichlet);
  void set_volumes(const double* volumes);
  // The rows apply() computes (default: every assembled row; e.g. a rank's own particles).
  void set_active(const std::uint8_t* active);
  // Layered bodies (call before build): path means by half cells along z. Then set_halves()
  // gives, per stage, the conductivities of the front (smaller z) half of each cell k_lo (n x 3;
  // apply's k is the back half's), which cells are split (their halves differ: a particle on
  // an interface) and the contact resistance at a split cell's centre plane (m^2 K / W). A
  // path's part in a split cell counts each half with its own k, a part lying in the centre
  // plane the mean of the two (side by side), and a path through the front half crosses the
  // contact plane (its z component adds Rc / L_z): a steady layered wall is then exact at
  // every particle, the interface particles (their T is that of the back side) included.
  void use_halves();
  void set_halves(const double* k_lo, const std::uint8_t* split, const double* Rc);
  // Layered and graded bodies (after use_halves): static factors f_lo, f_hi (n x 3) of each
  // half cell's conductivities that the cap is to ignore -- the structure of the body (the
  // stretch of a mapped lattice, msph.numerics.geometry.DepthMap, and a layer's own in-plane
  // conductivity), not a roughness of k. row_minima's kmin is then the smallest k / f over
  // the support, and a component with W'_a < 0 takes at most (1 + cap) kmin F_a, F_a the path
  // mean of f_a alone: a k that is f times a uniform field is never capped. f = 1 on an axis
  // keeps the plain cap there (msph.solver.Simulation._cap_factors).
  void set_stretch(const double* f_lo, const double* f_hi);
  // Plies whose angles are not quarter turns of the frame's (call use_mixed before build):
  // each cell's tensor in the frame of the principal axes has an in-plane off-diagonal
  // component K_12, and K : W = sum_a K_aa W'_a + K_12 w12 with w12 = 2 W'_12 (per offset,
  // 1/m^2; W'_12 = (R^T W R)_12). set_mixed() gives, per stage (before row_minima), K_12 of
  // every cell (its back half) and of the front halves (k12_lo: read at split cells only).
  // A path's K_12 is its arithmetic mean A_12 (by half cells at split cells) times
  // sqrt(H_11 H_22 / (A_11 A_22)), H the harmonic and A the arithmetic means of K_11 and K_22
  // along the path: every pair's in-plane mean tensor [[H_11, K_12], [K_12, H_22]] is then
  // positive semidefinite like the cells' own (harmonic means alone with the arithmetic K_12
  // are not: a 0-degree ply of contrast 100 beside a 45-degree one), and where the path's
  // cells agree it is exactly their K_12. No cap acts on it (see numerics.md).
  void use_mixed(const double* w12);
  void set_mixed(const double* k12, const double* k12_lo);
  bool mixed() const { return mixed_; }
  int offset_count() const { return n_off_; }
  // Assembles every row; update() re-assembles the rows whose terms can have changed after
  // the fronts of the listed global columns moved (and their partners), and returns them.
  void build();
  std::vector<std::int32_t> update(const std::int32_t* columns, std::int64_t m);

  // Per row and principal axis: the smallest k over the box of the stencil's reach around it
  // (it holds every cell the row reads: itself, its partners, their paths); uniform (may be
  // null): 1 where all of them have the row's k, 2 if moreover the cap cannot act on any of
  // its terms (apply: three weighted sums). Only the principal axes some term weighs are
  // compared and given a kmin (read_axes; 1-D and 2-D bodies: the axes along the body): an
  // axis that no row reads has kmin NaN -- except in layered, graded or mixed-ply bodies,
  // whose minima take all three.
  // Incremental: only the rows near cells whose k (or liveness) changed since the last call
  // are recomputed; the results equal a full computation exactly.
  // Mixed plies (use_mixed): uniform moreover needs K_12 of every cell (both halves) equal
  // to the row's.
  void row_minima(const double* k, double* kmin, std::uint8_t* uniform) const;
  // row_minima without its copies: kmin and uniform point to the operator's own results,
  // valid until the next call of either (or a change of the operator)
  void minima(const double* k, const double*& kmin, const std::uint8_t*& uniform) const;
  // whether some term weighs principal axis a (W'_a != 0 for some offset)
  bool read_axis(int a) const { return read_[a] != 0; }
  // whether some row has a prescribed-temperature partner or a coupling to a face temperature
  // (else apply's QD is +0 everywhere)
  bool any_prescribed() const {
    return std::any_of(cls_dir_.begin(), cls_dir_.end(), [](std::uint8_t x) { return x != 0; });
  }
  // f: prod(shape) x nc values (nc per lattice node); from (optional): filter these instead,
  // f their filtered copy
  void box_filter(std::vector<double>& f, const std::int64_t* shape, const std::int64_t* r, double sign,
                  int nc = 3, const std::vector<double>* from = nullptr) const;
  // row_minima's passes (conduction_apply.cpp): the change scan, the filters' inputs and the
  // results over the box of rows that can change (MinimaBox), each on a thread's range
  struct MinimaBox {
    std::int64_t ilo[3], olo[3], ohi[3], shape[3], size;  // inputs from ilo (shape), rows olo..ohi
    int nc, ax[3];  // the principal axes compared (ax[0 .. nc-1]): lo, hi, lo2 hold nc per node
    std::int64_t window(const std::int64_t* x, int d, const std::int64_t* stride) const;
  };
  void minima_scan(const double* k, bool first, const int* ax, int nc, std::int64_t* lo_c, std::int64_t* hi_c,
                   bool* any) const;
  void minima_fill(const MinimaBox& b, double* lo, double* hi, double* lp, double* m12) const;
  // minima_out's part: every result from lo, hi, lo2 (all); kmin and the "same" flags from lo
  // and hi (same); uniform from the kept "same" flags and lo2 (flags)
  enum class MinimaPart { all, same, flags };
  void minima_out(const MinimaBox& b, const double* k, const double* lo, const double* hi, const double* lo2,
                  const double* lp, const double* m12, MinimaPart part = MinimaPart::all) const;
  void minima_lo2_fill(const MinimaBox& b, double* lo2) const;
  void components(std::int64_t t, std::int32_t c, std::int64_t i, const double* k, const double* rk,
                  const double* kmin, bool flat,
                  double cap, double* ga) const;
  // Q (n): sum_j Q_ij + couplings with the prescribed face temperatures Tface (2d values),
  // QD (n): the part of Q exchanged with prescribed-temperature particles and faces.
  // k, kmin (n x 3). Rows not assembled get 0.
  // uniform (may be null): from row_minima; such rows skip the path means (exactly k).
  void apply(const double* T, const double* k, const double* kmin, const std::uint8_t* uniform, const double* Tface,
             double* Q, double* QD) const;
  // Gershgorin-type rate bound per row: sum over terms of |scale| sum_a max(W'_a, 0) kmax_a / V_i,
  // kmax of row i at kmax + i * stride (stride 0: one kmax for all rows, 3: one per row); with
  // mixed plies kmax has a fourth value, a bound on |K_12|, which adds |scale| |w12| kmax_12
  // (stride 0 or 4).
  void positive_rate(const double* kmax, std::int64_t stride, double* out) const;
  // The assembled exchange matrix for the given k, kmin: COO triplets (row, col, value) with
  // sum_j L_ij T_j = Q_i for T with zero face temperatures (couplings only on the diagonal).
  void matrix(const double* k, const double* kmin, std::vector<std::int64_t>& rows,
              std::vector<std::int64_t>& cols, std::vector<double>& vals) const;

  const std::vector<std::uint8_t>& assembled() const { return assembled_; }
  const std::vector<std::int32_t>& row_class() const { return row_class_; }
  std::int64_t class_count() const { return static_cast<std::int64_t>(cls_start_.size()) - 1; }
  std::int64_t term_count() const { return static_cast<std::int64_t>(t_dj_.size()); }
  // Rows with a pair whose two rows see it differently (two views, see above).
  const std::vector<std::uint8_t>& averaged() const { return averaged_; }
  std::size_t storage_bytes() const;
  // apply's last call, for tests: its general blocks (path means) along columns, across
  // columns, and 1 if they read the transposed copies (the same operations, other loads)
  std::array<std::int64_t, 3> general_blocks() const { return {blocks_[0], blocks_[1], blocks_[2]}; }
  // The terms of row i as raw_terms computes them (before sharing and averaging), for tests:
  // (partner or -1 - face, offset index, scale, cells, alphas) per term.
  std::vector<std::tuple<std::int64_t, std::int32_t, double, std::vector<std::int64_t>, std::vector<double>>>
  debug_terms(std::int64_t i) const;

 private:
  // one term of a row before sharing: partner (window index, or -1 - face for a coupling),
  // offset index, path cells (window indices, sorted) and alphas, scale
  struct Raw {
    std::int64_t j;
    std::int32_t k;
    std::vector<std::int64_t> cells;
    std::vector<double> alpha;
    std::vector<double> lo, hi, on;  // the parts of alpha in the front / back half / the centre plane
    double scale;
  };
  bool inside(const std::int64_t* q) const;  // a global node of the body (not ablated)
  bool walk(const std::int64_t* g, int k, std::int64_t* image, double* sign,
            std::vector<std::pair<int, double>>& couplings,
            std::vector<std::tuple<std::int64_t, std::int64_t, int>>& cells) const;
  std::int64_t window_index(const std::int64_t* gp) const;
  bool complete(std::int64_t i) const;
  std::vector<Raw> raw_terms(std::int64_t i) const;
  struct RawMemo {  // raw terms relative to their row, per narrow local key
    std::vector<std::int32_t> key_of;  // per particle, -1: not needed
    std::vector<std::vector<Raw>> terms;
  };
  std::vector<std::int64_t> local_key(std::int64_t i, int times) const;
  const std::vector<Raw>& raw_from(const RawMemo& memo, std::int64_t i) const;
  // a final term: a raw term of the table (the row's own, or its partner's seen from the row:
  // its cells shifted by shift), with its partner j; view 0: a mirror-symmetric pair, 1, 2: the
  // row's / the partner's view of one that is not; group: the row's view group (terms whose
  // components are compared together)
  struct Final {
    const Raw* raw;
    std::int64_t j, shift;
    int view, group;
  };
  std::vector<Final> final_terms(std::int64_t i, const RawMemo& memo, bool& avg) const;
  void assemble(const std::vector<std::int64_t>& rows);
  std::int32_t intern(std::int64_t i, const std::vector<Final>& terms);
  bool term_conductance(std::int64_t t, double scale, const double* ga, double (&view)[3][4], double& g) const;
  double mixed_mean(std::int64_t t, std::int32_t c, std::int64_t i, const double* k, const double* rk,
                    bool flat) const;
  int ncomp() const { return mixed_ ? 4 : 3; }
  // the bits of offset k's weights, the key of its weight class (w12 too with mixed plies)
  std::tuple<std::uint64_t, std::uint64_t, std::uint64_t, std::uint64_t> wclass_bits(std::int32_t k) const;
  void rank_classes();
  std::vector<std::int32_t> wrank_;  // per offset: the rank of its wclass_bits among the distinct ones
  // apply's cold rows (null where none): 1 where every cell of the box of the stencil's reach
  // around the row is live with T bitwise that of the window's last cell
  const std::uint8_t* cold_rows(const double* T) const;
  GeneralTerms class_terms(std::int32_t c) const;  // (conduction_apply.cpp)
  void apply_row(std::int64_t i, const double* T, const double* k, const double* rk, const double* kmin,
                 const std::uint8_t* uniform,
                 const double* Tface, double* Q, double* QD) const;

  int d_;
  std::int64_t n_;
  std::int64_t gshape_[3], wlo_[3], wshape_[3], stride_[3];
  double spacing_[3];
  std::vector<std::int32_t> off_;
  std::vector<double> w_;
  std::vector<std::uint8_t> wmask_;  // n_off x 3: W'_a != 0
  std::uint8_t read_[3] = {0, 0, 0};  // per principal axis: some offset has W'_a != 0
  int n_off_;
  int reach_[3];  // largest |offset| per axis
  // apply's general blocks across columns (rows s = stride_[d - 2] apart) read copies in the
  // transposed window: the last two axes swapped, so that those rows are consecutive (one
  // vector load where a strided block gathers four). tstride_: its strides; across_: the
  // window is wide enough along both axes (more than 4 reaches) for every relative offset of
  // a term to map to one relative offset there (transposed_offset), whatever the row
  bool across_ = false;
  std::int64_t tstride_[3] = {0, 0, 0};
  std::int64_t transposed_offset(std::int64_t rel) const;
  std::int64_t transposed_index(std::int64_t i) const;  // of window index i
  std::int8_t odd_[6];
  double cap_;
  // path of the segment 0 -> o of each offset: cells (relative lattice offsets) and lengths
  std::vector<std::int32_t> path_start_, path_cell_;
  std::vector<std::int64_t> path_num_, path_den_;  // lengths: num / den (den per offset)
  std::vector<std::int8_t> path_half_;  // -1: in the cell's front half, 1: back half, 0: its centre plane
  bool halves_ = false;
  std::vector<double> k_lo_, rc_;
  bool stretch_ = false;
  std::vector<double> f_lo_, f_hi_, rf_lo_, rf_hi_, rf_on_;  // set_stretch: f, 1/f, 2/(f_lo + f_hi)
  std::vector<std::uint8_t> split_;
  bool mixed_ = false;
  std::vector<double> w12_;  // per offset: 2 W'_12
  std::vector<double> k12_, k12lo_;  // set_mixed: K_12 of each cell's back and front half
  std::vector<double> t_cw12_;  // per term: scale * w12
  std::vector<std::uint8_t> cls_views_;  // the class has view groups (mixed: no fast path)
  mutable std::vector<double> mm_in12_;  // row_minima's last K_12 (n x 2: back, front half)
  mutable std::vector<double> mm_lo_in_, rk_lo_;

  std::vector<std::int32_t> fronts_;  // global columns
  std::vector<std::uint8_t> dirichlet_;
  std::vector<double> vol_;
  std::vector<std::uint8_t> active_;
  std::vector<std::uint8_t> live_;  // not ablated (from the fronts)
  std::vector<std::uint8_t> assembled_, averaged_;
  std::vector<std::int32_t> row_class_;  // -1: not assembled
  // shared term lists (classes): terms [cls_start_[c], cls_start_[c+1]); relative partner,
  // offset index, kind (-1: pair, f >= 0: coupling with face f), scale, path [p_start_, ...)
  std::vector<std::int64_t> cls_start_;
  std::vector<std::uint8_t> cls_dir_;  // the class has couplings or prescribed-temperature partners
  std::vector<std::int64_t> t_dj_;
  std::vector<std::int32_t> t_k_;
  std::vector<std::int8_t> t_kind_;
  std::vector<std::uint8_t> t_dir_;  // partner held at a prescribed temperature
  std::vector<double> t_scale_;
  std::vector<std::int8_t> t_view_;  // Raw::view
  std::vector<std::uint8_t> t_gend_;  // the last term of a view group
  std::vector<double> t_cw_;  // scale * W'_a per term (3 each)
  std::vector<std::int64_t> t_pstart_;
  std::vector<std::int64_t> t_pcell_;  // relative cells
  std::vector<std::int64_t> t_djT_, t_pcellT_;  // across_: t_dj_ and t_pcell_ in the transposed window
  std::vector<double> t_palpha_;
  std::vector<double> t_plo_, t_phi_, t_pon_;  // halves mode: the parts of t_palpha_
  std::vector<std::int64_t> c_cell_start_{0}, c_cells_;  // per class: the cells it reads
  std::unordered_map<std::vector<std::int64_t>, std::int32_t, KeyHash> cls_index_;
  // row_minima's last input (k, inf where removed) and results
  mutable std::vector<double> mm_in_, mm_kmin_;
  mutable std::vector<std::uint8_t> mm_uni_;
  mutable std::vector<std::uint8_t> mm_same_;  // per row: every live cell of its box has its k
  mutable std::vector<double> mm_lo_, mm_hi_, mm_lo2_, mm_tmp_;  // row_minima's filter buffers, reused
  mutable std::vector<double> mm_lp_, mm_m12_;  // (graded layers, turned plies), reused
  mutable std::vector<double> rk_;  // apply's 1/k (n x 3), reused
  mutable std::vector<double> ks_;  // apply's general blocks: k, 1/k, kmin by axis (9 x n), reused
  mutable std::vector<double> ksT_;  // the same and T (10 x n) in the transposed window (across_), reused
  // apply's last call: general blocks along columns (or the first axis), across columns,
  // whether they read the transposed copies
  mutable std::int64_t blocks_[3] = {0, 0, 0};
  mutable std::vector<std::uint8_t> done_;  // apply: rows already done by a block across columns
  mutable std::vector<std::uint8_t> cold_, cold_tmp_;  // cold_rows: the flags and the filter's buffer
};

}  // namespace msph
