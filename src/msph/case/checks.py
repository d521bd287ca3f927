"""What is checked about a case beyond its validity: whether it fits this machine's memory
(``msph check`` and the start of a run; a case is valid on any machine) and whether its
output rows can show a pulsed beam (warnings)."""


from __future__ import annotations

import math

from .schema import BYTES_PER_PARTICLE, Case


def physical_memory() -> int | None:
    """Bytes of physical memory of this machine (None if unknown)."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def memory_problem(case: Case) -> str | None:
    """The refusal of a case too large for this machine's memory (None if it fits or the
    memory is unknown). Not part of :func:`validate`: a case is valid whatever machine it is
    checked on; ``msph check`` and the start of a serial run ask this."""
    n, need = case.memory_estimate()
    have = physical_memory()
    if not have or need <= have:
        return None
    return (f"geometry: {n} particles need about {need / 1e9:.3g} GB of memory (about "
            f"{BYTES_PER_PARTICLE} B per particle, measured by msph bench size), more than this "
            f"machine's {have / 1e9:.3g} GB; use fewer particles (geometry.counts or "
            f"geometry.spacing), split the run over the memory of several nodes with mpiexec, "
            f"or pass --force to try anyway")


def pulse_sampling_warnings(case: Case) -> list[str]:
    """Warnings (one line each, naming the keys) when the rows of probes.csv and history.csv
    cannot show a pulsed beam's pulses. The rule: the row interval -- ``output.interval``
    (default end/200) rounded to whole time steps, as the run writes them -- must be at most
    half the pulse length, two rows or more per pulse. The warning says what a longer one
    does: a whole multiple of the pulse period (or any interval whose rows drift through the
    pulse train more slowly than the run lasts) samples every row at the same phase, and the
    pulses are invisible; one longer than half the period aliases the pulse train into a false,
    slower oscillation (its period is given); one shorter than that but longer than half the
    pulse length misses the shape of each pulse."""
    las = case.laser
    if las is None or las.temporal != "pulsed":
        return []
    dt, end = case.time.dt, case.time.end
    given = case.output.interval
    every = max(1, round((given or end / 200) / dt))
    rows = every * dt  # the interval of the rows as written
    period, pulse = 1.0 / las.repetition_rate, las.pulse_length
    if rows <= pulse / 2 * (1 + 1e-9) or pulse >= period * (1 - 1e-9):  # resolved, or always on
        return []
    what = (f"output.interval: rows every {rows:.6g} s" if given is not None else
            f"output.interval: not set, rows every end/200 = {rows:.6g} s")
    beam = (f"the laser's pulses (laser.repetition_rate = {las.repetition_rate:g} Hz: a period "
            f"of {period:.6g} s; laser.pulse_length = {pulse:.6g} s)")
    fix = f"use output.interval <= {pulse / 2:.6g} s (half the pulse length: two rows or more per pulse)"
    if dt > pulse / 2 * (1 + 1e-9):
        fix += f"; time.dt = {dt:g} s is longer than that too: the time steps do not resolve a pulse"
    n = round(rows / period)
    alias = abs(1.0 / period - n / rows)  # the pulse frequency as the rows see it, Hz
    unseen = "the pulses do not show in probes.csv and history.csv"
    if rows > period / 2 and abs(rows / period - n) <= 1e-6 * n:
        return [f"{what}, {n} x the pulse period of {beam}: every row falls at the same phase "
                f"of the pulse train, and {unseen}; {fix}"]
    if rows > period / 2 and alias * end <= 1.0:
        return [f"{what}, nearly {n} x the pulse period of {beam}: the rows drift through the "
                f"pulse train with an apparent period of {1.0 / alias:.6g} s, longer than the run "
                f"(time.end = {end:g} s), so {unseen}; {fix}"]
    if rows > period / 2:
        return [f"{what}, more than half the pulse period of {beam}: the rows alias the pulse "
                f"train into a false oscillation of period {1.0 / alias:.6g} s in probes.csv and "
                f"history.csv; {fix}"]
    return [f"{what}, more than half the pulse length of {beam}: fewer than two rows per pulse, "
            f"so the rows do not resolve the pulses; {fix}"]


def probe_interface_warnings(case: Case) -> list[str]:
    """Warnings for probes on an interface plane with a contact conductance: the particle
    there carries the temperature of the back side of the jump (the layer behind), not that of
    the front side. (With perfect contact it is the interface temperature: no warning.)"""
    if not case.layers:
        return []
    plies = case.layer_stack()
    nz = case.geometry.particle_counts()[-1]
    dz0 = case.geometry.lengths[-1] / (nz - 1)
    out = []
    for name, pos in case.probes.items():
        z = pos[-1]
        for k, p in enumerate(plies[1:]):
            # the spacing in front of the interface (graded layers: the front ply's last one)
            dz = plies[k].spacings[-1] if plies[k].spacings is not None else dz0
            if p.contact_conductance is not None and abs(z - p.z0) < 0.25 * dz:
                out.append(f"probes.{name}: at z = {z:g} m, on the interface in front of {p.key} "
                           f"(contact_conductance = {p.contact_conductance:g} W/(m^2 K)): the probe reads "
                           f"the temperature of the back side of the jump, {p.key}'s; for the front "
                           f"side's, put it a spacing ({dz:g} m) in front of the plane")
                break
    return out


def symmetry_plane_warnings(case: Case) -> list[str]:
    """A warning when the beam (its centre, a moving beam's every position) stays on a lateral
    face -- the usual way to model half or a quarter of a plate -- while a ply's in-plane
    principal axes are turned against the faces (an angle that is not a multiple of 90 degrees,
    k1 != k2): mirroring such a ply turns +phi into -phi, so the adiabatic face is not a
    symmetry plane for it, and the body is a plate cut there, not part of a larger one."""
    from .schema import _in_plane_anisotropic, _ply_angle

    las = case.laser
    g = case.geometry
    if las is None or g.dim < 2 or las.profile == "uniform":
        return []
    if las.path is not None:
        pts = [row[1:] for row in las.path]
    elif las.centre is not None and las.velocity is None:
        pts = [las.centre]
    elif las.centre is not None:
        pts = [las.centre, [c + v for c, v in zip(las.centre, las.velocity)]]  # along its velocity
    else:
        return []  # the face centre
    for p in case.layer_stack():
        m = p.material
        ang = _ply_angle(m)
        if ang is None or not _in_plane_anisotropic(m) or abs(math.remainder(ang, 90.0)) < 1e-9:
            continue
        for a in range(g.dim - 1):
            L = float(g.lengths[a])
            for side, x in (("min", 0.0), ("max", L)):
                if all(abs(q[a] - x) <= 1e-9 * L for q in pts):
                    face = "xy"[a] + "_" + side
                    who = "the material" if p.key == "material" else p.key
                    return [f"laser: the beam stays on the face {face} (a symmetry plane?), but {who} "
                            f"has its fibres at {ang:g} degrees to it: mirroring turns a ply at +phi into "
                            f"one at -phi, so that adiabatic face is the edge of a plate, not a symmetry "
                            f"plane; model the whole plate for the field of the whole plate"]
    return []
