"""The project's solver against the independent 1-D finite-volume reference (tests/fv1d_reference.py,
written from PHYSICS.md; converged data in tests/fv1d_reference_gfrp.json, made by
tests/make_fv1d_reference.py): a gfrp_epoxy slab under a laser, with pyrolysis, gas
transpiration, re-radiation and ablation -- the case that the expanded-form conduction got
wrong by ~280 K at the surface at 50 um (issue 14)."""

import json
from pathlib import Path

import numpy as np
import pytest

from msph import case as casemod
from msph.solver import Simulation

REF = json.loads((Path(__file__).parent / "fv1d_reference_gfrp.json").read_text())


def slab(dx, dt, I0, end, ablation=True, probes=None):
    raw = {"name": "slab", "material": "gfrp_epoxy", "initial_temperature": 298.0,
           "geometry": {"dim": 1, "lengths": [0.01], "spacing": dx},
           "boundary": {"front": {"type": "flux", "radiation": True}},
           "laser": {"profile": "uniform", "peak_intensity": I0},
           "probes": probes or {},
           "time": {"dt": dt, "end": end}}
    if ablation:
        raw["ablation"] = {"temperature": 1400.0, "latent_heat": 1.0e6}
    return Simulation(casemod.validate(raw))


def advance_to(sim, t, dt):
    while sim.t < t - 1e-9:
        sim.step(dt)


def test_ablating_slab_agrees_with_the_reference_at_50_um():
    """50 um (the resolution the expanded form needed 6 um for), Euler, dt = 2 ms, 12 s:
    surface temperature within 15 K (measured 1.1 K before ablation; held at T_abl after),
    temperatures 1 and 2 mm deep within 3 K (measured 1.6 K), 0.5 mm deep -- two to five
    spacings below the receding front from 6 s -- within the surface's 15 K (measured 4.2 K),
    pyrolysis mass loss within 2 % (0.5 %), recession within 2 % once established (from 8 s,
    8 spacings and more: 1.3 %) and within 0.2 spacing before (0.18: the first removals
    come a little early); the ledger closes to round-off."""
    dx, dt = 5e-5, 2e-3
    sim = slab(dx, dt, 0.7e6, 12.0, probes=ABLATION_PROBES)
    worst = ablation_errors(sim, dt, dx)
    print(f"\nagainst the FV reference, 50 um: {worst}")
    assert_ablation_tolerances(sim, worst)


ABLATION_PROBES = {"d05": [0.0005], "d1": [0.001], "d2": [0.002]}


def ablation_errors(sim, dt, dx):
    """The worst differences from the reference case A over its rows: surface, 0.5 mm
    ("near"), 1 and 2 mm ("depth") in K, mass loss and recession (relative; late: from 8 s),
    recession in spacings dx, the ledger. ``sim``: the ablating slab with ABLATION_PROBES."""
    ref = REF["A_ablation_12s"]["values"]
    worst = dict.fromkeys(["surface", "near", "depth", "mass", "recession_late", "recession_abs", "ledger"], 0.0)
    for i, t in enumerate(ref["time"]):
        advance_to(sim, t, dt)
        h = sim.history()
        p = sim.probe_values()
        worst["surface"] = max(worst["surface"], abs(sim.T[sim.columns.front[0]] - ref["T_surface"][i]))
        for name, k, key in (("T_0.5mm", 0, "near"), ("T_1mm", 1, "depth"), ("T_2mm", 2, "depth")):
            if ref[name][i] is not None:
                assert np.isfinite(p[k])
                worst[key] = max(worst[key], abs(p[k] - ref[name][i]))
        worst["mass"] = max(worst["mass"], abs(h["mass_loss_kg"] / ref["pyrolysis_mass_loss"][i] - 1))
        drec = abs(h["ablation_depth_centre_m"] - ref["recession_m"][i])
        worst["recession_abs"] = max(worst["recession_abs"], drec / dx)
        if t >= 8.0:
            worst["recession_late"] = max(worst["recession_late"], drec / ref["recession_m"][i])
        worst["ledger"] = max(worst["ledger"], abs(h["energy_error"]))
    return worst


def assert_ablation_tolerances(sim, worst):
    """The tolerances of the 50 um test (its docstring says why)."""
    assert worst["surface"] < 15.0 and worst["near"] < 15.0
    assert worst["depth"] < 3.0
    assert worst["mass"] < 0.02
    assert worst["recession_late"] < 0.02 and worst["recession_abs"] < 0.2
    assert worst["ledger"] < 1e-12
    assert sim.history()["ablation_depth_centre_m"] > 0.7e-3  # it did ablate (0.77 mm)


@pytest.mark.parametrize("dx", [2.5e-4, 1.25e-4, 6.25e-5])
def test_laser_column_without_ablation_ledger_and_reference(dx):
    """The ledger-1d column of issue 14 (1.5915 MW/m^2, no ablation, 1 s): |energy_error| <= 1e-4
    at every output time at each resolution (it was -0.32 to -0.69 with the expanded form); the
    temperature 1 mm deep against the reference (the surface crosses the resin's
    decomposition, which coarse cells resolve only roughly: reported, and checked at 1 s)."""
    ref = REF["B_no_ablation_1s"]["values"]
    dt = 2e-4
    sim = slab(dx, dt, 1.5915e6, 1.0, ablation=False, probes={"d1": [0.001]})
    worst, dTs, dT1 = 0.0, [], []
    for i, t in enumerate(ref["time"]):
        advance_to(sim, t, dt)
        worst = max(worst, abs(sim.history()["energy_error"]))
        dTs.append(sim.T[0] - ref["T_surface"][i])
        dT1.append(sim.probe_values()[0] - ref["T_1mm"][i])
    print(f"\nledger-1d column, dx {dx * 1e6:.1f} um: worst |energy_error| {worst:.1e}; surface - reference "
          f"{np.round(dTs, 1).tolist()} K; 1 mm - reference {np.round(dT1, 2).tolist()} K")
    assert worst <= 1e-4 and worst < 1e-12
    assert abs(dT1[-1]) < {2.5e-4: 20.0, 1.25e-4: 6.0, 6.25e-5: 3.0}[dx]
    assert abs(dTs[-1]) < {2.5e-4: 80.0, 1.25e-4: 40.0, 6.25e-5: 10.0}[dx]
