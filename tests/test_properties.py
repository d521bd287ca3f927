"""Property tables: interpolation, clamping, and the exact integral used for h = h_ref + ∫cp."""

import numpy as np
import pytest
from scipy.integrate import quad

from msph.physics.properties import Property


def test_table_interpolates_and_clamps():
    p = Property([[300.0, 1.0], [500.0, 3.0], [900.0, 2.0]])
    np.testing.assert_allclose(p(np.array([200.0, 300.0, 400.0, 700.0, 2000.0])), [1.0, 1.0, 2.0, 2.5, 2.0])
    assert p.range == (300.0, 900.0)
    assert Property(4.0)(np.array([1.0, 2.0])).tolist() == [4.0, 4.0]


@pytest.mark.parametrize("T, T_ref", [(800.0, 298.0), (250.0, 600.0), (1500.0, 100.0), (400.0, 400.0)])
def test_integral_is_exact_including_beyond_the_table(T, T_ref):
    p = Property([[300.0, 900.0], [500.0, 1300.0], [900.0, 1600.0]])
    ref, _ = quad(lambda x: float(np.interp(x, p.T, p.v)), T_ref, T, points=[300.0, 500.0, 900.0], limit=200)
    assert float(p.integral(np.array([T]), T_ref)[0]) == pytest.approx(ref, rel=1e-12, abs=1e-9)
    assert float(Property(1000.0).integral(np.array([T]), T_ref)[0]) == pytest.approx(1000.0 * (T - T_ref))


def test_bad_tables():
    with pytest.raises(ValueError, match="strictly increasing"):
        Property([[300.0, 1.0], [300.0, 2.0]])
    with pytest.raises(ValueError, match="two"):
        Property([[300.0, 1.0]])


def test_conductivity_tensor_is_R_diag_k_Rt():
    """K = R diag(k1, k2, k3) R^T per particle, against an explicit matrix product, and
    restricted to the body's axes in 1-D (z) and 2-D (x, z)."""
    from msph.physics.material import Material, Phase

    rng = np.random.default_rng(4)
    R, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    const = Property(1.0)
    ph = Phase(density=1.0, cp=const, h_ref=0.0, k=(const, const, const), emissivity=const)
    m = Material("t", ph, ph, [], const, rotation=R)
    kp = rng.uniform(0.1, 3.0, (5, 3))
    K3 = m.conductivity_tensor(kp, 3)
    for i in range(5):
        np.testing.assert_allclose(K3[i], R @ np.diag(kp[i]) @ R.T, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(m.conductivity_tensor(kp, 2), K3[:, [0, 2]][:, :, [0, 2]])
    np.testing.assert_array_equal(m.conductivity_tensor(kp, 1), K3[:, [2]][:, :, [2]])


def test_table_lookup_equals_numpy_interp_on_long_tables_and_odd_inputs():
    """The core's table lookup (binary search per value) against numpy.interp: many nodes
    (TACOT-like), values on the nodes, beyond both ends, NaN, any array shape."""
    rng = np.random.default_rng(3)
    nodes = np.cumsum(rng.uniform(5.0, 100.0, 60)) + 200.0
    vals = rng.normal(size=60)
    p = Property(np.c_[nodes, vals])
    x = np.concatenate([rng.uniform(nodes[0] - 300, nodes[-1] + 300, 5000), nodes, [np.nan, -np.inf, np.inf]])
    np.testing.assert_allclose(p(x), np.interp(x, nodes, vals), rtol=1e-14, atol=1e-14)
    assert np.isnan(p(np.array([np.nan])))[0]
    assert p(x.reshape(-1, 1)).shape == (x.size, 1) and np.shape(p(700.0)) == ()


def test_primitive_equals_an_independent_cumulative_quadrature():
    """Prim(x) = ∫_{T_0}^{x} P against scipy quad of numpy.interp, on a long table, inside,
    on nodes and beyond both ends (constant extension)."""
    rng = np.random.default_rng(4)
    nodes = np.cumsum(rng.uniform(10.0, 80.0, 25)) + 250.0
    vals = rng.uniform(500.0, 2000.0, 25)
    p = Property(np.c_[nodes, vals])
    xs = np.concatenate([[nodes[0] - 120.0, nodes[-1] + 200.0], nodes[[0, 3, 24]], rng.uniform(nodes[0], nodes[-1], 20)])
    got = p._primitive(xs)
    for x, g in zip(xs, got):
        ref, _ = quad(lambda t: float(np.interp(t, nodes, vals)), nodes[0], x, points=nodes, limit=500)
        assert g == pytest.approx(ref, rel=1e-11, abs=1e-8)
