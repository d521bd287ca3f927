"""Small complete runs shared by the output, plot and restart tests."""

import subprocess
import sys

import msph

#: gfrp-laser-small on 12^3 particles with a strong beam: pyrolysis, ablation (several
#: removal events) and outputs, 200 steps in a couple of seconds.
ABLATING = ["geometry.counts=[12,12,12]", "laser.power=500", "time.end=0.4",
            "output.interval=0.02", "output.fields_interval=0.04"]


def ablating_case(*extra):
    return msph.load_case("gfrp-laser-small", ABLATING + list(extra))


def set_args(*extra):
    """The same case for the command line: ``gfrp-laser-small --set ...``."""
    args = ["gfrp-laser-small"]
    for s in ABLATING + list(extra):
        args += ["--set", s]
    return args


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "msph", *args], capture_output=True, text=True, **kw)
