"""Scene configs: a TOML file describing a run, validated, then built with the Python API.

A config is a thin layer over the Python API, not a second implementation:
:func:`build` turns a validated :class:`RunConfig` into the same
``Materials``, ``ContactModel``, ``State``, ``Planes``, ``System`` and
``NeighbourSearch`` objects a script would create. Every key is documented in
``docs/configs.md`` (generated from this schema) and by ``configs/*.toml``.

Validation is strict: an unknown key, a wrong type, a missing field or an
unphysical value raises :class:`ConfigError` naming the key path
(``materials.poisson``) and what is allowed. TOML is data: nothing in a config
is evaluated as code or unpickled.

The defaults are the settle benchmark of ``shared/BENCHMARKS.md`` (Hertz +
Mindlin, E = 5 MPa, nu = 0.3, rho = 2500 kg/m^3, mu = 0.5, e = 0.5, g = 9.81 m/s^2
along -z, dt = 1e-5 s), so the built-in default scene is an empty config.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class ConfigError(ValueError):
    """A config that cannot be run; the message names the key path and what is allowed."""


class _Section(BaseModel):
    # no NaN or inf anywhere (a NaN wall velocity ran to the end and wrote NaN); the material table allows inf (rigid)
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


Positive = Annotated[float, Field(gt=0)]
Vector = list[float]


# ----------------------------------------------------------------------------
# particles: one of several sources


class SettleLattice(_Section):
    """The settle benchmark's lattice: a x a x 2a spheres of R = 1 mm at spacing 2.2 R
    with random velocities (bit-identical to the peers' ``gen_init.py``); its
    default walls are the benchmark's open box."""

    kind: Literal["settle"]
    size: Annotated[int, Field(ge=1, le=200)] = 5


class Lattice(_Section):
    """A regular (simple cubic / square) lattice of ``shape`` sites, with optional jitter
    of the positions and random initial velocities (uniform in +-velocity_spread)."""

    kind: Literal["lattice"]
    shape: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=2, max_length=3)]
    radius: Positive
    spacing: Positive
    origin: Vector | None = None
    jitter: Annotated[float, Field(ge=0, lt=0.5)] = 0.0  # fraction of the spacing
    velocity_spread: Annotated[float, Field(ge=0)] = 0.0  # m/s
    seed: int = 0
    disks: Annotated[float, Field(gt=0)] | None = None  # 2D: disk thickness [m] (default: spheres in a plane)

    @model_validator(mode="after")
    def _fits(self):
        if self.origin is not None and len(self.origin) != len(self.shape):
            raise ValueError(f"origin: must have {len(self.shape)} components, like shape")
        if self.spacing < 2 * self.radius:
            raise ValueError(f"spacing: {self.spacing:g} m puts neighbouring spheres of radius {self.radius:g} m into each other; "
                             "need spacing >= 2 radius")
        if self.jitter > 0 and self.spacing * (1 - 2 * self.jitter) < 2 * self.radius:
            raise ValueError("jitter: too large for this spacing (neighbours could overlap); need spacing (1 - 2 jitter) >= 2 radius")
        return self


class Explicit(_Section):
    """Particles listed in the file (small scenes, impacts)."""

    kind: Literal["explicit"]
    position: Annotated[list[Vector], Field(min_length=1)]
    radius: Positive | list[Positive]
    velocity: list[Vector] | None = None
    angular_velocity: list[Vector] | None = None
    material: int | list[int] = 0
    disks: Annotated[float, Field(gt=0)] | None = None


class SizeDistribution(_Section):
    """A size distribution (jaxdem.specimen.psd): ``kind`` uniform (r_min, r_max), lognormal
    (median, sigma), monodisperse (radius) or grading (sizes = sieve diameters, percent_passing);
    ``by`` number or mass."""

    kind: Literal["monodisperse", "uniform", "lognormal", "grading"]
    radius: Positive | None = None  # m (monodisperse)
    r_min: Positive | None = None  # m (uniform)
    r_max: Positive | None = None  # m (uniform)
    median: Positive | None = None  # m (lognormal)
    sigma: Positive | None = None  # of ln r (lognormal)
    sizes: list[Positive] | None = None  # sieve diameters [m] (grading)
    percent_passing: list[float] | None = None  # (grading)
    by: Literal["number", "mass"] = "number"

    @model_validator(mode="after")
    def _needs(self):
        need = {"monodisperse": ("radius",), "uniform": ("r_min", "r_max"), "lognormal": ("median", "sigma"),
                "grading": ("sizes", "percent_passing")}[self.kind]
        for key in need:
            if getattr(self, key) is None:
                raise ValueError(f"{key}: required for a {self.kind} distribution")
        return self


class RandomPacking(_Section):
    """``count`` particles with sizes from ``size``, placed without overlap at random (RSA,
    jaxdem.specimen.generate) in the box ``lower``..``upper``, reproducible from ``seed``."""

    kind: Literal["random"]
    count: Annotated[int, Field(ge=1)]
    size: SizeDistribution
    lower: Vector
    upper: Vector
    seed: int = 0
    periodic: bool = False  # the box is a periodic cell (minimum-image RSA; lower must be the origin)

    @model_validator(mode="after")
    def _box(self):
        if len(self.lower) not in (2, 3) or len(self.lower) != len(self.upper) or not all(u > lo for lo, u in zip(self.lower, self.upper)):
            raise ValueError("upper: lower and upper need 2 or 3 components with upper > lower")
        if self.periodic and any(lo != 0 for lo in self.lower):
            raise ValueError("lower: a periodic cell starts at the origin; give lower = [0, 0(, 0)]")
        return self


class FromFile(_Section):
    """Particles from a jaxdem results file (positions, velocities, spins, radii, materials of one frame)."""

    kind: Literal["file"]
    path: str
    frame: int = -1


Particles = Annotated[SettleLattice | Lattice | Explicit | RandomPacking | FromFile, Field(discriminator="kind")]


# ----------------------------------------------------------------------------
# everything else


Table = Union[float, list[float], list[list[float]]]

#: allowed range of each material entry: (test, description)
_MATERIAL_RANGES = {
    "young": (lambda v: v > 0, "> 0 Pa (inf: rigid)"),
    "poisson": (lambda v: -1 < v < 0.5, "in (-1, 0.5)"),
    "density": (lambda v: 0 < v < np.inf, "finite and > 0 kg/m^3"),
    "friction": (lambda v: 0 <= v < np.inf, "finite and >= 0"),
    "restitution": (lambda v: 0 < v <= 1, "in (0, 1]"),
}


class MaterialsConfig(_Section):
    """Material table. Scalars: one material. Lists: one entry per material; friction and
    restitution may also be (M, M) tables for unlike pairs (default: arithmetic mean).
    Allowed: young > 0 Pa (inf: rigid), poisson in (-1, 0.5), density > 0, friction >= 0,
    restitution in (0, 1]."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=True)  # young = inf: rigid (ranges below)

    young: float | list[float] = 5.0e6  # Pa
    poisson: float | list[float] = 0.3  # Poisson's ratio nu
    density: float | list[float] = 2500.0  # kg/m^3
    friction: Table = 0.5  # Coulomb coefficient mu
    restitution: Table = 0.5  # normal coefficient of restitution e

    @model_validator(mode="after")
    def _ranges(self):
        for name, (ok, allowed) in _MATERIAL_RANGES.items():
            value = getattr(self, name)
            if not all(ok(v) for v in np.ravel(np.asarray(value, float))):
                raise ValueError(f"{name}: must be {allowed} (every entry); got {value!r}")
        return self


NonNegative = Annotated[float, Field(ge=0)]


class ContactConfig(_Section):
    """Contact model: ``normal`` x ``tangential`` x ``rolling`` (see jaxdem.contact, docs/contact_physics.md)."""

    normal: Literal["hertz", "linear", "thornton"] = "hertz"
    tangential: Literal["mindlin", "linear", "mindlin_deresiewicz", "none"] = "mindlin"
    stiffness: Positive | None = None  # N/m, linear normal spring (required with normal = "linear")
    stiffness_ratio: Positive = 2.0 / 7.0  # k_t / k_n for the linear tangential spring
    clip_tensile: bool = False  # Hertz end-of-contact rule: true clips the total normal force at zero (raises e; docs/design.md)
    tangential_damping: bool = True
    tangential_convention: Literal["capped", "liggghts"] = "capped"  # mindlin, linear: dashpot capped with the spring, or LIGGGHTS' step
    yield_pressure: Positive | None = None  # Pa, Thornton limiting contact pressure p_y (required with normal = "thornton")
    rolling: Literal["none", "constant", "spring", "jiang"] = "none"  # rolling resistance: constant torque, Iwashita-Oda spring, Jiang
    rolling_friction: NonNegative = 0.0  # mu_r (constant, spring): |M_r| <= mu_r R* |F_n|
    rolling_stiffness_ratio: Positive | None = None  # beta in k_r = beta k_n R*^2 (spring; default 2.25 mu_r^2)
    rolling_damping: NonNegative = 0.0  # rolling damping ratio zeta_r (spring, jiang)
    shape_factor: Positive | None = None  # Jiang et al. contact width over the common radius (required with rolling = "jiang")
    twisting_friction: NonNegative | None = None  # mu_w, twisting resistance in 3D (constant, spring, jiang); none by default

    @model_validator(mode="after")
    def _linear_needs_stiffness(self):
        if self.normal == "linear" and self.stiffness is None:
            raise ValueError("stiffness: required with normal = 'linear' (the spring stiffness, N/m)")
        if self.normal == "thornton" and self.yield_pressure is None:
            raise ValueError("yield_pressure: required with normal = 'thornton' (the limiting contact pressure, Pa)")
        if self.rolling == "jiang" and self.shape_factor is None:
            raise ValueError("shape_factor: required with rolling = 'jiang' (contact width / common radius, > 0)")
        if self.rolling == "none" and (self.rolling_friction or self.twisting_friction is not None):
            raise ValueError("rolling_friction, twisting_friction: set rolling = 'constant', 'spring' or 'jiang' to use them")
        return self


class BondsConfig(_Section):
    """Bonds between the particles that touch at the start (O'Sullivan 2011 §3.8; Potyondy & Cundall 2004).

    Every pair whose surfaces are closer than ``gap`` times the smaller radius
    is bonded (:func:`jaxdem.bonds.bond_pairs`). ``law = "parallel"``: PFC's
    parallel bond, a cement cylinder of radius R_b = radius_ratio min(R_i, R_j)
    (stiffnesses per unit area [Pa/m], strengths as stresses [Pa]; it carries
    moments); ``"contact"``: PFC's contact bond, a point bond (stiffnesses [N/m],
    strengths as forces [N]). A bond that breaks stays broken; the contact law
    keeps acting beside it.
    """

    law: Literal["parallel", "contact"] = "parallel"
    normal_stiffness: Positive  # kbar_n [Pa/m] (parallel) or k_n [N/m] (contact)
    shear_stiffness: Positive  # kbar_s [Pa/m] or k_s [N/m]
    tensile_strength: Positive  # Pa (parallel) or N (contact)
    shear_strength: Positive  # Pa (parallel) or N (contact)
    radius_ratio: Positive = 1.0  # parallel: R_b / min(R_i, R_j)
    gap: NonNegative = 0.0  # bond the pairs whose surfaces are closer than gap x the smaller radius


class Plane(_Section):
    point: Vector
    normal: Vector
    velocity: Vector | None = None
    material: Annotated[int, Field(ge=0)] = 0


class WallsConfig(_Section):
    """Rigid walls: an axis-aligned box (``lower``/``upper``, normals inwards) and/or planes."""

    lower: Vector | None = None
    upper: Vector | None = None
    open_top: bool = False
    material: Annotated[int, Field(ge=0)] = 0
    planes: list[Plane] = []

    @model_validator(mode="after")
    def _box(self):
        if (self.lower is None) != (self.upper is None):
            raise ValueError("upper: a box needs both 'lower' and 'upper'")
        if self.lower is not None and (len(self.lower) != len(self.upper) or not all(u > lo for lo, u in zip(self.lower, self.upper))):
            raise ValueError("upper: must exceed 'lower' in every component (and have as many)")
        return self


class TimeConfig(_Section):
    """Time step (absolute ``dt`` or ``dt_fraction`` of the stable step) and duration (``steps`` or ``duration``)."""

    dt: Positive | None = None  # s
    dt_fraction: Annotated[float, Field(gt=0, lt=1)] | None = None  # of jaxdem.timestep.stable_step
    steps: Annotated[int, Field(ge=1)] | None = None
    duration: Positive | None = None  # s

    @model_validator(mode="after")
    def _one_each(self):
        if self.dt is not None and self.dt_fraction is not None:
            raise ValueError("dt_fraction: give 'dt' or 'dt_fraction', not both")
        if self.steps is not None and self.duration is not None:
            raise ValueError("duration: give 'steps' or 'duration', not both")
        return self


RecordField = Literal["position", "velocity", "angular_velocity", "force", "torque", "wall_force", "wall_position", "energy", "contacts",
                      "orientation"]


class RecordConfig(_Section):
    """What to record and how often (``every`` steps, or ``count`` records over the run)."""

    fields: list[RecordField] = ["position", "velocity", "angular_velocity", "energy"]
    every: Annotated[int, Field(ge=1)] | None = None
    count: Annotated[int, Field(ge=1)] | None = None  # about this many records (default 20); stages round up to whole intervals
    chunk: Annotated[int, Field(ge=1)] | None = None  # records per compiled chunk = per write and checkpoint

    @model_validator(mode="after")
    def _one(self):
        if self.every is not None and self.count is not None:
            raise ValueError("count: give 'every' or 'count', not both")
        return self


class NeighboursConfig(_Section):
    skin: Positive | None = None  # m (default 0.2 R_max)
    capacity_multiplier: Annotated[float, Field(ge=1)] = 1.25
    row_capacity: Annotated[int, Field(ge=0)] | None = None  # slots per particle for the densest state (LIGGGHTS' neigh_modify one); 0: sized for the initial state and grown by reallocation, the default except for particles.kind = "settle" (16)
    pair_capacity: Annotated[int, Field(ge=0)] | None = None  # pair-table entries (neigh_modify page); 0: sized for the initial state and grown by reallocation, the default except for particles.kind = "settle" (3.75 N)
    wall_capacity: Annotated[int, Field(ge=0)] | None = None  # particle-wall table entries; default 0: sized for the initial state and grown by reallocation
    cell_capacity: Annotated[int, Field(ge=0)] | None = None  # particles per grid cell; 0: sized for a dense packing of the mean radius and grown by reallocation, the default except for particles.kind = "settle" (6)


class OutputConfig(_Section):
    dir: str = "jaxdem-output"
    name: str | None = None  # results file OUT/NAME.h5, picture OUT/NAME.png (default: the title); log OUT/jaxdem.log
    picture: bool = True
    vtk: bool = False  # also write OUT/vtk/NAME/ (particles and contacts per record, .pvd collections) for ParaView


class WallMotion(_Section):
    index: Annotated[int, Field(ge=0)]
    velocity: Vector


class Stage(_Section):
    """One loading stage: a duration and the wall velocities during it."""

    name: str
    steps: Annotated[int, Field(ge=1)] | None = None
    duration: Positive | None = None
    walls: list[WallMotion] = []

    @model_validator(mode="after")
    def _length(self):
        if (self.steps is None) == (self.duration is None):
            raise ValueError("steps: a stage needs exactly one of 'steps' and 'duration'")
        return self


class LabStage(_Section):
    """One stage of a virtual laboratory test (jaxdem.lab.scenes); compression positive.

    ``test``: "isotropic" (compression to ``stress`` until in equilibrium; ``friction``
    during it selects dense or loose), "drained_triaxial" (axial strain to ``strain``,
    lateral stresses held at ``stress``, default the current mean stress),
    "constant_volume" (undrained), "oedometric" (K0), "simple_shear" (shear strain
    ``strain`` at the normal stress ``stress``; periodic cells only). The loading
    rate is ``strain_per_step`` (rate = strain_per_step / dt)."""

    test: Literal["isotropic", "drained_triaxial", "constant_volume", "oedometric", "simple_shear"]
    stress: Positive | None = None  # Pa in 3D; N/m in 2D (spheres in a plane: stress per unit length)
    friction: Annotated[float, Field(ge=0)] | None = None  # isotropic only: friction while compacting
    strain: Positive | None = None  # axial (or shear) strain of the stage
    strain_per_step: Annotated[float, Field(gt=0, lt=0.01)] = 1.0e-5
    tolerance: Annotated[float, Field(gt=0, lt=1)] = 0.01  # isotropic: stress tolerance and unbalanced-force ratio
    max_steps: Annotated[int, Field(ge=1)] = 500_000  # isotropic: give up after this many steps

    @model_validator(mode="after")
    def _fields(self):
        if self.test == "isotropic":
            if self.stress is None:
                raise ValueError("stress: an isotropic stage needs the target mean stress [Pa]")
            if self.strain is not None:
                raise ValueError("strain: an isotropic stage runs to its stress; leave strain out")
        else:
            if self.strain is None:
                raise ValueError(f"strain: a {self.test} stage needs the strain to reach")
            if self.friction is not None:
                raise ValueError("friction: only an isotropic (preparation) stage sets its own friction")
            if self.test in ("constant_volume", "oedometric") and self.stress is not None:
                raise ValueError(f"stress: a {self.test} stage is strain controlled on every axis; leave stress out")
        return self


class LabConfig(_Section):
    """Run the particles as a virtual laboratory test (book ch. 5, 12) instead of ``[[stages]]``.

    The boundary is the periodic cell of ``particles`` (kind "random", periodic = true)
    or the wall box of ``[walls]`` (lower/upper); no gravity. Each stage's stress path
    is written, when the stage ends, to ``OUT/NAME.<k>-<test>.nc`` (xarray/netCDF)."""

    damping: Annotated[float, Field(ge=0, lt=1)] = 0.2  # Cundall local damping coefficient
    record_every: Annotated[int, Field(ge=1)] = 500
    stages: Annotated[list[LabStage], Field(min_length=1)]


class RunConfig(_Section):
    """A whole run. Every section is optional; the defaults are the settle benchmark."""

    title: str = "settle"
    precision: Literal[32, 64] = 64
    particles: Particles = SettleLattice(kind="settle")
    materials: MaterialsConfig = MaterialsConfig()
    contact: ContactConfig = ContactConfig()
    walls: WallsConfig | None = None  # default: the settle box for particles.kind = "settle", else none
    gravity: Vector | Literal["none"] = [0.0, 0.0, -9.81]  # m/s^2; "none" compiles no gravity
    time: TimeConfig = TimeConfig()
    record: RecordConfig = RecordConfig()
    neighbours: NeighboursConfig = NeighboursConfig()
    output: OutputConfig = OutputConfig()
    stages: list[Stage] = []
    lab: LabConfig | None = None
    bonds: BondsConfig | None = None

    @model_validator(mode="after")
    def _bonds(self):
        if self.bonds is None:
            return self
        if self.lab is not None:
            raise ValueError("bonds: not supported in lab tests yet (run the bonded specimen with [[stages]])")
        if self.contact.tangential == "none" and self.contact.rolling == "none":
            raise ValueError("bonds: need rotation (a bond carries shear and moments): set contact.tangential or contact.rolling")
        return self

    @model_validator(mode="after")
    def _energy(self):
        """'energy' (a default field) only where the ledger books the scene: core laws, no bonds, no periodic cell,
        no lab; refused where listed, else dropped from the default fields."""
        if "energy" not in self.record.fields or self.lab is not None:
            return self
        c = self.contact
        why = ("with bonds yet (the bond springs are not in the energy ledger)" if self.bonds is not None else
               "for the contact model (the energy ledger books only Hertz/linear normal and Mindlin/linear tangential laws)"
               if c.rolling != "none" or c.normal == "thornton" or c.tangential == "mindlin_deresiewicz" else
               "for a periodic cell (its work is not booked)" if getattr(self.particles, "periodic", False) else None)
        if why is None:
            return self
        if "fields" in self.record.model_fields_set:
            raise ValueError(f"record.fields: 'energy' is not booked {why}; list the fields without it")
        # the default fields without 'energy' (a copy: the sections are frozen)
        return self.model_copy(update={"record": self.record.model_copy(update={"fields": [f for f in self.record.fields if f != "energy"]})})

    @model_validator(mode="after")
    def _stages_or_time(self):
        if self.stages and (self.time.steps is not None or self.time.duration is not None):
            raise ValueError("stages: with [[stages]], give each stage's length there and leave time.steps/time.duration out")
        if self.lab is not None:
            if self.stages:
                raise ValueError("stages: a lab test is loaded by lab.stages; leave [[stages]] out")
            if self.time.steps is not None or self.time.duration is not None:
                raise ValueError("time: a lab stage runs to its strain or stress; leave time.steps/time.duration out")
            if "gravity" in self.model_fields_set and self.gravity != "none":
                raise ValueError("gravity: lab tests run without gravity; leave gravity out or set it to \"none\"")
            if "record" in self.model_fields_set:
                raise ValueError("record: a lab test records its own stress path; set lab.record_every instead")
            if self.output.vtk:
                raise ValueError("output.vtk: not written for lab tests")
            periodic = getattr(self.particles, "periodic", False)
            box = self.walls is not None and self.walls.lower is not None
            if periodic == box:
                raise ValueError("lab: needs exactly one boundary: a periodic cell (particles.kind = \"random\", periodic = true) "
                                 "or a wall box (walls.lower/upper)")
            if box and any(s.test == "simple_shear" for s in self.lab.stages):
                raise ValueError("lab: a simple_shear stage needs a periodic cell (particles.periodic = true)")
        return self


# ----------------------------------------------------------------------------
# the reference page (docs/configs.md is this function's output; a test keeps them equal)

_SECTIONS = [("(top level)", RunConfig), ("particles, kind = \"settle\"", SettleLattice), ("particles, kind = \"lattice\"", Lattice),
             ("particles, kind = \"explicit\"", Explicit), ("particles, kind = \"random\"", RandomPacking),
             ("particles.size (kind = \"random\")", SizeDistribution), ("particles, kind = \"file\"", FromFile), ("materials", MaterialsConfig),
             ("contact", ContactConfig), ("walls", WallsConfig), ("walls.planes (array of tables)", Plane), ("time", TimeConfig),
             ("record", RecordConfig), ("neighbours", NeighboursConfig), ("output", OutputConfig), ("stages (array of tables)", Stage),
             ("stages.walls (array of tables)", WallMotion),
             ("lab", LabConfig), ("lab.stages (array of tables)", LabStage), ("bonds", BondsConfig)]


def _type_name(t) -> str:
    """A readable type with its constraints, e.g. ``float > 0 or list of float > 0``."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin is Annotated:
        bounds = []
        for m in t.__metadata__:
            for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="), ("min_length", "length >="), ("max_length", "length <=")):
                for item in getattr(m, "metadata", [m]):
                    if getattr(item, attr, None) is not None:
                        bounds.append(f"{sym} {getattr(item, attr)}")
        return " ".join([_type_name(args[0]), ", ".join(bounds)]).strip()
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is list:
        return f"list of ({_type_name(args[0])})"
    if origin is Literal:
        return " / ".join(f"`{a!r}`" for a in args)
    if t is type(None):
        return "none"
    return getattr(t, "__name__", str(t))


def reference() -> str:
    """Markdown reference of every config key (``docs/configs.md``)."""
    lines = ["# Scene configs", "", "<!-- generated by jaxdem.config.reference(); edit the schema, not this file -->", "",
             __doc__.split("\n\n", 1)[1].strip(), "",
             "Examples: `configs/settle.toml` (the default scene, every default spelled out), `configs/impact.toml`",
             "(two-sphere Hertz impact), `configs/box_compression.toml` (settle, then a moving lid).", ""]
    for title, model in _SECTIONS:
        notes = dict(re.findall(r"^    (\w+):[^#\n]*#\s*(.*)$", inspect.getsource(model), re.M))  # the schema's comments
        lines += [f"## {title}", "", " ".join((model.__doc__ or "").split()), "", "| key | type | default | meaning |", "|---|---|---|---|"]
        for name, field in model.model_fields.items():
            if title == "(top level)" and name in ("particles", "materials", "contact", "walls", "time", "record", "neighbours", "output", "stages"):
                continue
            default = "required" if field.is_required() else f"`{field.default!r}`"
            kind = _type_name(field.annotation if not field.metadata else Annotated[(field.annotation, *field.metadata)])
            lines.append(f"| `{name}` | {kind} | {default} | {notes.get(name, '')} |")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------
# reading


_TAGS = ("settle", "lattice", "explicit", "random", "file", "monodisperse", "uniform", "lognormal", "grading")


def _key_path(loc: tuple) -> str:
    """``loc`` as a key path, without pydantic's union-member and tag entries."""
    keep = [str(p) for p in loc if isinstance(p, int) or (p.isidentifier() and p not in _TAGS and p not in ("float", "int", "str", "bool"))]
    return ".".join(keep) or "(top level)"


def _describe(error: dict) -> str:
    loc, kind = _key_path(error["loc"]), error["type"]
    if kind == "extra_forbidden":
        return f"{loc}: unknown key"
    if kind == "missing":
        return f"{loc}: missing (required)"
    if kind == "value_error":  # our validators: "key: message" or "message"
        msg = error["msg"].removeprefix("Value error, ")
        key, sep, rest = msg.partition(": ")
        if sep and key.isidentifier():
            return f"{loc}.{key}: {rest}" if loc != "(top level)" else f"{key}: {rest}"
        return f"{loc}: {msg}"
    got = error.get("input")
    return f"{loc}: {error['msg']}" + ("" if isinstance(got, dict) else f"; got {got!r}")


def _allowed(loc: tuple) -> list[str]:
    """Keys allowed in the section that holds ``loc`` (for the unknown-key message)."""
    model, parts, i = RunConfig, list(loc[:-1]), 0
    while i < len(parts):
        if isinstance(parts[i], int):
            i += 1
            continue
        field = model.model_fields.get(parts[i])
        if field is None:
            return []
        models = _models_in(field.annotation)
        if len(models) > 1:  # a tagged union: the next part of loc is the tag
            i += 1
            tag = parts[i] if i < len(parts) else None
            models = [m for m in models if tag in typing.get_args(m.model_fields["kind"].annotation)]
        if not models:
            return []
        model, i = models[0], i + 1
    return list(model.model_fields)


def _models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for a in typing.get_args(annotation) for m in _models_in(a)]


def validate(data: dict, source: str = "config") -> RunConfig:
    """Validate a config dict (as read from TOML); raise :class:`ConfigError` naming every bad key."""
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        lines, seen = [], set()
        for err in exc.errors():  # a union reports once per member: keep the first message per key
            key = _key_path(err["loc"])
            if key in seen:
                continue
            seen.add(key)
            line = _describe(err)
            if err["type"] == "extra_forbidden":
                allowed = _allowed(err["loc"])
                if allowed:
                    line += f"; allowed: {', '.join(allowed)}"
            lines.append(line)
        raise ConfigError(f"{source}: " + "\n  ".join(lines)) from None


def load(path) -> RunConfig:
    """Read and validate a TOML run config."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return validate(data, str(path))


def to_dict(cfg: RunConfig) -> dict:
    """The config with every default filled in (what is stored in a results file)."""
    return cfg.model_dump(mode="json")


# ----------------------------------------------------------------------------
# building


@dataclasses.dataclass
class Scene:
    """A built run: what :func:`jaxdem.init` and :func:`jaxdem.run` need, plus the plan."""

    config: RunConfig
    system: Any
    state: Any
    search: Any
    stages: list[tuple[str, int, dict[int, np.ndarray]]]  # (name, steps, wall index -> velocity)
    record_every: int
    bonds: Any = None  # jaxdem.bonds.BondState of the bonded pairs, or None

    @property
    def n_steps(self) -> int:
        return sum(n for _, n, _ in self.stages)


def _particles(p, dtype) -> dict:
    from .scenes import SETTLE_RADIUS, settle_box, settle_lattice

    if p.kind == "settle":
        pos, vel, _ = settle_lattice(p.size)
        return dict(position=pos, velocity=vel, radius=np.full(len(pos), SETTLE_RADIUS), settle_box=settle_box(p.size))
    if p.kind == "lattice":
        dim = len(p.shape)
        axes = np.meshgrid(*[np.arange(n) for n in p.shape], indexing="ij")
        sites = np.stack([a.ravel() for a in axes], axis=1).astype(float)
        origin = np.zeros(dim) if p.origin is None else np.asarray(p.origin)
        rng = np.random.default_rng(p.seed)
        pos = origin + (sites + 0.5) * p.spacing + p.jitter * p.spacing * rng.uniform(-1, 1, sites.shape)
        vel = rng.uniform(-p.velocity_spread, p.velocity_spread, sites.shape) if p.velocity_spread else None
        return dict(position=pos, velocity=vel, radius=np.full(len(pos), p.radius), thickness=p.disks)
    if p.kind == "explicit":
        pos = np.asarray(p.position, float)
        if pos.ndim != 2 or pos.shape[1] not in (2, 3):
            raise ConfigError("particles.position: rows of 2 (2D) or 3 (3D) coordinates, all the same length")
        out = dict(position=pos, radius=np.broadcast_to(np.asarray(p.radius, float), len(pos)).copy(), material=p.material, thickness=p.disks)
        for name in ("velocity", "angular_velocity"):
            value = getattr(p, name)
            if value is not None:
                out[name] = np.asarray(value, float)
        return out
    if p.kind == "random":
        import jax

        from .specimen import generate, psd

        s = p.size
        dim = len(p.lower)
        try:
            law = {"monodisperse": lambda: psd.Monodisperse(s.radius),
                   "uniform": lambda: psd.Uniform(s.r_min, s.r_max, by=s.by, dim=dim),
                   "lognormal": lambda: psd.LogNormal(s.median, s.sigma, by=s.by, dim=dim),
                   "grading": lambda: psd.Grading(tuple(s.sizes), tuple(s.percent_passing), by=s.by, dim=dim)}[s.kind]()
        except ValueError as exc:
            raise ConfigError(f"particles.size: {exc}") from None
        k_size, k_pos = jax.random.split(jax.random.key(p.seed))
        radius = law.sample(k_size, p.count)
        try:
            pos = generate.random_packing(k_pos, radius, generate.Box(tuple(p.lower), tuple(p.upper), periodic=p.periodic))
        except generate.GenerationError as exc:
            raise ConfigError(f"particles: {exc}") from None
        order = generate.spatial_order(pos, radii=radius)  # neighbours in space stored together (faster contact gathers)
        return dict(position=pos[order], radius=np.asarray(radius)[order], cell=np.asarray(p.upper, float) if p.periodic else None)
    from .io import open as open_results

    try:
        ds = open_results(p.path)
    except (FileNotFoundError, OSError) as exc:
        raise ConfigError(f"particles.path: cannot open {p.path!r} as a jaxdem results file ({exc})") from None
    if "position" not in ds:
        raise ConfigError(f"particles.path: {p.path!r} has no recorded positions")
    frame = ds.isel(time=p.frame)
    out = dict(position=frame["position"].values, radius=ds["radius"].values, material=ds["material"].values)
    for name in ("velocity", "angular_velocity"):
        if name in frame:
            out[name] = frame[name].values
    return out


def _walls(cfg: RunConfig, settle_box):
    from .state import Planes, box_walls

    w = cfg.walls
    if w is None:
        if settle_box is None:
            return None
        width = settle_box[0]
        return box_walls([0.0, 0.0, 0.0], [width, width, 0.0], open_top=True)
    parts = []
    try:
        if w.lower is not None:
            parts.append(box_walls(w.lower, w.upper, open_top=w.open_top, material=w.material))
    except ValueError as exc:
        raise ConfigError(f"walls: {exc}") from None
    for k, plane in enumerate(w.planes):
        try:
            parts.append(Planes.create(np.asarray([plane.point]), np.asarray([plane.normal]),
                                       None if plane.velocity is None else np.asarray([plane.velocity]), material=plane.material))
        except ValueError as exc:
            raise ConfigError(f"walls.planes.{k}: {exc}") from None
    if not parts:
        return None
    import jax

    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *parts) if len(parts) > 1 else parts[0]


def _model(c: ContactConfig):
    import jax.numpy as jnp

    from .contact import (
        ConstantTorque,
        ContactModel,
        Hertz,
        Jiang,
        LinearCoulomb,
        LinearSpringDashpot,
        Mindlin,
        MindlinDeresiewicz,
        RollingSpring,
        Thornton,
    )

    def leaf(value):  # law parameters are array leaves (cast with the scene's dtype)
        return None if value is None else jnp.asarray(value, float)

    normal = {"hertz": lambda: Hertz(clip_tensile=c.clip_tensile), "linear": lambda: LinearSpringDashpot(c.stiffness),
              "thornton": lambda: Thornton(leaf(c.yield_pressure))}[c.normal]()
    tangential = {"mindlin": lambda: Mindlin(damped=c.tangential_damping, convention=c.tangential_convention),
                  "linear": lambda: LinearCoulomb(c.stiffness_ratio, damped=c.tangential_damping, convention=c.tangential_convention),
                  "mindlin_deresiewicz": MindlinDeresiewicz,
                  "none": lambda: None}[c.tangential]()
    rolling = {"none": lambda: None,
               "constant": lambda: ConstantTorque(leaf(c.rolling_friction), leaf(c.twisting_friction)),
               "spring": lambda: RollingSpring(leaf(c.rolling_friction), leaf(c.rolling_stiffness_ratio), leaf(c.rolling_damping),
                                               leaf(c.twisting_friction)),
               "jiang": lambda: Jiang(leaf(c.shape_factor), leaf(c.rolling_damping), leaf(c.twisting_friction))}[c.rolling]()
    return ContactModel(normal, tangential, rolling)


def build(cfg: RunConfig, track_energy: bool | None = None) -> Scene:
    """Build the scene a config describes (host-side; creates the same objects a script would)."""
    import jax
    import jax.numpy as jnp

    from .cell import Cell
    from .damping import LocalDamping
    from .materials import Materials
    from .neighbours import NeighbourSearch
    from .lab.scenes import DENSE_FRACTION
    from .scenes import _cast
    from .simulate import System
    from .state import State
    from .timestep import check_step, stable_step

    if cfg.precision == 64 and not jax.config.jax_enable_x64:
        raise ConfigError("precision: 64 needs jax_enable_x64 (the jaxdem command sets it; in Python call "
                          "jax.config.update('jax_enable_x64', True) before creating arrays)")
    dtype = jnp.float64 if cfg.precision == 64 else jnp.float32
    m = cfg.materials
    try:
        mats = Materials.create(m.young, m.poisson, m.density, friction=m.friction, restitution=m.restitution)
    except ValueError as exc:
        raise ConfigError(f"materials: {exc}") from None
    p = _particles(cfg.particles, dtype)
    settle_box = p.pop("settle_box", None)
    dim = p["position"].shape[1]
    walls = _walls(cfg, settle_box)
    if walls is not None and walls.point.shape[1] != dim:
        raise ConfigError(f"walls: {walls.point.shape[1]}-dimensional walls for {dim}-dimensional particles")
    gravity = None if (cfg.gravity == "none" or cfg.lab is not None) else np.asarray(cfg.gravity, float)
    if gravity is not None and gravity.shape != (dim,):
        raise ConfigError(f"gravity: needs {dim} components for {dim}D particles; got {cfg.gravity}")
    cell = None if p.get("cell") is None else Cell.create(p["cell"])
    try:
        state = State.create(p["position"], p["radius"], mats, material=p.get("material", 0), velocity=p.get("velocity"),
                             angular_velocity=p.get("angular_velocity"), walls=walls, thickness=p.get("thickness"), cell=cell,
                             orientation="orientation" in cfg.record.fields)
    except ValueError as exc:
        raise ConfigError(f"particles: {exc}") from None
    model = _model(cfg.contact)
    record_energy = "energy" in cfg.record.fields if track_energy is None else track_energy
    if cfg.lab is not None:
        record_energy = False
    law, bonds = _bonds(cfg.bonds, p, dim)
    system = System(model=model, materials=mats, dt=jnp.asarray(1.0), gravity=None if gravity is None else jnp.asarray(gravity),
                    track_energy=record_energy, damping=None if cfg.lab is None else LocalDamping(jnp.asarray(cfg.lab.damping)), bonds=law)
    t = cfg.time
    if t.dt_fraction is not None:
        dt = t.dt_fraction * stable_step(system, state, bonds)
    else:
        dt = 1.0e-5 if t.dt is None else t.dt
    system = dataclasses.replace(system, dt=jnp.asarray(dt))
    try:
        check_step(float(dt), system, state, bonds)
    except ValueError as exc:
        raise ConfigError(f"time.{'dt_fraction' if t.dt_fraction is not None else 'dt'}: {exc}") from None
    state, system = _cast(state, dtype), _cast(system, dtype)

    def steps_of(steps, duration, where):
        if steps is not None:
            return steps
        n = int(round(duration / dt))
        if n < 1:
            raise ConfigError(f"{where}.duration: shorter than one time step ({dt:g} s)")
        return n

    if cfg.lab is not None:
        # an isotropic stage compacts the gas: in a periodic cell its rows and pair table are sized for the dense
        # state from the start (not in a wall box: see lab.scenes.box_specimen)
        dense = DENSE_FRACTION[dim] if cell is not None and any(s.test == "isotropic" for s in cfg.lab.stages) else None
        search = NeighbourSearch.for_particles(p["position"], p["radius"], skin=cfg.neighbours.skin, cell=cell,
                                               capacity_multiplier=max(cfg.neighbours.capacity_multiplier, 1.5), dense_fraction=dense,
                                               **_table_sizes(cfg, state.count))
        return Scene(cfg, system, state, search, [], cfg.lab.record_every)
    if cfg.stages:
        stages = []
        for k, s in enumerate(cfg.stages):
            motion = {}
            for w in s.walls:
                count = 0 if walls is None else walls.count
                if w.index >= count:
                    raise ConfigError(f"stages.{k}.walls.index: wall {w.index} does not exist (the scene has {count} walls)")
                if len(w.velocity) != dim:
                    raise ConfigError(f"stages.{k}.walls.velocity: needs {dim} components; got {w.velocity}")
                motion[w.index] = np.asarray(w.velocity, float)
            stages.append((s.name, steps_of(s.steps, s.duration, f"stages.{k}"), motion))
    else:
        n = steps_of(t.steps, t.duration, "time") if (t.steps or t.duration) else 10_000
        stages = [("run", n, {})]
    total = sum(n for _, n, _ in stages)
    r = cfg.record
    if r.every is not None:
        every = r.every
        for k, (name, n, _) in enumerate(stages):
            if n % every:
                where = "time.steps" if not cfg.stages else f"stages.{k}"
                raise ConfigError(f"{where}: {n} steps is not a multiple of record.every ({every} steps)")
    else:  # 'count' records over the run: each stage is rounded up to whole record intervals
        every = max(1, total // (r.count or 20))
        stages = [(name, -(-n // every) * every, motion) for name, n, motion in stages]
    search = NeighbourSearch.for_particles(p["position"], p["radius"], skin=cfg.neighbours.skin, cell=cell,
                                           capacity_multiplier=cfg.neighbours.capacity_multiplier, box=settle_box,
                                           **_table_sizes(cfg, state.count))
    return Scene(cfg, system, state, search, stages, every, bonds)


def _table_sizes(cfg: RunConfig, n: int) -> dict:
    """The neighbour tables' sizes asked for (``NeighbourSearch.for_particles``): the config's, and for the settle
    lattice, whose end state is known (a settled bed), the bed's (:data:`jaxdem.scenes.SETTLED_ROW_CAPACITY`):
    grown from the sparse lattice's, the default 250-sphere scene reallocated twice (K 4 -> 8 -> 16), each a new
    compiled chunk."""
    nb = cfg.neighbours
    sizes = dict(row_capacity=nb.row_capacity, pair_capacity=nb.pair_capacity, wall_capacity=nb.wall_capacity, cell_capacity=nb.cell_capacity)
    if cfg.particles.kind == "settle":
        from .scenes import SETTLED_CELL_CAPACITY, SETTLED_PAIRS_PER_PARTICLE, SETTLED_ROW_CAPACITY

        if sizes["row_capacity"] is None:
            sizes["row_capacity"] = SETTLED_ROW_CAPACITY
        if sizes["cell_capacity"] is None:
            sizes["cell_capacity"] = SETTLED_CELL_CAPACITY
        if sizes["pair_capacity"] is None:
            sizes["pair_capacity"] = int(np.ceil(SETTLED_PAIRS_PER_PARTICLE * n))
    return {k: v or None for k, v in sizes.items()}  # 0: none asked for


def _bonds(b: BondsConfig | None, p: dict, dim: int):
    """The bond law and the :class:`~jaxdem.bonds.BondState` of the pairs that touch (within the gap), or (None, None)."""
    if b is None:
        return None, None
    import jax.numpy as jnp

    from . import bonds as jb

    pairs = jb.bond_pairs(np.asarray(p["position"]), np.asarray(p["radius"]), b.gap)
    if len(pairs) == 0:
        raise ConfigError(f"bonds.gap: no two particles are within {b.gap} x the smaller radius of each other; nothing to bond "
                          "(raise the gap or start from a packing whose particles touch)")
    stiff = dict(normal_stiffness=jnp.asarray(b.normal_stiffness), shear_stiffness=jnp.asarray(b.shear_stiffness),
                 tensile_strength=jnp.asarray(b.tensile_strength), shear_strength=jnp.asarray(b.shear_strength))
    if b.law == "parallel":
        law = jb.ParallelBond(**stiff, radius_ratio=jnp.asarray(b.radius_ratio))
    else:
        if "radius_ratio" in b.model_fields_set:
            raise ConfigError("bonds.radius_ratio: only for law = 'parallel' (a contact bond is a point)")
        law = jb.ContactBond(**stiff)
    return law, jb.BondState.create(pairs, dim)
