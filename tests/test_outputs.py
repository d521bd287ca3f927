"""Run outputs: fields.vtkhdf read back by VTK itself, CSVs, msph plot."""

import json
import time
import warnings

import numpy as np
import pytest
from run_cases import ablating_case, cli

import msph
from msph.io import output

vtk = pytest.importorskip("vtk")
from vtk.util.numpy_support import vtk_to_numpy  # noqa: E402


@pytest.fixture(scope="module")
def ablated_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "ablating"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the clamp warning of the property tables
        res = msph.run(ablating_case(), out=out, progress="off")
    return res


def read_with_vtk(path):
    r = vtk.vtkHDFReader()
    r.SetFileName(str(path))
    r.UpdateInformation()
    steps = []
    for k in range(r.GetNumberOfSteps()):
        r.SetStep(k)
        r.Update()
        o = r.GetOutput()
        pd = o.GetPointData()
        steps.append({
            "points": vtk_to_numpy(o.GetPoints().GetData()),
            "cells": o.GetNumberOfCells(),
            **{pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())},
        })
    times = r.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    return np.asarray(times), steps


def test_vtkhdf_read_by_vtk(ablated_run):
    """Steps, times and particle counts per step as VTK reads them, before and after
    ablation; VTK's arrays equal what the run wrote (our reader) and the particle set of
    each step is exactly the live particles (history: removed mass > 0 at the end)."""
    res = ablated_run
    times, steps = read_with_vtk(res.out_dir / "fields.vtkhdf")
    ours = res.fields()
    fi, end = 0.04, 0.4
    expect_t = np.arange(0, round(end / fi) + 1) * fi
    assert len(steps) == len(ours) == expect_t.size == 11
    np.testing.assert_allclose(times, expect_t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours.times, expect_t, rtol=0, atol=1e-12)
    counts = [s["points"].shape[0] for s in steps]
    assert counts[0] == 12**3
    assert counts[-1] < counts[0], "the case should ablate"
    assert all(b <= a for a, b in zip(counts, counts[1:]))
    for sv, so in zip(steps, ours.steps):
        assert sv["cells"] == sv["points"].shape[0]
        for name in output.FIELDS:
            np.testing.assert_array_equal(sv[name], so[name])
        np.testing.assert_array_equal(sv["points"], so["points"])
        # the particles are the lattice points of their ids (C order, z fastest)
        ids = so["id"]
        assert np.all(np.diff(ids) > 0)
    h = res.history()
    assert h["removed_mass_kg"][-1] > 0
    # T of the last step is the run's final field: its max is history's last T_max
    assert float(ours.steps[-1]["T"].max()) == pytest.approx(h["T_max"][-1], rel=1e-6)
    # single precision by default, exact int fields
    assert ours.steps[0]["T"].dtype == np.float32
    assert ours.steps[0]["id"].dtype == np.int64


def test_fields_reuse_geometry_only_while_unchanged(ablated_run):
    """Steps without removals share points (written once); each removal writes a new set."""
    import h5py

    with h5py.File(ablated_run.out_dir / "fields.vtkhdf") as f:
        s = f["VTKHDF/Steps"]
        po = s["PointOffsets"][:]
        npts = f["VTKHDF/NumberOfPoints"][:]
        distinct = len(np.unique(po))
        assert distinct == npts.size  # one partition per distinct particle set
        assert f["VTKHDF/Points"].shape[0] == npts.sum()
        assert distinct < s.attrs["NSteps"]


def _fields(ids, t):
    return {k: ids * 1.0 + t for k in output.FIELDS}


_SETS = [np.arange(10), np.arange(10), np.arange(3, 10), np.arange(3, 10), np.arange(5, 10), np.arange(5, 10)]


@pytest.mark.parametrize("flush_seconds", [0.0, np.inf])
def test_repair_cuts_trailing_steps(tmp_path, flush_seconds):
    """A file cut back to k steps (what a restart does) reads as exactly those k steps, and
    appending after it continues correctly -- also across a particle-set change; steps
    written one by one (flush_seconds 0) or kept until close()."""
    w = output.VTKHDFWriter(tmp_path / "f.vtkhdf", "double", flush_seconds)
    w.create()
    pts = np.random.default_rng(1).random((10, 3))
    sets, fields = _SETS[:5], _fields
    for t, ids in enumerate(sets):
        w.append(float(t), ids, pts[ids], fields(ids, t))
    w.close()
    w2 = output.VTKHDFWriter(tmp_path / "f.vtkhdf", "double", flush_seconds)
    w2.resume(3)
    assert len(output.read_fields(tmp_path / "f.vtkhdf")) == 3
    for t, ids in list(enumerate(sets))[3:]:
        w2.append(float(t), ids, pts[ids], fields(ids, t))
    w2.close()
    times, steps = read_with_vtk(tmp_path / "f.vtkhdf")
    assert len(steps) == 5
    for t, (ids, s) in enumerate(zip(sets, steps)):
        np.testing.assert_array_equal(s["id"], ids)
        np.testing.assert_array_equal(s["T"], ids + float(t))
        np.testing.assert_array_equal(s["points"], pts[ids])


def test_steps_written_together_are_those_written_one_by_one(tmp_path):
    """Steps kept in memory and written together (the first at once, then three and two
    together: the first of those reuses the particle set of the step already in the file)
    make the same datasets, value for value, as steps written one by one; nothing is in the
    file before a write, and a write comes after every flush_seconds of wall time."""
    import h5py

    pts = np.random.default_rng(2).random((10, 3))
    paths = {}
    for mode in ("each", "together"):
        paths[mode] = tmp_path / f"{mode}.vtkhdf"
        w = output.VTKHDFWriter(paths[mode], "single", 0.0 if mode == "each" else np.inf)
        w.create()
        for t, ids in enumerate(_SETS):
            w.append(0.5 * t, ids, pts[ids], _fields(ids, t))
            if mode == "together":
                with h5py.File(paths[mode]) as f:
                    assert f["VTKHDF/Steps"].attrs["NSteps"] == (1 if t <= 3 else 4)
                if t == 3:
                    w.flush()
        w.close()

    def datasets(path):
        out = {}
        with h5py.File(path) as f:
            f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
            out["NSteps"] = f["VTKHDF/Steps"].attrs["NSteps"]
        return out

    a, b = datasets(paths["each"]), datasets(paths["together"])
    assert a.keys() == b.keys() and a["NSteps"] == len(_SETS)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        assert np.asarray(a[name]).dtype == np.asarray(b[name]).dtype, name
    # on a clock: the first step at once, the next ones when flush_seconds have passed
    w = output.VTKHDFWriter(tmp_path / "clock.vtkhdf", "single", 0.3)
    w.create()
    w.append(0.0, _SETS[0], pts, _fields(_SETS[0], 0))
    w.append(1.0, _SETS[0], pts, _fields(_SETS[0], 1))
    with h5py.File(tmp_path / "clock.vtkhdf") as f:
        assert f["VTKHDF/Steps"].attrs["NSteps"] == 1
    time.sleep(0.35)
    w.append(2.0, _SETS[0], pts, _fields(_SETS[0], 2))
    with h5py.File(tmp_path / "clock.vtkhdf") as f:
        assert f["VTKHDF/Steps"].attrs["NSteps"] == 3


def test_csv_and_run_json(ablated_run):
    d = ablated_run.out_dir
    meta = json.loads((d / "run.json").read_text())
    assert meta["status"] == "completed"
    assert meta["fields"]["T"]["unit"] == "K"
    p = ablated_run.probes()
    assert p["time"].size == 21 and p["time"][-1] == pytest.approx(0.4)
    # an incomplete last line (a run killed while writing) is ignored by the reader
    text = (d / "probes.csv").read_text()
    (d / "partial.csv").write_text(text + "0.42,1")
    q = output.read_csv(d / "partial.csv")
    assert q["time"].size == 21


def test_plot_writes_pngs(ablated_run, tmp_path):
    r = cli("plot", str(ablated_run.out_dir), "--out", str(tmp_path / "plots"))
    assert r.returncode == 0, r.stderr
    from msph.io.plot import FIGURES

    for name in FIGURES:
        f = tmp_path / "plots" / name
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f.stat().st_size > 10_000, name  # a figure, not an empty canvas
    r = cli("plot", str(tmp_path / "nothing-here"))
    assert r.returncode == 2 and "run.json" in r.stderr
    assert r.stderr.startswith(f"error: {tmp_path / 'nothing-here'}: 1 problem(s):")  # as given


def test_plot_at_a_time(ablated_run, tmp_path):
    """--time picks the field output nearest it for the maps; outside the outputs: exit 2
    naming --time and the range, nothing written."""
    from msph.io.plot import plot_run

    times = ablated_run.fields().times
    paths = plot_run(ablated_run.out_dir, tmp_path / "p", time=float(times[1]) + 1e-4)
    assert tmp_path / "p" / "midplane.png" in paths
    r = cli("plot", str(ablated_run.out_dir), "--out", str(tmp_path / "q"), "--time", "1e6")
    assert r.returncode == 2 and "--time: 1e+06 s is outside the field outputs of the run" in r.stderr
    assert not (tmp_path / "q").exists()


def test_no_fields_file_when_disabled(tmp_path):
    c = ablating_case("output.fields_interval=0", "time.end=0.02")
    res = msph.run(c, out=tmp_path / "r", progress="off")
    assert not (res.out_dir / "fields.vtkhdf").exists()
    assert res.history()["time"].size == 2
    r = cli("plot", str(res.out_dir))  # the plots that need fields are skipped, and it says so
    assert r.returncode == 0, r.stderr
    assert ("warning: skipped depth_profiles.png and midplane.png: the run wrote no "
            "fields.vtkhdf (output.fields_interval = 0)") in r.stderr
    written = {line.rsplit("/", 1)[-1] for line in r.stdout.split()}
    assert written == {"probes.png", "fronts.png", "energy.png"}


def test_times_written_without_float_noise(tmp_path):
    """k * dt is 0.7000000000000001 for k = 700, dt = 1 ms: the time column of probes.csv and
    history.csv (and the fields file's step times) say 0.7; the other columns keep every
    digit (repr round-trips)."""
    c = msph.case.validate({
        "name": "rod", "initial_temperature": 300.0,
        "geometry": {"dim": 1, "lengths": [0.01], "counts": [11]},
        "material": {"virgin": {"density": 1000.0, "cp": 1000.0, "k": 1.0},
                     "char": {"density": 1000.0, "cp": 1000.0, "k": 1.0}},
        "boundary": {"front": {"type": "flux", "flux": 1e4}},
        "probes": {"surface": [0.0]},
        "time": {"dt": 1e-3, "end": 1.0},
        "output": {"interval": 0.1, "fields_interval": 0.1}})
    assert 700 * 1e-3 != 0.7  # the float noise this is about
    res = msph.run(c, out=tmp_path / "r", progress="off")
    want = [repr(round(0.1 * i, 10)) for i in range(11)]
    for name in ("probes.csv", "history.csv"):
        lines = (res.out_dir / name).read_text().splitlines()[1:]
        assert [line.split(",")[0] for line in lines] == want, name
    T = [line.split(",")[1] for line in (res.out_dir / "probes.csv").read_text().splitlines()[2:]]
    assert max(len(x) for x in T) > 14  # full precision, not rounded like the time
    assert [repr(float(t)) for t in res.fields().times] == want


def test_worst_energy_error_is_reported_and_warned(tmp_path, monkeypatch):
    """The run's largest |energy_error| over all history rows goes to run.json and the
    result; a run warns when it passes ENERGY_WARN (here lowered below round-off so that the
    warning must fire on a healthy run; at the real 1 % it must not)."""
    from msph.app import driver
    case = ablating_case("time.end=0.2")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a healthy run: no ledger warning at 1 %
        res = msph.run(case, out=tmp_path / "a", progress="off")
    meta = json.loads((tmp_path / "a" / "run.json").read_text())
    assert res.worst_energy_error == (meta["worst_energy_error"], meta["worst_energy_error_time_s"])
    assert 0.0 < abs(meta["worst_energy_error"]) < 1e-12
    hist = np.genfromtxt(tmp_path / "a" / "history.csv", delimiter=",", names=True)
    i = np.argmax(np.abs(hist["energy_error"]))
    assert meta["worst_energy_error"] == pytest.approx(hist["energy_error"][i], rel=1e-9, abs=1e-30)
    assert meta["worst_energy_error_time_s"] == pytest.approx(hist["time"][i])
    monkeypatch.setattr(driver, "ENERGY_WARN", 1e-300)
    with pytest.warns(UserWarning, match="energy ledger's error reached"):
        msph.run(case, out=tmp_path / "b", progress="off")
