"""Case files: validation with one clear line per problem naming the key path, exit code 2,
nothing written; overrides; presets."""

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from msph import case as casemod

GOOD = """
name = "good"
initial_temperature = 300.0
[geometry]
dim = 1
lengths = [0.01]
spacing = 0.001
[material]
[material.virgin]
density = 1000.0
cp = 1000.0
k = 1.0
[material.char]
density = 1000.0
cp = 1000.0
k = 1.0
[boundary.front]
type = "flux"
flux = 1e4
[probes]
surface = [0.0]
[time]
dt = 0.01
end = 0.1
"""


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "msph", *args], capture_output=True, text=True, cwd=cwd)


def test_good_case_runs(tmp_path):
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    r = cli("run", str(f), "--out", str(tmp_path / "out"), "--quiet")
    assert r.returncode == 0, r.stderr
    for name in ("probes.csv", "history.csv", "run.json"):
        assert (tmp_path / "out" / name).exists()


BAD = [
    ("unknown key", GOOD.replace("dt = 0.01", "dt = 0.01\nstep = 3"), ["time.step: unknown key"]),
    ("wrong type", GOOD.replace("end = 0.1", 'end = "long"'), ["time.end:"]),
    ("negative density", GOOD.replace("density = 1000.0\ncp", "density = -5.0\ncp", 1),
     ["material.virgin.density:", "greater than 0"]),
    ("table not increasing", GOOD.replace("cp = 1000.0\nk = 1.0\n[material.char]",
                                          "cp = [[300.0, 900.0], [300.0, 950.0]]\nk = 1.0\n[material.char]"),
     ["material.virgin.cp", "strictly increasing"]),
    ("unstable dt", GOOD.replace("dt = 0.01", "dt = 5.0").replace("end = 0.1", "end = 10.0"),
     ["time.dt: 5 s is unstable", "use time.dt <="]),
    ("probe outside", GOOD.replace("surface = [0.0]", "surface = [0.02]"),
     ["probes.surface: position [0.02] lies outside the body"]),
    ("two problems", GOOD.replace("dim = 1", "dim = 1\ncolour = 2").replace("k = 1.0", "k = -1.0", 1),
     ["geometry.colour: unknown key", "material.virgin.k"]),
    ("malformed toml", GOOD.replace("[probes]", "[probes"), ["malformed TOML"]),
    ("unknown preset", GOOD.replace('name = "good"', 'name = "good"\nmaterial = "unobtainium"')
     .split("[material]")[0] + GOOD.split("[material.char]")[1].split("\n", 5)[-1],
     ["material.preset: unknown material 'unobtainium'"]),
    ("face of another dimension", GOOD.replace("[probes]", "[boundary.y_min]\ntype = 'adiabatic'\n[probes]"),
     ["boundary.y_min: no such face in a 1-D body"]),
]


@pytest.mark.parametrize("label, text, expected", BAD, ids=[b[0] for b in BAD])
def test_bad_case_exit_2_names_key_and_writes_nothing(tmp_path, label, text, expected):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    out = tmp_path / "out"
    r = cli("run", str(f), "--out", str(out))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    for e in expected:
        assert e in r.stderr, r.stderr
    assert not out.exists()


def test_one_line_per_problem():
    with pytest.raises(casemod.CaseError) as exc:
        casemod.validate(tomllib.loads(
            GOOD.replace("dim = 1", "dim = 1\nfoo = 1\nbar = 2")), "x")
    lines = exc.value.problems
    assert lines == ["geometry.foo: unknown key (got 1)", "geometry.bar: unknown key (got 2)"]


def test_overrides_and_builtin_name():
    c = casemod.load("tacot-tc1", ["time.end=5", "geometry.spacing=2e-4", "name='short'"])
    assert c.time.end == 5.0 and c.geometry.spacing == 2e-4 and c.name == "short"
    with pytest.raises(casemod.CaseError, match="KEY=VALUE"):
        casemod.load("tacot-tc1", ["time.end"])
    with pytest.raises(casemod.CaseError, match="no such case file or built-in case"):
        casemod.load("no-such-case")


def test_existing_run_directory_is_not_overwritten(tmp_path):
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.csv").write_text("1,2,3\n")
    r = cli("run", str(f), "--out", str(out))
    assert r.returncode == 2 and "exists and is not empty" in r.stderr
    assert (out / "precious.csv").read_text() == "1,2,3\n"


SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tacot"


@pytest.mark.skipif(not SHARED.exists(), reason="shared/data/tacot not beside the checkout")
def test_tacot_preset_matches_shared_data():
    """The preset transcribes the PATO tables; h = h_ref + int cp reproduces their h column."""
    from msph.physics.material import from_spec

    c = casemod.load("tacot-tc1")
    m = from_spec(c.material)
    for phase, fn in ((m.virgin, "virgin.csv"), (m.char, "char.csv")):
        a = np.loadtxt(SHARED / fn, delimiter=",", skiprows=2)
        np.testing.assert_allclose(phase.cp(a[:, 0]), a[:, 1], rtol=1e-6)
        np.testing.assert_allclose(phase.k[0](a[:, 0]), a[:, 3], rtol=1e-6)
        h = m.phase_enthalpy(phase, a[:, 0])
        assert np.abs(h - a[:, 2]).max() < 2e3  # J/kg: table rounding (range ~7e6 J/kg)
    g = np.loadtxt(SHARED / "gas_1atm.csv", delimiter=",", skiprows=2)
    np.testing.assert_allclose(m.gas_h(g[:, 0]), g[:, 2], rtol=1e-6)
    assert sum(r.drho for r in m.reactions) == pytest.approx(60.0)


def test_errors_are_labelled_as_the_user_named_the_case(tmp_path):
    """Every error about a case starts with the case as the user gave it: the path typed
    (relative here), or the built-in case's name -- not the installed file's path, and not
    the case's `name` key (the solver's checks, such as the time step, included)."""
    (tmp_path / "bad.toml").write_text(GOOD.replace("dt = 0.01", "dt = 5.0").replace("end = 0.1", "end = 10.0"))
    (tmp_path / "typo.toml").write_text(GOOD.replace("dt = 0.01", "dt = 0.01\nstep = 3"))
    for cmd in ("run", "check"):
        r = cli(cmd, "bad.toml", cwd=tmp_path)  # the solver's time-step check
        assert r.returncode == 2 and r.stderr.startswith("error: bad.toml: 1 problem(s):"), r.stderr
        r = cli(cmd, "typo.toml", cwd=tmp_path)  # the schema
        assert r.returncode == 2 and r.stderr.startswith("error: typo.toml: 1 problem(s):"), r.stderr
        r = cli(cmd, "typo.toml", "--set", "time.end", cwd=tmp_path)  # a malformed --set
        assert r.returncode == 2 and r.stderr.startswith("error: typo.toml: 1 problem(s):"), r.stderr
        r = cli(cmd, "tacot-tc1", "--set", "time.endd=1", cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.startswith("error: tacot-tc1: 1 problem(s):"), r.stderr
        r = cli(cmd, "tacot-tc1", "--set", "time.dt=0.05", cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.startswith("error: tacot-tc1: 1 problem(s):"), r.stderr
        assert "site-packages" not in r.stderr and "data/cases" not in r.stderr
    assert not any(p.name == "runs" for p in tmp_path.iterdir())
    assert casemod.load("tacot-tc1").label == "tacot-tc1"
    assert casemod.load(str(tmp_path / "bad.toml"), ["time.dt=0.01"]).label == str(tmp_path / "bad.toml")
    assert casemod.validate(tomllib.loads(GOOD)).label == "good"  # no source: its name



#: GOOD under a pulsed beam (10 Hz, 50 ms pulses), 1 s
PULSED_1D = (GOOD.replace("k = 1.0\n", "k = 1.0\nabsorptance = 0.9\n")
             .replace("dt = 0.01\nend = 0.1", "dt = 0.001\nend = 1.0") + """
[laser]
profile = "uniform"
peak_intensity = 1e5
temporal = "pulsed"
repetition_rate = 10.0
pulse_length = 0.05
""")


@pytest.mark.parametrize("interval, end, expected", [
    (0.1, 1.0, "1 x the pulse period"),             # the tutorial's trap: every row in a pulse
    (0.2, 1.0, "2 x the pulse period"),
    (0.102, 1.0, "nearly 1 x the pulse period"),     # drifts by 2 % of a period per row
    (0.15, 1.0, "false oscillation of period 0.3 s"),
    (0.04, 1.0, "fewer than two rows per pulse"),
    (None, 20.0, "not set, rows every end/200 = 0.1 s"),
    (0.025, 1.0, None), (0.01, 1.0, None),           # two rows or more per pulse
])
def test_pulse_sampling_warnings(interval, end, expected):
    raw = tomllib.loads(PULSED_1D)
    raw["time"]["end"] = end
    if interval is not None:
        raw["output"] = {"interval": interval}
    got = casemod.pulse_sampling_warnings(casemod.validate(raw))
    if expected is None:
        assert got == []
    else:
        assert len(got) == 1 and expected in got[0], got
        assert got[0].startswith("output.interval: ") and "use output.interval <= 0.025 s" in got[0]
        assert "laser.repetition_rate = 10 Hz" in got[0] and "laser.pulse_length = 0.05 s" in got[0]


def test_pulse_sampling_warning_is_not_an_error(tmp_path):
    """Continuous beams and full duty cycles never warn; msph check warns with exit code 0."""
    raw = tomllib.loads(PULSED_1D)
    raw["output"] = {"interval": 0.1}
    assert len(casemod.pulse_sampling_warnings(casemod.validate(raw))) == 1
    raw["laser"]["pulse_length"] = 0.1  # always on
    assert casemod.pulse_sampling_warnings(casemod.validate(raw)) == []
    raw["laser"]["temporal"] = "continuous"
    assert casemod.pulse_sampling_warnings(casemod.validate(raw)) == []
    f = tmp_path / "pulsed.toml"
    f.write_text(PULSED_1D)
    r = cli("check", str(f), "--set", "output.interval=0.1")
    assert r.returncode == 0, r.stderr
    assert "case good: valid" in r.stdout
    assert r.stderr.count("warning: output.interval: rows every 0.1 s, 1 x the pulse period") == 1
    r = cli("check", str(f), "--set", "output.interval=0.02")
    assert r.returncode == 0 and "warning" not in r.stderr


def test_gfrp_preset_tables_cover_its_cases(tmp_path):
    """gfrp_epoxy's property tables reach 2000 K (its cases ablate at 1400 K; its cp tables
    ended at 1000 K, so every GFRP run warned 'beyond the property tables'), with the values
    up to 1000 K as they were and cp rising slowly above. A 1-D GFRP column heated to its
    ablation temperature runs without that warning."""
    import warnings

    import msph
    from msph.physics.material import from_spec

    m = from_spec(casemod.load("gfrp-laser-small").material)
    lo, hi = m.table_range()
    assert lo <= 298.0 and hi >= 2000.0
    T = np.array([298.0, 600.0, 1000.0])
    np.testing.assert_array_equal(m.virgin.cp(T), [950.0, 1250.0, 1400.0])
    np.testing.assert_array_equal(m.char.cp(np.array([298.0, 1000.0])), [850.0, 1250.0])
    for phase in (m.virgin, m.char):
        hot = phase.cp(np.linspace(1000.0, 2000.0, 11))
        assert np.all(np.diff(hot) >= 0) and hot[-1] < 1.15 * hot[0]  # a slow rise
    c = casemod.validate({
        "name": "gfrp-column", "material": "gfrp_epoxy", "initial_temperature": 298.0,
        "geometry": {"dim": 1, "lengths": [0.005], "counts": [41]},
        "boundary": {"front": {"type": "flux", "radiation": True}},
        "laser": {"profile": "uniform", "peak_intensity": 3e6},
        "ablation": {"temperature": 1400.0, "latent_heat": 1e6},
        "time": {"dt": 2e-3, "end": 0.7}, "output": {"fields_interval": 0}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = msph.run(c, out=tmp_path / "r", progress="off")
    assert res.history()["T_max"].max() == pytest.approx(1400.0)  # it did get hot


def test_very_unequal_spacings_are_refused_before_the_stencil_is_built():
    """The smoothing length follows the largest spacing: spacings 100 times apart on two axes
    would make a stencil of a million points (found by the fuzz test at a larger scale: a
    MemoryError in set-up). Refused naming the key, with the reach and the limit."""
    raw = {"name": "x", "material": "gfrp_epoxy", "initial_temperature": 300.0,
           "geometry": {"dim": 3, "lengths": [0.004, 0.004, 0.004], "spacing": [1e-5, 1e-5, 1e-3]},
           "time": {"dt": 1e-3, "end": 1e-2}}
    with pytest.raises(casemod.CaseError) as e:
        casemod.validate(raw)
    assert e.value.problems[0].startswith("geometry.spacing: spacings [1e-05, 1e-05, 0.001] m (largest "
                                          "over smallest 100) make the interior MSPH stencil reach "
                                          "[240, 240, 2] lattice layers per axis, 1156805 points")
    raw["geometry"]["spacing"] = [1e-4, 1e-3, 1e-3]  # 10 times apart on one axis: accepted
    casemod.validate(raw)


def test_large_h_over_dx_is_refused_naming_the_key_not_crashed():
    """h/dx = 2 in 3-D once crashed in the stencil's symmetrisation (an offset at the support
    radius counted on one side and not on its mirror image: a KeyError traceback); now the
    stencil is built and refused for its growing mode, naming geometry.h_over_dx. Above 2 in
    2-D and 3-D (minutes and gigabytes of set-up at 5) it is refused before anything is
    built; in 1-D it stays allowed."""
    with pytest.raises(casemod.CaseError) as e:
        casemod.load("gfrp-laser-small", ["geometry.h_over_dx=2.5"])
    assert e.value.problems[0].startswith("geometry.h_over_dx: 2.5 is above 2, the most allowed in 3-D")
    from msph.solver import Simulation
    with pytest.raises(casemod.CaseError) as e:
        Simulation(casemod.load("gfrp-laser-small", ["geometry.h_over_dx=2"]))
    assert "growing mode" in str(e.value) and "geometry.h_over_dx" in str(e.value)
    casemod.load("semi-infinite-flux", ["geometry.h_over_dx=2.5"])


@pytest.mark.parametrize("name", ["a,b", "", "time", 'q"z', " padded", "tab\there"])
def test_a_probe_name_that_would_break_probes_csv_is_refused(name):
    """A probe's name is a column of probes.csv: a comma, a quote or a line break in it, an
    empty one or 'time' once gave a header with more columns than the rows (and a plot that
    could not read it). Refused naming the probe."""
    raw = tomllib.loads(casemod.builtin_cases()["gfrp-laser-small"].read_text())
    raw["probes"][name] = [0.005, 0.005, 0.001]
    with pytest.raises(casemod.CaseError) as e:
        casemod.validate(raw)
    assert "cannot be a column of probes.csv" in str(e.value) and repr(name) in str(e.value)


def test_set_reads_quoted_keys_as_toml_does():
    """--set 'probes."x.5mm"=[...]' names one probe called x.5mm (the key is TOML's), not a
    table x with a key 5mm"""
    c = casemod.load("gfrp-laser-small", ['probes."x.5mm"=[0.005, 0.005, 0.0005]', "probes.'ok name'=[0.005, 0.005, 0.001]"])
    assert c.probes["x.5mm"] == [0.005, 0.005, 0.0005] and c.probes["ok name"] == [0.005, 0.005, 0.001]
    with pytest.raises(casemod.CaseError) as e:
        casemod.load("gfrp-laser-small", ['probes."open=1'])
    assert "malformed key" in str(e.value)


@pytest.mark.parametrize("override, says", [
    ("geometry.dim=3.0", "geometry.dim: must be an integer, got 3.0"),
    ('material={preset="gfrp_epoxy", virgin={cp=[[-10.0, 950.0], [298.0, 1000.0]]}}',
     "table temperatures (first column) must be positive (K), got -10"),
    ('boundary.back={type="adiabatic", T_inf=300.0}', "an adiabatic face takes no flux, h_conv, T_inf"),
    ('material={preset="gfrp_epoxy", eta=0.5, gas={cp=2000.0, h_ref=5e5, molar_mass=-0.02}}',
     "molar_mass (got -0.02) must be positive"),
])
def test_values_without_physical_meaning_are_refused(override, says):
    """Accepted before 2026-12-25 and run (a float dimension, a negative temperature in a
    property table, an ambient temperature on an adiabatic face, a negative gas molar mass)."""
    with pytest.raises(casemod.CaseError) as e:
        casemod.load("gfrp-laser-small", [override])
    assert says in str(e.value), str(e.value)


def test_malformed_toml_names_the_line(tmp_path):
    """A duplicate key: the message gives the line's text, so the key is named."""
    f = tmp_path / "dup.toml"
    f.write_text('name = "x"\n[time]\ndt = 1.0\ndt = 2.0\n')
    with pytest.raises(casemod.CaseError) as e:
        casemod.load(str(f))
    assert "malformed TOML" in str(e.value) and "'dt = 2.0'" in str(e.value), str(e.value)
