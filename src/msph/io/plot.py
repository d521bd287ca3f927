"""The figures of a run directory (``msph plot RUN_DIR``), as PNG files in RUN_DIR/plots.

probes.png          temperature histories at the probes
depth_profiles.png  T through the beam centre (the centre column) at several output times
fronts.png          virgin front (tau = 0.98), char front (tau = 0.02) and ablation depth vs t
energy.png          the energy ledger and its relative error vs t
midplane.png        maps of T and of tau (1 virgin, 0 char) on the mid-plane at the last output
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from .output import read_csv, read_fields

FIGURES = ("probes.png", "depth_profiles.png", "fronts.png", "energy.png", "midplane.png")
#: the figures drawn from fields.vtkhdf (skipped, with a warning, without it)
FIELD_FIGURES = ("depth_profiles.png", "midplane.png")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3,
                         "figure.dpi": 120, "savefig.bbox": "tight"})
    return plt


def _centre(meta: dict) -> list[float]:
    """Lateral beam centre (m): laser.centre, else the centre of the front face."""
    case = meta["case"]
    L = case["geometry"]["lengths"]
    las = case.get("laser") or {}
    if las.get("centre") is not None:
        return list(las["centre"])
    return [0.5 * x for x in L[:-1]]


def _lateral_axes(dim: int) -> list[int]:
    """Columns of the 3-D output points that hold the lateral coordinates."""
    return {1: [], 2: [0], 3: [0, 1]}[dim]


def _interfaces(meta) -> list[float]:
    """Depths (m) of the interfaces between the layers of the run's case (none without
    [[layers]], or if the case no longer validates)."""
    if not meta["case"].get("layers"):
        return []
    from ..case import CaseError, validate

    def strip(d):
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if v is not None}
        return [strip(v) for v in d] if isinstance(d, list) else d

    try:
        plies = validate(strip(meta["case"])).layer_stack()
    except CaseError:
        return []
    return [p.z0 for p in plies[1:]]


def plot_run(run_dir, out_dir=None, time: float | None = None) -> list[Path]:
    """Write the figures of ``run_dir``; returns their paths. The figures that need the
    fields file (:data:`FIELD_FIGURES`) are skipped, with a warning saying so, when the run
    wrote none. ``time``: the mid-plane maps at the field output nearest it (s; default the
    last); ValueError if it lies outside the outputs' times."""
    plt = _plt()
    run_dir = Path(run_dir)
    fpath = run_dir / "fields.vtkhdf"
    fields = read_fields(fpath) if fpath.exists() else None
    k_map = None if fields is None or len(fields) == 0 else len(fields) - 1
    if time is not None:  # checked before anything is written
        if k_map is None:
            raise ValueError(f"--time: {time:g} s, but the run has no field outputs")
        t = np.asarray(fields.times)
        if not (t[0] - 1e-9 * max(1.0, abs(t[-1])) <= time <= t[-1] * (1 + 1e-9) + 1e-12):
            raise ValueError(f"--time: {time:g} s is outside the field outputs of the run "
                             f"({t[0]:g} to {t[-1]:g} s)")
        k_map = int(np.argmin(np.abs(t - time)))
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads((run_dir / "run.json").read_text())
    name = meta["case"]["name"]
    dim = int(meta["dim"])
    probes = read_csv(run_dir / "probes.csv")
    hist = read_csv(run_dir / "history.csv")
    written = []

    def save(fig, fname):
        fig.savefig(out / fname)
        plt.close(fig)
        written.append(out / fname)

    # probes
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    t = probes["time"]
    for k, v in probes.items():
        if k != "time":
            ax.plot(t, v, label=k)
    ax.set(xlabel="time (s)", ylabel="temperature (K)", title=f"{name}: probe temperatures")
    if len(probes) > 1:
        ax.legend(fontsize=8)
    save(fig, "probes.png")

    # fronts
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    th = hist["time"]
    for key, label in [("virgin_front_m", "virgin front, pyrolysis onset (tau = 0.98)"),
                       ("char_front_m", "char front (tau = 0.02)"),
                       ("ablation_depth_centre_m", "ablation depth, beam centre"),
                       ("ablation_depth_m", "ablation depth, deepest")]:
        ax.plot(th, 1e3 * hist[key], label=label)
    ax.set(xlabel="time (s)", ylabel="depth below the initial front face (mm)",
           title=f"{name}: fronts along the beam centre")
    ax.legend(fontsize=8)
    save(fig, "fronts.png")

    # energy
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True,
                                  gridspec_kw={"height_ratios": [2, 1]})
    for key, label in [("energy_in_J", "in through the faces (laser included)"),
                       ("absorbed_laser_J", "laser absorbed"),
                       ("energy_lost_J", "lost (convection, radiation)"),
                       ("energy_gas_J", "carried out by pyrolysis gas"),
                       ("energy_removed_J", "removed with ablated material"),
                       ("energy_stored_J", "stored (change)")]:
        ax.plot(th, hist[key], label=label)
    unit = {1: "J/m^2", 2: "J/m", 3: "J"}[dim]
    ax.set(ylabel=f"energy ({unit})", title=f"{name}: energy balance")
    ax.legend(fontsize=8)
    err = hist["energy_error"]
    if np.isfinite(err).any():
        ax2.plot(th, err, color="k")
        ax2.set(ylabel="relative error")
    else:
        ax2.text(0.5, 0.5, "not defined with a prescribed-temperature face", ha="center",
                 va="center", transform=ax2.transAxes)
    ax2.set(xlabel="time (s)")
    save(fig, "energy.png")

    if fields is None or len(fields) == 0:
        if fields is not None:
            why = "fields.vtkhdf holds no complete step"
        elif meta["case"].get("output", {}).get("fields_interval") == 0:
            why = "the run wrote no fields.vtkhdf (output.fields_interval = 0)"
        else:
            why = "the run directory has no fields.vtkhdf"
        warnings.warn(f"skipped {' and '.join(FIELD_FIGURES)}: {why}; they need the particle "
                      f"fields", stacklevel=2)
        return written
    lat = _lateral_axes(dim)
    centre = np.asarray(_centre(meta))

    def column(step):
        p = step["points"]
        if not lat:
            return np.arange(p.shape[0])
        d2 = ((p[:, lat] - centre) ** 2).sum(axis=1)
        return np.flatnonzero(d2 <= d2.min() * (1 + 1e-9) + 1e-18)

    interfaces = _interfaces(meta)

    # depth profiles
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for zi in interfaces:
        ax.axvline(1e3 * zi, color="0.6", lw=0.8, ls="--")
    picks = np.unique(np.linspace(0, len(fields) - 1, min(6, len(fields))).round().astype(int))
    for k in picks:
        s = fields.step(k)
        c = column(s)
        o = np.argsort(s["points"][c, 2])
        ax.plot(1e3 * s["points"][c, 2][o], s["T"][c][o], marker=".", ms=3,
                label=f"t = {fields.times[k]:.3g} s")
    ax.set(xlabel="depth z (mm)", ylabel="temperature (K)",
           title=f"{name}: temperature through the beam centre")
    ax.legend(fontsize=8)
    save(fig, "depth_profiles.png")

    # mid-plane maps at the last output (or the one nearest ``time``)
    k = k_map
    s = fields.step(k)
    p = s["points"]
    tl = fields.times[k]
    if dim == 1:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        o = np.argsort(p[:, 2])
        ax.plot(1e3 * p[o, 2], s["T"][o], label="T (K)")
        ax.set(xlabel="z (mm)", ylabel="temperature (K)", title=f"{name}: t = {tl:.3g} s")
        ax2 = ax.twinx()
        ax2.plot(1e3 * p[o, 2], s["tau"][o], "r--", label="tau")
        ax2.set(ylabel="tau (-): 1 virgin, 0 char", ylim=(-0.05, 1.05))
        save(fig, "midplane.png")
        return written
    if dim == 3:
        y = p[:, 1]
        yc = np.unique(y)[np.argmin(np.abs(np.unique(y) - centre[1]))]
        sel = np.flatnonzero(np.isclose(y, yc, rtol=0, atol=1e-12 + 1e-9 * abs(yc)))
        where = f"y = {1e3 * yc:.3g} mm"
    else:
        sel = np.arange(p.shape[0])
        where = "x-z plane"
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, key, label, cmap in [(axes[0], "T", "temperature (K)", "inferno"),
                                 (axes[1], "tau", "tau (1 virgin, 0 char)", "viridis")]:
        vals = s[key][sel]
        sc = ax.scatter(1e3 * p[sel, 0], 1e3 * p[sel, 2], c=vals, s=12, marker="s", cmap=cmap,
                        linewidths=0, vmin=(0 if key == "tau" else None), vmax=(1 if key == "tau" else None))
        ax.set(xlabel="x (mm)", ylabel="depth z (mm)", title=f"{label}, {where}")
        for zi in interfaces:  # the layers' interfaces
            ax.axhline(1e3 * zi, color="0.7", lw=0.6, ls="--")
        ax.invert_yaxis()
        ax.set_aspect("equal")
        fig.colorbar(sc, ax=ax, shrink=0.85)
    fig.suptitle(f"{name}: t = {tl:.3g} s")
    save(fig, "midplane.png")
    return written
