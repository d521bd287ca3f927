"""Verification cases: runnable folders, each a case with its reference (``msph verify``).

Each folder ``src/msph/data/verification/<name>/`` holds

- ``case.toml``: an ordinary case (``msph run <name>`` runs it, ``msph cases`` lists it);
- ``reference.toml``: the kind of reference, what it is compared on (``probes``: every probe
  at every output row; ``history``: a history column) and the tolerance, with the measured
  error and where it comes from in a comment;
- ``README.md``: what the case checks, the closed form or the reference data, the result;
- for data references, ``reference.csv`` (``time`` and one column per probe).

The closed forms below are written from PHYSICS.md §10 and read their parameters from the
case itself (material constants, the face flux, the beam), so a case and its reference
cannot disagree. :func:`verify` runs a case and compares; :func:`compare` compares a run
directory that exists.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.special import erfc, erfcx


def folders() -> dict[str, Path]:
    """{case name: folder} of the verification cases."""
    from ..case import verification_cases

    return {n: p.parent for n, p in sorted(verification_cases().items())}


@dataclass
class Outcome:
    """One comparison: the largest error, where it is, against the tolerance."""

    case: str
    what: str  # e.g. "probes (K)", "recession speed"
    error: float  # in the tolerance's unit (K, or a fraction)
    where: str
    tolerance: float
    unit: str  # "K" or "rel"

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.error) and abs(self.error) <= self.tolerance)

    def line(self) -> str:
        fmt = (lambda v: f"{v:.3g} K") if self.unit == "K" else (lambda v: f"{v:+.3%}")
        return (f"{self.case:<20} {self.what:<30} {fmt(self.error):>11}  tolerance "
                f"{fmt(self.tolerance).lstrip('+'):>8}  {'PASS' if self.passed else 'FAIL'}  ({self.where})")


# -- closed forms (PHYSICS.md §10), parameters from the case ----------------------------------
def _const(prop, key):
    if isinstance(prop, (int, float)):
        return float(prop)
    raise ValueError(f"{key}: a verification closed form needs a constant, got a table")


def _props(case):
    v = case.material.virgin
    k = _const(v.k, "material.virgin.k")
    rho_c = _const(v.density, "material.virgin.density") * _const(v.cp, "material.virgin.cp")
    return k, rho_c, k / rho_c


def ierfc(x):
    return np.exp(-x * x) / np.sqrt(np.pi) - x * erfc(x)


def semi_infinite_flux(case, z, t):
    """T0 + (2 q/k) sqrt(kappa t) ierfc(z / (2 sqrt(kappa t)))."""
    k, _, kappa = _props(case)
    q = _const(case.boundary.front.flux, "boundary.front.flux")
    s = np.sqrt(kappa * t)
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(t > 0, 2 * q / k * s * ierfc(z / (2 * np.where(s > 0, s, 1.0))), 0.0)
    return case.initial_temperature + rise


def slab_flux(case, z, t, terms=400):
    """Flux q into a slab of thickness L, insulated back: the Fourier series (x = L - z)."""
    k, rho_c, kappa = _props(case)
    q = _const(case.boundary.front.flux, "boundary.front.flux")
    L = case.geometry.lengths[-1]
    x = L - z
    n = np.arange(1, terms + 1)[:, None]
    s = ((-1.0) ** n / n**2 * np.exp(-kappa * n**2 * np.pi**2 * t / L**2) * np.cos(n * np.pi * x / L)).sum(0)
    rise = q * t / (rho_c * L) + q * L / k * ((3 * x**2 - L**2) / (6 * L**2) - 2 / np.pi**2 * s)
    return case.initial_temperature + np.where(t > 0, rise, 0.0)


def gaussian_beam_centre(case, z, t):
    """Beam centre on the surface: T0 + a P / (pi^1.5 k r) arctan(2 sqrt(kappa t) / r), r = w/sqrt 2."""
    k, _, kappa = _props(case)
    las = case.laser
    a = _const(case.material.virgin.absorptance, "material.virgin.absorptance")
    r = las.radius / np.sqrt(2)
    return case.initial_temperature + a * las.power / (np.pi**1.5 * k * r) * np.arctan(2 * np.sqrt(kappa * t) / r)


def beer_lambert_surface(case, z, t):
    """Surface of a half-space absorbing I = a I0 by Beer-Lambert (mu):
    (2 I/k) sqrt(kappa t/pi) - I/(mu k) + I/(mu k) exp(mu^2 kappa t) erfc(mu sqrt(kappa t))."""
    k, _, kappa = _props(case)
    v = case.material.virgin
    mu = _const(v.extinction, "material.virgin.extinction")
    I = _const(v.absorptance, "material.virgin.absorptance") * case.laser.peak_intensity
    s = mu * np.sqrt(kappa * t)
    return (case.initial_temperature + 2 * I / k * np.sqrt(kappa * t / np.pi) - I / (mu * k)
            + I / (mu * k) * erfcx(s))


def steady_recession_speed(case) -> float:
    """v = q / (rho (c (T_abl - T0) + L)), q = a I0."""
    v = case.material.virgin
    rho = _const(v.density, "material.virgin.density")
    c = _const(v.cp, "material.virgin.cp")
    q = _const(v.absorptance, "material.virgin.absorptance") * case.laser.peak_intensity
    return q / (rho * (c * (case.ablation.temperature - case.initial_temperature) + case.ablation.latent_heat))


def two_material_contact(case, z, t):
    """Two half-spaces (the case's two layers: constant k, rho c, initial temperature) in
    perfect contact from t = 0 at the interface: T_i = (e_A T_A + e_B T_B)/(e_A + e_B) with
    e = sqrt(k rho c), and erfc profiles either side."""
    plies = case.layer_stack()
    if len(plies) != 2:
        raise ValueError(f"layers: the two-material closed form needs two layers, got {len(plies)}")
    side = []
    for i, p in enumerate(plies):
        v = p.material.virgin
        k = _const(v.k, f"layers.{i}.material.virgin.k")
        rc = _const(v.density, f"layers.{i}.material.virgin.density") * _const(v.cp, f"layers.{i}.material.virgin.cp")
        T0 = case.initial_temperature if p.initial_temperature is None else p.initial_temperature
        side.append((k, rc, T0))
    (ka, ca, Ta), (kb, cb, Tb) = side
    ea, eb = np.sqrt(ka * ca), np.sqrt(kb * cb)
    Ti = (ea * Ta + eb * Tb) / (ea + eb)
    s = z - plies[1].z0
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = np.where(t > 0, t, 1.0)
        A = Ta + (Ti - Ta) * erfc(-s / (2 * np.sqrt(ka / ca * tt)))
        B = Tb + (Ti - Tb) * erfc(s / (2 * np.sqrt(kb / cb * tt)))
    T = np.where(s < 0, A, B)
    return np.where(t > 0, T, np.where(s < 0, Ta, Tb))


CLOSED_FORMS = {"semi_infinite_flux": semi_infinite_flux, "slab_flux": slab_flux,
                "gaussian_beam_centre": gaussian_beam_centre, "beer_lambert_surface": beer_lambert_surface,
                "two_material_contact": two_material_contact}


def reference_spec(name: str) -> dict:
    return tomllib.loads((folders()[name] / "reference.toml").read_text())


def compare(name: str, run_dir: Path) -> list[Outcome]:
    """Compare the run directory of verification case ``name`` with its reference."""
    from .driver import case_of_run, open_run

    spec = reference_spec(name)
    run = open_run(run_dir)
    case = case_of_run(run_dir)
    kind = spec["kind"]
    if kind == "steady_recession":
        h = run.history()
        t, d = h["time"], h["ablation_depth_m"]
        late = t > 0.5 * t[-1]
        v = float(np.polyfit(t[late], d[late], 1)[0])
        ref = steady_recession_speed(case)
        return [Outcome(name, "recession speed", v / ref - 1.0,
                        f"{v * 1e3:.5g} mm/s against {ref * 1e3:.5g} mm/s, fit over t > {0.5 * t[-1]:g} s",
                        float(spec["tolerance_rel"]), "rel")]
    p = run.probes()
    t = p["time"]
    rel = "tolerance_rel" in spec
    unit = "rel" if rel else "K"
    errors = {}  # probe: (times, msph, reference, error)
    if kind == "data":
        ref_tab = np.genfromtxt(folders()[name] / "reference.csv", delimiter=",", names=True)
    for probe, pos in case.probes.items():
        if kind == "data":
            sel = np.isin(np.round(t, 9), np.round(ref_tab["time"], 9))
            if sel.sum() != ref_tab["time"].size:
                raise ValueError(f"{name}: the run has no rows at the reference times {ref_tab['time']}")
            tt, T, R = t[sel], p[probe][sel], ref_tab[probe]
        else:
            tt, T = t, p[probe]
            R = CLOSED_FORMS[kind](case, np.full(tt.size, pos[-1]), tt)
        with np.errstate(divide="ignore", invalid="ignore"):  # rel.: 0/0 at t = 0 is no error
            err = np.nan_to_num((T - R) / (R - case.initial_temperature)) if rel else T - R
        errors[probe] = (tt, T, R, err)

    def worst(rows_of, what, tol_key):
        best = (0.0, "no rows")
        for probe, (tt, T, R, err) in errors.items():
            rows = np.flatnonzero(rows_of(tt))
            if rows.size == 0:
                continue
            i = rows[int(np.argmax(np.abs(err[rows])))]
            if not np.isfinite(err[i]) or abs(err[i]) >= abs(best[0]):
                best = (float(err[i]), f"probe {probe} at t = {tt[i]:.4g} s: {T[i]:.2f} K against {R[i]:.2f} K")
        return Outcome(name, what, best[0], best[1], float(spec[tol_key]), unit)

    start = float(spec.get("from_time", 0.0))
    span = ("probes, reference rows" if kind == "data" else
            "probes, whole run" if start == 0.0 else f"probes, t >= {start:g} s")
    out = [worst(lambda tt: tt >= start - 1e-12, span + (" (rel.)" if rel else ""),
                 "tolerance_rel" if rel else "tolerance_K")]
    final_key = "final_tolerance_rel" if rel else "final_tolerance_K"
    if final_key in spec:
        out.append(worst(lambda tt: tt == tt[-1], "probes, last row" + (" (rel.)" if rel else ""), final_key))
    return out


def verify(names=None, out: Path | str = "verification", threads=None, log=print, plot=False) -> list[Outcome]:
    """Run the verification cases (default: all) into ``out/<name>`` and compare each with its
    reference; returns the outcomes (also printed through ``log``)."""
    from .. import case as casemod
    from .driver import run

    known = folders()
    names = sorted(known) if not names else list(names)
    bad = [n for n in names if n not in known]
    if bad:
        raise casemod.CaseError([f"no verification case {n!r} (there are: {', '.join(sorted(known))})"
                                 for n in bad], "verify")
    out = Path(out)
    results = []
    for n in names:
        c = casemod.load(n)
        res = run(c, out=out / n, progress="off", threads=threads, overwrite=True)
        got = compare(n, res.out_dir)
        if plot:
            plot_comparison(n, res.out_dir)
        for o in got:
            log(o.line())
        results += got
    return results


def plot_comparison(name: str, run_dir: Path) -> Path:
    """PNG of the run against its reference: probes and closed form (or data), or the
    recession depth and the steady speed; written to ``run_dir/plots/verification.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .driver import case_of_run, open_run

    spec = reference_spec(name)
    run = open_run(run_dir)
    case = case_of_run(run_dir)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    if spec["kind"] == "steady_recession":
        h = run.history()
        ax.plot(h["time"], h["ablation_depth_m"] * 1e3, label="msph")
        v = steady_recession_speed(case)
        t = h["time"]
        late = t > 0.5 * t[-1]
        b = float(np.mean(h["ablation_depth_m"][late] - v * t[late]))
        ax.plot(t[late], (v * t[late] + b) * 1e3, "k--", label=f"steady speed {v * 1e3:.3g} mm/s")
        ax.set_ylabel("recession (mm)")
    else:
        p = run.probes()
        t = p["time"]
        fine = np.linspace(t[0], t[-1], 400)
        if spec["kind"] == "data":
            ref = np.genfromtxt(folders()[name] / "reference.csv", delimiter=",", names=True)
        for j, (probe, pos) in enumerate(case.probes.items()):
            line, = ax.plot(t, p[probe], label=f"msph {probe}")
            if spec["kind"] == "data":
                ax.plot(ref["time"], ref[probe], "o", color=line.get_color(), mfc="none")
            else:
                ax.plot(fine, CLOSED_FORMS[spec["kind"]](case, np.full(fine.size, pos[-1]), fine), "k--",
                        lw=0.8, label="reference" if j == 0 else None)
        ax.set_ylabel("temperature (K)")
    ax.set_xlabel("time (s)")
    ax.set_title(f"{name}: msph against the reference")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    dest = Path(run_dir) / "plots" / "verification.png"
    dest.parent.mkdir(exist_ok=True)
    fig.savefig(dest)
    plt.close(fig)
    return dest
