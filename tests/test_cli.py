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
