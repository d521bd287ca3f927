"""Domain decomposition and communication plan (no MPI needed: every rank's plan is a pure
function of the box and the rank count), and the exact sums of the reductions."""

import math
from fractions import Fraction

import numpy as np
import pytest

import msph
from msph import _core, parallel
from msph.numerics import geometry
from msph.case import CaseError
from msph.parallel import Decomposition, DecompositionError
from msph.solver import Simulation

H = 2.4  # cubic spline, h/dx = 1.2: support 2h in lattice units


@pytest.mark.parametrize("shape,ranks", [((12, 12, 12), [1, 2, 3, 4, 6, 9]),
                                         ((40, 40, 40), [2, 7, 16, 128]),
                                         ((30, 20), [1, 2, 5, 7])])
def test_parts_partition_the_box_by_whole_columns(shape, ranks):
    n = int(np.prod(shape))
    for P in ranks:
        d = Decomposition(shape, [1.0] * len(shape), H, P)
        owner = -np.ones(n, dtype=int)
        for r in range(P):
            p = d.part(r)
            own = p.ids[p.owned]
            assert (owner[own] == -1).all()  # nobody owns a particle twice
            owner[own] = r
            assert np.all(np.diff(p.ids) > 0)  # the window keeps the global id order
        assert (owner >= 0).all()  # everybody is owned
        cols = owner.reshape(-1, shape[-1])  # a column (all z) is contiguous in the ids
        assert (cols == cols[:, :1]).all(), "a column is split over ranks"


def test_windows_hold_every_neighbour_of_the_own_particles():
    """Against an independent neighbour search of the whole box: every neighbour of an own
    particle is in the window, and so is every lattice neighbour of those (the ablation
    bookkeeping's reach)."""
    b = geometry.box([11.0, 9.0, 6.0], counts=[12, 10, 7])
    offsets, idx = _core.neighbours(b.points, H)
    shape = b.shape
    for P in (2, 3, 4, 6):
        d = Decomposition(shape, b.spacing, H, P)
        for r in range(P):
            p = d.part(r)
            win = np.zeros(b.size, dtype=bool)
            win[p.ids] = True
            own = p.ids[p.owned]
            nb = np.unique(np.concatenate([idx[offsets[i]:offsets[i + 1]] for i in own]))
            assert win[nb].all()
            ijk = np.stack(np.unravel_index(nb, shape), axis=1)
            for a in range(2):
                for s in (-1, 1):
                    q = ijk.copy()
                    q[:, a] += s
                    ok = (q[:, a] >= 0) & (q[:, a] < shape[a])
                    assert win[np.ravel_multi_index(tuple(q[ok].T), shape)].all()


def test_send_and_receive_lists_match():
    d = Decomposition((14, 9, 5), [1.0] * 3, H, 6)
    parts = [d.part(r) for r in range(6)]
    for r, p in enumerate(parts):
        for s, idx in p.recv.items():
            q = parts[s]
            assert np.array_equal(p.ids[idx], q.ids[q.send[r]])  # same particles, same order
            assert (q.owned[q.send[r]]).all() and (~p.owned[idx]).all()
        assert set(p.recv) == {s for s, q in enumerate(parts) if r in q.send}


def test_cuts_balance_the_work():
    """Neighbour counts (the work) per rank: no rank exceeds the mean by more than one row
    of its columns (the granularity of a cut), for up to 64 ranks on the paper's 40^3 box;
    within 2 % where the rows are fine enough. The cuts follow the work, not the column
    count (edge columns have fewer neighbours)."""
    for P in (2, 3, 4, 8, 16, 64):
        d = Decomposition((40, 40, 40), [1.0] * 3, H, P)
        pieces = [d.work[x0:x1, y0:y1] for x0, x1, y0, y1 in d.rects]
        loads = np.array([w.sum() for w in pieces])
        row = max(max(w.sum(axis=0).max(), w.sum(axis=1).max()) for w in pieces)
        assert loads.max() - loads.mean() <= row, (P, loads.max() / loads.mean())
        if P in (2, 4):  # halves: the cuts fall on whole columns
            assert loads.max() / loads.mean() < 1.02
    # the work per column is the neighbour count of an independent search
    b = geometry.box([7.0, 5.0, 4.0], counts=[8, 6, 5])
    offsets, _ = _core.neighbours(b.points, H)
    per_col = np.diff(offsets).reshape(8, 6, 5).sum(axis=2)
    assert np.array_equal(parallel.column_work(b.shape, b.spacing, H), per_col)


def test_halo_volume_falls_with_ranks_unlike_an_allgather():
    """From the plan, per rank per step: the halo (ghosts x fields) against the paper's
    all-gather of the same fields of every particle. The all-gather grows towards N; the
    halo is bounded by a rank's perimeter and falls once every rank has cut sides."""
    for shape in ((40, 40, 40), (80, 80, 40)):
        mean_ratio, max_halo = [], []
        for P in (2, 4, 8, 16, 32, 64, 128):
            t = Decomposition(shape, [1.0] * 3, H, P).halo_table(fields_per_step=3)
            halo = np.array([r["halo_bytes"] for r in t])
            allg = np.array([r["allgather_bytes"] for r in t])
            assert (halo < 0.2 * allg).all()
            mean_ratio.append(float(np.mean(halo / allg)))
            max_halo.append(int(halo.max()))
        assert all(a > b for a, b in zip(mean_ratio, mean_ratio[1:])), mean_ratio
        assert all(a > b for a, b in zip(max_halo[2:], max_halo[3:])), max_halo  # P >= 8


def test_impossible_decompositions_are_refused_clearly():
    with pytest.raises(DecompositionError, match="1-D case is a single column"):
        Decomposition((50,), [1.0], H, 2)
    with pytest.raises(DecompositionError, match="at most 16 ranks"):
        Decomposition((4, 4, 10), [1.0] * 3, H, 17)
    with pytest.raises(DecompositionError, match="px \\* py"):
        Decomposition((3, 3, 10), [1.0] * 3, H, 7)

    class Fake(parallel.Comm):
        size, rank = 2, 0

    case = msph.load_case("tacot-tc1")
    with pytest.raises(CaseError, match="geometry.counts: a 1-D case"):
        Simulation(case, comm=Fake())


def test_exact_partials_give_the_exactly_rounded_sum():
    """Comm.sum is exactly rounded (equal to the rational sum rounded once), hence
    independent of order and grouping -- unlike np.sum."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=20000) * 10.0 ** rng.integers(-12, 12, 20000)
    x = np.concatenate([x, [1e20, -1e20, 3e-20]])
    exact = float(sum(Fraction(v) for v in x.tolist()))
    c = parallel.Comm()
    assert c.sum(x)[0] == exact == math.fsum(x)
    assert c.sum(rng.permutation(x))[0] == exact
    parts = [_core.exact_partials(p) for p in np.array_split(x, 7)]
    assert math.fsum(np.concatenate(parts)) == exact
    assert np.sum(x) != exact or np.sum(rng.permutation(x)) != exact  # np.sum is not
    assert np.isnan(c.sum(np.array([1.0, np.nan]))[0])
    assert c.sum(np.array([np.inf, 1.0]))[0] == np.inf


def test_exact_partials_over_the_whole_double_range():
    """The superaccumulator of cpp/exact_sum.hpp against rational arithmetic: subnormals,
    the largest finite values, cancellation to zero and to a subnormal, a total within a digit
    of the overflow threshold (the fallback), an overflowing total (inf)."""
    rng = np.random.default_rng(11)
    cases = [rng.normal(size=3000) * 10.0 ** rng.integers(-300, 300, 3000),
             np.array([5e-324, -5e-324, 2.2e-308, 1e308, -1e308, 3e-320]),
             np.array([1e308, 1e308, -1e308, -1e308, 5e-324]),
             np.array([1.7e308, 0.09e308, -1e290, 5e300]),
             np.array([0.0, -0.0]), np.zeros(0)]
    x = rng.normal(size=2000)
    cases.append(np.concatenate([x, -x]))
    for x in cases:
        exact = float(sum(Fraction(v) for v in x.tolist()))
        assert math.fsum(_core.exact_partials(x)) == exact
    assert math.fsum(_core.exact_partials(np.array([1.7e308, 1e307]))) == np.inf
    # the serial Comm's one-call path (exact_sums) gives math.fsum's bits, ties included
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(0, 40))
        x = rng.normal(size=n) * 10.0 ** rng.integers(-300 if trial % 2 else -3, 300 if trial % 2 else 3, n)
        assert _core.exact_sums([x])[0] == math.fsum(x)
    for x in ([1e-16, 1.0, 1e16], [1.0, 2**-53, 2**-106], [1.0, -2**-54, -2**-106], [2**53, 1.0, 1e-30]):
        assert _core.exact_sums([np.array(x)])[0] == math.fsum(x)


def test_halo_rows_are_not_assembled_but_neighbours_are_kept():
    """The operator of a window: own rows equal the whole box's rows bitwise, ghost rows
    apply 0 and are not solved."""
    b = geometry.box([11.0, 11.0, 6.0], counts=[12, 12, 7])
    f = np.sin(b.points[:, 0]) * np.cos(b.points[:, 1]) + b.points[:, 2] ** 2
    whole = msph.operators.build(b.points, b.volumes, 1.2, lattice_spacing=b.spacing)
    Dw = whole.derivatives(f)
    d = Decomposition(b.shape, b.spacing, 2 * 1.2, 3)
    lat = geometry.lattice([11.0, 11.0, 6.0], counts=[12, 12, 7])
    for r in range(3):
        p = d.part(r)
        wb = geometry.box_part(lat, p.ranges)
        op = msph.operators.build(wb.points, wb.volumes, 1.2, lattice_spacing=wb.spacing,
                                  halo=p.ghosts)
        D = op.derivatives(f[p.ids])
        assert np.array_equal(D[p.owned], Dw[p.ids[p.owned]])
        assert (D[~p.owned] == 0).all()
        assert np.array_equal(op._core.halo().astype(bool), ~p.owned)
