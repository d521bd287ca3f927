"""Input validation shared by the public functions: clear ValueErrors before C++ sees data."""

from __future__ import annotations

import numpy as np


def as_points(points, name: str = "points") -> np.ndarray:
    """(N, d) float64 C-contiguous array of finite coordinates, d in 1..3 (1-D input -> (N, 1))."""
    try:
        x = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not an array of numbers ({exc})") from None
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[1] not in (1, 2, 3):
        raise ValueError(f"{name}: expected shape (N, d) with d in 1..3, got {x.shape}")
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name}: {int(bad.sum())} particle(s) with non-finite coordinates, first id {i}: {x[i]}"
        )
    return np.ascontiguousarray(x)


def as_field(f, n: int, name: str = "f") -> np.ndarray:
    """(n,) float64 array."""
    a = np.ascontiguousarray(f, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a


def as_ids(ids, n: int, name: str = "ids") -> np.ndarray:
    """Sorted unique int32 particle ids in [0, n)."""
    a = np.asarray(ids)
    if a.size == 0:
        return np.zeros(0, dtype=np.int32)
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name}: particle ids must be integers, got dtype {a.dtype}")
    a = np.unique(a.ravel())
    if a[0] < 0 or a[-1] >= n:
        bad = a[(a < 0) | (a >= n)][0]
        raise ValueError(f"{name}: particle id {int(bad)} out of range [0, {n})")
    return a.astype(np.int32)
