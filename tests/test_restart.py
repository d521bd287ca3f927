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
from msph.io import checkpoint
from msph.app.driver import Interrupted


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
    h = msph.io.output.read_csv(d / "history.csv")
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
    h = msph.io.output.read_csv(d / "history.csv")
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
    assert "warning: time.dt: 10 s is unstable" in msg and "(going on anyway: --force)" in msg
    h = msph.io.output.read_csv(d / "history.csv")
    assert np.isfinite(h["T_max"]).all()
    f = msph.read_fields(d / "fields.vtkhdf")
    assert all(np.isfinite(s["T"]).all() and (s["T"] > 0).all() for s in f.steps)
    st = checkpoint.load_latest(d / "checkpoints")[2]
    assert np.isfinite(st["T"]).all()
    assert "failed" in msph.open_run(d).meta["status"]


def test_beyond_tables_clamp_warns_once_or_stops(tmp_path):
    # a virgin cp table that ends at 1000 K (the preset's reaches 2000 K): the case's surface
    # passes it on its way to the ablation temperature, 1400 K
    short = "material.virgin.cp=[[298.0, 950.0], [1000.0, 1400.0]]"
    c = ablating_case("time.end=0.1", short)
    with pytest.warns(UserWarning, match="beyond the property tables") as rec:
        msph.run(c, out=tmp_path / "a", progress="off")
    assert sum("property tables" in str(w.message) for w in rec) == 1
    r = cli("run", *set_args("time.end=0.1", short, "material.beyond_tables=stop"), "--out",
            str(tmp_path / "b"), "--no-progress")
    assert r.returncode == 3 and "outside the property tables" in r.stderr
    # a start below the tables with 'stop': refused as bad input before anything is written
    # (it ran, wrote its directory and stopped at step 1 with exit code 3)
    r = cli("run", *set_args("time.end=0.1", "material.beyond_tables=stop", "initial_temperature=200"),
            "--out", str(tmp_path / "c"), "--no-progress")
    assert r.returncode == 2 and "initial_temperature: 200 K lies outside the property tables" in r.stderr, r.stderr
    assert not (tmp_path / "c").exists()


def test_progress_log_lines_when_not_a_terminal(tmp_path):
    r = cli("run", *set_args("time.end=0.02"), "--out", str(tmp_path / "r"))
    assert r.returncode == 0
    assert "T_max =" in r.stderr and "ETA" in r.stderr  # a log record, not a bar
    assert "\r" not in r.stderr
    r = cli("run", *set_args("time.end=0.02"), "--out", str(tmp_path / "q"), "--no-progress")
    assert "ETA" not in r.stderr
    assert os.path.exists(tmp_path / "q" / "fields.vtkhdf")


# -- extending a finished run ----------------------------------------------------------------

#: a 1-D column under a strong uniform beam: heats, pyrolyses, ablates within 0.5 s, in well
#: under a second. Output rows every 0.03 s and fields every 0.07 s: 0.5 s is a multiple of
#: neither, so the run's last rows are written only because it ends there.
ONE_D = """
name = "one-d"
material = "gfrp_epoxy"
initial_temperature = 298.0
[geometry]
dim = 1
lengths = [0.005]
counts = [41]
[boundary.front]
type = "flux"
radiation = true
[laser]
profile = "uniform"
peak_intensity = 3e6
[ablation]
temperature = 1400.0
latent_heat = 1.0e6
[probes]
surface = [0.0]
inside = [0.00037]
[time]
dt = 2e-3
end = 0.5
[output]
interval = 0.03
fields_interval = 0.07
"""


def one_d(tmp_path, *overrides):
    f = tmp_path / "one-d.toml"
    f.write_text(ONE_D)
    return f, msph.load_case(str(f), list(overrides))


@pytest.fixture(scope="module")
def one_d_long(tmp_path_factory):
    """The single run to t = 1 s that every extended run must equal."""
    d = tmp_path_factory.mktemp("long")
    _, c = one_d(d, "time.end=1.0")
    return quiet_run(c, out=d / "run").out_dir


@pytest.mark.parametrize("first_end", ["0.5", "0.301"])
def test_finished_run_extended_equals_one_longer_run(one_d_long, tmp_path, first_end):
    """A finished run, extended with --restart --set time.end=1: probes.csv and history.csv
    byte for byte, every field of every fields.vtkhdf step bit for bit those of one run to
    t = 1 s. 0.5 s ends on a full step between output times; 0.301 s ends with a shorter
    step, which the longer run does not take."""
    f, c = one_d(tmp_path, f"time.end={first_end}")
    d = tmp_path / "run"
    first = quiet_run(c, out=d)
    assert first.status == "completed"
    assert msph.io.output.read_csv(d / "history.csv")["time"][-1] == float(first_end)
    assert checkpoint.list_checkpoints(d / "checkpoints"), "a finished run leaves a checkpoint"
    r = cli("run", "--restart", str(d), "--set", "time.end=1.0", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert_same_run(one_d_long, d)
    meta = msph.open_run(d).meta
    assert meta["status"] == "completed" and meta["steps"] == 500


def test_interrupted_restarted_finished_then_extended(one_d_long, tmp_path):
    """Stopped at step 40, restarted to its end (t = 0.5 s, step 250), then extended to 1 s:
    the extension starts from the finished state, not from the interruption's checkpoint,
    says how many steps it ran, and equals the single longer run."""
    f, c = one_d(tmp_path)
    d = tmp_path / "run"
    with pytest.raises(Interrupted):
        quiet_run(c, out=d, stop_after=40)
    r = cli("run", "--restart", str(d), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "one-d: 210 steps (from step 40 to 250) in" in r.stdout
    r = cli("run", "--restart", str(d), "--set", "time.end=1.0", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "restarting from" in r.stderr and "step 250, t = 0.5 s" in r.stderr
    assert "one-d: 250 steps (from step 250 to 500) in" in r.stdout
    assert_same_run(one_d_long, d)
    meta = msph.open_run(d).meta
    assert meta["steps"] == 500 and meta["steps_run"] == 250
    res = msph.open_run(d)
    assert res.steps == 500 and res.steps_run == 250


def _snapshot(d):
    return {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_restart_to_an_earlier_or_the_same_end(tmp_path):
    """time.end before the run's current time: exit 2 naming time.end and the time, nothing
    touched. The same time.end as a finished run: nothing to run, exit 0, nothing touched."""
    f, c = one_d(tmp_path, "time.end=0.301")
    d = tmp_path / "run"
    quiet_run(c, out=d)
    before = _snapshot(d)
    r = cli("run", "--restart", str(d), "--set", "time.end=0.2")
    assert r.returncode == 2, r.stderr
    assert "time.end: 0.2 s is before the run's current time, t = 0.301 s" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("run", "--restart", str(d), "--set", "time.end=0.3005")  # after the checkpoint's 0.3 s
    assert r.returncode == 2 and "t = 0.301 s" in r.stderr
    r = cli("run", "--restart", str(d))
    assert r.returncode == 0, r.stderr
    assert "nothing to run" in r.stderr and "--set time.end=" in r.stderr
    assert _snapshot(d) == before


def test_no_checkpoint_message_and_restart_hint(tmp_path):
    """A run directory without checkpoints: the error says so, without the unrelated line about
    the geometry keys (that belongs to MSPH systems that cannot be solved). The 'not empty'
    error suggests --restart only where there is a checkpoint to restart from."""
    f, c = one_d(tmp_path, "time.end=0.02")
    d = tmp_path / "run"
    quiet_run(c, out=d)
    r = cli("run", str(f), "--out", str(d))
    assert r.returncode == 2 and f"msph run --restart {d}" in r.stderr
    for p in (d / "checkpoints").iterdir():
        p.unlink()
    r = cli("run", str(f), "--out", str(d))
    assert r.returncode == 2 and "--overwrite" in r.stderr and "--restart" not in r.stderr
    r = cli("run", "--restart", str(d))
    assert r.returncode == 2
    assert "no checkpoint to restart from" in r.stderr and "when it finishes" in r.stderr
    assert "geometry" not in r.stderr and "Traceback" not in r.stderr


def test_eta_waits_for_a_measured_rate():
    """A first step that is slow (first-time set-up) and then 1 s per step: no ETA from the
    first step (it would say 49:30 for a 1:40 run), and once measured over enough steps and
    seconds, the ETA of the steady rate. The rate counts the steps of this call only (a
    restart at step 500 of 600 has 100 to go)."""
    import io
    from types import SimpleNamespace

    from msph.app.driver import Progress

    hist = {"T_max": 300.0, "energy_error": 0.0, "char_front_m": 0.0, "ablation_depth_centre_m": 0.0}

    def drive(k0, nsteps, first, then, upto):
        sim = SimpleNamespace(step_index=k0, t=0.0, last_history=hist)
        now = [0.0]
        out = io.StringIO()
        bar = Progress(sim, float(nsteps), nsteps, "log", stream=out, log_every=0.0,
                       clock=lambda: now[0])
        lines = []
        for k in range(k0 + 1, upto + 1):
            now[0] += first if k == k0 + 1 else then
            sim.step_index, sim.t = k, float(k)
            bar.update()
            lines.append(out.getvalue().splitlines()[-1])
        return lines

    lines = drive(0, 100, 30.0, 1.0, 20)
    assert "ETA (measuring)" in lines[0] and "steps/s" not in lines[0]
    assert all("ETA (measuring)" in x for x in lines[:Progress.ETA_MIN_STEPS])
    assert "1.0 steps/s, ETA 0:01:20" in lines[-1]  # 80 steps to go at 1 step/s
    lines = drive(500, 600, 5.0, 0.5, 530)
    assert "2.0 steps/s, ETA 0:00:35" in lines[-1]  # 70 steps at 2 steps/s


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_during_setup_says_so_and_writes_nothing(tmp_path, monkeypatch, signum):
    """A signal while the Simulation is being built stops the run at once with a message that
    says set-up was interrupted and nothing was written; the run directory is not created,
    and the signal handlers are the caller's again afterwards."""
    import msph.app.driver as drv

    real = drv.Simulation

    def slow_setup(*a, **kw):
        os.kill(os.getpid(), signum)
        time.sleep(0.5)  # the handler interrupts this
        return real(*a, **kw)

    monkeypatch.setattr(drv, "Simulation", slow_setup)
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    out = tmp_path / "run"
    t0 = time.perf_counter()
    with pytest.raises(Interrupted) as exc:
        msph.run(ablating_case(), out=out, progress="off")
    assert time.perf_counter() - t0 < 0.4  # stopped at once, not after the sleep
    assert exc.value.signum == signum
    assert f"interrupted by {signal.Signals(signum).name} during set-up, nothing written" in str(exc.value)
    assert not out.exists()
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_sigterm_during_setup_from_the_command_line(tmp_path):
    """msph run killed by SIGTERM in set-up: exit 143 and the message, nothing on disk."""
    code = ("import os, signal, sys, time\n"
            "import msph.app.driver as d\n"
            "real = d.Simulation\n"
            "def slow(*a, **k):\n"
            "    os.kill(os.getpid(), signal.SIGTERM); time.sleep(2); return real(*a, **k)\n"
            "d.Simulation = slow\n"
            "from msph.app.cli import main\n"
            f"sys.exit(main({['run', *set_args(), '--out', str(tmp_path / 'run')]!r}))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 143, r.stderr
    assert "stopped: interrupted by SIGTERM during set-up, nothing written" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "run").exists()


def test_overwrite_leaves_nothing_of_the_old_run(tmp_path):
    """--overwrite once left the old run's fields file and checkpoints beside the new run's
    files, and a later --restart continued from the stale checkpoint (a traceback: the CSVs
    had fewer rows than it needed). Now the old outputs go, the user's other files stay, and the
    restart continues the new run."""
    f, c = one_d(tmp_path, "time.end=0.04")
    d = tmp_path / "run"
    quiet_run(c, out=d)
    (d / "notes.txt").write_text("mine")
    old = sorted(p.name for p in (d / "checkpoints").iterdir())
    r = cli("run", str(f), "--out", str(d), "--overwrite", "--set", "time.end=0.02", "--set",
            "output.fields_interval=0", "--quiet", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert not (d / "fields.vtkhdf").exists() and (d / "notes.txt").read_text() == "mine"
    new = sorted(p.name for p in (d / "checkpoints").iterdir())
    assert new and not set(new) & set(old), (old, new)
    r = cli("run", "--restart", str(d), "--set", "time.end=0.04", "--quiet", "--no-progress")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr


def test_damaged_run_directories_are_refused_naming_the_file(tmp_path):
    """A restart whose probes.csv is gone or short of the checkpoint's rows, a changed case,
    and msph plot of a damaged run: exit 2 with what is wrong (these were tracebacks, or a
    message that did not say which key differed), and no empty plot folder left."""
    import shutil

    f, c = one_d(tmp_path, "time.end=0.04")
    d = tmp_path / "run"
    quiet_run(c, out=d)
    e = tmp_path / "copy"
    shutil.copytree(d, e)
    (d / "probes.csv").unlink()
    r = cli("run", "--restart", str(d), "--set", "time.end=0.08")
    assert r.returncode == 2 and "probes.csv' is missing" in r.stderr and "Traceback" not in r.stderr, r.stderr
    (e / "history.csv").write_text((e / "history.csv").read_text().splitlines()[0] + "\n")
    r = cli("run", "--restart", str(e), "--set", "time.end=0.08")
    assert r.returncode == 2 and "history.csv' has 0 complete rows, the checkpoint needs" in r.stderr, r.stderr
    r = cli("run", "--restart", str(e), "--set", "time.end=0.08", "--set", "time.dt=0.001")
    assert r.returncode == 2 and "time.dt: " in r.stderr and "in the run, 0.001 now" in r.stderr, r.stderr
    (e / "fields.vtkhdf").write_text("not HDF5")
    r = cli("plot", str(e), "--out", str(tmp_path / "p"))
    assert r.returncode == 2 and "cannot be plotted" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "p").exists()
    (tmp_path / "afile").write_text("")
    r = cli("plot", str(e), "--out", str(tmp_path / "afile"))
    assert r.returncode == 2 and "exists and is not a directory" in r.stderr, r.stderr
