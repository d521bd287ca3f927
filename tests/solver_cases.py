"""Case dictionaries for the solver tests (constant properties unless stated)."""

import copy


def const_phase(rho=1000.0, cp=1000.0, k=1.0, **kw):
    return {"density": rho, "cp": cp, "k": k, **kw}


def base_case(dim=1, lengths=None, spacing=1e-4, k=1.0, rho=1000.0, cp=1000.0, dt=1e-3, end=1.0,
              front=None, back=None, sides=None, probes=None, T0=300.0, material=None, **extra):
    lengths = lengths or [0.01] * dim
    case = {
        "name": "test",
        "initial_temperature": T0,
        "geometry": {"dim": dim, "lengths": lengths, "spacing": spacing},
        "material": material or {"virgin": const_phase(rho, cp, k), "char": const_phase(rho, cp, k)},
        "boundary": {},
        "probes": probes or {},
        "time": {"dt": dt, "end": end},
    }
    for key, bc in (("front", front), ("back", back), ("sides", sides)):
        if bc is not None:
            case["boundary"][key] = bc
    for k_, v in extra.items():
        case[k_] = v
    return copy.deepcopy(case)


def pyrolysing_material(k=0.5, heat=2.0e5, A=1.0e8, E=1.2e5):
    """Constant-cp virgin/char with one first-order reaction; h_g - hbar = heat at every T
    (same cp for all phases and the gas, so the heat of decomposition is temperature
    independent)."""
    return {
        "T_ref": 300.0,
        "virgin": {"density": 1200.0, "cp": 1200.0, "k": k, "emissivity": 0.8},
        "char": {"density": 900.0, "cp": 1200.0, "k": 0.6 * k, "emissivity": 0.9},
        "reactions": [{"drho": 300.0, "A": A, "E": E, "m": 1.0, "T_onset": 400.0}],
        "gas": {"cp": 1200.0, "h_ref": heat},
    }
