import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


#: Each test file's tier (a marker): ``pytest -m unit`` (one part against its own
#: reference), ``-m verification`` (whole runs against closed forms and independent
#: solutions), ``-m robustness`` (bad input, signals, restarts, outputs, the documents a user
#: follows). The default run and CI run them all; the MPI tier is tests/mpi under mpiexec.
TIERS = {
    "unit": ["test_kernels", "test_neighbours", "test_operators", "test_geometry", "test_properties",
             "test_physics_terms", "test_conduction", "test_stability", "test_parallel", "test_case",
             "test_materials", "test_fv1d_reference", "test_bench", "test_structure"],
    "verification": ["test_solver", "test_laser_ablation", "test_beams", "test_against_fv_reference",
                     "test_ablation_columns", "test_tacot_tc1", "test_verification", "test_layers", "test_stage",
                     "test_grading"],
    "robustness": ["test_fuzz", "test_restart", "test_outputs", "test_probes", "test_cli", "test_docs",
                   "test_tutorial", "test_mpi_launch"],
}
TIER_OF = {name: tier for tier, names in TIERS.items() for name in names}


def pytest_collection_modifyitems(config, items):
    for item in items:
        stem = item.path.stem
        if item.path.parent.name == "mpi":
            item.add_marker("mpi")
        elif stem in TIER_OF:
            item.add_marker(TIER_OF[stem])
        else:
            raise pytest.UsageError(f"{item.path.name} has no tier: add it to TIERS in tests/conftest.py")
