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
    ref, _ = quad(lambda x: float(p(np.array([x]))[0]), T_ref, T, points=[300.0, 500.0, 900.0], limit=200)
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
