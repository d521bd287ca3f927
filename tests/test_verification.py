"""The verification folders (src/msph/data/verification/<name>/): every case runs and lies
within its tolerance; the package's closed forms equal the test suite's own; a run that is
off fails the comparison; the command line."""

import csv
import shutil
import subprocess
import sys

import numpy as np
import pytest

import msph
from msph.app import verification

from test_laser_ablation import laser_material  # noqa: F401  (the same constants as the cases)
from test_solver import ierfc, slab_exact

FAST = [n for n in verification.folders() if n != "tacot-tc1"]  # TC1: tests/test_tacot_tc1.py


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("verification")
    results = verification.verify(FAST, out=out, log=lambda line: print("\n" + line, end=""))
    return out, results


def test_every_verification_case_is_within_its_tolerance(runs):
    _, results = runs
    assert {o.case for o in results} == set(FAST)
    bad = [o.line() for o in results if not o.passed]
    assert not bad, bad


def test_each_folder_has_case_reference_and_readme():
    for name, d in verification.folders().items():
        assert {"case.toml", "reference.toml", "README.md"} <= {p.name for p in d.iterdir()}, name
        spec = verification.reference_spec(name)
        assert spec["kind"] in (*verification.CLOSED_FORMS, "steady_recession", "data"), name
        assert msph.load_case(name).name == name  # msph run NAME runs it
        if spec["kind"] == "data":
            assert (d / "reference.csv").is_file()


def test_closed_forms_equal_the_test_suites_own():
    z, t = np.array([0.0, 5e-4, 2e-3]), np.array([0.3, 1.0, 2.0])
    c = msph.load_case("semi-infinite-flux")
    kappa = 1e-6
    own = 300 + 2 * 1e5 * np.sqrt(kappa * t) * ierfc(z / (2 * np.sqrt(kappa * t)))
    np.testing.assert_allclose(verification.semi_infinite_flux(c, z, t), own, rtol=1e-13)
    c = msph.load_case("slab-flux")
    for zz, tt in zip(z, t * 4):
        own = 300 + slab_exact(np.array([zz]), tt, 0.01, 1.0, 1000.0, 1000.0, 1e5)[0]
        assert verification.slab_flux(c, np.array([zz]), np.array([tt]))[0] == pytest.approx(own, rel=1e-13)
    c = msph.load_case("gaussian-beam")
    r = 2e-3 / np.sqrt(2)
    own = 300 + 0.8 * 12.5 / (np.pi**1.5 * r) * np.arctan(2 * np.sqrt(kappa * t) / r)
    np.testing.assert_allclose(verification.gaussian_beam_centre(c, z * 0, t), own, rtol=1e-13)
    c = msph.load_case("steady-recession")
    assert verification.steady_recession_speed(c) == pytest.approx(1e6 / (1000 * 1000 * 500))


def test_a_run_that_is_off_fails(runs, tmp_path):
    """The same run with its surface probe 0.8 K too warm in one row (at 0.4 s, where it is 0.15 K too cold): outside the 0.5 K of
    the whole-run tolerance (its error is 0.30 K)."""
    out, _ = runs
    d = tmp_path / "off"
    shutil.copytree(out / "semi-infinite-flux", d)
    rows = list(csv.reader(open(d / "probes.csv")))
    rows[5][1] = repr(float(rows[5][1]) + 0.8)
    with open(d / "probes.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    got = verification.compare("semi-infinite-flux", d)
    assert not got[0].passed and got[1].passed
    assert "FAIL" in got[0].line() and "t = 0.4 s" in got[0].line()


def test_cli_verify(tmp_path):
    r = subprocess.run([sys.executable, "-m", "msph", "verify", "beer-lambert", "--out", str(tmp_path / "v"),
                        "--plot"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "beer-lambert" in r.stdout and "PASS" in r.stdout and "1 of 1 comparisons" in r.stdout
    assert (tmp_path / "v" / "beer-lambert" / "plots" / "verification.png").is_file()
    r = subprocess.run([sys.executable, "-m", "msph", "verify", "no-such"], capture_output=True, text=True,
                       cwd=tmp_path)
    assert r.returncode == 2 and "no verification case 'no-such'" in r.stderr
    assert not (tmp_path / "verification").exists()
    r = subprocess.run([sys.executable, "-m", "msph", "cases"], capture_output=True, text=True)
    listed = r.stdout.split("verification cases", 1)[1]
    assert all(n in listed for n in verification.folders())
