"""Checks of the conduction operator that several test files share: the same rows computed one
at a time (set_active breaks every vectorised block), and a computation on two threads."""

from __future__ import annotations

import numpy as np


def on_threads(n, f):
    """f() with the core on n OpenMP threads (then the thread count as it was)."""
    from msph import _core
    before = _core.get_max_threads()
    try:
        _core.set_num_threads(n)
        return f()
    finally:
        _core.set_num_threads(before)


def on_two_threads(f):
    """f() with the core on two OpenMP threads (then the thread count as it was)."""
    return on_threads(2, f)


def rows_one_at_a_time(op, T, k, bounds, Tface):
    """(Q, Q_D) of ``op.apply`` with every other row active, twice: no two active rows are
    consecutive or one column apart (odd lattice strides), so no block forms and each row
    takes the row-by-row path. Leaves every row active."""
    n = len(T)
    Q, QD = np.zeros(n), np.zeros(n)
    for parity in (0, 1):
        rows = np.arange(n) % 2 == parity
        op.set_active(rows)
        q, qd = op.apply(T, k, bounds, Tface)
        Q[rows], QD[rows] = q[rows], qd[rows]
    op.set_active(np.ones(n, dtype=bool))
    return Q, QD
