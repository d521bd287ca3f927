"""The case schema: every key of a case file, its type, unit, default and bounds, and the
rules across keys (pydantic v2 models; unknown keys refused). Every quantity is SI: m, s, K,
kg, W, J. ``docs/case-reference.md`` is generated from it."""


from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Annotated, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    field_validator,
    model_validator,
)

from .errors import key_path

# A table of [x, value] rows, x strictly increasing (x = T in K, or t in s).
Row = Annotated[list[float], Field(min_length=2, max_length=2)]
Table = Annotated[list[Row], Field(min_length=2)]
PathTable = Annotated[list[Annotated[list[float], Field(min_length=2, max_length=3)]], Field(min_length=2)]
ScalarOrTable = Union[float, Table]


#: Highest temperature msph handles, K (a run above it is declared a blow-up).
T_MAX = 1.0e5


def _check_table(v, what: str = "temperature"):
    if isinstance(v, list):
        xs = [row[0] for row in v]
        if any(not math.isfinite(x) for row in v for x in row):
            raise ValueError("table values must be finite")
        if what == "temperature" and min(xs) <= 0:
            raise ValueError(f"table temperatures (first column) must be positive (K), got {min(xs):g}")
        if what == "temperature" and max(xs) > T_MAX:
            raise ValueError(f"table temperatures (first column) must not exceed {T_MAX:g} K, "
                             f"got {max(xs):g}")
        if any(b <= a for a, b in zip(xs, xs[1:])):
            raise ValueError(f"table {what}s (first column) must be strictly increasing, got {xs}")
    elif v is not None and not math.isfinite(v):
        raise ValueError("must be finite")
    return v


def _positive(v, name="value"):
    vals = [row[1] for row in v] if isinstance(v, list) else [v]
    if any(x <= 0 for x in vals):
        raise ValueError(f"{name} must be positive")
    return v


def _exactly_one(model, a: str, b: str, what: str):
    """Model check: exactly one of the fields a and b is given."""
    if (getattr(model, a) is None) == (getattr(model, b) is None):
        raise ValueError(f"give exactly one of {what}")
    return model


class Strict(BaseModel):
    # strict: no silent coercion of a bool or a string to a number (``cp = true``, ``dt = "1"``)
    # or of a float to an integer; numbers must be finite (no nan/inf).
    model_config = ConfigDict(extra="forbid", validate_default=True, strict=True,
                              allow_inf_nan=False)


class PhaseSpec(Strict):
    """Virgin or char phase. Properties are constants or tables of [T (K), value] rows,
    interpolated linearly and held constant beyond the table."""

    density: float = Field(gt=0, description="density, kg/m^3")
    cp: ScalarOrTable = Field(description="specific heat, J/(kg K)")
    h_ref: float = Field(0.0, description="specific enthalpy at material.T_ref (formation "
                                          "enthalpy included), J/kg")
    k: ScalarOrTable | None = Field(None, description="isotropic conductivity, W/(m K)")
    k_principal: list[ScalarOrTable] | None = Field(
        None, min_length=3, max_length=3,
        description="principal conductivities [k1, k2, k3], W/(m K): k1 along the fibres, k2 "
                    "in plane across them, k3 through the thickness (z); rotated by "
                    "material.ply_angle_deg")
    emissivity: ScalarOrTable = Field(0.9, description="total hemispherical emissivity, -")
    absorptance: ScalarOrTable | None = Field(None, description="laser absorptance of the surface, - "
                                                                "(needed with a laser)")
    extinction: ScalarOrTable | None = Field(None, description="laser extinction coefficient mu, 1/m "
                                                               "(needed with laser.absorption = 'volume')")

    _tables = field_validator("cp", "k", "emissivity", "absorptance", "extinction")(_check_table)

    @field_validator("cp", "k")
    @classmethod
    def _pos(cls, v, info):
        return v if v is None else _positive(v, info.field_name)

    @field_validator("k_principal")
    @classmethod
    def _kp(cls, v):
        if v is not None:
            for x in v:
                _check_table(x)
                _positive(x, "k_principal")
        return v

    @field_validator("emissivity", "absorptance")
    @classmethod
    def _eps(cls, v, info):
        if v is None:
            return v
        vals = [row[1] for row in v] if isinstance(v, list) else [v]
        if any(not 0 <= x <= 1 for x in vals):
            raise ValueError(f"{info.field_name} must be in [0, 1]")
        return v

    @field_validator("extinction")
    @classmethod
    def _mu(cls, v):
        return v if v is None else _positive(v, "extinction")

    _one_k = model_validator(mode="after")(
        lambda self: _exactly_one(self, "k", "k_principal", "k (isotropic) or k_principal"))


class ReactionSpec(Strict):
    """One Arrhenius reaction: d chi/dt = A T^n (1 - chi)^m exp(-E/(R T)) for T >= T_onset."""

    drho: float = Field(gt=0, description="density lost at completion, kg/m^3")
    A: float = Field(gt=0, description="pre-exponential factor, 1/s (K^-n/s if n != 0)")
    E: float = Field(ge=0, description="activation energy, J/mol")
    m: float = Field(1.0, ge=0, description="reaction order in (1 - chi), -")
    n: float = Field(0.0, description="temperature exponent, -")
    T_onset: float = Field(0.0, ge=0, le=T_MAX, description="no reaction below this temperature, K")


class GasSpec(Strict):
    """Pyrolysis gas enthalpy: a table h(T) or a constant cp with h_ref at material.T_ref."""

    h: Table | None = Field(None, description="enthalpy table [[T (K), h (J/kg)], ...]")
    cp: float | None = Field(None, gt=0, description="constant specific heat, J/(kg K)")
    h_ref: float = Field(0.0, description="enthalpy at material.T_ref when cp is given, J/kg")
    molar_mass: ScalarOrTable | None = Field(None, description="kg/mol (needed only if eta != 0)")

    _tables = field_validator("h", "molar_mass")(_check_table)
    _molar = field_validator("molar_mass")(lambda v: v if v is None else _positive(v, f"molar_mass (got {v})"))

    _one = model_validator(mode="after")(lambda self: _exactly_one(self, "h", "cp", "h (table) or cp"))


class MaterialSpec(Strict):
    """The composite (PHYSICS.md §3)."""

    name: str = Field("material", description="label")
    description: str = Field("", description="free text, sources")
    T_ref: float = Field(298.0, gt=0, le=T_MAX, description="reference temperature of h_ref, K")
    eta: float = Field(0.0, ge=0, description="char porosity constant of h-bar (0 = FIAT/CMA form)")
    ply_angle_deg: float = Field(0.0, description="rotation of the principal conductivity axes "
                                                  "about z, degrees")
    rotation: list[list[float]] | None = Field(
        None, description="general 3x3 rotation matrix of the principal axes (columns); "
                          "overrides ply_angle_deg")
    virgin: PhaseSpec = Field(description="virgin (undecomposed) phase")
    char: PhaseSpec = Field(description="char (fully decomposed) phase")
    reactions: list[ReactionSpec] = Field(default_factory=list, description="parallel reactions")
    gas: GasSpec = Field(default_factory=lambda: GasSpec(cp=1000.0),
                         description="pyrolysis gas")
    beyond_tables: Literal["clamp", "stop"] = Field(
        "clamp", description="when a temperature leaves the range of the property tables: "
                             "clamp (hold the end values, warn once) or stop the run")

    @model_validator(mode="after")
    def _consistent(self):
        if self.char.density > self.virgin.density:
            raise ValueError(f"char.density ({self.char.density}) exceeds virgin.density "
                             f"({self.virgin.density})")
        total = sum(r.drho for r in self.reactions)
        dv = self.virgin.density - self.char.density
        if self.reactions and not abs(total - dv) <= 1e-6 * abs(dv):
            raise ValueError(f"reactions: drho adds up to {total:g} kg/m^3, but virgin.density - "
                             f"char.density = {dv:g} kg/m^3")
        if dv > 0 and not self.reactions:
            raise ValueError("virgin and char densities differ but no reactions are given")
        if self.eta != 0 and self.gas.molar_mass is None:
            raise ValueError("eta != 0 needs gas.molar_mass")
        if (self.virgin.k is None) != (self.char.k is None):
            raise ValueError("virgin and char must both use k or both use k_principal")
        if self.rotation is not None:
            import numpy as np

            if len(self.rotation) != 3 or any(len(row) != 3 for row in self.rotation):
                raise ValueError(f"rotation: must be a 3x3 matrix (3 rows of 3), got {self.rotation}")
            R = np.asarray(self.rotation, dtype=float)
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-9):
                raise ValueError(f"rotation: must be an orthonormal 3x3 matrix, got {self.rotation}")
        return self


class FaceBC(Strict):
    """Condition on one face (PHYSICS.md §5); the inward heat flux into the body is
    q_in - h_conv (T - T_inf) - eps sigma (T^4 - T_inf^4)."""

    type: Literal["adiabatic", "temperature", "flux"] = Field(
        "adiabatic", description="adiabatic | temperature (prescribed T) | flux")
    temperature: ScalarOrTable | None = Field(
        None, description="prescribed temperature (type = temperature): K, or [[t (s), T (K)], ...]")
    flux: ScalarOrTable = Field(0.0, description="absorbed inward heat flux q_in: W/m^2, or "
                                                 "[[t (s), q (W/m^2)], ...]")
    h_conv: float = Field(0.0, ge=0, description="convection coefficient, W/(m^2 K)")
    T_inf: float | None = Field(None, gt=0, le=T_MAX, description="ambient temperature for convection and "
                                                        "radiation, K (default: initial temperature)")
    radiation: bool = Field(False, description="re-radiation with the material's emissivity")

    _t = field_validator("temperature", "flux")(lambda v: _check_table(v, "time"))

    @model_validator(mode="after")
    def _need(self):
        if self.type == "temperature":
            if self.temperature is None:
                raise ValueError("type = 'temperature' needs temperature")
            vals = [r[1] for r in self.temperature] if isinstance(self.temperature, list) else [self.temperature]
            if any(v <= 0 for v in vals):
                raise ValueError(f"temperature must be positive (K), got {self.temperature}")
            if any(v > T_MAX for v in vals):
                raise ValueError(f"temperature must not exceed {T_MAX:g} K")
            if self.flux != 0.0 or self.h_conv or self.radiation:
                raise ValueError("a temperature face takes no flux, h_conv or radiation")
        elif self.temperature is not None:
            raise ValueError(f"temperature is only for type = 'temperature' (type is {self.type!r})")
        if self.type == "adiabatic" and (self.flux != 0.0 or self.h_conv or self.radiation or self.T_inf is not None):
            raise ValueError("an adiabatic face takes no flux, h_conv, T_inf or radiation (use type = 'flux')")
        return self


FACE_OF = {"front": "z-", "back": "z+", "x_min": "x-", "x_max": "x+", "y_min": "y-", "y_max": "y+"}


class BoundarySpec(Strict):
    """Face conditions. front = z- (irradiated), back = z+; ``sides`` sets every lateral face
    not given individually. Default: adiabatic."""

    front: FaceBC | None = Field(None, description="front face z- (the irradiated one)")
    back: FaceBC | None = Field(None, description="back face z+")
    x_min: FaceBC | None = Field(None, description="lateral face x- (2-D and 3-D)")
    x_max: FaceBC | None = Field(None, description="lateral face x+ (2-D and 3-D)")
    y_min: FaceBC | None = Field(None, description="lateral face y- (3-D)")
    y_max: FaceBC | None = Field(None, description="lateral face y+ (3-D)")
    sides: FaceBC | None = Field(None, description="every lateral face not given individually "
                                                   "(2-D and 3-D)")


#: Most particles a case may have: the core numbers particles with 32-bit ids, and 10^8
#: particles would need over 100 GB of memory.
MAX_PARTICLES = 100_000_000
#: Peak resident memory of a run per particle, bytes, and what the process holds whatever the
#: case (Python, numpy, scipy, msph), for :meth:`Case.memory_estimate`. Measured with
#: ``OMP_NUM_THREADS=1 msph bench size --counts 40,80,100`` (gfrp-laser, 2026-12-18): 1645,
#: 1280 and 1264 B per particle above the baseline at 64,000, 512,000 and 10^6 particles
#: (the conduction operator is 15-20 B of it: rows share their stencils), rounded up.
BYTES_PER_PARTICLE = 1500
BYTES_FIXED = 150e6
#: Particle spacings accepted, m (beyond them volumes and 1/dx^2 leave the floating-point range).
MIN_SPACING, MAX_SPACING = 1e-9, 1e3
#: graded layers: the largest ratio of neighbouring spacings along z (docs/numerics.md)
MAX_SPACING_JUMP = 2.0
#: the most points the interior stencil box may have (the cubic spline at h/dx = 1.2 on equal
#: spacings: 125 in 3-D; one axis 10 times finer: 1,225, two: 12,005)
MAX_STENCIL_POINTS = 4_000  # spacings 10 apart on one axis: 1,225 (cubic), 3,577 (quintic); 50 apart 6,025, whose set-up
# ran out of memory
#: Most time steps a run may take (time.end / time.dt).
MAX_STEPS = 1_000_000_000
#: Kernel support radius in units of h (as msph.numerics.kernels.support; repeated here so that
#: validating a case needs no compiled core).
KERNEL_SUPPORT = {"cubic_spline": 2.0, "wendland_c2": 2.0, "quintic_spline": 3.0}


def _no_bool(v):
    """A TOML boolean is not an integer (pydantic's Literal[1, 2, 3] would take true as 1)."""
    if isinstance(v, bool):
        raise ValueError("must be an integer, not a boolean")
    if isinstance(v, float):  # (Literal[1, 2, 3] would take 3.0)
        raise ValueError(f"must be an integer, got {v!r}")
    return v


class GeometrySpec(Strict):
    """A box of particles on a node-centred lattice; the last axis is depth (z, along the beam).
    1-D: [z]; 2-D: [x, z]; 3-D: [x, y, z]."""

    dim: Literal[1, 2, 3] = Field(description="dimension")
    lengths: list[float] = Field(description="edge lengths per axis, m")
    spacing: float | list[float] | None = Field(None, description="particle spacing, m (scalar or per axis)")
    counts: list[int] | None = Field(None, description="particles per axis (instead of spacing)")
    h_over_dx: float = Field(1.2, ge=0.5, le=5.0, description="smoothing length / spacing (0.5 to 5; in 2-D and 3-D at most 2)")
    kernel: Literal["cubic_spline", "wendland_c2", "quintic_spline"] = Field(
        "cubic_spline", description="smoothing kernel")

    _dim = field_validator("dim", mode="before")(_no_bool)
    # the depth is not a whole multiple of the z spacing: refused by the case unless every
    # layer sets its own spacing (graded layers; then the z spacing is only the computation's)
    _z_uneven: bool = PrivateAttr(False)

    @model_validator(mode="after")
    def _shape(self):
        d = self.dim
        if len(self.lengths) != d:
            raise ValueError(f"lengths: {len(self.lengths)} entries {self.lengths} for dim = {d}")
        if any(not (math.isfinite(x) and x > 0) for x in self.lengths):
            raise ValueError(f"lengths: must be positive, got {self.lengths}")
        if (self.spacing is None) == (self.counts is None):
            raise ValueError(f"give exactly one of spacing or counts, got spacing = {self.spacing} and "
                             f"counts = {self.counts}")
        if self.counts is not None:
            if len(self.counts) != d or min(self.counts) < 2:
                raise ValueError(f"counts: needs {d} entries >= 2, got {self.counts}")
            n = list(self.counts)
        else:
            sp = self.spacing if isinstance(self.spacing, list) else [self.spacing]
            if len(sp) not in (1, d):
                raise ValueError(f"spacing: needs {'1' if d == 1 else f'1 or {d}'} entries, got {self.spacing}")
            if any(not (math.isfinite(s) and s > 0) for s in sp):
                raise ValueError(f"spacing: must be positive, got {self.spacing}")
            n = []
            for a, (L, s) in enumerate(zip(self.lengths, sp * d if len(sp) == 1 else sp)):
                r = L / s
                if not math.isfinite(r) or r > MAX_PARTICLES:
                    raise ValueError(f"spacing: {s} m gives {r:.3g} particles along a length of "
                                     f"{L} m (geometry.lengths), more than the limit of "
                                     f"{MAX_PARTICLES:.0e} particles")
                if abs(r - round(r)) > 1e-6 * max(r, 1) or round(r) < 1:
                    if a < d - 1 or round(r) < 1:
                        raise ValueError(self.uneven_message(L, s))
                    self._z_uneven = True
                n.append(max(1, round(r)) + 1)
        total = math.prod(n)
        via = "counts" if self.counts is not None else "spacing"
        for a, (L, k) in enumerate(zip(self.lengths, n)):
            dx = L / (k - 1)
            if not MIN_SPACING <= dx <= MAX_SPACING:
                raise ValueError(f"{via}: a particle spacing of {dx:.3g} m along axis {a} "
                                 f"(geometry.lengths {self.lengths}, {via} {getattr(self, via)}); "
                                 f"spacings must lie between {MIN_SPACING:g} and {MAX_SPACING:g} m")
        if total > MAX_PARTICLES:
            raise ValueError(f"{via}: {' x '.join(map(str, n))} = {total:.3g} particles, more than "
                             f"the limit of {MAX_PARTICLES:.0e}")
        if d > 1 and self.h_over_dx > 2.0:
            # (beyond 1.5 every kernel's 2-D/3-D stencil has growing modes, docs/numerics.md; and
            # its patch systems grow as (h/dx)^d: h/dx = 5 took minutes and gigabytes to refuse)
            raise ValueError(f"h_over_dx: {self.h_over_dx:g} is above 2, the most allowed in {d}-D (every "
                             f"kernel's stencil has growing modes there); use cubic_spline with 1.1-1.25 "
                             f"(default 1.2) or wendland_c2 with 1.2-1.5")
        # the interior stencil reaches 2 h / dx_a lattice layers along each axis, h = h/dx times
        # the largest spacing: very unequal spacings make it huge (millions of points)
        dxs = [L / (k - 1) for L, k in zip(self.lengths, n)]
        h = self.h_over_dx * max(dxs)
        reach = [math.floor(KERNEL_SUPPORT[self.kernel] * h / dx + 1e-9) for dx in dxs]
        points = math.prod(2 * r + 1 for r in reach)
        if points > MAX_STENCIL_POINTS:
            raise ValueError(
                f"{via}: spacings {[float(f'{dx:.4g}') for dx in dxs]} m (largest over smallest "
                f"{max(dxs) / min(dxs):.3g}) make the interior MSPH stencil reach {reach} lattice "
                f"layers per axis, {points} points (at most {MAX_STENCIL_POINTS}): the smoothing "
                f"length follows the largest spacing; keep the spacings within a factor of about "
                f"10 of each other")
        nsys = 1 + d + d * (d + 1) // 2
        if total < nsys:
            raise ValueError(f"{via}: {' x '.join(map(str, n))} = {total} particles are too few "
                             f"for a {d}-D MSPH system ({nsys} unknowns)")
        return self

    @staticmethod
    def uneven_message(L, s) -> str:
        return f"spacing: length {L} m is not a whole multiple of spacing {s} m"

    def z_spacing(self) -> float:
        """The spacing along z (m): of the lattice, or with graded layers of the computation
        and of the layers that set none."""
        if self.counts is not None:
            return self.lengths[-1] / (self.counts[-1] - 1)
        sp = self.spacing if isinstance(self.spacing, list) else [self.spacing]
        return float(sp[-1])

    def particle_counts(self) -> list[int]:
        """Particles per axis."""
        if self.counts is not None:
            return list(self.counts)
        sp = self.spacing if isinstance(self.spacing, list) else [self.spacing]
        sp = sp * self.dim if len(sp) == 1 else sp
        return [round(L / s) + 1 for L, s in zip(self.lengths, sp)]



class TimeSpec(Strict):
    dt: float = Field(gt=0, description="time step, s")
    end: float = Field(gt=0, description="end time, s")
    scheme: Literal["euler", "heun"] = Field("euler", description="forward Euler (the paper's) or Heun RK2")
    stability_T_max: float | None = Field(
        None, gt=0, le=T_MAX, description="highest temperature assumed by the time-step check, K (default: "
                                "the highest of the initial and prescribed temperatures and the ablation "
                                "temperature; without ablation, also the radiative equilibrium of the largest "
                                "flux a face receives, or 3000 K if no face radiates)")

    @model_validator(mode="after")
    def _steps(self):
        steps = self.end / self.dt
        if not steps <= MAX_STEPS:  # also catches an overflow to inf
            raise ValueError(f"dt: time.end / time.dt = {self.end:g} / {self.dt:g} = {steps:.3g} "
                             f"steps, more than the limit of {MAX_STEPS:.0e}; use a larger time.dt "
                             f"or a shorter time.end")
        return self


def _path_text(v):
    """A name that becomes (part of) a path: no control characters, not blank."""
    if v is not None:
        if not v.strip():
            raise ValueError("must not be empty")
        if any(ord(c) < 32 or ord(c) == 127 for c in v):
            raise ValueError(f"must not contain control characters, got {v!r}")
    return v


def _file_name(v):
    """The case name: the default run directory is runs/<name>, so one folder name (no path
    separators, not '.' or '..': 'a/../../b' would put the run outside runs/)."""
    if v is not None and ("/" in v or "\\" in v or v.strip() in (".", "..")):
        raise ValueError(f"must be a name, not a path (no '/' or '\\', not '.' or '..'), got {v!r}; "
                         f"output.directory or --out choose where the run goes")
    return v


class OutputSpec(Strict):
    """What a run writes into its directory. With a pulsed laser, ``msph check`` and ``msph run``
    warn (a warning line, exit code 0) when the rows of probes.csv and history.csv cannot show
    the pulses: the rule is an interval (rounded to whole time steps) of at most half of
    laser.pulse_length, two rows or more per pulse. A whole multiple of the pulse period puts
    every row at the same phase (the pulses are invisible); more than half the period aliases
    the pulse train into a false, slower oscillation."""

    interval: float | None = Field(None, gt=0, description="probe/history output interval, s "
                                                           "(default: end/200)")
    directory: str | None = Field(None, description="run directory (default: runs/<name>)")
    fields_interval: float | None = Field(
        None, ge=0, description="interval of the particle fields written to fields.vtkhdf, s "
                                "(default: end/20; 0: no fields file)")
    precision: Literal["single", "double"] = Field(
        "single", description="floating-point precision of the fields in fields.vtkhdf "
                              "(CSV files always carry full double precision)")

    _dir = field_validator("directory")(_path_text)


class CheckpointSpec(Strict):
    """Restart files (``msph run --restart RUN_DIR``), written atomically with a checksum into
    RUN_DIR/checkpoints; one is also written when a run is interrupted (SIGINT/SIGTERM,
    --stop-after) and when it finishes (to extend it with a later time.end)."""

    interval: float | None = Field(None, gt=0, description="checkpoint interval in simulated "
                                                           "time, s (default: none)")
    wall_interval: float | None = Field(
        600.0, gt=0, description="checkpoint interval in wall-clock time, s (default 600; "
                                 "set a very large value to disable)")
    keep: int = Field(2, ge=1, le=100, description="how many of the newest checkpoints are kept")


class LaserSpec(Strict):
    """The beam (PHYSICS.md §4), along +z onto the front face."""

    profile: Literal["gaussian", "top_hat", "uniform"] = Field("gaussian", description="spatial profile")
    radius: float | None = Field(None, gt=0, description="1/e^2 radius (gaussian) or radius (top_hat), m")
    centre: list[float] | None = Field(None, description="beam centre on the front face (lateral "
                                                         "coordinates), m (default: face centre)")
    power: float | None = Field(None, ge=0, description="beam power, W (3-D bodies)")
    peak_intensity: float | None = Field(None, ge=0, description="peak incident intensity, W/m^2")
    absorption: Literal["surface", "volume"] = Field(
        "surface", description="surface: absorbed at the front particle of each column; volume: "
                               "Beer-Lambert along the column")
    temporal: Literal["continuous", "pulsed", "table"] = Field("continuous", description="temporal profile")
    on: float = Field(0.0, ge=0, description="switch-on time, s")
    off: float | None = Field(None, gt=0, description="switch-off time, s (default: never)")
    repetition_rate: float | None = Field(None, gt=0, description="pulse repetition rate, Hz (pulsed)")
    pulse_length: float | None = Field(None, gt=0, description="pulse length, s (pulsed)")
    table: Table | None = Field(None, description="[[t (s), power factor], ...] (temporal = 'table')")
    velocity: list[float] | None = Field(
        None, description="moving beam: lateral velocity of the beam centre, m/s (d - 1 components); the "
                          "centre is laser.centre at laser.on and moves at this velocity from then on")
    path: PathTable | None = Field(
        None, description="moving beam: [[t (s), x (m)(, y (m))], ...], the beam centre interpolated "
                          "linearly in time, held at the first (last) point before (after) the table")
    incidence: float = Field(0.0, ge=0, lt=90, description="angle between the beam axis and the front "
                                                           "face's normal, degrees (0: normal incidence)")
    azimuth: float = Field(0.0, description="oblique beam: direction in the face plane towards which the "
                                            "beam is tilted (from +x towards +y; the footprint is "
                                            "stretched by 1/cos(incidence) along it), degrees")

    _t = field_validator("table")(lambda v: _check_table(v, "time"))
    _p = field_validator("path")(lambda v: _check_table(v, "time"))

    @model_validator(mode="after")
    def _consistent(self):
        if (self.power is None) == (self.peak_intensity is None):
            raise ValueError("give exactly one of power or peak_intensity")
        if self.profile != "uniform" and self.radius is None:
            raise ValueError(f"a {self.profile} beam needs radius")
        if self.profile == "uniform" and self.power is not None:
            raise ValueError("a uniform beam is given by peak_intensity, not power")
        if self.temporal == "pulsed":
            if self.repetition_rate is None or self.pulse_length is None:
                raise ValueError("a pulsed beam needs repetition_rate and pulse_length")
            if self.pulse_length > 1.0 / self.repetition_rate:
                raise ValueError(f"pulse_length {self.pulse_length} s exceeds the period "
                                 f"{1.0 / self.repetition_rate} s")
        if self.temporal == "table" and self.table is None:
            raise ValueError("temporal = 'table' needs table")
        if self.table is not None and any(r[1] < 0 for r in self.table):
            raise ValueError(f"table power factors must be >= 0, got {[r[1] for r in self.table]}")
        if self.off is not None and self.off <= self.on:
            raise ValueError(f"off ({self.off} s) must be after on ({self.on} s)")
        if self.velocity is not None and self.path is not None:
            raise ValueError("give velocity or path for a moving beam, not both")
        if self.path is not None and self.centre is not None:
            raise ValueError("a beam on a path starts at the path's first point: leave out centre")
        if (self.velocity is not None or self.path is not None) and self.profile == "uniform":
            raise ValueError("a uniform beam covers the whole face: it cannot move (velocity, path)")
        if self.incidence > 0 and self.absorption == "volume":
            raise ValueError(f"incidence = {self.incidence} degrees with absorption = 'volume': "
                             "Beer-Lambert absorption along a tilted path is not modelled (the beam "
                             "would cross the particle columns); use absorption = 'surface' or "
                             "incidence = 0")
        return self


class AblationSpec(Strict):
    """Removal of surface particles (PHYSICS.md §6)."""

    temperature: float = Field(gt=0, le=T_MAX, description="ablation temperature T_abl, K")
    tau_max: float | None = Field(None, ge=0, le=1, description="ablate only once charred: tau <= tau_max")
    latent_heat: float = Field(0.0, ge=0, description="latent heat of ablation, J/kg (0: remove on "
                                                      "reaching T_abl)")


class LayerSpec(Strict):
    """One layer of the body along the depth (front to back), or a laminate of plies
    (``layup``). Interfaces lie on particle planes: the particle on an interface is half in
    each layer (its cell's halves)."""

    thickness: float = Field(gt=0, description="thickness of the layer along z, m (a layup: of all "
                                               "its plies together, shared equally)")
    material: MaterialSpec | None = Field(
        None, description="the layer's material: a preset name, a table with preset and "
                          "overrides, or a full table (default: the case's material)")
    ply_angle_deg: float | None = Field(
        None, description="rotation of the layer's principal conductivity axes about z, degrees "
                          "(default: its material's)")
    layup: str | None = Field(
        None, description="laminate shorthand: ply angles in degrees, e.g. '[0/90]s', '[0/90]2s', "
                          "'[+-45/0]' (+-45 gives 45/-45); the plies share thickness equally")
    contact_conductance: float | None = Field(
        None, gt=0, description="thermal contact conductance of the interface with the layer in "
                                "front of this one, W/(m^2 K) (default: perfect contact)")
    initial_temperature: float | None = Field(
        None, gt=0, le=T_MAX, description="initial temperature of the layer, K (default: the "
                                          "case's initial_temperature)")
    spacing: float | None = Field(
        None, gt=0, description="graded resolution: the particle spacing along z in this layer (in "
                                "each ply of a layup), m; it must divide the layer's (ply's) "
                                "thickness. Default: the geometry's spacing along z. The lateral "
                                "spacing is the geometry's in every layer")
    cells: int | None = Field(
        None, ge=1, le=100_000, description="graded resolution, instead of spacing: the number of "
                                            "spacings across the layer, in a geometric progression "
                                            "set by grading")
    grading: float | None = Field(
        None, gt=0, description="with cells: the last spacing (at the back of the layer) over the "
                                "first (at its front); the spacings grow (or shrink) by a constant "
                                "ratio from one to the next. Default 1: uniform")

    _cells = field_validator("cells", mode="before")(_no_bool)

    @model_validator(mode="after")
    def _one_angle(self):
        if self.layup is not None:
            if self.ply_angle_deg is not None:
                raise ValueError("give layup or ply_angle_deg, not both")
            parse_layup(self.layup)
            if self.cells is not None:
                raise ValueError("cells (and grading) with a layup: give spacing, the spacing of "
                                 "every ply")
        if self.spacing is not None and self.cells is not None:
            raise ValueError("give spacing or cells (with grading), not both")
        if self.grading is not None and self.cells is None:
            raise ValueError(f"grading = {self.grading:g} needs cells, the number of spacings across "
                             f"the layer")
        if self.grading is not None and not (1e-3 <= self.grading <= 1e3):
            raise ValueError(f"grading: {self.grading:g}; the last spacing over the first must lie "
                             f"between 1e-3 and 1e3")
        return self

    def graded(self) -> bool:
        """The layer sets its own spacing along z."""
        return self.spacing is not None or self.cells is not None


def parse_layup(text: str) -> list[float]:
    """Ply angles (degrees) of a layup in the usual notation: ``[a/b/c]`` (front to back),
    ``n`` after the bracket repeats it, a final ``s`` appends the mirror image;
    ``+-45`` (or ``±45``) is 45/-45."""
    m = re.fullmatch(r"\s*\[([^\]]+)\]\s*(\d*)\s*(s?)\s*", text)
    if not m:
        raise ValueError(f"layup: {text!r} is not a layup such as '[0/90]s' or '[0/+-45/90]2s'")
    angles = []
    for item in m.group(1).split("/"):
        item = item.strip().replace("±", "+-")
        try:
            if item.startswith("+-"):
                a = float(item[2:])
                angles += [a, -a]
            else:
                angles.append(float(item))
        except ValueError:
            raise ValueError(f"layup: {item!r} in {text!r} is not an angle in degrees") from None
    angles = angles * (int(m.group(2)) if m.group(2) else 1)
    if m.group(3):
        angles = angles + angles[::-1]
    if not angles or len(angles) > 1000:
        raise ValueError(f"layup: {text!r} gives {len(angles)} plies (1 to 1000)")
    return angles


def _ply_spacings(lay: LayerSpec, t: float) -> tuple[float, ...] | None:
    """The spacings along z across one ply (thickness t) of a layer: ``spacing`` repeated,
    or ``cells`` in a geometric progression of ratio grading^(1/(cells - 1)); None: the
    geometry's. A spacing that does not divide the ply gives the nearest count (refused by
    the case's checks)."""
    if lay.spacing is not None:
        n = max(1, round(t / lay.spacing))
        return (t / n,) * n
    if lay.cells is None:
        return None
    n = lay.cells
    R = 1.0 if lay.grading is None else float(lay.grading)
    if n == 1 or R == 1.0:
        return (t / n,) * n
    r = R ** (1.0 / (n - 1))
    first = t * (r - 1.0) / (r**n - 1.0)
    return tuple(first * r**k for k in range(n))


@dataclass(frozen=True)
class Ply:
    """One layer of the stack (a layup's ply counts as one): front plane z0 and thickness (m),
    material, contact conductance with the ply in front (W/(m^2 K); None: perfect), initial
    temperature (None: the case's), and the key that names it in messages."""

    z0: float
    thickness: float
    material: MaterialSpec
    contact_conductance: float | None
    initial_temperature: float | None
    key: str
    #: the spacings along z across the ply, front to back (m; None: the geometry's)
    spacings: tuple[float, ...] | None = None


def _ply_angle(m: MaterialSpec) -> float | None:
    """The rotation of the principal axes about z, degrees; None if they do not turn about z."""
    if m.rotation is None:
        return float(m.ply_angle_deg)
    R = m.rotation
    if abs(abs(R[2][2]) - 1.0) > 1e-9:
        return None
    return math.degrees(math.atan2(R[1][0], R[0][0]))


def _in_plane_anisotropic(m: MaterialSpec) -> bool:
    """k1 != k2 in either phase (then the ply angle matters)."""
    return any(ph.k is None and ph.k_principal[0] != ph.k_principal[1] for ph in (m.virgin, m.char))


class Case(Strict):
    """A run: geometry, material, initial state, boundary conditions, probes, time, output."""

    name: str = Field("case", description="case name")
    description: str = Field("", description="free text")
    geometry: GeometrySpec = Field(description="the particle box")
    material: MaterialSpec = Field(description="the composite (a table, or the name of a preset); "
                                               "with layers, the default of each layer")
    layers: list[LayerSpec] | None = Field(
        None, description="layers along the depth, front to back ([[layers]]); their thicknesses "
                          "add up to the body's depth (default: one material throughout)")
    initial_temperature: float = Field(gt=0, le=T_MAX, description="uniform initial temperature, K")
    boundary: BoundarySpec = Field(default_factory=BoundarySpec,
                                   description="face conditions (default: adiabatic)")
    probes: dict[str, list[float]] = Field(default_factory=dict,
                                           description="name = position [m] (d coordinates)")
    laser: LaserSpec | None = Field(None, description="laser beam")
    ablation: AblationSpec | None = Field(None, description="ablation of surface particles")
    time: TimeSpec = Field(description="time stepping")
    output: OutputSpec = Field(default_factory=OutputSpec, description="run outputs")
    checkpoint: CheckpointSpec = Field(default_factory=CheckpointSpec,
                                       description="restart files")

    _name = field_validator("name")(lambda v: _file_name(_path_text(v)))
    _source: str | None = PrivateAttr(None)

    @property
    def label(self) -> str:
        """The case as the user named it, for messages: the path given, the built-in case's
        name (set by :func:`load`/:func:`validate`), else the case's ``name``."""
        return self._source or self.name

    @model_validator(mode="after")
    def _cross(self):
        d = self.geometry.dim
        probs = []
        lateral = {1: [], 2: ["x_min", "x_max"], 3: ["x_min", "x_max", "y_min", "y_max"]}[d]
        for key in ("x_min", "x_max", "y_min", "y_max"):
            if getattr(self.boundary, key) is not None and key not in lateral:
                probs.append(f"boundary.{key}: no such face in a {d}-D body")
        if self.boundary.sides is not None and d == 1:
            probs.append("boundary.sides: a 1-D body has no sides")
        for name, pos in self.probes.items():
            # a probe's name is a column of probes.csv (and a legend): no separator, quote or
            # line break of the CSV, not empty, not the time column's
            if (not name.strip() or name != name.strip() or name == "time"
                    or any(ch in name for ch in ',"\'\r\n\t')):
                probs.append(f"{key_path(['probes', name])}: the name {name!r} cannot be a column of probes.csv "
                             f"(it must be non-empty, not 'time', without commas, quotes, tabs, line "
                             f"breaks or spaces at its ends)")
                continue
            if len(pos) != d:
                probs.append(f"{key_path(['probes', name])}: needs {d} coordinate(s), got {pos}")
                continue
            for a, (x, L) in enumerate(zip(pos, self.geometry.lengths)):
                if not (-1e-12 * L <= x <= L * (1 + 1e-12)):
                    probs.append(f"{key_path(['probes', name])}: position {pos} lies outside the body "
                                 f"[0, {L}] along axis {a}")
                    break
        if self.time.dt > self.time.end:
            probs.append(f"time.dt: {self.time.dt} s exceeds time.end = {self.time.end} s")
        las = self.laser
        lateral = self.geometry.lengths[:-1]
        if las is not None:
            if las.power is not None and d != 3:
                probs.append(f"laser.power: a {d}-D body takes laser.peak_intensity (W/m^2)")
            for ph in ("virgin", "char"):
                if getattr(self.material, ph).absorptance is None:
                    probs.append(f"material.{ph}.absorptance: needed with a laser")
                if las.absorption == "volume" and getattr(self.material, ph).extinction is None:
                    probs.append(f"material.{ph}.extinction: needed with laser.absorption = 'volume'")
            if las.radius is not None and lateral and las.radius > 100 * max(lateral):
                probs.append(f"laser.radius: {las.radius} m is more than 100 times the body's "
                             f"width ({max(lateral)} m); use profile = 'uniform'")
            sp = self.geometry.spacing
            dx = (sp if not isinstance(sp, list) else min(sp)) if sp is not None else min(
                L / (n - 1) for L, n in zip(self.geometry.lengths, self.geometry.counts))
            if las.radius is not None and d > 1 and las.radius < dx:
                probs.append(f"laser.radius: {las.radius} m is smaller than the particle spacing "
                             f"{dx:.4g} m: the spot is not resolved")
            if las.centre is not None:
                if len(las.centre) != d - 1:
                    probs.append(f"laser.centre: needs {d - 1} lateral coordinate(s), got {las.centre}")
                elif any(not (0 <= c <= L) for c, L in zip(las.centre, lateral)):
                    probs.append(f"laser.centre: {las.centre} lies outside the front face")
            probs += self._beam_path_problems()
        if self.ablation is not None:
            if self.ablation.temperature <= self.initial_temperature:
                probs.append(f"ablation.temperature: {self.ablation.temperature} K is not above "
                             f"initial_temperature = {self.initial_temperature} K")
            front = self.boundary.front
            if front is not None and front.type == "temperature":
                probs.append("ablation: the front face has a prescribed temperature; ablation needs "
                             "a flux or adiabatic front")
        g = self.geometry
        if g._z_uneven and not (self.layers and all(p.spacings is not None for p in self.layer_stack())):
            probs.append(f"geometry.{g.uneven_message(g.lengths[-1], g.z_spacing())} (along z it may be "
                         f"uneven only when every layer sets its own spacing)")
        probs += self._layer_problems()
        if probs:
            raise ValueError("\n".join(probs))
        return self

    def layer_stack(self) -> list[Ply]:
        """The body's layers front to back, layups expanded into their plies (one layer of
        the case's material without ``layers``)."""
        if not self.layers:
            return [Ply(0.0, float(self.geometry.lengths[-1]), self.material, None, None, "material")]
        out, z = [], 0.0
        for i, lay in enumerate(self.layers):
            mat = lay.material if lay.material is not None else self.material
            angles = parse_layup(lay.layup) if lay.layup is not None else [lay.ply_angle_deg]
            t = lay.thickness / len(angles)
            for n, a in enumerate(angles):
                m = mat if a is None else mat.model_copy(update={"ply_angle_deg": float(a), "rotation": None})
                key = f"layers.{i}" + (f" (ply {n + 1} of layup {lay.layup!r})" if lay.layup is not None else "")
                out.append(Ply(z, t, m, lay.contact_conductance if n == 0 else None,
                               lay.initial_temperature, key, _ply_spacings(lay, t)))
                z += t
        return out

    def graded(self) -> bool:
        """Some layer sets its own spacing along z (graded resolution)."""
        return bool(self.layers) and any(lay.graded() for lay in self.layers)

    def z_planes(self) -> list[float] | None:
        """The depth z (m) of every particle plane, front to back, when layers set their own
        spacing (:meth:`graded`); None otherwise (the geometry's uniform lattice). Each ply's
        planes are its front plus the running sum of its spacings, its last plane its back."""
        if not self.graded():
            return None
        dz = self.geometry.z_spacing()
        planes = [0.0]
        for p in self.layer_stack():
            sp = p.spacings if p.spacings is not None else (p.thickness / max(1, round(p.thickness / dz)),) * max(
                1, round(p.thickness / dz))
            z = p.z0
            for k, h in enumerate(sp[:-1]):
                z += h
                planes.append(z)
            planes.append(p.z0 + p.thickness)
        return planes

    def particle_counts(self) -> list[int]:
        """Particles per axis (along z: the planes of graded layers)."""
        n = self.geometry.particle_counts()
        planes = self.z_planes()
        if planes is not None:
            n[-1] = len(planes)
        return n

    def memory_estimate(self) -> tuple[int, float]:
        """(particles, estimated peak resident memory of a serial run in bytes)."""
        total = math.prod(self.particle_counts())
        return total, total * BYTES_PER_PARTICLE + BYTES_FIXED

    def _layer_problems(self) -> list[str]:
        if self.layers is None:
            return []
        if not self.layers:
            return ["layers: an empty list; leave it out for a body of one material"]
        probs = []
        depth = float(self.geometry.lengths[-1])
        dz = self.geometry.z_spacing()
        total = sum(lay.thickness for lay in self.layers)
        if not abs(total - depth) <= 1e-9 * depth:
            probs.append(f"layers: the thicknesses add up to {total:.9g} m, but the body is "
                         f"{depth:.9g} m deep (geometry.lengths[-1])")
            return probs
        plies = self.layer_stack()
        if self.graded():
            probs += self._grading_problems(plies, dz)
        for p in plies[:-1] if not self.graded() else []:
            z = p.z0 + p.thickness
            r = z / dz
            if abs(r - round(r)) > 1e-6 or round(r) < 1:
                probs.append(f"{p.key}.thickness: the interface behind it lies at z = {z:.9g} m, not on "
                             f"a particle plane (the spacing along z is {dz:.6g} m: planes at whole "
                             f"multiples of it); make each layer (each ply) a whole number of spacings "
                             f"thick")
                break
        if self.layers[0].contact_conductance is not None:
            probs.append("layers.0.contact_conductance: the first layer has no interface in front of "
                         "it (its front is the body's front face)")
        for p in plies:
            m = p.material
            if len(plies) > 1 and m.eta != 0:
                probs.append(f"{p.key}.material.eta: {m.eta:g}; eta != 0 is not supported in a body "
                             f"of several layers")
            if _ply_angle(m) is None:
                probs.append(f"{p.key}.material.rotation: in a layered body the principal axes may turn "
                             f"only about z (the third axis along z); got {m.rotation}")
        if self.laser is not None:
            for i, lay in enumerate(self.layers):
                if lay.material is None:
                    continue
                for ph in ("virgin", "char"):
                    if getattr(lay.material, ph).absorptance is None:
                        probs.append(f"layers.{i}.material.{ph}.absorptance: needed with a laser")
                    if self.laser.absorption == "volume" and getattr(lay.material, ph).extinction is None:
                        probs.append(f"layers.{i}.material.{ph}.extinction: needed with "
                                     f"laser.absorption = 'volume'")
        if self.ablation is not None:
            for i, lay in enumerate(self.layers):
                T0 = lay.initial_temperature
                if T0 is not None and self.ablation.temperature <= T0:
                    probs.append(f"ablation.temperature: {self.ablation.temperature} K is not above "
                                 f"layers.{i}.initial_temperature = {T0} K")
        return probs

    def _grading_problems(self, plies: list[Ply], dz: float) -> list[str]:
        """Layers with their own spacing along z: each spacing divides its ply, lies within the
        spacings allowed, and the planes are not too many."""
        probs = []
        for p in plies:
            i = int(p.key.split(".")[1].split(" ")[0])
            lay = self.layers[i]
            h = lay.spacing if lay.spacing is not None else (dz if lay.cells is None else None)
            if h is not None:
                r = p.thickness / h
                if abs(r - round(r)) > 1e-6 * max(r, 1.0) or round(r) < 1:
                    key = f"{p.key}.spacing" if lay.spacing is not None else f"{p.key}.thickness"
                    probs.append(f"{key}: a thickness of {p.thickness:.9g} m is not a whole number of "
                                 f"spacings of {h:.6g} m ({r:.6g}); "
                                 + ("choose a spacing that divides it, or give cells"
                                    if lay.spacing is not None else
                                    "give the layer its own spacing (or cells), or make it a whole "
                                    "number of the geometry's spacings along z thick"))
                    break
            sp = p.spacings or (dz,)
            lo, hi = min(sp), max(sp)
            if not (MIN_SPACING <= lo and hi <= MAX_SPACING):
                probs.append(f"layers.{i}: spacings from {lo:.3g} to {hi:.3g} m along z; spacings must "
                             f"lie between {MIN_SPACING:g} and {MAX_SPACING:g} m")
                break
        if not probs:  # neighbouring spacings (across plies too) within a factor of MAX_SPACING_JUMP
            planes = self.z_planes()
            sp = [b - a for a, b in zip(planes[:-1], planes[1:])]
            for k in range(len(sp) - 1):
                r = sp[k + 1] / sp[k]
                if not 1.0 / MAX_SPACING_JUMP - 1e-9 <= r <= MAX_SPACING_JUMP + 1e-9:
                    z = planes[k + 1]
                    zm = 0.5 * (planes[k + 1] + planes[k + 2])  # the segment behind the plane
                    where = next(p.key for p in plies if p.z0 <= zm <= p.z0 + p.thickness)
                    probs.append(
                        f"{where}: at z = {z:.6g} m the spacing along z changes from {sp[k]:.4g} to "
                        f"{sp[k + 1]:.4g} m, a factor of {max(r, 1 / r):.3g}; neighbouring spacings may "
                        f"differ by at most a factor of {MAX_SPACING_JUMP:g} (larger jumps can give the "
                        f"conduction operator growing modes in 3-D): grade a layer from its neighbour's "
                        f"spacing (cells, grading), or add a layer between")
                    break
        n = self.particle_counts()
        if math.prod(n) > MAX_PARTICLES:
            probs.append(f"layers: {' x '.join(map(str, n))} = {math.prod(n):.3g} particles, more than "
                         f"the limit of {MAX_PARTICLES:.0e}")
        return probs

    def _beam_path_problems(self) -> list[str]:
        """A moving beam's centre must stay on the front face while the beam is on."""
        las, d = self.laser, self.geometry.dim
        key = "laser.velocity" if las.velocity is not None else "laser.path"
        moving = las.velocity if las.velocity is not None else las.path
        if moving is None:
            return []
        if d == 1:
            return [f"{key}: a 1-D body has no lateral direction for a beam to move along"]
        rows = [las.velocity] if las.velocity is not None else [row[1:] for row in las.path]
        if any(len(r) != d - 1 for r in rows):
            bad = next(r for r in rows if len(r) != d - 1)
            what = "components" if las.velocity is not None else "coordinates after t in each row"
            return [f"{key}: needs {d - 1} lateral {what} in a {d}-D body, got {bad}"]
        if las.centre is not None and len(las.centre) != d - 1:
            return []  # reported with laser.centre
        from ..physics.laser import beam_centre

        lateral = self.geometry.lengths[:-1]
        stop = min(self.time.end, las.off if las.off is not None else self.time.end)
        times = [las.on, max(las.on, stop)]
        if las.path is not None:
            times += [row[0] for row in las.path if las.on < row[0] < stop]
        for t in sorted(times):
            c = beam_centre(las, t, [0.5 * L for L in lateral])
            if any(not (-1e-12 * L <= x <= L * (1 + 1e-12)) for x, L in zip(c, lateral)):
                face = " x ".join(f"[0, {L:g}]" for L in lateral)
                pos = "[" + ", ".join(f"{x:.6g}" for x in c) + "]"
                return [f"{key}: the beam centre reaches {pos} m at t = {t:.6g} s, outside the front "
                        f"face {face} m (the beam is on from laser.on = {las.on:g} s to "
                        f"{stop:.6g} s); keep the path on the face or end the run (time.end) or "
                        f"the beam (laser.off) earlier"]
        return []

    def face_conditions(self) -> dict[str, FaceBC]:
        """Condition per face name of :mod:`msph.numerics.geometry` (every face of the body)."""
        from ..numerics.geometry import face_names

        out = {}
        for key, face in FACE_OF.items():
            if face not in face_names(self.geometry.dim):
                continue
            bc = getattr(self.boundary, key)
            if bc is None and key not in ("front", "back"):
                bc = self.boundary.sides
            out[face] = bc or FaceBC()
        return out
