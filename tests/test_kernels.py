"""Kernels: normalisation, compact support, analytic derivatives vs finite differences."""

import numpy as np
import pytest
from scipy.integrate import quad

from msph.numerics import kernels

NAMES = ["cubic_spline", "wendland_c2", "quintic_spline"]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_normalised(name, dim):
    h = 0.37
    R = kernels.support(name) * h
    measure = {1: lambda r: 2.0, 2: lambda r: 2 * np.pi * r, 3: lambda r: 4 * np.pi * r * r}[dim]

    def integrand(r):
        w, _, _ = kernels.evaluate(name, dim, [r], h)
        return measure(r) * w[0]

    total, err = quad(integrand, 0.0, R, points=[h, 2 * h], limit=200, epsabs=1e-13)
    assert total == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_derivatives_match_finite_differences(name, dim):
    h = 1.3
    R = kernels.support(name) * h
    # avoid the knots (q = 1, 2), where the second derivative of the splines jumps
    r = np.linspace(0.03, R - 0.03, 97)
    r = r[np.min(np.abs(r[:, None] / h - np.array([1.0, 2.0])[None, :]), axis=1) > 0.01]
    eps = 1e-5
    w, dw_r, d2w = kernels.evaluate(name, dim, r, h)
    wp, _, _ = kernels.evaluate(name, dim, r + eps, h)
    wm, _, _ = kernels.evaluate(name, dim, r - eps, h)
    scale = np.abs(w).max()
    np.testing.assert_allclose(dw_r * r, (wp - wm) / (2 * eps), atol=1e-8 * scale / h)
    np.testing.assert_allclose(d2w, (wp - 2 * w + wm) / eps**2, atol=1e-4 * scale / h**2)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_compact_support_positive_and_smooth_at_origin(name, dim):
    h = 0.5
    R = kernels.support(name) * h
    w, dw_r, d2w = kernels.evaluate(name, dim, [0.0, 1e-9, 0.5 * R, R, 1.5 * R], h)
    assert w[0] > 0 and w[2] > 0
    assert w[3] == 0.0 and w[4] == 0.0
    # W'/r is finite at r = 0 and equals W''(0) (radial function with a smooth top)
    assert np.isfinite(dw_r[0]) and dw_r[0] == pytest.approx(d2w[0], rel=1e-12)
    assert dw_r[1] == pytest.approx(dw_r[0], rel=1e-6)


def test_bad_kernel_name():
    with pytest.raises(ValueError, match="unknown kernel 'gauss'"):
        kernels.support("gauss")
