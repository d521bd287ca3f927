"""Ablation Workshop Test Case 1.0 (PHYSICS.md §11) through the command line.

The built-in case (dx = 0.1 mm, dt = 2 ms) is compared with an independent run at half the
spacing and a quarter of the step (dx = 0.05 mm, dt = 0.5 ms, made with
``msph run tacot-tc1 --set geometry.spacing=5e-5 --set time.dt=5e-4``): the thermocouple
temperatures are converged to within 1 K (measured 0.19 K), the claim of the case file.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from msph.app import verification
from msph.io.output import read_csv

NAMES = ["tc_1mm", "tc_2mm", "tc_4mm", "tc_8mm", "tc_12mm", "tc_16mm", "tc_24mm", "back"]


@pytest.fixture(scope="module")
def tc1_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tc1") / "run"
    r = subprocess.run([sys.executable, "-m", "msph", "run", "tacot-tc1", "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def test_tc1_thermocouples_converged_within_1K(tc1_run):
    """The thermocouples against the fine run (the verification folder's reference.csv),
    read here independently of msph.verification, and msph.verification's comparison."""
    p = read_csv(tc1_run / "probes.csv")
    assert list(p) == ["time", *NAMES]
    ref = read_csv(verification.folders()["tacot-tc1"] / "reference.csv")
    assert list(ref["time"]) == [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    for j, t in enumerate(ref["time"]):
        i = int(np.argmin(np.abs(p["time"] - t)))
        assert p["time"][i] == pytest.approx(t)
        got = np.array([p[k][i] for k in NAMES])
        want = np.array([ref[k][j] for k in NAMES])
        assert np.abs(got - want).max() < 1.0, (t, got - want)
    (o,) = verification.compare("tacot-tc1", tc1_run)
    assert o.passed and abs(o.error) < 1.0


def test_tc1_fronts_gas_flux_and_metadata(tc1_run):
    h = read_csv(tc1_run / "history.csv")
    # converged values of the fine run at 60 s
    assert h["char_front_m"][-1] == pytest.approx(2.722e-3, abs=2e-5)
    assert h["virgin_front_m"][-1] == pytest.approx(15.042e-3, abs=2e-5)
    assert h["gas_flux_front"][-1] == pytest.approx(5.386e-3, rel=2e-3)
    assert np.all(np.diff(h["char_front_m"]) >= -1e-12)  # fronts only advance
    # the prescribed-temperature face's heat is booked from the exchanges (flux form): closes
    assert np.nanmax(np.abs(h["energy_error"])) < 1e-12 and h["energy_in_J"][-1] > 0
    meta = json.loads((tc1_run / "run.json").read_text())
    assert meta["status"] == "completed" and meta["steps"] == 30000 and meta["particles"] == 501
    for key in ("msph_version", "case", "ranks", "threads", "wall_s", "setup_s", "phase_s"):
        assert key in meta
