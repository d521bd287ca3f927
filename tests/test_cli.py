"""The command line entry point."""

import os
import subprocess
import sys

import pytest

import msph


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "msph", *args], capture_output=True, text=True,
                          cwd=cwd)


def test_version():
    r = run("--version")
    assert r.returncode == 0
    assert r.stdout.strip() == f"msph {msph.__version__}"


def test_info():
    r = run("info")
    assert r.returncode == 0
    assert "OpenMP threads" in r.stdout
    assert "core: compiler" in r.stdout and "MPI:" in r.stdout


def test_cases_and_show_case(tmp_path):
    r = run("cases")
    assert r.returncode == 0
    names = [line.split()[0] for line in r.stdout.splitlines() if line.strip()]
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


def test_check_good_and_bad(tmp_path):
    r = run("check", "tacot-tc1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for key in ("particles       501", "conduction      MSPH stencil of 5 points, flux form",
                "stable dt <=", "for any conductivity field", "steps           30000", "memory", "estimate"):
        assert key in r.stdout, r.stdout
    r = run("check", "tacot-tc1", "--set", "time.dt=0.05", cwd=tmp_path)
    assert r.returncode == 2 and "time.dt: 0.05 s is unstable" in r.stderr
    assert not any(tmp_path.iterdir())  # check writes nothing


def test_help_is_plain_text_with_exit_codes():
    r = run("--help")
    assert r.returncode == 0
    assert "``" not in r.stdout and ":mod:" not in r.stdout
    for code in ("0 done", "2 bad input", "3", "4 stopped by --stop-after", "130", "143"):
        assert code in r.stdout, code


def test_check_threads(tmp_path):
    r = run("check", "tacot-tc1", "--threads", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "(1 thread)" in r.stdout
    r = run("check", "tacot-tc1", "--threads", "0", cwd=tmp_path)
    assert r.returncode == 2 and "--threads" in r.stderr and "positive integer" in r.stderr


@pytest.mark.parametrize("user, seen, spin", [({}, "PASSIVE", "300"),
                                              ({"OMP_WAIT_POLICY": "active"}, "ACTIVE", "30000000000"),
                                              ({"GOMP_SPINCOUNT": "77"}, "PASSIVE", "77"),
                                              ({"OMP_WAIT_POLICY": "passive"}, "PASSIVE", "0")])
def test_openmp_threads_wait_passively_unless_the_user_says_otherwise(user, seen, spin):
    """The core's OpenMP runtime reads OMP_WAIT_POLICY (and libgomp GOMP_SPINCOUNT) when msph
    loads it: by default PASSIVE after a spin of 300 iterations (spinning barriers doubled
    the step time on a shared machine; sleeping at once cost a wake-up at every parallel loop
    on an idle one), the user's choice kept: a policy of their own without our spin, a spin
    count of their own. libgomp's own report (OMP_DISPLAY_ENV) says what it uses."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env["OMP_DISPLAY_ENV"] = "verbose"
    env.update(user)
    r = subprocess.run([sys.executable, "-c", "import msph"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"OMP_WAIT_POLICY = '{seen}'" in r.stderr
    assert f"GOMP_SPINCOUNT = '{spin}'" in r.stderr


def test_a_run_holds_blas_to_one_thread_throughout(tmp_path, monkeypatch):
    """msph.run keeps numpy's BLAS on one thread for the whole run, set-up and steps alike
    (its spinning threads took the cores from the OpenMP loops: gfrp-laser, Python stage, 2
    threads, 2 cores: 7.4-8.5 ms a step with two BLAS threads, 5.9-6.6 with one). The limit
    once applied to the output files' constructor alone: a class had been put between the
    decorator and run. What BLAS reports at every history row of a run is recorded here."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from msph.solver import Simulation

    def blas_threads():
        return [p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]

    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        if not before or max(before) < 2:
            pytest.skip(f"numpy's BLAS cannot take two threads here ({before})")
        seen = []
        history_row = Simulation.history_row

        def recording(self):
            seen.append(max(blas_threads()))
            return history_row(self)

        monkeypatch.setattr(Simulation, "history_row", recording)
        case = msph.load_case("tacot-tc1", ["time.end=1", "output.interval=0.5", "output.fields_interval=0"])
        msph.run(case, out=tmp_path / "run", progress="off")
        after = blas_threads()
    assert len(seen) >= 3 and set(seen) == {1}, seen
    assert after == before  # the user's setting back after the run


@pytest.mark.parametrize("argv, says", [
    (["check", "gfrp-laser-small", "--threads", "100000"], "at most 1024 threads"),   # was a segfault
    (["run", "tacot-tc1", "--stop-after", "0"], "--stop-after: expected a positive integer"),  # ran a step
    (["bench", "overhead", "--steps", "-3"], "--steps: expected a positive integer"),   # a traceback
    (["bench", "size", "--counts", "1"], "needs at least 4 particles per axis"),       # a ZeroDivisionError row
    (["check", "gfrp-laser-small", "--set", 'name="sub/../../x"'], "must be a name, not a path"),
    (["check", "gfrp-laser-small", "--set", 'material="gfrp_epxy"'], "1 problem(s)"),  # not also 'required'
    (["run", "tacot-tc1", "--bogus"], "msph run: error: unrecognized arguments: --bogus"),  # the top usage
])
def test_bad_command_lines_exit_2_with_a_message(tmp_path, argv, says):
    r = run(*argv, cwd=tmp_path)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, (r.returncode, r.stderr)
    assert not any(tmp_path.iterdir())  # nothing written
