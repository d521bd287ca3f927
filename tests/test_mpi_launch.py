"""MPI runs started by a launcher: the command line under mpiexec, a rank that fails, and
the launcher's termination signal. Skipped where the MPI extra (mpi4py, mpiexec) is missing.
The bitwise comparisons with serial runs are in tests/mpi (run under mpiexec)."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from msph.app import driver
from run_cases import differences, set_args

pytest.importorskip("mpi4py")
MPIEXEC = shutil.which("mpiexec") or shutil.which("mpiexec", path=str(Path(sys.executable).parent))
pytestmark = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (pip install 'msph[mpi]')")
HERE = Path(__file__).resolve().parent


def mpiexec(n, *args, **kw):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return [MPIEXEC, "-n", str(n), *args], env


def test_rank_error_stops_every_rank(tmp_path):
    """One rank raises: the job ends (no hang) within the timeout, non-zero, with the
    error and the rank shown."""
    cmd, env = mpiexec(2, sys.executable, str(HERE / "mpi" / "fail_rank.py"), str(tmp_path / "run"))
    t0 = time.monotonic()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0
    assert "error on MPI rank 1 of 2: RuntimeError: injected failure on rank 1" in p.stderr
    assert time.monotonic() - t0 < 120


def test_cli_under_mpiexec_equals_serial(tmp_path):
    """``mpiexec -n 2 msph run`` writes the same files as ``msph run`` (bitwise), says how it
    ran, and records the decomposition and the halo traffic per rank in run.json."""
    serial = subprocess.run([sys.executable, "-m", "msph", "run", *set_args(), "--out",
                             str(tmp_path / "s"), "--no-progress", "--threads", "1"],
                            capture_output=True, text=True, timeout=300)
    assert serial.returncode == 0, serial.stderr
    cmd, env = mpiexec(2, sys.executable, "-m", "msph", "run", *set_args(), "--out",
                       str(tmp_path / "m"), "--no-progress", "--threads", "1")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "2 MPI ranks x 1 OpenMP threads" in p.stderr
    assert p.stdout.count("steps in") == 1  # one summary, from rank 0
    a, b = driver.open_run(tmp_path / "s"), driver.open_run(tmp_path / "m")
    for name in ("probes", "history"):
        for k, v in getattr(a, name)().items():
            assert np.array_equal(v, getattr(b, name)()[k], equal_nan=True), (name, k)
    meta = b.meta
    assert meta["ranks"] == 2 and len(meta["per_rank"]) == 2
    for r in meta["per_rank"]:
        assert r["exchange_bytes"] > 0 and r["ghosts"] > 0


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_killed_mpi_run_restarts_bitwise(tmp_path, how):
    """SIGTERM to mpiexec (what a batch system sends at its wall limit): every rank finishes
    its step, a checkpoint is written, the job exits non-zero saying how to restart. SIGKILL
    to the whole job (no warning): the newest periodic checkpoint and the outputs written so
    far survive. Either way the restart on 2 ranks finishes with fields, probes and history
    identical to an uninterrupted serial run."""
    out = tmp_path / "run"
    args = [*set_args("time.end=1.2", "checkpoint.interval=0.1")]
    cmd, env = mpiexec(2, sys.executable, "-m", "msph", "run", *args, "--out", str(out),
                       "--no-progress", "--threads", "1")
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    hist, ck = out / "history.csv", out / "checkpoints"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:  # wait until it is stepping (and has checkpointed)
        rows = len(hist.read_text().splitlines()) if hist.exists() else 0
        if rows > (8 if how == "SIGTERM" else 14) and (how == "SIGTERM" or list(ck.glob("*.ckpt"))):
            break
        time.sleep(0.05)
    if how == "SIGTERM":
        p.send_signal(signal.SIGTERM)
    else:
        os.killpg(p.pid, signal.SIGKILL)
    _, err = p.communicate(timeout=120)
    assert p.returncode != 0
    if how == "SIGTERM":
        assert "continue with: msph run --restart" in err, err
    assert list(ck.glob("*.ckpt")), "no checkpoint written"
    cmd, env = mpiexec(2, sys.executable, "-m", "msph", "run", "--restart", str(out),
                       "--no-progress", "--threads", "1")
    q = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert q.returncode == 0, q.stderr
    ref = subprocess.run([sys.executable, "-m", "msph", "run", *args, "--out", str(tmp_path / "ref"),
                          "--no-progress", "--threads", "1"], capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr
    assert differences(tmp_path / "ref", out) == []


def test_bench_scaling_prints_the_table_and_the_model(tmp_path):
    """``msph bench scaling``: one row per configuration with the measured halo traffic
    (2 ranks exchange, 1 rank does not), and the plan-based model against the all-gather."""
    import json

    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "msph", "bench", "scaling", "gfrp-laser-small",
                        "--ranks", "1,2", "--threads", "1", "--steps", "4", "--json", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "speed-up" in r.stdout and "efficiency" in r.stdout
    rows = json.loads(out.read_text())
    assert [(x["ranks"], x["threads"]) for x in rows] == [(1, 1), (2, 1)]
    assert rows[0]["halo_bytes_per_rank_step"] == 0 and rows[1]["halo_bytes_per_rank_step"] > 0
    assert rows[0]["speed_up"] == 1.0
    m = subprocess.run([sys.executable, "-m", "msph", "bench", "scaling", "gfrp-laser",
                        "--model", "2,4,128", "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert m.returncode == 0, m.stderr
    model = json.loads(out.read_text())
    assert [x["ranks"] for x in model] == [2, 4, 128]
    # from the plan: 2 ranks of the 40^3 box hold 2 r + 1 = 5 ghost layers of 40 x 40 particles
    # (r = 2, docs/parallel.md)
    assert model[0]["ghosts_mean"] == 5 * 40 * 40
    assert all(x["halo_bytes_mean"] < 0.25 * x["allgather_bytes_mean"] for x in model[1:])
    # the model is the runs' plan: for gfrp-laser-small on 2 ranks, what the run above measured
    m = subprocess.run([sys.executable, "-m", "msph", "bench", "scaling", "gfrp-laser-small",
                        "--model", "2", "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert m.returncode == 0, m.stderr
    small = json.loads(out.read_text())[0]
    assert small["halo_bytes_mean"] == rows[1]["halo_bytes_per_rank_step"], (small, rows[1])
