"""A run in which one rank raises once it has passed step 3 (``mpiexec -n 2 python
fail_rank.py OUT``): every rank must stop, with the error shown, instead of waiting for the
failed one. (The driver advances the Simulation by runs of steps: ``advance``.)"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msph.app import cli
from msph import parallel  # noqa: E402
from msph.solver import Simulation  # noqa: E402
from run_cases import set_args  # noqa: E402

original = Simulation.advance


def advance(self, steps, dt, *args, **kw):
    if self.comm.rank == 1 and self.step_index >= 3:
        raise RuntimeError("injected failure on rank 1")
    return original(self, steps, dt, *args, **kw)


Simulation.advance = advance
assert parallel.world().size > 1
sys.exit(cli.main(["run", *set_args(), "--out", sys.argv[1], "--no-progress", "--threads", "1"]))
