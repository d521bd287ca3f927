"""Probe readings (issue 19): a probe interpolates multilinearly between the particles at the
corners of its lattice cell, so it reproduces constant and linear fields exactly and never
leaves the range of those corners; on a face (a flux face included) it reads the face
particles."""

import numpy as np
import pytest

import msph
from msph.solver import Simulation

PROBES = {"surface": [0.005, 0.005, 0.0],          # the front (flux) face, between nodes in x, y
          "between": [0.00123, 0.00771, 0.00337],   # inside a cell, off every node
          "node": [0.0, 0.0, 0.0],                  # a corner node
          "depth_1mm": [0.005, 0.005, 0.001],
          "back": [0.005, 0.005, 0.01]}


@pytest.fixture(scope="module")
def sim():
    case = msph.load_case("gfrp-laser-small", ["probes=" + "{" + ", ".join(
        f"{k} = [{', '.join(repr(v) for v in p)}]" for k, p in PROBES.items()) + "}"])
    return Simulation(case)


def test_uniform_field_is_read_exactly(sim):
    """At t = 0 every particle is at 298 K: every probe reads 298 K exactly (the issue saw
    296.7 K on the surface probe of this case)."""
    vals = sim.probe_values()
    assert np.array_equal(vals, np.full(len(PROBES), sim.case.initial_temperature))


def test_linear_field_is_read_exactly(sim):
    x = sim.box.points
    T0 = sim.T.copy()
    try:
        sim.T = 300.0 + 1e4 * x[:, 0] - 2e4 * x[:, 1] + 3e4 * x[:, 2]
        names = list(sim.case.probes)
        pos = np.array([sim.case.probes[n] for n in names])
        exact = 300.0 + 1e4 * pos[:, 0] - 2e4 * pos[:, 1] + 3e4 * pos[:, 2]
        assert np.abs(sim.probe_values() - exact).max() <= 1e-9
    finally:
        sim.T = T0


def test_probe_stays_within_its_neighbours(sim):
    """A rough field: each probe lies between the smallest and largest of the particles at its
    cell's corners (no overshoot), and a probe on a node reads that particle."""
    rng = np.random.default_rng(3)
    T0 = sim.T.copy()
    try:
        sim.T = 300.0 + 800.0 * rng.random(sim.T.size)
        vals = sim.probe_values()
        for k, corners in enumerate(sim._probe_corners):
            c = corners[corners >= 0]
            assert sim.T[c].min() - 1e-9 <= vals[k] <= sim.T[c].max() + 1e-9
        node = list(sim.case.probes).index("node")
        i = int(np.argmin(np.linalg.norm(sim.box.points - np.array(PROBES["node"]), axis=1)))
        assert vals[node] == sim.T[i]
    finally:
        sim.T = T0
