"""The MPI tests: run under an MPI launcher, every rank runs pytest on these files::

    mpiexec -n 2 python -m pytest tests/mpi     (and -n 3, -n 4: oversubscribed is fine)

Outside ``mpiexec`` (or with one rank) they are not collected: the serial suite covers that.
Each test is collective: all ranks run it and compare on rank 0, then agree on the verdict
(so a failure on one rank fails the test on all, and nobody waits forever)."""

import sys
from pathlib import Path

# Oversubscribed ranks (4 on 2 cores) must not spin while they wait: msph itself makes the
# OpenMP threads sleep at barriers after a short spin (OMP_WAIT_POLICY=PASSIVE, GOMP_SPINCOUNT=300
# unless set, msph/__init__.py).

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/run_cases.py

from msph import parallel  # noqa: E402

collect_ignore_glob = [] if parallel.world().size > 1 else ["test_*.py"]
