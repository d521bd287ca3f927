"""Case files: TOML -> validated :class:`Case` (pydantic v2, unknown keys refused).

Every quantity is SI: m, s, K, kg, W, J. See ``docs/case-reference.md`` (generated from the
schema) for every key with its unit and default.

- :mod:`msph.case.schema`   the keys, their types, units, defaults and bounds; rules across keys
- :mod:`msph.case.errors`   :class:`CaseError` and the key paths and values of its messages
- :mod:`msph.case.loading`  files, built-in cases, presets, ``--set`` overrides, validation
- :mod:`msph.case.checks`   beyond validity: this machine's memory, pulse sampling warnings
"""

from .checks import (memory_problem, physical_memory, probe_interface_warnings, pulse_sampling_warnings,
                     symmetry_plane_warnings)
from .errors import CaseError, format_errors, key_path
from .loading import (apply_overrides, builtin_cases, load, load_raw, material_presets, parse_value,
                      validate, verification_cases)
from .schema import (FACE_OF, KERNEL_SUPPORT, MAX_PARTICLES, MAX_SPACING, MAX_STEPS, MIN_SPACING, T_MAX,
                     AblationSpec, BoundarySpec, Case, CheckpointSpec, FaceBC, GasSpec, GeometrySpec,
                     LaserSpec, LayerSpec, MaterialSpec, OutputSpec, PathTable, PhaseSpec, Ply, ReactionSpec,
                     Row, ScalarOrTable, Strict, Table, TimeSpec, parse_layup)

__all__ = [
    "memory_problem", "physical_memory", "probe_interface_warnings", "pulse_sampling_warnings",
    "symmetry_plane_warnings",
    "CaseError", "format_errors", "key_path",
    "apply_overrides", "builtin_cases", "load", "load_raw", "material_presets", "parse_value", "validate",
    "verification_cases",
    "FACE_OF", "KERNEL_SUPPORT", "MAX_PARTICLES", "MAX_SPACING", "MAX_STEPS", "MIN_SPACING", "T_MAX",
    "AblationSpec", "BoundarySpec", "Case", "CheckpointSpec", "FaceBC", "GasSpec", "GeometrySpec",
    "LaserSpec", "LayerSpec", "MaterialSpec", "OutputSpec", "PathTable", "PhaseSpec", "Ply", "ReactionSpec",
    "Row", "ScalarOrTable", "Strict", "Table", "TimeSpec", "parse_layup",
]
