"""Moving and oblique beams (msph.physics.laser) against closed forms and exact sums.

References, all written here from the heat equation (not from the code under test):
- the footprint of a tilted beam by plain 3-D geometry (the distance of a face point from
  the beam axis);
- the surface temperature of a half-space under a Gaussian source with lateral variances
  sx^2, sy^2 switched on at t = 0 (the instantaneous surface point source
  2 Q / (rho c (4 pi alpha tau)^(3/2)) exp(-r^2 / (4 alpha tau)) convolved with the source):
      dT(x, y, 0, t) = ∫_0^t 2 a P / (rho c) / sqrt(4 pi alpha tau)
                       * g(x - xb(t - tau); sx^2 + 2 alpha tau) g(y - yb; sy^2 + 2 alpha tau) dtau,
  g(u; v) = exp(-u^2 / (2 v)) / sqrt(2 pi v). A beam moving at speed U along x has
  xb(t - tau) = xb(t) - U tau; with t -> infinity the integral is the quasi-steady field in the
  beam frame.
"""


import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize_scalar

from msph import case as casemod
from msph.numerics.geometry import box
from msph.physics.laser import Laser

from solver_cases import base_case
from test_laser_ablation import LASER_TOML, assert_refused, laser_material, run_sim

ALPHA, RHO_C = 1e-6, 1e6  # laser_material(): k = 1, rho = cp = 1000


def beam(b, **kw):
    raw = {"profile": "gaussian", "radius": 2e-3, "power": 10.0, **kw}
    return Laser(casemod.LaserSpec.model_validate(raw), b)


def surface_rise(x, y, t, sx2, sy2, aP, U=0.0, tmax=None):
    """dT at the surface point (x, y) (beam frame: the beam centre at the origin at time t,
    moving along +x at U), t = None: quasi-steady (the integral to infinity)."""

    def f(u):  # tau = u^2 removes the 1/sqrt(tau) singularity
        tau = u * u
        vx, vy = sx2 + 2 * ALPHA * tau, sy2 + 2 * ALPHA * tau
        gx = np.exp(-((x + U * tau) ** 2) / (2 * vx)) / np.sqrt(2 * np.pi * vx)
        gy = np.exp(-(y * y) / (2 * vy)) / np.sqrt(2 * np.pi * vy)
        return 2 * u * 2 * aP / RHO_C / np.sqrt(4 * np.pi * ALPHA) / max(u, 1e-300) * gx * gy

    return quad(f, 0.0, np.inf if t is None else np.sqrt(t), limit=500)[0]


def test_beam_centre_moves_with_velocity_or_along_a_path():
    b = box([0.01, 0.01, 0.002], counts=[11, 11, 3])
    v = beam(b, centre=[0.002, 0.004], velocity=[1e-3, -5e-4], on=1.0)
    assert v.centre.tolist() == [0.002, 0.004]
    np.testing.assert_allclose(v.centre_at(0.5), [0.002, 0.004])  # before on: at the start
    np.testing.assert_allclose(v.centre_at(3.0), [0.004, 0.003], rtol=1e-15)
    p = beam(b, path=[[0.0, 0.001, 0.001], [2.0, 0.005, 0.001], [4.0, 0.005, 0.009]])
    np.testing.assert_allclose(p.centre_at(1.0), [0.003, 0.001], rtol=1e-15)
    np.testing.assert_allclose(p.centre_at(3.0), [0.005, 0.005], rtol=1e-15)
    np.testing.assert_allclose(p.centre_at(9.0), [0.005, 0.009], rtol=1e-15)  # held at the end
    # the profile follows the centre: the peak is under it at every time; fronts given once
    ids = np.arange(b.size)[b.points[:, 2] == 0.0]
    for t in (0.0, 1.0, 2.5, 4.0):
        I = p.intensity_at(ids, b.points, t)
        c = p.centre_at(t)
        nearest = ids[np.argmin(((b.points[ids, :2] - c) ** 2).sum(axis=1))]
        assert I.max() == I[ids == nearest][0]
        np.testing.assert_allclose(I, p.intensity(b.points[ids], t), rtol=1e-15)


@pytest.mark.parametrize("profile", ["gaussian", "top_hat"])
def test_oblique_footprint_is_the_beam_cut_by_the_face(profile):
    """I0 = cos(theta) I_beam(distance from the tilted axis): the distance computed by 3-D
    geometry (a face point minus its projection on the axis)."""
    b = box([0.02, 0.02, 0.002], counts=[41, 41, 3])
    theta, phi = 50.0, 30.0
    las = beam(b, profile=profile, incidence=theta, azimuth=phi, centre=[0.008, 0.011])
    th, ph = np.deg2rad(theta), np.deg2rad(phi)
    axis = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    pts = b.points[b.points[:, 2] == 0.0]
    rel = np.column_stack([pts[:, 0] - 0.008, pts[:, 1] - 0.011, np.zeros(len(pts))])
    dist2 = ((rel - np.outer(rel @ axis, axis)) ** 2).sum(axis=1)
    w = 2e-3
    if profile == "gaussian":
        ref = np.cos(th) * 2 * 10.0 / (np.pi * w * w) * np.exp(-2 * dist2 / w**2)
        np.testing.assert_allclose(las.intensity(pts, 0.0), ref, rtol=1e-13)
    else:
        inside = dist2 <= w * w * (1 - 1e-12)
        I = las.intensity(pts, 0.0)
        assert np.all(I[inside] == pytest.approx(np.cos(th) * 10.0 / (np.pi * w * w)))
        assert np.all(I[dist2 > w * w * (1 + 1e-12)] == 0.0)


@pytest.mark.parametrize("azimuth", [0.0, 30.0])
def test_oblique_beam_puts_its_whole_power_on_the_face(azimuth):
    """Sum of I0 over the face's trapezoid cells = P to round-off for incidence 0-75 degrees:
    the lattice sum of a Gaussian is exact up to aliasing terms of order
    exp(-2 pi^2 s^2 / dx^2) (s = w/2, dx = w/3: 1e-19) when the footprint's tails are below
    round-off at the face's edges (18 w from the centre, the footprint 3.9 w long at 75°)."""
    w, L = 1e-3, 0.036
    b = box([L, L, 1e-3], counts=[109, 109, 2])
    f = b.points[:, 2] == 0.0
    area = b.volumes[f] / 0.5 / b.spacing[2]  # the front cells' cross sections
    for theta in (0.0, 15.0, 30.0, 45.0, 60.0, 75.0):
        las = beam(b, radius=w, power=7.0, incidence=theta, azimuth=azimuth)
        total = float(np.sum(las.intensity(b.points[f], 0.0) * area))
        assert total == pytest.approx(7.0, rel=1e-12), theta


def test_oblique_beam_absorbed_power_is_booked_by_the_solver():
    """The solver books a P dt per step for a 60° beam whose footprint lies on the face."""
    w = 1e-3
    raw = base_case(dim=3, lengths=[0.03, 0.012, 1e-3], spacing=w / 3, dt=1e-4, end=3e-4,
                    material=laser_material(a=0.8))
    raw["laser"] = {"profile": "gaussian", "radius": w, "power": 5.0, "incidence": 60.0}
    sim = run_sim(raw)
    assert sim.E_laser == pytest.approx(0.8 * 5.0 * 3e-4, rel=1e-12)


def test_oblique_centre_rise_matches_the_stretched_profile():
    """A 60° beam on an adiabatic half-space heats the footprint's centre as a normal beam
    with the profile stretched by 1/cos(theta) = 2 along the tilt: the closed form above with
    sx = s / cos(theta), sy = s (s = w/2). Quarter domain as in the normal-incidence test
    (the footprint centre on the corner, tilt along x), resolution 12 particles per radius;
    the normal-incidence error there is +0.3 %."""
    w, P, a, t_end, theta = 2e-3, 12.5, 0.8, 1.0, 60.0
    dx = 5e-3 / 30
    raw = base_case(dim=3, lengths=[1e-2, 5e-3, 5e-3], spacing=dx, dt=0.2 * dx * dx / ALPHA,
                    end=t_end, material=laser_material(a=a))
    raw["laser"] = {"profile": "gaussian", "radius": w, "power": P, "centre": [0.0, 0.0],
                    "incidence": theta}
    sim = run_sim(raw)
    s2 = (w / 2) ** 2
    c2 = np.cos(np.deg2rad(theta)) ** 2
    exact = surface_rise(0.0, 0.0, t_end, s2 / c2, s2, a * P)
    # the closed form at normal incidence is PHYSICS.md's arctan formula (checks the reference)
    r = w / np.sqrt(2)
    arctan = a * P / (np.pi**1.5 * 1.0 * r) * np.arctan(2 * np.sqrt(ALPHA * t_end) / r)
    assert surface_rise(0.0, 0.0, t_end, s2, s2, a * P) == pytest.approx(arctan, rel=1e-9)
    centre = sim.T[0] - 300.0
    print(f"\noblique 60°: centre rise {centre:.2f} K, stretched-profile closed form {exact:.2f} K")
    assert centre == pytest.approx(exact, rel=0.02)
    # the quarter of the footprint on the body: a P / 4 (erf tails below 1e-5)
    assert sim.E_laser == pytest.approx(a * P / 4 * t_end, rel=1e-5)


def moving_run(per_radius):
    """Gaussian beam (w = 1 mm) moving along the y- face (a symmetry plane through the path)
    at U = 4 mm/s (Peclet U w / alpha = 4) for 1 s from x = 3 mm: the surface temperature
    along the path and the beam centre at the end."""
    w, P, a, U, t_end, x0 = 1e-3, 10.0, 0.8, 4e-3, 1.0, 3e-3
    dx = w / per_radius
    Lx = np.ceil((x0 + U * t_end + 3e-3) / dx) * dx
    raw = base_case(dim=3, lengths=[Lx, 3.5e-3, 3e-3], spacing=dx, dt=0.2 * dx * dx / ALPHA,
                    end=t_end, material=laser_material(a=a))
    raw["laser"] = {"profile": "gaussian", "radius": w, "power": P, "centre": [x0, 0.0],
                    "velocity": [U, 0.0]}
    sim = run_sim(raw)
    pts = sim.box.points
    line = np.flatnonzero((pts[:, 1] == 0.0) & (pts[:, 2] == 0.0))
    x, T = pts[line, 0], sim.T[line] - 300.0
    i = int(np.argmax(T))
    spline = CubicSpline(x, T)
    r = minimize_scalar(lambda q: -spline(q), bounds=(x[i - 1], x[i + 1]), method="bounded",
                        options={"xatol": 1e-10})
    lag = x0 + U * t_end - r.x
    # half the beam is on the body (its centre on the y- face): a P / 2 per second
    assert sim.E_laser == pytest.approx(a * P / 2 * t_end, rel=1e-9)
    return -r.fun, lag, dict(w=w, aP=a * P, U=U, t=t_end)


@pytest.mark.slow
def test_moving_beam_reaches_the_quasi_steady_moving_source_solution():
    """Peak surface temperature and its lag behind the beam against the quasi-steady
    moving-source solution (the Green's-function integral in the beam frame, to infinity).
    At t = 1 s the field is quasi-steady: the transient integral's peak is within 0.2 % of
    the quasi-steady one. Two resolutions (8 and 12 particles per radius): the peak within
    2 % at both, the lag converging at second order, its extrapolation within 2 %."""
    runs = [moving_run(n) for n in (8, 12)]
    p = runs[0][2]
    s2 = (p["w"] / 2) ** 2

    def ref(t):
        r = minimize_scalar(lambda xi: -surface_rise(xi, 0.0, t, s2, s2, p["aP"], U=p["U"]),
                            bounds=(-3 * p["w"], p["w"]), method="bounded", options={"xatol": 1e-10})
        return -r.fun, -r.x

    T_qs, lag_qs = ref(None)
    T_t, lag_t = ref(p["t"])
    assert T_t == pytest.approx(T_qs, rel=2e-3) and lag_t == pytest.approx(lag_qs, rel=1e-2)
    (T8, lag8, _), (T12, lag12, _) = runs
    lag_ext = (lag12 * 1.5**2 - lag8) / (1.5**2 - 1)
    print(f"\nmoving beam, Pe = 4: quasi-steady peak {T_qs:.2f} K, lag {lag_qs * 1e3:.4f} mm;"
          f" 8/radius {T8:.2f} K ({T8 / T_qs - 1:+.2%}), lag {lag8 * 1e3:.4f} mm ({lag8 / lag_qs - 1:+.2%});"
          f" 12/radius {T12:.2f} K ({T12 / T_qs - 1:+.2%}), lag {lag12 * 1e3:.4f} mm "
          f"({lag12 / lag_qs - 1:+.2%}); extrapolated lag {lag_ext * 1e3:.4f} mm ({lag_ext / lag_qs - 1:+.2%})")
    for T in (T8, T12):
        assert T == pytest.approx(T_qs, rel=0.02)
    assert abs(lag12 - lag_qs) < abs(lag8 - lag_qs) / 1.8  # second order: 2.25 for 1.5x finer
    assert lag_ext == pytest.approx(lag_qs, rel=0.02)


@pytest.mark.parametrize("change, key", [
    (("power = 5.0", "power = 5.0\nincidence = 90.0"), "laser.incidence"),
    (("power = 5.0", "power = 5.0\nincidence = 30.0\nabsorption = 'volume'"), "laser"),
    (("power = 5.0", "power = 5.0\nvelocity = [2.0, 0.0]"), "laser.velocity"),
    (("power = 5.0", "power = 5.0\nvelocity = [0.0001]"), "laser.velocity"),
    (("power = 5.0", "power = 5.0\npath = [[0.0, 0.001, 0.001], [0.005, 0.003, 0.001]]"), "laser.path"),
    (("power = 5.0", "power = 5.0\npath = [[0.0, 0.001, 0.001], [0.005, 0.0015]]"), "laser.path"),
    (("power = 5.0", "power = 5.0\npath = [[0.0, 0.001, 0.001], [0.02, 0.0015, 0.001]]\ncentre = [0.001, 0.001]"), "laser"),
    (("power = 5.0", "power = 5.0\nvelocity = [0.01, 0.0]\npath = [[0.0, 0.001, 0.001], [0.02, 0.0015, 0.001]]"), "laser"),
])
def test_bad_beam_input(tmp_path, change, key):
    assert_refused(tmp_path, LASER_TOML.replace(*change), key)


def test_moving_beam_refused_in_1d_and_for_uniform_beams():
    raw = base_case(dim=1, material=laser_material())
    raw["laser"] = {"profile": "uniform", "peak_intensity": 1e5, "velocity": [0.01]}
    with pytest.raises(casemod.CaseError, match="laser: .*uniform beam"):
        casemod.validate(raw)
    raw["laser"] = {"profile": "gaussian", "radius": 1e-3, "peak_intensity": 1e5, "velocity": [0.01]}
    with pytest.raises(casemod.CaseError, match="laser.velocity: a 1-D body"):
        casemod.validate(raw)


def test_the_tutorials_scanning_beam_is_a_valid_edit():
    """docs/tutorial.md's scanning, tilted beam, put into gfrp-laser-small's [laser]: a valid
    case whose beam ends 4 mm further along +x (4 s at 1 mm/s) and leans 45 degrees."""
    import tomllib
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "tutorial.md").read_text()
    block = next(b.split("```", 1)[0] for b in text.split("```toml\n")[1:]
                 if b.startswith("# a scanning, tilted beam"))
    raw = casemod.load("gfrp-laser-small").model_dump(exclude_none=True)
    raw["laser"].update(tomllib.loads(block))
    c = casemod.validate(raw)
    las = Laser(c.laser, box(c.geometry.lengths, counts=c.geometry.counts))
    np.testing.assert_allclose(las.centre_at(c.time.end), [0.007, 0.005], rtol=1e-12)
    assert las.cos_incidence == pytest.approx(np.sqrt(0.5))
