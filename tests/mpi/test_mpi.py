"""Distributed runs against serial ones, bit for bit (run under mpiexec; see conftest.py)."""

import math
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from msph import _core, parallel
from msph.app import driver
from msph.solver import Simulation
from run_cases import ablating_case, differences

WORLD = parallel.world()
N = WORLD.size


@pytest.fixture
def shared_dir():
    """A fresh directory, the same on every rank (rank 0 makes it)."""
    d = WORLD.bcast(tempfile.mkdtemp(prefix="msph-mpi-") if WORLD.rank == 0 else None)
    yield Path(d)
    idle_barrier()
    if WORLD.rank == 0:
        shutil.rmtree(d, ignore_errors=True)


def idle_barrier():
    """A barrier that sleeps while it waits (MPICH's blocking barrier spins, taking a core
    from the rank that is computing on an oversubscribed machine)."""
    req = WORLD.comm.Ibarrier()
    while not req.Test():
        time.sleep(0.002)


def agree(ok: bool, what: str):
    """Every rank fails if any rank failed."""
    oks = WORLD.allgather(bool(ok))
    assert all(oks), f"{what}: failed on rank(s) {[r for r, o in enumerate(oks) if not o]}"


def serial_reference(case, out: Path, **kw):
    """Rank 0 runs the case alone (serial communicator, 1 thread); the others wait."""
    if WORLD.rank == 0:
        driver.run(case, out=out, progress="off", comm=parallel.Comm(), threads=1, **kw)
    idle_barrier()


def run_against_serial(case, shared_dir):
    """The case on every rank (1 thread each) against rank 0 alone: bitwise the same outputs."""
    serial_reference(case, shared_dir / "serial")
    res = driver.run(case, out=shared_dir / "mpi", progress="off", comm=WORLD, threads=1)
    assert res.status == "completed"
    diff = differences(shared_dir / "serial", shared_dir / "mpi") if WORLD.rank == 0 else []
    diff = WORLD.bcast(diff)
    assert not diff, f"{N} ranks differ from serial in: {diff}"
    return res


@pytest.mark.parametrize("threads", [1, 2])
def test_ablating_run_is_bitwise_serial(shared_dir, threads):
    """Pyrolysis, surface laser, ablation with removals near the rank boundaries (the beam
    centre sits on the cut for 2 and 4 ranks): fields, probes and history identical to a
    serial run, for this number of ranks and 1 or 2 threads per rank."""
    case = ablating_case()
    serial_reference(case, shared_dir / "serial")
    res = driver.run(case, out=shared_dir / "mpi", progress="off", comm=WORLD, threads=threads)
    assert res.status == "completed"
    diff = differences(shared_dir / "serial", shared_dir / "mpi") if WORLD.rank == 0 else []
    diff = WORLD.bcast(diff)
    assert not diff, f"{N} ranks x {threads} threads differ from serial in: {diff}"
    if WORLD.rank == 0:  # it did ablate, and every rank owned some of it
        meta = res.meta
        assert meta["ranks"] == N and meta["threads"] == threads
        assert res.history()["removed_mass_kg"][-1] > 0
        ranks = set(np.unique(res.fields().step(-1)["rank"]).tolist())
        assert ranks == set(range(N))
    _core.set_num_threads(2)


def test_scanning_tilted_beam_is_bitwise_serial(shared_dir):
    """A beam moving across the rank cuts at 45 degrees incidence, ablating as it goes:
    identical to the serial run."""
    case = ablating_case("laser.centre=[0.003, 0.004]", "laser.velocity=[0.01, 0.005]",
                         "laser.incidence=45.0", "laser.azimuth=30.0", "time.end=0.3")
    res = run_against_serial(case, shared_dir)
    if WORLD.rank == 0:
        assert res.history()["removed_mass_kg"][-1] > 0
    _core.set_num_threads(2)


def test_layered_run_is_bitwise_serial(shared_dir):
    """A CFRP coating on a [0/90] layup of the GFRP with a contact conductance, ablating
    through the coating: identical to the serial run (the interfaces are planes, every rank
    holds all of them)."""
    from msph import case as casemod

    dz = 0.01 / 11
    raw = ablating_case("time.end=0.3").model_dump(exclude_none=True)
    raw["layers"] = [{"thickness": 3 * dz, "material": {"preset": "cfrp_epoxy"}},
                     {"thickness": 8 * dz, "layup": "[0/90]", "contact_conductance": 2e3}]
    case = casemod.validate(raw)
    res = run_against_serial(case, shared_dir)
    if WORLD.rank == 0:
        assert res.history()["removed_mass_kg"][-1] > 0
        assert set(np.unique(res.fields().step(-1)["layer"]).tolist()) == {0, 1, 2}
    _core.set_num_threads(2)


@pytest.mark.parametrize("angle", [None, 30.0])
def test_graded_run_is_bitwise_serial(shared_dir, angle):
    """Graded layers (a mapped lattice: half spacings at the front, a grading behind a contact)
    with the beam drilling into the graded layer: identical to the serial run, the time-step
    check's limit included (every rank takes the largest of the ranks' rates); also with the
    graded CFRP layer turned by 30 degrees against the front layer (an off-diagonal K'_12)."""
    from run_cases import graded_ablating_case

    case = graded_ablating_case("time.end=0.3", angle=angle)
    res = run_against_serial(case, shared_dir)
    if WORLD.rank == 0:
        assert res.history()["removed_mass_kg"][-1] > 0
        assert res.history()["ablation_depth_centre_m"][-1] > 4 * 0.01 / 11  # into the graded layer
    _core.set_num_threads(2)


def test_turned_plies_run_is_bitwise_serial_and_ranks_agree_on_the_step(shared_dir):
    """A single material turned by 30 degrees about z (rows near the faces with two views, whose
    rate comes from each rank's assembled rows): every rank takes the same stable step (the
    largest of the ranks' rates; a refusal on one rank alone would leave the others waiting),
    and the run is bitwise the serial one."""
    case = ablating_case("material.ply_angle_deg=30", "time.end=0.1")
    sim = Simulation(case, comm=WORLD)
    assert sim.cond.averaged.any() or N > 2
    dts = WORLD.allgather(sim.stability.dt_max)
    assert len(set(dts)) == 1, dts
    run_against_serial(case, shared_dir)
    _core.set_num_threads(2)


def test_signal_during_setup_stops_every_rank(shared_dir, monkeypatch):
    """SIGTERM on rank 0 alone while the ranks build the Simulation: noted (a rank may be in a
    collective operation), then every rank stops with the set-up message; nothing written."""
    import os
    import signal

    real = driver.Simulation

    def setup(*a, **kw):
        if WORLD.rank == 0:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(*a, **kw)

    monkeypatch.setattr(driver, "Simulation", setup)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(driver.Interrupted) as exc:
        driver.run(ablating_case(), out=shared_dir / "run", progress="off", comm=WORLD, threads=1)
    agree("during set-up, nothing written" in str(exc.value) and exc.value.signum == signal.SIGTERM,
          "set-up interrupted on every rank")
    agree(not (shared_dir / "run").exists(), "nothing written")
    agree(signal.getsignal(signal.SIGTERM) == before, "handlers restored")


def test_restart_under_mpi_is_bitwise(shared_dir):
    """A serial run stopped half way and continued on N ranks, and an N-rank run stopped
    half way and continued on N ranks, both equal the uninterrupted serial run."""
    case = ablating_case()
    serial_reference(case, shared_dir / "full")
    # serial start, MPI finish (checkpoints hold the whole box: any rank count continues)
    if WORLD.rank == 0:
        with pytest.raises(driver.Interrupted):
            driver.run(case, out=shared_dir / "a", progress="off", comm=parallel.Comm(),
                       threads=1, stop_after=90)
    idle_barrier()
    driver.run(case, restart=shared_dir / "a", progress="off", comm=WORLD, threads=1)
    # MPI start, MPI finish
    with pytest.raises(driver.Interrupted):
        driver.run(case, out=shared_dir / "b", progress="off", comm=WORLD, threads=1, stop_after=110)
    driver.run(case, restart=shared_dir / "b", progress="off", comm=WORLD, threads=1)
    if WORLD.rank == 0:
        diff = {k: differences(shared_dir / "full", shared_dir / k) for k in "ab"}
    else:
        diff = None
    diff = WORLD.bcast(diff)
    assert not diff["a"] and not diff["b"], diff
    _core.set_num_threads(2)


def test_extending_a_finished_run_under_mpi_is_bitwise(shared_dir):
    """A finished N-rank run (its end between output times) and a finished serial run (its
    end after a shorter last step), both extended on N ranks with a later time.end: equal to
    the single serial run to that end."""
    case = ablating_case()
    serial_reference(case, shared_dir / "full")
    driver.run(ablating_case("time.end=0.25"), out=shared_dir / "a", progress="off", comm=WORLD,
               threads=1)
    serial_reference(ablating_case("time.end=0.301"), shared_dir / "b")
    for k in "ab":
        res = driver.run(case, restart=shared_dir / k, progress="off", comm=WORLD, threads=1)
        assert res.status == "completed" and res.steps == 200
    if WORLD.rank == 0:
        diff = {k: differences(shared_dir / "full", shared_dir / k) for k in "ab"}
    else:
        diff = None
    diff = WORLD.bcast(diff)
    assert not diff["a"] and not diff["b"], diff
    # the same time.end again: nothing to run, on every rank alike
    res = driver.run(case, restart=shared_dir / "a", progress="off", comm=WORLD, threads=1)
    assert res.steps_run == 0
    _core.set_num_threads(2)


def test_halo_exchange_gives_owner_values():
    """After an exchange every ghost holds its owner's value (fields of 1 and 2 rows)."""
    case = ablating_case()
    sim = Simulation(case, comm=WORLD)
    g = sim.gid.astype(float)
    a = np.where(sim.owned, g, -1.0)
    b = np.stack([np.where(sim.owned, 2 * g, -1.0), np.where(sim.owned, 3 * g, -1.0)])
    WORLD.exchange(sim.part, [a, b])
    agree(np.array_equal(a, g) and np.array_equal(b, np.stack([2 * g, 3 * g])), "exchange")
    # the ghosts are all neighbours of the own particles (and their lattice neighbours)
    agree(sim.part.halo_size == sim.part.ghosts.size, "every ghost is received")


def test_exact_sums_do_not_depend_on_the_split():
    """Comm.sum over ranks equals math.fsum of all terms on one process, however the terms
    are split (an adversarial set: huge and tiny values that cancel)."""
    rng = np.random.default_rng(7)
    terms = np.concatenate([rng.normal(size=5000) * 10.0 ** rng.integers(-20, 20, 5000),
                            [1e30, -1e30, 1e-30]])
    exact = math.fsum(terms)
    for split in (np.array_split(terms, N), np.array_split(rng.permutation(terms), N)):
        got = WORLD.sum(split[WORLD.rank])[0]
        agree(got == exact, "exact sum")
    agree(WORLD.sum(np.zeros(0))[0] == 0.0, "empty sum")
    # several arrays at once; the general gather when the fixed buffer is too small
    a, b = WORLD.sum(np.array_split(terms, N)[WORLD.rank], np.full(3, float(WORLD.rank)))
    agree(a == exact and b == 3.0 * sum(range(N)), "two sums")
    width = type(WORLD).SUM_WIDTH
    try:
        type(WORLD).SUM_WIDTH = 1
        agree(WORLD.sum(np.array_split(terms, N)[WORLD.rank])[0] == exact, "sum via the general gather")
    finally:
        type(WORLD).SUM_WIDTH = width
    inf = WORLD.sum(np.array([np.inf if WORLD.rank == 0 else 1.0]))[0]
    agree(inf == np.inf, "an infinite term")


def test_core_stage_under_mpi_gives_the_python_stage_files(shared_dir):
    """The core's whole-step stage on every rank (its halo exchanges and exact reductions
    called back into Python) against the Python stage on the same ranks: Heun (an exchange
    within the step), laser, pyrolysis, ablation with removals: the same files; and a
    blow-up stops both at the same step with the same message."""
    from msph.solver import BlowUp

    case = ablating_case("time.scheme='heun'", "time.end=0.2")
    ra = driver.run(case, out=shared_dir / "python", progress="off", comm=WORLD, threads=1, stage="python")
    rb = driver.run(case, out=shared_dir / "core", progress="off", comm=WORLD, threads=1)
    diff = differences(ra.out_dir, rb.out_dir) if WORLD.rank == 0 else []
    diff = WORLD.bcast(diff)
    assert not diff, f"{N} ranks: the core's stage differs from the Python stage in: {diff}"
    if WORLD.rank == 0:
        assert rb.meta["stage"] == "core" and rb.history()["removed_mass_kg"][-1] > 0
    bad = ablating_case("time.dt=5.0", "time.end=400")  # far above the stable step (forced)
    msgs = []
    for stage in ("python", "auto"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = Simulation(bad, force=True, comm=WORLD, stage=stage)
        with pytest.raises(BlowUp) as exc:
            sim.advance(40, bad.time.dt)
        msgs.append((str(exc.value), sim.step_index))
    agree(msgs[0] == msgs[1] and "numerical blow-up" in msgs[0][0], "the same blow-up")
    _core.set_num_threads(2)
