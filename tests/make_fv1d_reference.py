"""Reference data for the lead from the independent 1-D solver (tests/fv1d_reference.py).

    python3 tests/make_fv1d_reference.py            # full study, ~12 min on one core
    python3 tests/make_fv1d_reference.py --quick    # coarser levels only, ~2 min

Two gfrp_epoxy cases (10 mm slab, T0 = 298 K, incident I0, absorptance from the preset,
surface absorption, re-radiation to T_inf = 298 K, pyrolysis, back face adiabatic):
  A. I0 = 0.7 MW/m^2, ablation at T_abl = 1400 K with latent heat 1 MJ/kg, 12 s;
  B. I0 = 1.5915 MW/m^2, no ablation, 1 s.
Grids: uniform cells of dx down to 3 mm (A) or 2 mm (B), then growing by 5 % per cell to the
back face (the results differ from a uniform grid by < 1e-3 K, checked at dx = 25 and 12.5 um).
Gas enthalpy at the faces: "central" (second order) for the reference values; the upwind faces
(first order) are run at the finest level as a cross-check (their Richardson extrapolation
2 f(dx) - f(2 dx) must agree with the central values).
Writes tests/fv1d_reference_gfrp.json and prints the tables.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fv1d_reference as fv  # noqa: E402

QUICK = "--quick" in sys.argv
OUT = Path(__file__).resolve().parent / "fv1d_reference_gfrp.json"
MAT = fv.load_preset("gfrp_epoxy")

CASES = {
    "A_ablation_12s": dict(
        run=dict(L=0.01, T0=298.0, I0=0.7e6, radiation=True, T_inf=298.0, absorption="surface",
                 ablation={"temperature": 1400.0, "latent_heat": 1.0e6}, depths=[5e-4, 1e-3, 2e-3],
                 t_end=12.0, out_every=1.0),
        fine_depth=3e-3, dt=4e-3, report_times=[1, 2, 4, 6, 8, 10, 12],
        levels=[2.5e-5, 1.25e-5] if QUICK else [1.25e-5, 6.25e-6, 3.125e-6]),
    "B_no_ablation_1s": dict(
        run=dict(L=0.01, T0=298.0, I0=1.5915e6, radiation=True, T_inf=298.0, absorption="surface",
                 ablation=None, depths=[1e-3], t_end=1.0, out_every=0.1),
        fine_depth=2e-3, dt=1e-3, report_times=[round(0.1 * i, 1) for i in range(11)],
        levels=[2.5e-5, 1.25e-5] if QUICK else [6.25e-6, 3.125e-6, 1.5625e-6]),
}


def one(case, dx, dt, gas_face="central"):
    c = CASES[case]
    t0 = time.time()
    r = fv.run(MAT, dx=fv.graded_widths(c["run"]["L"], dx, c["fine_depth"], 1.05), dt=dt, gas_face=gas_face,
               **c["run"])
    wall = time.time() - t0
    print(f"  {case} dx = {dx * 1e6:g} um, dt = {dt * 1e3:g} ms, {gas_face}: {r.info['cells']} cells, "
          f"{wall:.1f} s, max |energy_error| {np.abs(r.energy_error).max():.1e}", flush=True)
    return r, wall


def pick(r, times):
    idx = [int(np.argmin(np.abs(r.time - t))) for t in times]
    out = dict(time=[float(r.time[i]) for i in idx], T_surface=[float(r.T_surface[i]) for i in idx])
    for j, z in enumerate(r.depths):
        out[f"T_{z * 1e3:g}mm"] = [None if np.isnan(r.T_at_depth[i, j]) else float(r.T_at_depth[i, j]) for i in idx]
    out["recession_m"] = [float(r.recession[i]) for i in idx]
    out["pyrolysis_mass_loss"] = [float(r.pyrolysis_mass_loss[i]) for i in idx]
    for key in ("removed_mass", "absorbed_laser", "energy_in", "energy_lost", "energy_gas", "energy_removed",
                "energy_stored", "energy_error", "surface_gas_flux"):
        out[key] = [float(getattr(r, key)[i]) for i in idx]
    return out


def maxdiff(a, b):
    out = {}
    for key, va in a.items():
        if key == "time":
            continue
        x = np.array([np.nan if v is None else v for v in va], dtype=float)
        y = np.array([np.nan if v is None else v for v in b[key]], dtype=float)
        ok = ~(np.isnan(x) | np.isnan(y))
        out[key] = float(np.abs(x[ok] - y[ok]).max()) if ok.any() else 0.0
    return out


def table(name, d, keys):
    print(f"\n{name}")
    print("  " + " ".join(f"{k:>14s}" for k in ["t (s)"] + keys))
    for i, t in enumerate(d["time"]):
        row = [f"{t:14.2f}"]
        for k in keys:
            v = d[k][i]
            if v is None:
                row.append(f"{'(ablated)':>14s}")
            elif k == "recession_m":
                row.append(f"{v * 1e3:14.6f}")
            elif k.startswith("T"):
                row.append(f"{v:14.3f}")
            else:
                row.append(f"{v:14.6g}")
        print("  " + " ".join(row))


def main():
    results = {}
    for case, c in CASES.items():
        print(f"\n== {case}", flush=True)
        times = c["report_times"]
        LEVELS = c["levels"]
        per_level, walls = {}, {}
        for dx in LEVELS:
            r, walls[dx] = one(case, dx, c["dt"])
            per_level[dx] = pick(r, times)
        fine, second = per_level[LEVELS[-1]], per_level[LEVELS[-2]]
        # time-step check at the middle level
        r_dt, _ = one(case, LEVELS[-2], c["dt"] / 2)
        dt_diff = maxdiff(pick(r_dt, times), second)
        # upwind faces at the two finest levels, Richardson-extrapolated (first order)
        up = {dx: pick(one(case, dx, c["dt"], "upwind")[0], times) for dx in LEVELS[-2:]}
        rich = {k: [None if (a is None or b is None) else 2 * a - b for a, b in zip(up[LEVELS[-1]][k], up[LEVELS[-2]][k])]
                for k in fine if k != "time"}
        rich["time"] = fine["time"]
        results[case] = dict(
            inputs=dict(c["run"], material="gfrp_epoxy (src/msph/data/materials/gfrp_epoxy.toml)",
                        grid=f"uniform dx to {c['fine_depth'] * 1e3:g} mm, then x1.05 per cell",
                        dt=c["dt"], scheme="trbdf2", gas_face="central"),
            reference_dx=LEVELS[-1], values=fine,
            differences_vs_dx2=maxdiff(fine, second),
            differences_dx_levels={f"{a * 1e6:g}um-{b * 1e6:g}um": maxdiff(per_level[b], per_level[a])
                                   for a, b in zip(LEVELS[:-1], LEVELS[1:])},
            time_step_check={f"dt={c['dt'] / 2:g} vs {c['dt']:g} at dx={LEVELS[-2] * 1e6:g}um": dt_diff},
            upwind_richardson_minus_central=maxdiff(rich, fine),
            upwind_finest_minus_central=maxdiff(up[LEVELS[-1]], fine),
            wall_s={f"{dx * 1e6:g}um": round(w, 1) for dx, w in walls.items()})
        keys = ["T_surface"] + [k for k in fine if k.startswith("T_") and k != "T_surface"] + \
            ["recession_m", "pyrolysis_mass_loss"]
        table(f"{case}: reference (central faces, dx = {LEVELS[-1] * 1e6:g} um, dt = {c['dt'] * 1e3:g} ms)"
              " -- recession in mm, mass loss in kg/m^2", fine, keys)
        if case.startswith("B"):
            table(f"{case}: energy ledger (J/m^2)", fine,
                  ["absorbed_laser", "energy_in", "energy_lost", "energy_gas", "energy_stored", "energy_error"])
        print("  max differences vs the next coarser level:", json.dumps(results[case]["differences_dx_levels"], indent=None))
        print("  time-step check:", json.dumps(dt_diff))
        print("  upwind Richardson - central:", json.dumps(results[case]["upwind_richardson_minus_central"]))
    if not QUICK:
        OUT.write_text(json.dumps(results, indent=1))
        print(f"\nwrote {OUT}")


if __name__ == "__main__":
    main()
