"""The core's whole-step stage (msph.solver.stage, cpp/stage.cpp) against the Python stage
(Simulation(stage="python"), the sequence of core loops in msph.solver.simulation): both
compute the same step from the same loops in the same order, so every array of the state,
the ledger and the clock must agree to the bit, step by step and over runs of steps --
with the laser (surface and volume), ablation fronts held, falling back and removed (the
criterion acting in Python between runs of steps), blow-ups and range stops."""

import numpy as np
import pytest

import msph
from msph import case as casemod
from msph.app import driver
from msph.solver import BlowUp, Simulation

from run_cases import ablating_case, differences


def box_3d(**over):
    """CFRP turned by a quarter turn (its principal axes along the body's, permuted), a
    9 x 8 x 7 box: a front flux rising in time with convection and re-radiation, a radiating
    back, a prescribed temperature ramp on x-, convection on the other sides; hot enough
    to pyrolyse the front."""
    raw = {"name": "box", "material": "cfrp_epoxy", "initial_temperature": 298.0,
           "geometry": {"dim": 3, "lengths": [4.0e-3, 3.5e-3, 3.0e-3], "counts": [9, 8, 7]},
           "boundary": {"front": {"type": "flux", "flux": [[0.0, 5.0e6], [0.1, 1.5e7]], "h_conv": 20.0,
                                  "radiation": True},
                        "back": {"type": "flux", "radiation": True},
                        "x_min": {"type": "temperature", "temperature": [[0.0, 298.0], [0.1, 700.0]]},
                        "sides": {"type": "flux", "h_conv": 15.0, "T_inf": 320.0}},
           "time": {"dt": 2.0e-3, "end": 0.3}}
    raw["material"] = {"preset": "cfrp_epoxy", "ply_angle_deg": 90.0}
    raw.update(over)
    return casemod.validate(raw)


def plate_2d():
    """GFRP in 2-D, Heun: a constant flux on the front, a prescribed back temperature."""
    raw = {"name": "plate", "material": "gfrp_epoxy", "initial_temperature": 298.0,
           "geometry": {"dim": 2, "lengths": [5.0e-3, 2.0e-3], "counts": [11, 9]},
           "boundary": {"front": {"type": "flux", "flux": 3.0e6, "radiation": True},
                        "back": {"type": "temperature", "temperature": 350.0}},
           "time": {"dt": 2.0e-4, "end": 0.1, "scheme": "heun"}}
    return casemod.validate(raw)


def ablating(*extra):
    """gfrp-laser-small on 12^3 with a strong beam (surface absorption): fronts held at
    T_abl and removed within 200 steps."""
    return msph.load_case("gfrp-laser-small", ["geometry.counts=[12,12,12]", "laser.power=500",
                                               "time.dt=2e-3", *extra])


#: (case, steps, pyrolyses, ablates)
CASES = {
    "tacot-tc1": (lambda: msph.load_case("tacot-tc1", ["geometry.spacing=2.5e-4", "time.dt=0.01"]), 250, True, False),
    "tacot-tc1-heun": (lambda: msph.load_case("tacot-tc1", ["geometry.spacing=2.5e-4", "time.scheme='heun'",
                                                            "time.dt=0.01"]), 150, True, False),
    "box-3d": (box_3d, 120, True, False),
    "plate-2d": (plate_2d, 150, False, False),
    "laser-ablation-3d": (ablating, 200, True, True),
    "laser-ablation-3d-heun": (lambda: ablating("geometry.counts=[10,10,10]", "laser.power=300",
                                                "time.scheme='heun'"), 150, True, True),
    "beer-lambert-1d": (lambda: msph.load_case("beer-lambert"), 200, False, False),
    "steady-recession-1d": (lambda: msph.load_case("steady-recession"), 400, False, True),
}

STATE = ("T", "E", "chi", "rho", "_mdot", "_q_laser", "e_abl", "front_clamped", "alive", "vol", "fronts")
SCALARS = ("E_in", "E_lost", "E_gas", "E_laser", "E_removed", "M_removed", "M_removed_pyro", "t", "step_index")


def same_state(a, b):
    bad = [k for k in STATE if not np.array_equal(getattr(a, k), getattr(b, k))]
    return bad + [k for k in SCALARS if getattr(a, k) != getattr(b, k)]


@pytest.mark.parametrize("name", list(CASES))
def test_core_stage_gives_the_python_stage_bits(name):
    make, steps, pyrolyses, ablates = CASES[name]
    case = make()
    a, b = Simulation(case, stage="python"), Simulation(case)
    assert a.stage_reason == "stage = 'python'" and b.fused, b.stage_reason
    dt = case.time.dt
    k, chunks = 0, [1, 7, 30, 2]
    while k < steps:  # single steps and runs of steps
        n = min(chunks[0], steps - k)
        chunks = chunks[1:] + chunks[:1]
        for _ in range(n):
            a.step(dt)
        assert b.advance(n, dt)[0] == n
        k += n
        assert same_state(a, b) == [], f"after step {k}"
    assert a.history_row() == b.history_row()
    # the run did what the case is for: heated, pyrolysed, ablated (fronts held and removed)
    assert a.T.max() > 320.0 and a.E_in != 0.0
    assert not pyrolyses or (a.chi.max() > 0.0 and np.any(a._mdot != 0.0))
    assert not ablates or (a.front_clamped.any() and not a.alive.all() and a.E_removed > 0.0)
    assert case.laser is None or (a.E_laser > 0.0 and a._q_laser.max() > 0.0)
    # a shorter last step to a given time
    t_end = b.t + 0.4 * dt
    a.step(0.4 * dt, t_end)
    b.advance(1, 0.4 * dt, t_end)
    assert same_state(a, b) == [] and b.t == t_end


@pytest.mark.parametrize("stage", ["python", "auto"])
def test_advance_by_zero_steps_does_nothing_and_a_negative_count_is_refused(stage):
    """advance(0) (a caller's loop whose last chunk is empty) returns the range now and leaves
    the state alone, on both stages (the core's once raised UnboundLocalError)."""
    case = msph.load_case("tacot-tc1")
    a, b = Simulation(case, stage=stage), Simulation(case, stage=stage)
    dt = case.time.dt
    a.advance(20, dt)
    b.advance(20, dt)
    assert a.advance(0, dt) == (0, *a.T_range())
    assert same_state(a, b) == [] and a.step_index == 20
    with pytest.raises(ValueError, match="steps must be >= 0, got -3"):
        a.advance(-3, dt)
    assert same_state(a, b) == []


def test_core_stage_on_two_threads_gives_the_python_stage_bits():
    """gfrp-laser-small's 8,000 particles (above the size where the loops go parallel) with a
    strong beam, on two threads: pyrolysis, ablation, removals, the same bits."""
    from operator_checks import on_two_threads

    def run():
        case = ablating("geometry.counts=[20,20,20]", "laser.power=300")
        a, b = Simulation(case, stage="python"), Simulation(case)
        dt = case.time.dt
        for n in (1, 40, 9, 60):
            for _ in range(n):
                a.step(dt)
            b.advance(n, dt)
            assert same_state(a, b) == []
        assert a.box.size == 8000 and not a.alive.all() and a.chi.max() > 0.0

    on_two_threads(run)


def test_a_full_rebuild_after_removals_gives_the_python_stage_bits():
    """rebuild = "full" builds a new conduction operator at every removal: the core's stage
    takes it (not the one it was set up with)."""
    case = ablating()
    a, b = Simulation(case, stage="python", rebuild="full"), Simulation(case, rebuild="full")
    dt = case.time.dt
    for _ in range(200):
        a.step(dt)
    b.advance(200, dt)
    assert b.fused and len(b.removal_log) >= 1 and same_state(a, b) == []


def test_fronts_that_fall_back_below_the_criterion_are_solid_again_in_both_stages():
    """The beam goes off; the held fronts' accounts (made small here, in both simulations
    alike) go negative and the fronts are solid again: each such step ends a run of steps."""
    case = ablating("laser.off=0.06")
    a, b = Simulation(case, stage="python"), Simulation(case)
    dt = case.time.dt
    for _ in range(40):
        a.step(dt)
    b.advance(40, dt)
    assert same_state(a, b) == [] and a.front_clamped.sum() == 4
    for s in (a, b):
        e = s.e_abl.copy()
        e[s.front_clamped] = 1.0e3  # J/m^3: a few steps of losses
        s.e_abl = e
    for _ in range(30):
        a.step(dt)
    b.advance(30, dt)
    assert same_state(a, b) == [] and not a.front_clamped.any() and a.alive.all()


def test_a_blow_up_stops_both_stages_at_the_same_step_with_the_last_good_state():
    case = box_3d(time={"dt": 0.1, "end": 10.0})  # far above the stable step (forced)
    with pytest.warns(UserWarning):
        sims = [Simulation(case, force=True, stage="python"), Simulation(case, force=True)]
    msgs = []
    for sim in sims:
        with pytest.raises(BlowUp) as exc:
            sim.advance(10_000, case.time.dt)
        msgs.append(str(exc.value))
    assert msgs[0] == msgs[1] and "numerical blow-up at step" in msgs[0]
    assert same_state(*sims) == [] and sims[1].step_index > 0
    assert np.all(np.isfinite(sims[1].T))


def test_runs_of_steps_stop_where_the_temperatures_leave_a_range():
    case = box_3d()
    a, b = Simulation(case, stage="python"), Simulation(case)
    dt = case.time.dt
    ra, rb = a.advance(500, dt, range_=(290.0, 420.0)), b.advance(500, dt, range_=(290.0, 420.0))
    assert ra == rb and 1 < ra[0] < 500 and ra[2] > 420.0
    assert same_state(a, b) == []


def test_which_cases_take_the_python_stage():
    assert Simulation(box_3d()).fused  # a quarter turn: principal axes along the body's
    assert Simulation(msph.load_case("gfrp-laser-small", ["geometry.counts=[6,6,6]"])).fused
    reasons = {
        "principal axes turned": (box_3d(material={"preset": "cfrp_epoxy", "ply_angle_deg": 30.0}), {}),
        "layers": (msph.load_case("two-material-contact"), {}),
        "graded layers": (msph.load_case("graded-half-space"), {}),
        "the paper's algorithm": (box_3d(), {"rebuild": "every-step"}),
    }
    for why, (case, kw) in reasons.items():
        sim = Simulation(case, **kw)
        assert not sim.fused and why in sim.stage_reason, (why, sim.stage_reason)
    with pytest.raises(ValueError, match="stage"):
        Simulation(box_3d(), stage="c++")


@pytest.mark.parametrize("which", ["tacot-tc1", "ablating"])
def test_runs_on_the_core_stage_write_the_same_files(tmp_path, which):
    """The driver's runs of steps (up to each output, with the ablation criterion acting
    between them) against single Python steps: probes, history and every field of every
    output identical, and the core's stage really ran."""
    if which == "tacot-tc1":
        case = msph.load_case("tacot-tc1", ["geometry.spacing=2.5e-4", "time.end=3", "output.interval=0.25",
                                            "time.dt=0.01"])
    else:
        case = ablating_case()
    ra = driver.run(case, out=tmp_path / "python", progress="off", stage="python")
    rb = driver.run(case, out=tmp_path / "core", progress="off")
    assert differences(ra.out_dir, rb.out_dir) == []
    meta, meta_py = driver.open_run(rb.out_dir).meta, driver.open_run(ra.out_dir).meta
    assert "whole steps (C++ stage)" in meta["phase_s"] and "conduction" not in meta["phase_s"]
    assert "conduction" in meta_py["phase_s"]
    assert meta["stage"] == "core" and meta_py["stage"] == "python (stage = 'python')"


def test_runs_of_steps_end_at_outputs_checkpoints_and_stops():
    from msph.app.driver import _batch

    assert _batch(0, 1000, [50], None, None) == 1  # not measured yet: one step
    assert _batch(3, 1000, [50, 20], None, 1e-5) == 17  # to step 20
    assert _batch(3, 1000, [50], 10, 1e-5) == 7  # to the stop
    assert _batch(990, 1000, [50], None, 1e-5) == 9  # not the last step (it may be shorter)
    assert _batch(0, 1000, [500], None, 0.05) == 4  # about 0.2 s
    assert _batch(999, 1000, [50], None, 1e-5) == 1


def test_a_simulation_is_freed_without_the_garbage_collector(tmp_path):
    """Nothing a Simulation owns refers back to it (the core's stage holds a proxy), so a
    finished run's arrays are freed as soon as the last reference goes -- a parameter sweep of
    msph.run calls does not hold every earlier run's state until a collection happens."""
    import gc
    import weakref

    gc.collect()
    gc.disable()
    try:
        case = ablating("geometry.counts=[10,10,10]", "laser.power=300")
        s = Simulation(case)
        assert s.fused
        s.advance(40, case.time.dt)
        r = weakref.ref(s)
        del s
        assert r() is None
        msph.run(msph.load_case("tacot-tc1", ["time.end=0.5"]), out=tmp_path / "run", progress="off")
        assert not [o for o in gc.get_objects() if isinstance(o, Simulation)]
    finally:
        gc.enable()
