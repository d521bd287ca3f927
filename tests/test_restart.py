"""Checkpoint/restart, interruption by signals, kill -9, corrupted checkpoints, blow-up.

The reference of every comparison is the same case run without interruption: after a
restart the probes and history files must be byte-identical and every field of every
fields.vtkhdf step bit-identical (the HDF5 container's bytes differ with its write
history; its contents do not).
"""

import filecmp
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from run_cases import ablating_case, cli, set_args

import msph
from msph import checkpoint
from msph.driver import Interrupted


def quiet_run(case, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the property-table clamp warning
        return msph.run(case, progress="off", **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return quiet_run(ablating_case(), out=tmp_path_factory.mktemp("ref") / "run")


def assert_same_run(a, b):
    for f in ("probes.csv", "history.csv"):
        assert filecmp.cmp(a / f, b / f, shallow=False), f"{f} differs"
    fa, fb = msph.read_fields(a / "fields.vtkhdf"), msph.read_fields(b / "fields.vtkhdf")
    assert len(fa) == len(fb)
    np.testing.assert_array_equal(fa.times, fb.times)
    for sa, sb in zip(fa.steps, fb.steps):
        assert sa.keys() == sb.keys()
        for k in sa:
            np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)


@pytest.mark.parametrize("stop", [37, 100, 157])
def test_stop_and_restart_is_bitwise(reference, tmp_path, stop):
    """Stopped after `stop` steps (before, at and after the first removals), restarted,
    finished: identical to the uninterrupted run."""
    d = tmp_path / "run"
    with pytest.raises(Interrupted, match="msph run --restart"):
        quiet_run(ablating_case(), out=d, stop_after=stop)
    h = msph.output.read_csv(d / "history.csv")
    assert h["time"][-1] < 0.4  # really stopped early
    quiet_run(ablating_case(), restart=d)
    assert_same_run(reference.out_dir, d)
    assert msph.open_run(d).meta["status"] == "completed"
    removed = reference.history()["removed_mass_kg"]
    assert removed[-1] > 0


def _start(tmp_path, *extra):
    d = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "msph", "run", *set_args(*extra), "--out", str(d),
                          "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return d, p


def _wait_rows(d, rows, p, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        f = d / "history.csv"
        if f.exists() and f.read_text().count("\n") > rows:
            return
        if p.poll() is not None:
            pytest.fail(f"the run ended before it could be signalled: {p.stderr.read()}")
        time.sleep(0.02)
    pytest.fail("the run produced no rows")


def test_sigterm_checkpoints_and_restarts(reference, tmp_path):
    d, p = _start(tmp_path)
    _wait_rows(d, 4, p)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "interrupted by SIGTERM" in err and f"msph run --restart {d}" in err
    assert checkpoint.list_checkpoints(d / "checkpoints")
    r = cli("run", "--restart", str(d), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert_same_run(reference.out_dir, d)


def test_sigkill_leaves_readable_outputs_and_restarts(reference, tmp_path):
    """kill -9 at an arbitrary moment: probes/history parse up to their last complete row,
    fields.vtkhdf reads up to its last complete step, and a restart from the last
    checkpoint reproduces the uninterrupted run."""
    d, p = _start(tmp_path, "checkpoint.interval=0.05")
    _wait_rows(d, 9, p)  # past the first checkpoint (t = 0.05 s; rows every 0.02 s)
    p.kill()
    p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL
    h = msph.output.read_csv(d / "history.csv")
    assert h["time"].size >= 9 and np.isfinite(h["T_max"]).all()
    f = msph.read_fields(d / "fields.vtkhdf")
    assert len(f) >= 1 and all(np.isfinite(s["T"]).all() for s in f.steps)
    r = cli("run", "--restart", str(d), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert_same_run(reference.out_dir, d)


def _two_checkpoints(tmp_path):
    d = tmp_path / "run"
    with pytest.raises(Interrupted):
        quiet_run(ablating_case("checkpoint.interval=0.1"), out=d, stop_after=130)
    cks = checkpoint.list_checkpoints(d / "checkpoints")
    assert [c.name for c in cks] == ["step-0000000130.ckpt", "step-0000000100.ckpt"]
    return d, cks


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage"])
def test_corrupted_newest_checkpoint_falls_back(reference, tmp_path, damage):
    d, cks = _two_checkpoints(tmp_path)
    data = bytearray(cks[0].read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 3]
    else:
        data = bytearray(b"not a checkpoint at all")
    cks[0].write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="skipping checkpoint"):
        quiet_run_warn(ablating_case("checkpoint.interval=0.1"), restart=d)
    assert_same_run(reference.out_dir, d)


def quiet_run_warn(case, **kw):
    """Like quiet_run but lets the checkpoint warnings through."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*property tables.*")
        return msph.run(case, progress="off", **kw)


def test_no_usable_checkpoint_is_exit_2(tmp_path):
    d, cks = _two_checkpoints(tmp_path)
    for c in cks:
        c.write_bytes(c.read_bytes()[:100])
    r = cli("run", "--restart", str(d), "--no-progress")
    assert r.returncode == 2
    assert "no usable checkpoint" in r.stderr and "truncated" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("run", "--restart", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_restart_refuses_a_different_case(tmp_path):
    d, _ = _two_checkpoints(tmp_path)
    r = cli("run", *set_args("laser.power=400"), "--restart", str(d))
    assert r.returncode == 2 and "differs" in r.stderr


def test_blow_up_stops_with_last_good_state(tmp_path):
    """dt far above the stable limit (forced): exit 3, the step, particle, position and cause
    named; outputs hold only finite values; a checkpoint of the last good state exists."""
    d = tmp_path / "run"
    # the stable limit is 0.92 s here (fastest decay rate 2.2 1/s, of which 1.0 1/s is
    # conduction): 10 s grows the fastest conduction mode by |1 - 10| = 9 per step
    r = cli("run", *set_args("time.dt=10", "time.end=1000", "laser.power=5", "output.interval=10",
                             "output.fields_interval=10"),
            "--out", str(d), "--force", "--no-progress")
    assert r.returncode == 3, r.stderr
    msg = r.stderr
    assert "numerical blow-up at step" in msg and "particle" in msg and "Likely cause" in msg
    assert "stable limit" in msg and "Traceback" not in msg
    h = msph.output.read_csv(d / "history.csv")
    assert np.isfinite(h["T_max"]).all()
    f = msph.read_fields(d / "fields.vtkhdf")
    assert all(np.isfinite(s["T"]).all() and (s["T"] > 0).all() for s in f.steps)
    st = checkpoint.load_latest(d / "checkpoints")[2]
    assert np.isfinite(st["T"]).all()
    assert "failed" in msph.open_run(d).meta["status"]


def test_beyond_tables_clamp_warns_once_or_stops(tmp_path):
    c = ablating_case("time.end=0.1")
    with pytest.warns(UserWarning, match="beyond the property tables") as rec:
        msph.run(c, out=tmp_path / "a", progress="off")
    assert sum("property tables" in str(w.message) for w in rec) == 1
    r = cli("run", *set_args("time.end=0.1", "material.beyond_tables=stop"), "--out",
            str(tmp_path / "b"), "--no-progress")
    assert r.returncode == 3 and "outside the property tables" in r.stderr


def test_progress_log_lines_when_not_a_terminal(tmp_path):
    r = cli("run", *set_args("time.end=0.02"), "--out", str(tmp_path / "r"))
    assert r.returncode == 0
    assert "T_max =" in r.stderr and "ETA" in r.stderr  # a log record, not a bar
    assert "\r" not in r.stderr
    r = cli("run", *set_args("time.end=0.02"), "--out", str(tmp_path / "q"), "--no-progress")
    assert "ETA" not in r.stderr
    assert os.path.exists(tmp_path / "q" / "fields.vtkhdf")
