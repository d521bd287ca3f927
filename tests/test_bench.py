"""The benchmark's reference mode (the paper's algorithm) agrees with the cached path."""

import warnings

import numpy as np
import pytest
from run_cases import ablating_case, cli

from msph.solver import Simulation


def test_reference_mode_equals_cached_operators_through_ablation():
    """The MSPH stencil and every conduction row rebuilt at every stage (the paper's scheme of
    rebuilding everything every step) against an operator built once and updated locally
    after each removal: the same temperatures, densities and removed particles, bit for bit
    (assembly is deterministic and a local update equals a rebuild), over steps with several
    removal events; the cached operator runs in the core's stage, the reference in the Python
    stage."""
    c = ablating_case()
    sims = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for mode in ("local", "every-step"):
            s = Simulation(c, rebuild=mode)
            for _ in range(200):
                s.step(c.time.dt)
            sims[mode] = s
    a, b = sims["local"], sims["every-step"]
    assert len(a.removal_log) >= 1, "the comparison should cross removals"
    np.testing.assert_array_equal(a.alive, b.alive)
    np.testing.assert_array_equal(a.T, b.T)
    np.testing.assert_array_equal(a.rho, b.rho)
    # the cached operator in the core's stage, the paper's algorithm in the Python stage
    assert a.fused and a.timers["whole steps (C++ stage)"] > 0 and not b.fused
    assert "operator rebuild (reference)" in b.timers and "operator rebuild (reference)" not in a.timers


def test_bench_paper_cli_smoke(tmp_path):
    """The command runs, prints the phase table and the reference ratio, writes JSON."""
    import json

    out = tmp_path / "b.json"
    r = cli("bench", "paper", "--case", "gfrp-laser-small", "--steps", "3", "--compare-reference",
            "--reference-steps", "1", "--json", str(out))
    assert r.returncode == 0, r.stderr
    for text in ("per step", "ns per particle-step", "extrapolated from the first 3", "a lower bound",
                 "conduction operator", "whole steps (C++ stage)", "B/particle", "ratio", "the C++ core's stage"):
        assert text in r.stdout, text
    d = json.loads(out.read_text())
    assert d["particles"] == 8000 and d["steps_run"] == 3 and d["stage"] == "core"
    il = d["interleaved"]  # the bench's steps again, a reference pass before each block
    assert il["blocks"] * il["block_steps"] >= 3 and il["ratio"] >= il["best_ratio"] > 0
    assert "passes per step" in r.stdout and "the best block" in r.stdout
    # the Python stage times its phases one by one
    r = cli("bench", "paper", "--case", "gfrp-laser-small", "--steps", "3", "--stage", "python")
    assert r.returncode == 0, r.stderr
    for text in ("boundary heat", "laser columns", "gas-flux columns", "properties", "conduction",
                 "the Python stage (stage = 'python')"):
        assert text in r.stdout, text
    assert d["reference"]["max_abs_dT_K"] == 0.0
    assert d["reference_ratio"] > 1.0
    assert "GB/s" in r.stdout and "bound" in r.stdout
    k = d["conduction_kernel"]
    assert k["particles"] == 8000 and k["pass_s"] > 0 and d["copy_bandwidth_GB_s"] > 0
    assert k["bytes_per_pass"] >= 8000 * 8 * 5  # T, k (3) and Q of every row at least


def test_bench_paper_from_times_the_steps_after_the_given_step(tmp_path):
    """``--from STEP``: the Simulation advanced to STEP first (here across the ablating case's
    first removals, which begin near step 200), then --steps steps timed in blocks against
    reference passes; a STEP the run cannot reach, or --from with another benchmark, is a
    clear error (exit 2) that writes no JSON."""
    import json

    out = tmp_path / "late.json"
    r = cli("bench", "paper", "--case", "gfrp-laser-small", "--steps", "4", "--from", "300", "--json", str(out))
    assert r.returncode == 0, r.stderr
    late = json.loads(out.read_text())["interleaved_late"]
    assert late["first_step"] == 300  # (without the advance: 1, after the warm-up step)
    assert late["last_step"] == 300 + late["blocks"] * late["block_steps"] and late["blocks"] * late["block_steps"] >= 4
    assert late["ratio"] >= late["best_ratio"] > 0 and late["advance_s"] > 0
    assert f"late in the run, steps 301-{late['last_step']}" in r.stdout
    bad = tmp_path / "bad.json"
    for args in (("paper", "--case", "gfrp-laser-small", "--steps", "4", "--from", "797"),
                 ("paper", "--case", "gfrp-laser-small", "--from", "-1"),
                 ("paper", "--case", "tacot-tc1", "--steps", "2", "--from", "5"),
                 ("size", "--from", "5")):
        r = cli("bench", *args, "--json", str(bad))
        assert r.returncode == 2 and "--from" in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert not bad.exists()


def test_bench_size_runs_each_size_in_its_own_process():
    """Rows with set-up, time per step and peak RSS per size; the time step scaled with the
    spacing squared; a size that cannot run is a row that says why, not a crash."""
    from msph.app import bench

    lines = []
    rows = bench.size("gfrp-laser-small", counts=(2, 10, 24), steps=2, say=lines.append)
    assert rows[0]["counts"] == 2 and "too few for a 3-D MSPH system" in rows[0]["error"]
    small, big = rows[1], rows[2]
    assert (small["particles"], big["particles"]) == (1000, 24**3)
    assert small["dt_s"] == 5e-3  # coarser than the case's 20^3: its dt kept
    assert big["dt_s"] == pytest.approx(5e-3 * (19 / 23) ** 2, rel=1e-15)
    for r in (small, big):
        assert r["setup_s"] > 0 and r["per_step_s"] > 0 and r["peak_rss_mb"] >= r["rss_before_mb"] > 0
    assert any("not run" in ln for ln in lines) and len(lines) == 5


def test_bench_overhead_times_both_stages_and_fits_the_fixed_cost():
    """Per column length a timing of each stage, then the line through them; a 3-D case is
    refused with a message that names it."""
    from msph import case as casemod
    from msph.app import bench

    lines = []
    out = bench.overhead("tacot-tc1", counts=(11, 31, 61), steps=20, say=lines.append)
    assert [r["particles"] for r in out["rows"]] == [11, 31, 61]
    assert all(r["fused"] and r["core_us"] > 0 and r["python_us"] > 0 for r in out["rows"])
    assert np.isfinite(out["core_fixed_us"]) and np.isfinite(out["python_ns_per_particle_step"])
    assert "fixed cost per step" in lines[-1] and len(lines) == 6
    with pytest.raises(casemod.CaseError, match="gfrp-laser-small.*3-D"):
        bench.overhead("gfrp-laser-small", counts=(5, 9), steps=2)
    r = cli("bench", "overhead", "--counts", "11,21", "--steps", "5")
    assert r.returncode == 0 and "core stage" in r.stdout, r.stderr


def test_reference_kernel_computes_its_six_sums():
    """benchmarks/reference_kernel.cpp against numpy on a small padded lattice: every row's six
    weighted sums of T[i + o] - T[i] (the summation order differs: round-off only)."""
    from msph import _core
    from msph.app import bench
    import msph

    c = msph.load_case("gfrp-laser-small", ["geometry.counts=[6,6,6]"])
    T, shape, pad, flat, w = bench.reference_inputs(c)
    out = _core.reference_pass(T, *map(int, shape), pad, flat, w)
    ps = shape + 2 * pad
    grid = np.stack(np.meshgrid(*[np.arange(n) + pad for n in shape], indexing="ij"), -1).reshape(-1, 3)
    centre = (grid[:, 0] * ps[1] + grid[:, 1]) * ps[2] + grid[:, 2]
    want = (T[centre[:, None] + flat[None, :]] - T[centre][:, None]) @ w
    assert out.shape == (216, 6) and flat.size == 56
    np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-9 * np.abs(want).max())
    r = bench.reference_pass_time(c, repeat=2)
    assert r["rows"] == 216 and r["points"] == 57 and r["pass_s"] > 0
