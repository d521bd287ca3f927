"""Laser irradiation and ablation (PHYSICS.md §4, §6) against §10 and independent references."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.special import erfcx

from msph import case as casemod
from msph.io.output import read_csv
from msph.solver import Simulation

from solver_cases import base_case


def laser_material(k=1.0, rho=1000.0, cp=1000.0, a=0.8, mu=None, kz=None):
    ph = {"density": rho, "cp": cp, "absorptance": a, "emissivity": 0.9}
    if kz is None:
        ph["k"] = k
    else:
        ph["k_principal"] = [k, k, kz]
    if mu is not None:
        ph["extinction"] = mu
    return {"virgin": dict(ph), "char": dict(ph)}


def run_sim(raw, rebuild="local"):
    case = casemod.validate(raw)
    sim = Simulation(case, rebuild=rebuild)
    n = int(round(case.time.end / case.time.dt))
    for k in range(n):
        sim.step(case.time.dt)
    return sim


@pytest.mark.parametrize("kz", [None, 1.0])
def test_gaussian_surface_source_centre_temperature(kz):
    """Gaussian beam on an adiabatic half-space: centre temperature vs
    P_abs/(pi^1.5 k a) arctan(2 sqrt(kappa t)/a), a = w/sqrt(2) (orthotropic: k -> sqrt(kr kz),
    kappa -> kr/(rho c)). Quarter domain: the beam centre sits on the corner, the two lateral
    faces through it are symmetry planes (adiabatic)."""
    kr = 2.0 if kz is not None else 1.0
    w, P, absorp, t_end = 2e-3, 12.5, 0.8, 1.0
    dx = 5e-3 / 30  # 12 particles per 1/e^2 radius; the error falls at second order (1.1 % here)
    raw = base_case(dim=3, lengths=[5e-3, 5e-3, 5e-3], spacing=dx, dt=0.2 * dx * dx / (kr / 1e6),
                    end=t_end, material=laser_material(k=kr, kz=kz, a=absorp))
    raw["laser"] = {"profile": "gaussian", "radius": w, "power": P, "centre": [0.0, 0.0]}
    sim = run_sim(raw)
    keff = np.sqrt(kr * (kz if kz is not None else kr))
    a = w / np.sqrt(2)
    exact = absorp * P / (np.pi**1.5 * keff * a) * np.arctan(2 * np.sqrt(kr / 1e6 * t_end) / a)
    centre = sim.T[0] - 300.0  # particle 0 is the corner (0, 0, 0)
    print(f"\nGaussian source kz={kz}: centre rise {centre:.2f} K, analytic {exact:.2f} K")
    assert centre == pytest.approx(exact, rel=0.02)
    # the absorbed power of the quarter beam is booked: a P / 4 (1 - exp(-2 (L/w)^2)) per second
    frac = (1 - np.exp(-2 * (5e-3 / w) ** 2)) ** 2
    assert sim.E_laser == pytest.approx(absorp * P / 4 * frac * t_end, rel=0.03)


def test_beer_lambert_surface_temperature():
    """Volume absorption on an insulated half-space: surface rise
    (2 Ia/k) sqrt(kappa t/pi) - Ia/(mu k) + Ia/(mu k) exp(mu^2 kappa t) erfc(mu sqrt(kappa t))."""
    k, kappa, mu, I, a, t_end = 1.0, 1e-6, 500.0, 2e5, 0.9, 4.0
    Ia = a * I
    s = mu * np.sqrt(kappa * t_end)
    exact = 2 * Ia / k * np.sqrt(kappa * t_end / np.pi) - Ia / (mu * k) + Ia / (mu * k) * erfcx(s)
    errs, imbalance = [], []
    for dx in (2e-4, 1e-4):
        raw = base_case(dim=1, lengths=[0.02], spacing=dx, dt=0.2 * dx * dx / kappa, end=t_end,
                        material=laser_material(a=a, mu=mu))
        raw["laser"] = {"profile": "uniform", "peak_intensity": I, "absorption": "volume"}
        sim = run_sim(raw)
        errs.append(abs(sim.T[0] - 300 - exact))
        # what the beam lost in each cell is absorbed there (cell-wise Beer-Lambert): the ledger
        # closes to round-off
        imbalance.append(abs(sim.history()["energy_error"]))
    print(f"\nBeer-Lambert: surface rise {exact:.2f} K, errors {np.round(errs, 4).tolist()} K")
    assert errs[1] < errs[0] / 3
    assert errs[1] < 4e-3 * exact  # 20 particles per absorption length: 0.3 %
    assert max(imbalance) < 1e-12


def ablation_column(dx, latent, end=8.0, q=1e6, extra=None):
    raw = base_case(dim=1, lengths=[0.02], spacing=dx, dt=0.2 * dx * dx / 1e-6, end=end,
                    material=laser_material(a=1.0))
    raw["laser"] = {"profile": "uniform", "peak_intensity": q}
    raw["ablation"] = {"temperature": 800.0, "latent_heat": latent}
    raw.update(extra or {})
    return raw


def recession(dx, latent, q=1e6, end=4.0):
    raw = ablation_column(dx, latent, q=q, end=end)
    case = casemod.validate(raw)
    sim = Simulation(case)
    times, depths = [], []
    n = int(round(case.time.end / case.time.dt))
    every = max(1, n // 200)
    for k in range(n):
        sim.step(case.time.dt)
        if k % every == 0:
            times.append(sim.t)
            depths.append(sim.ablation_depths()[1])
    times, depths = np.array(times), np.array(depths)
    late = times > 0.5 * times[-1]
    return np.polyfit(times[late], depths[late], 1)[0], sim


@pytest.mark.parametrize("latent", [0.0, 5.0e5])
def test_quasi_steady_ablation_speed(latent):
    """Recession under a constant absorbed flux: v = q / (rho (c (T_abl - T0) + L)); the
    thermal layer kappa/v ahead of the front (0.5 mm for L = 0, 1 mm for L = 5e5 J/kg) holds 5
    and 10 spacings at dx = 0.1 mm, 10 and 20 at 0.05 mm."""
    q = 1e6
    exact = q / (1000.0 * (1000.0 * (800.0 - 300.0) + latent))
    errs = []
    for dx in (1e-4, 5e-5):
        v, sim = recession(dx, latent, q=q)
        errs.append(abs(v / exact - 1))
        depth = sim.ablation_depths()[1]
        assert sim.M_removed == pytest.approx(1000.0 * depth, rel=0.01)
    print(f"\nablation L={latent:g}: relative speed errors {np.round(errs, 4).tolist()} "
          f"(analytic {exact * 1e3:.3f} mm/s)")
    assert errs[1] < errs[0]
    assert errs[1] < 0.04


def test_energy_ledger_closes_with_laser_and_ablation():
    """absorbed laser = stored + lost + removed, to round-off at every output time and every
    resolution (flux form, PHYSICS.md §7.1; the ablation hand-over books what leaves with a
    front): laser with losses, and laser with ablation (about 0.9 mm removed); the removed
    mass is the density times the recession."""
    for dx in (1e-4, 5e-5):
        raw = ablation_column(dx, 0.0, end=1.0, q=5e5)
        raw["boundary"]["front"] = {"type": "flux", "radiation": True, "h_conv": 10.0}
        del raw["ablation"]
        sim, worst = run_watch(raw)
        h = sim.history()
        assert h["energy_lost_J"] > 0
        assert h["absorbed_laser_J"] == pytest.approx(5e5 * 1.0, rel=1e-12)
        assert worst <= 1e-12
    for dx in (1e-4, 5e-5, 2.5e-5):
        raw = ablation_column(dx, 2e5, end=1.0)
        raw["geometry"]["lengths"] = [0.008]
        raw["boundary"]["front"] = {"type": "flux", "radiation": True, "h_conv": 10.0}
        sim, worst = run_watch(raw)
        h = sim.history()
        assert h["removed_mass_kg"] > 0.8  # kg/m^2: about 0.9 mm ablated
        front = sim.box.points[sim.columns.front[0], 0] - sim.z_front0
        assert h["removed_mass_kg"] == pytest.approx(1000.0 * front, rel=1e-12)  # rho x removed depth
        assert front <= h["ablation_depth_centre_m"] <= front + dx  # with the paid part of the next
        print(f"\nablation column dx {dx}: worst |energy_error| {worst:.2e}")
        assert worst <= 1e-12


def run_watch(raw):
    """run_sim, returning the largest |energy_error| over 50 history rows too."""
    case = casemod.validate(raw)
    sim = Simulation(case)
    n = int(round(case.time.end / case.time.dt))
    worst = 0.0
    for k in range(n):
        sim.step(case.time.dt)
        if (k + 1) % max(1, n // 50) == 0:
            worst = max(worst, abs(sim.history()["energy_error"]))
    return sim, worst


def crater_case():
    raw = base_case(dim=3, lengths=[2.4e-3, 2.4e-3, 2.4e-3], spacing=2e-4, dt=4e-3, end=0.6,
                    material=laser_material(k=0.5, a=0.9))
    raw["material"]["virgin"]["k_principal"] = [0.5, 0.3, 0.2]
    raw["material"]["char"]["k_principal"] = [0.5, 0.3, 0.2]
    del raw["material"]["virgin"]["k"], raw["material"]["char"]["k"]
    raw["material"]["ply_angle_deg"] = 20.0
    raw["boundary"]["front"] = {"type": "flux", "radiation": True}
    raw["laser"] = {"profile": "gaussian", "radius": 8e-4, "power": 4.0}
    raw["ablation"] = {"temperature": 900.0}
    raw["probes"] = {"top": [1.2e-3, 1.2e-3, 0.0], "deep": [1.2e-3, 1.2e-3, 2.4e-3]}
    return raw


def test_local_rebuild_equals_full_rebuild():
    a = run_sim(crater_case(), rebuild="local")
    b = run_sim(crater_case(), rebuild="full")
    assert (~a.alive).sum() >= 5  # a crater formed
    np.testing.assert_array_equal(a.alive, b.alive)
    np.testing.assert_array_equal(a.T[a.alive], b.T[b.alive])  # the same operator, bit for bit
    assert a.ablation_depths()[1] > 0
    assert a.cond.averaged.any()  # a crater: rows whose pair weights are averaged


def test_ablated_probe_reads_empty(tmp_path):
    raw = crater_case()
    import tomllib  # noqa: F401  (the case goes through the file path like a user's)

    case = casemod.validate(raw)
    from msph.app.driver import run

    res = run(case, out=tmp_path / "run")
    p = read_csv(res.out_dir / "probes.csv")
    assert np.isnan(p["top"][-1]) and np.isfinite(p["top"][0])  # ablated: empty cell
    assert np.isfinite(p["deep"]).all()
    h = read_csv(res.out_dir / "history.csv")
    assert h["ablation_depth_centre_m"][-1] > 0 and h["removed_mass_kg"][-1] > 0
    with open(res.out_dir / "probes.csv") as f:
        last = f.readlines()[-1].rstrip("\n").split(",")
    assert last[1] == ""


LASER_TOML = """
name = "bad-laser"
initial_temperature = 300.0
[geometry]
dim = 3
lengths = [0.002, 0.002, 0.002]
spacing = 0.0002
[material.virgin]
density = 1000.0
cp = 1000.0
k = 1.0
absorptance = 0.8
[material.char]
density = 1000.0
cp = 1000.0
k = 1.0
absorptance = 0.8
[laser]
profile = "gaussian"
radius = 0.0008
power = 5.0
[ablation]
temperature = 900.0
[time]
dt = 0.001
end = 0.01
"""


@pytest.mark.parametrize("change, key", [
    (("power = 5.0", "power = -5.0"), "laser.power"),
    (("radius = 0.0008", "radius = 5.0"), "laser.radius"),
    (("radius = 0.0008", "radius = 0.00001"), "laser.radius"),
    (("absorptance = 0.8\n[material.char]", "absorptance = 1.3\n[material.char]"), "material.virgin.absorptance"),
    (("temperature = 900.0", "temperature = 250.0"), "ablation.temperature"),
    (("power = 5.0", "power = 5.0\npeak_intensity = 1e6"), "laser"),
    (("[laser]", "[laser]\ncentre = [0.01, 0.0]"), "laser.centre"),
])
def test_bad_laser_and_ablation_input(tmp_path, change, key):
    assert_refused(tmp_path, LASER_TOML.replace(*change), key)


def assert_refused(tmp_path, text, key):
    """msph run of the case text: exit 2, the key named, no traceback, nothing written."""
    f = tmp_path / "bad.toml"
    f.write_text(text)
    r = subprocess.run([sys.executable, "-m", "msph", "run", str(f), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert f"  {key}" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_beam_profiles_and_temporal_shapes():
    from msph.numerics.geometry import box
    from msph.physics.laser import Laser

    b = box([0.01, 0.01, 0.01], counts=11)

    def beam(**kw):
        raw = {"profile": "gaussian", "radius": 2e-3, "power": 10.0, **kw}
        return Laser(casemod.LaserSpec.model_validate(raw), b)

    g = beam()
    pts = np.array([[0.005, 0.005, 0.0], [0.007, 0.005, 0.0]])
    I = g.intensity(pts, 0.0)
    assert I[0] == pytest.approx(2 * 10.0 / (np.pi * 4e-6))
    assert I[1] / I[0] == pytest.approx(np.exp(-2 * (2e-3) ** 2 / (2e-3) ** 2))
    th = beam(profile="top_hat", radius=1.5e-3)
    assert th.intensity(pts, 0.0).tolist() == [10.0 / (np.pi * 1.5e-3**2), 0.0]
    u = Laser(casemod.LaserSpec.model_validate({"profile": "uniform", "peak_intensity": 5e5}), b)
    assert u.intensity(pts, 3.0).tolist() == [5e5, 5e5]
    cw = beam(on=1.0, off=2.0)
    assert [cw.temporal(t) for t in (0.5, 1.0, 1.5, 2.0)] == [0.0, 1.0, 1.0, 0.0]
    # intensity_at: the same values, the cached profile renewed with a new ids array
    ids_a, ids_b = np.array([0, 1]), np.array([1])
    for ids, t in ((ids_a, 1.5), (ids_a, 0.5), (ids_b, 1.5), (ids_a, 1.2)):
        np.testing.assert_array_equal(cw.intensity_at(ids, pts, t), cw.intensity(pts[ids], t))
    pulsed = beam(temporal="pulsed", repetition_rate=10.0, pulse_length=0.02)
    assert [pulsed.temporal(t) for t in (0.0, 0.019, 0.021, 0.1, 0.115, 0.13)] == [1, 1, 0, 1, 1, 0]
    tab = beam(temporal="table", table=[[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    assert [tab.temporal(t) for t in (0.5, 1.0, 1.5, 3.0)] == [0.5, 1.0, 0.5, 0.0]
    with pytest.raises(Exception, match="pulse_length"):
        beam(temporal="pulsed", repetition_rate=100.0, pulse_length=0.5)


def test_columns_on_a_jittered_cloud():
    """Columns bin a non-lattice cloud by the lateral spacing, ordered by z; fronts follow
    removals."""
    from msph.numerics.geometry import box
    from msph.physics.columns import Columns

    b = box([1.0, 1.0, 1.0], counts=11, jitter=0.2, seed=2)
    cols = Columns(b.points, b.spacing[:-1])
    assert cols.count == 121
    assert np.all(np.bincount(cols.column_of) == 11)
    z = b.points[:, -1]
    assert np.all(z[cols.front] == 0.0)  # the front face stays on its face
    alive = np.ones(b.size, bool)
    gone = cols.front[:5].copy()
    alive[gone] = False
    cols.set_alive(alive)
    assert cols.front.size == 121 and np.all(alive[cols.front])
    # the new fronts of those columns are their second particles in z
    for g in gone:
        ids = np.flatnonzero(cols.column_of == cols.column_of[g])
        second = ids[np.argsort(z[ids])][1]
        assert second in cols.front
