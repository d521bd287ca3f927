"""Small complete runs shared by the output, plot and restart tests."""

import subprocess
import sys
from pathlib import Path

import numpy as np

import msph
from msph.app import driver

#: gfrp-laser-small on 12^3 particles with a strong beam: pyrolysis, ablation (several
#: removal events) and outputs, 200 steps in a couple of seconds.
ABLATING = ["geometry.counts=[12,12,12]", "laser.power=500", "time.dt=2e-3", "time.end=0.4",
            "output.interval=0.02", "output.fields_interval=0.04"]


def ablating_case(*extra):
    return msph.load_case("gfrp-laser-small", ABLATING + list(extra))


def graded_ablating_case(*extra, angle=None):
    """The ablating case with graded layers: half spacings through the front 3 (a plain
    layer), then 6 spacings growing by 2 through a CFRP layer behind a contact conductance.
    The beam drills through the interface into the graded layer. ``angle``: the CFRP layer's
    ply angle (degrees; 30: turned against the front layer's axes, an off-diagonal K'_12)."""
    from msph import case as casemod

    c = ablating_case(*extra)
    dz = c.geometry.lengths[-1] / 11
    raw = c.model_dump(exclude_none=True)
    raw["layers"] = [{"thickness": 3 * dz, "spacing": dz / 2},
                     {"thickness": 8 * dz, "cells": 6, "grading": 2.0, "material": {"preset": "cfrp_epoxy"},
                      "contact_conductance": 2e3}]
    if angle is not None:
        raw["layers"][1]["ply_angle_deg"] = float(angle)
    return casemod.validate(raw)


def set_args(*extra):
    """The same case for the command line: ``gfrp-laser-small --set ...``."""
    args = ["gfrp-laser-small"]
    for s in ABLATING + list(extra):
        args += ["--set", s]
    return args


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "msph", *args], capture_output=True, text=True, **kw)


def differences(a: Path, b: Path) -> list[str]:
    """Bitwise comparison of two run directories: probes, history, every field of every
    output step (except ``rank``, which says who computed a particle)."""
    ra, rb = driver.open_run(a), driver.open_run(b)
    out = []
    for name in ("probes", "history"):
        A, B = getattr(ra, name)(), getattr(rb, name)()
        if list(A) != list(B):
            out.append(f"{name}: columns differ")
            continue
        for k in A:
            if A[k].shape != B[k].shape or not np.array_equal(A[k], B[k], equal_nan=True):
                out.append(f"{name}.{k}")
    fa, fb = ra.fields(), rb.fields()
    if not np.array_equal(fa.times, fb.times):
        out.append("fields: output times differ")
    for s in range(min(len(fa), len(fb))):
        for k, x in fa.step(s).items():
            if k == "rank":
                continue
            y = fb.step(s)[k]
            if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
                out.append(f"fields[{s}].{k}")
    return out
