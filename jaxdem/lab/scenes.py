"""Ready-made element tests on a random specimen, 2D and 3D, each returning an xarray Dataset.

A specimen is a random gas (:func:`jaxdem.lab.packing.random_gas`) in a
periodic cell (:func:`periodic_specimen`) or in a closed wall box
(:func:`box_specimen`), Hertz-Mindlin contacts and Cundall local damping.
:func:`consolidate` compresses it isotropically to a mean stress (with a
chosen friction during compression: low -> dense, high -> loose); the tests
then load it (compression positive; the axial axis is the last one, z in 3D
and y in 2D):

==========================  =========================================================
:func:`drained_triaxial`    axial strain rate imposed, lateral stresses held (servo)
:func:`constant_volume`     axial strain rate, lateral rates -rate/(dim-1): tr L = 0
:func:`oedometric`          axial strain rate, lateral strains zero (K0 = sigma_r / sigma_a)
:func:`simple_shear`        L[0, -1] = gamma_dot, normal stress on the last axis held,
                            other normal strains zero (periodic cell only)
==========================  =========================================================

Each test returns ``(lab, dataset)``; the dataset (:func:`jaxdem.lab.results.to_dataset`)
covers the stages the function ran, with strains measured from the start of
the shearing stage.

**Signs.** Every rate and strain argument of the tests is a magnitude > 0 (finite)
of the loading in the table's sense: ``axial_strain=0.1`` is 10 % axial
*compression* (the axial axis shortens), ``shear_strain=0.3`` shears axis 0
along +last axis. A negative, zero or non-finite value is refused rather than
reinterpreted (PFC and YADE count tension positive, so a negated strain would
otherwise pass silently as compression). Extension or unloading paths: build
the stage with :meth:`jaxdem.lab.Stage.create` (strain rate > 0 = extension)
and run it with :func:`jaxdem.lab.run_stages`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._validate import count as _count, real as _real
from ..cell import Cell
from ..contact import ContactModel, Hertz, Mindlin
from ..damping import LocalDamping
from ..materials import Materials
from ..neighbours import NeighbourSearch
from ..simulate import System, init
from ..state import State, box_walls
from ..timestep import rayleigh_step
from .control import LabState, Stage
from .packing import random_gas
from .quasistatic import scale_density
from .results import to_dataset
from .runner import begin, converged, run_stage

# random close packing (jamming) of spheres and of disks (O'Hern, Silbert, Liu & Nagel 2003): a consolidated
# specimen is about this dense, and its neighbour rows are sized for it from the start
DENSE_FRACTION = {2: 0.84, 3: 0.64}
DEFAULTS = {"radius": 1e-3, "width": 0.2, "young": 1e9, "poisson": 0.3, "density": 2650.0, "friction": 0.5, "restitution": 0.5}




def _positive(name: str, value, what: str = "") -> float:
    """A finite ``value`` > 0 (``what``: the unit or the meaning, appended to the message)."""
    v = _real(name, value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0{what}; got {value!r}")
    return v




def _magnitude(name: str, value, what: str) -> float:
    """A loading magnitude of a test: finite and > 0 in the sense of the test (module doc, "Signs")."""
    return _positive(name, value, f" ({what}; see jaxdem.lab.scenes, 'Signs')")


def _material(caller: str, material: dict) -> dict:
    unknown = sorted(set(material) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"{caller}: unknown material parameter(s) {', '.join(map(repr, unknown))}; "
                         f"allowed: {', '.join(DEFAULTS)}")
    return {**DEFAULTS, **material}


def _scene_size(n, dim) -> tuple[int, int]:
    n = _count("n", n)
    try:
        d = _count("dim", dim)
    except ValueError:
        d = None
    if d not in DENSE_FRACTION:
        raise ValueError(f"dim must be 2 or 3; got {dim!r}")
    return n, d


def _system(mats, state, dt_fraction, damping, density_scaling):
    """Hertz-Mindlin with local damping; dt = dt_fraction t_R(R_min), times sqrt(density scaling)."""
    r_min = float(np.min(np.asarray(state.radius)))
    dt = dt_fraction * float(rayleigh_step(r_min, float(mats.density[0]), float(mats.young[0]), float(mats.poisson[0])))
    return System(ContactModel(Hertz(), Mindlin()), mats, jnp.asarray(dt * np.sqrt(density_scaling)), damping=LocalDamping(damping))


def periodic_specimen(n: int = 500, dim: int = 3, seed: int = 0, fraction: float = 0.25, damping: float = 0.2,
                      dt_fraction: float = 0.1, density_scaling: float = 1.0, **material):
    """A random gas of ``n`` spheres in a cubic periodic cell: ``(system, lab)``.

    ``material`` overrides :data:`DEFAULTS` (radius, width, young, poisson,
    density, friction, restitution; any other key is refused). ``density_scaling``
    multiplies every mass (and the time step by its square root).
    """
    n, dim = _scene_size(n, dim)
    p = _material("periodic_specimen", material)
    x, r, side = random_gas(n, dim, p["radius"], p["width"], fraction, seed)
    mats = Materials.create(p["young"], p["poisson"], p["density"], friction=p["friction"], restitution=p["restitution"])
    cell = Cell.create([side] * dim)
    state = scale_density(State.create(x, r, mats, cell=cell), density_scaling)
    system = _system(mats, state, dt_fraction, damping, density_scaling)
    sim = init(system, state, NeighbourSearch.for_particles(x, r, cell=cell, capacity_multiplier=1.5, dense_fraction=DENSE_FRACTION[dim]))
    return system, begin(system, sim)


def box_specimen(n: int = 300, dim: int = 3, seed: int = 0, fraction: float = 0.25, damping: float = 0.2,
                 dt_fraction: float = 0.1, density_scaling: float = 1.0, wall_friction: float = 0.0, **material):
    """A random gas in a closed box of rigid walls (``young=inf``, friction ``wall_friction``): ``(system, lab)``.

    ``material`` overrides :data:`DEFAULTS` as in :func:`periodic_specimen` (any other key is refused)."""
    n, dim = _scene_size(n, dim)
    p = _material("box_specimen", material)
    x, r, side = random_gas(n, dim, p["radius"], p["width"], fraction, seed, periodic=False)
    mu = np.array([[p["friction"], wall_friction], [wall_friction, wall_friction]])
    mats = Materials.create([p["young"], np.inf], p["poisson"], p["density"], friction=mu, restitution=p["restitution"])
    state = scale_density(State.create(x, r, mats, walls=box_walls(np.zeros(dim), np.full(dim, side), material=1)), density_scaling)
    system = _system(mats, state, dt_fraction, damping, density_scaling)
    sim = init(system, state, NeighbourSearch.for_particles(x, r, capacity_multiplier=1.5, box=np.full(dim, 1.2 * side)))
    # (no dense_fraction: in a small box the walls keep the packing looser than random close packing, and the
    # estimate sized a 120-sphere specimen's tables 2.4x what its consolidation needed; they grow by reallocation)
    return system, begin(system, sim)


def _steps(strain: float, rate: float, dt: float, record_every: int) -> int:
    n = int(np.ceil(abs(strain) / (abs(rate) * dt) / record_every - 1e-9))  # 2.0000000001 records are 2, not 3
    return max(n, 1) * record_every


def consolidate(system, lab: LabState, pressure: float, friction: float | None = None, max_rate: float = 1.0,
                record_every: int = 500, max_steps: int = 500_000, tolerance: float = 0.01):
    """Isotropic compression to ``pressure`` until every axis is within ``tolerance`` of it and the
    unbalanced-force ratio is below ``tolerance``; with ``friction`` set during the compression only.

    ``pressure`` [Pa] and ``max_rate`` [1/s] finite and > 0; ``friction`` finite and >= 0;
    ``tolerance`` finite and > 0; ``max_steps`` >= ``record_every`` (whole records are run).

    Returns ``(lab, records)``.
    """
    pressure = _positive("pressure", pressure, " Pa (the target mean stress, compression positive)")
    max_rate = _positive("max_rate", max_rate, " 1/s")
    if friction is not None:
        f = _real("friction", friction)
        if not (np.isfinite(f) and f >= 0):
            raise ValueError(f"friction must be finite and >= 0 (or None: keep the system's); got {friction!r}")
    tolerance = _positive("tolerance", tolerance, " (relative stress error and unbalanced-force ratio)")
    record_every = _count("record_every", record_every)
    max_steps = _count("max_steps", max_steps)
    if max_steps < record_every:
        raise ValueError(f"max_steps ({max_steps}) must be >= record_every ({record_every}): the compression runs whole "
                         f"records of record_every steps")
    dim = lab.sim.state.dim
    stage = Stage.create([True] * dim, stress=pressure, max_rate=max_rate)
    run_system = system
    if friction is not None:  # particles are material 0 (walls, if any, material 1 keep theirs)
        mats = system.materials
        run_system = system.replace(materials=mats.replace(friction=mats.friction.at[0, 0].set(f)))
    max_steps = max_steps // record_every * record_every
    lab, rec = run_stage(run_system, lab, stage, max_steps, record_every, until=converged(stage, tolerance, tolerance))
    if not converged(stage, tolerance, tolerance)({k: v[-1] for k, v in rec.items()}):
        raise RuntimeError(f"consolidate: not in equilibrium at {pressure} Pa after {max_steps} steps; raise max_steps or max_rate")
    return lab, rec


def _shear(system, lab, stage, strain, rate, record_every, name):
    h0 = np.asarray(lab.sim.state.cell.shape if lab.sim.state.cell is not None else np.diag(_extent(lab)))
    lab, rec = run_stage(system, lab, stage, _steps(strain, rate, float(system.dt), record_every), record_every)
    return lab, to_dataset(rec, lab.sim.state, reference_shape=h0, name=name)


def _extent(lab):
    from .stress import box_extent

    return box_extent(lab.sim.state.walls)


def _confining(lab, confining, name="confining"):
    if confining is not None:
        return _positive(name, confining, " Pa (compression positive)")
    sigma = float(np.mean(np.diagonal(np.asarray(lab.measurement.stress))))
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"{name}: the default, the specimen's current mean stress, is {sigma!r} Pa, not > 0; "
                         f"consolidate the specimen first or pass {name}=")
    return sigma


def _loading(rate_name, rate, strain_name, strain, max_rate, record_every):
    """The checked (rate, strain, max_rate, record_every) of a test (module doc, "Signs")."""
    rate = _magnitude(rate_name, rate, "1/s, a magnitude")
    strain = _magnitude(strain_name, strain, "the compressive log strain to reach" if "axial" in strain_name else "the shear strain to reach")
    if max_rate is not None:
        max_rate = _positive("max_rate", max_rate, " 1/s")
    return rate, strain, max_rate, _count("record_every", record_every)


def drained_triaxial(system, lab: LabState, axial_rate: float, axial_strain: float, confining: float | None = None,
                     max_rate: float | None = None, record_every: int = 500):
    """Axial compression at ``axial_rate`` [1/s] to ``axial_strain``, lateral stresses held at
    ``confining`` (default: the current mean stress). Periodic cell or wall box.

    ``axial_rate`` and ``axial_strain`` are finite magnitudes > 0 of a *compression*
    (compression positive; see the module doc, "Signs"); ``max_rate`` (default 10 axial_rate)
    caps the servo's lateral rates."""
    axial_rate, axial_strain, max_rate, record_every = _loading("axial_rate", axial_rate, "axial_strain", axial_strain, max_rate, record_every)
    sigma = _confining(lab, confining)
    dim = lab.sim.state.dim
    rate = np.zeros(dim)
    rate[-1] = -abs(axial_rate)
    stage = Stage.create([True] * (dim - 1) + [False], rate, sigma, max_rate=max_rate or 10 * abs(axial_rate))
    return _shear(system, lab, stage, axial_strain, axial_rate, record_every, "drained triaxial")


def constant_volume(system, lab: LabState, axial_rate: float, axial_strain: float, record_every: int = 500):
    """Undrained (constant-volume) axial compression: L = diag(rate/(dim-1), ..., -rate), tr L = 0.

    ``axial_rate`` and ``axial_strain``: finite magnitudes > 0 of the compression (module doc, "Signs")."""
    axial_rate, axial_strain, _, record_every = _loading("axial_rate", axial_rate, "axial_strain", axial_strain, None, record_every)
    dim = lab.sim.state.dim
    rate = np.full(dim, abs(axial_rate) / (dim - 1))
    rate[-1] = -abs(axial_rate)
    stage = Stage.create([False] * dim, rate, max_rate=abs(axial_rate))
    return _shear(system, lab, stage, axial_strain, axial_rate, record_every, "constant volume")


def oedometric(system, lab: LabState, axial_rate: float, axial_strain: float, record_every: int = 500):
    """One-dimensional (K0) compression: axial strain rate, lateral strains zero.

    ``axial_rate`` and ``axial_strain``: finite magnitudes > 0 of the compression (module doc, "Signs")."""
    axial_rate, axial_strain, _, record_every = _loading("axial_rate", axial_rate, "axial_strain", axial_strain, None, record_every)
    dim = lab.sim.state.dim
    rate = np.zeros(dim)
    rate[-1] = -abs(axial_rate)
    stage = Stage.create([False] * dim, rate, max_rate=abs(axial_rate))
    return _shear(system, lab, stage, axial_strain, axial_rate, record_every, "oedometric")


def simple_shear(system, lab: LabState, shear_rate: float, shear_strain: float, normal_stress: float | None = None,
                 max_rate: float | None = None, record_every: int = 500):
    """Simple shear u_0 = gamma_dot x_last at constant normal stress on the last axis (periodic cell).

    ``shear_rate`` (gamma_dot) and ``shear_strain``: finite magnitudes > 0, axis 0 sheared along
    the +last axis (module doc, "Signs"); ``normal_stress`` default: the current mean stress."""
    shear_rate, shear_strain, max_rate, record_every = _loading("shear_rate", shear_rate, "shear_strain", shear_strain, max_rate, record_every)
    if normal_stress is not None:
        _confining(lab, normal_stress, "normal_stress")
    if lab.sim.state.cell is None:
        raise ValueError("simple_shear needs a periodic cell (Lees-Edwards); use drained_triaxial in a wall box")
    dim = lab.sim.state.dim
    sigma = _confining(lab, normal_stress, "normal_stress")
    rate = np.zeros((dim, dim))
    rate[0, -1] = abs(shear_rate)
    stress = np.full(dim, sigma)
    stage = Stage.create([False] * (dim - 1) + [True], rate, stress, max_rate=max_rate or abs(shear_rate))
    return _shear(system, lab, stage, shear_strain, shear_rate, record_every, "simple shear")
