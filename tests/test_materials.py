"""The material presets: derived values recomputed from the constituent values their files cite."""

import numpy as np
import pytest

import msph
from msph import case as casemod
from msph.physics.material import from_spec
from msph.solver import Simulation


def preset(name):
    return casemod.validate({"name": "m", "material": name, "initial_temperature": 298.0,
                             "geometry": {"dim": 1, "lengths": [0.01], "spacing": 1e-3},
                             "time": {"dt": 1e-3, "end": 1e-2}}).material


def test_cfrp_epoxy_derives_from_its_cited_constituents():
    """T300 fibre (Toray data sheet): 1760 kg/m^3, 10.5 W/(m K) axial, 795 J/(kg K); epoxy
    (ASM Handbook vol. 21): 1200 kg/m^3, 0.2 W/(m K), 1100 J/(kg K); 60 % fibres by volume,
    20 % char yield of the resin."""
    vf, rf, kf, cf = 0.60, 1760.0, 10.5, 0.19 * 4184.0
    rm, km, cm = 1200.0, 0.2, 1100.0
    m = preset("cfrp_epoxy")
    rho_v = vf * rf + (1 - vf) * rm
    assert m.virgin.density == pytest.approx(rho_v, abs=0.5)
    wf = vf * rf / rho_v
    assert m.virgin.cp[0][1] == pytest.approx(wf * cf + (1 - wf) * cm, abs=1.0)
    assert m.virgin.k_principal[0] == pytest.approx(vf * kf + (1 - vf) * km, abs=0.005)
    assert m.char.k_principal[0] == pytest.approx(vf * kf, abs=0.05)
    rho_c = rho_v - 0.80 * (1 - vf) * rm
    assert m.char.density == pytest.approx(rho_c, abs=0.5)
    assert m.reactions[0].drho == pytest.approx(rho_v - rho_c, abs=0.5)
    # strongly anisotropic, and the tables reach 3500 K
    assert m.virgin.k_principal[0] / m.virgin.k_principal[2] > 10
    mat = from_spec(m)
    assert mat.table_range()[1] >= 3500.0


def test_the_cfrp_scan_case_closes_its_ledger_and_books_half_the_beam():
    """The built-in cfrp-scan for 1 s: the energy ledger closes to round-off, and the body (half
    plate, the track on its symmetry plane) absorbed a P / 2 per second with a between the
    virgin and the char absorptance."""
    case = msph.load_case("cfrp-scan", ["time.end=1.0"])
    sim = Simulation(case)
    dt = case.time.dt
    worst = 0.0
    for k in range(int(round(1.0 / dt))):
        sim.step(dt)
        if k % 50 == 49:
            worst = max(worst, abs(sim.history()["energy_error"]))
    assert worst < 1e-13
    P = case.laser.power / 2 * 1.0  # J over the second (the beam is on throughout)
    assert 0.9 * P <= sim.E_laser <= 0.95 * P * (1 + 1e-12)
    assert sim.T.max() < 3500.0  # inside the preset's tables
    assert np.isfinite(sim.T).all()
