"""The command line entry point."""

import subprocess
import sys

import msph


def run(*args):
    return subprocess.run([sys.executable, "-m", "msph", *args], capture_output=True, text=True)


def test_version():
    r = run("--version")
    assert r.returncode == 0
    assert r.stdout.strip() == f"msph {msph.__version__}"


def test_info():
    r = run("info")
    assert r.returncode == 0
    assert "OpenMP threads" in r.stdout


def test_cases_and_show_case(tmp_path):
    r = run("cases")
    assert r.returncode == 0
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert {"gfrp-laser", "gfrp-laser-small", "tacot-tc1"} <= set(names)
    assert "(default)" in [line for line in r.stdout.splitlines() if line.startswith("gfrp-laser ")][0]
    r = run("show-case", "tacot-tc1")
    assert r.returncode == 0 and 'name = "tacot-tc1"' in r.stdout
    # what show-case prints is a valid case file
    import msph

    f = tmp_path / "copy.toml"
    f.write_text(r.stdout)
    assert msph.load_case(str(f)).name == "tacot-tc1"
    r = run("show-case", "nope")
    assert r.returncode == 2 and "no built-in case 'nope'" in r.stderr
