"""Densifying a loose specimen (O'Sullivan sections 7.2.1, 7.2.2, 7.5): radius expansion
to a target porosity or to a target stress in a rigid box, and gravitational deposition.

**Radius expansion.** All radii are multiplied by the same factor s in ``stages``
geometric steps from the random (RSA) state to the factor that gives the target
porosity exactly, n = 1 - s^d V_s / V (the box is rigid, so porosity is set by the
radii alone); after each step the assembly relaxes for ``relax_steps`` steps with
kinetic damping (all velocities are zeroed every ``freeze_every`` steps, a
dynamic-relaxation device that removes the energy each growth step injects).
The inter-particle friction during expansion is the control the book
describes for dense (mu -> 0) or loose (mu large) specimens; restore the
physical friction afterwards. With a target *stress*, the factor is found by
bisection on the mean normal wall stress of the relaxed assembly.

**Equilibrium** is judged by the unbalanced-force ratio (PFC's criterion,
book 2.7): mean |net force| / mean |contact force| over the particles.

**Deposition (pluviation).** Particles placed at random (RSA) in a tall region
above a container are held (driven, at rest) and released in ``layers``
batches from the bottom up, at intervals, under gravity, and the assembly is
run until its kinetic energy is small. N is fixed throughout, so one compiled
step serves the whole deposition.

**Compaction in a periodic cell** (:func:`compact_periodic`): the cell
itself is shrunk by the stress servo of the virtual laboratory
(:func:`jaxdem.lab.scenes.consolidate`, the PFC/YADE periodic-compressor
practice) until every normal stress (Love-Weber, over the cell volume) is
within ``tolerance`` of the target and the unbalanced-force ratio is below
it; friction during compaction again selects dense or loose.

**Layer-by-layer compaction with under-compaction** (:func:`layered_compaction`,
book 7.2.3): Jiang, Konrad & Leroueil's (2003) multi-layer method with Ladd's (1978)
criterion. Equal-mass layers, each compacted by the lid to the height
h_i = (H/L)[(i - 1) + (1 + U_i)], so every later stage has to compress the
(under-compacted) layers below it.

Host-side drivers around :func:`jaxdem.run`; everything inside a run is jit-compiled.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from ..contact.geometry import dot
from ..forces import interactions
from ..neighbours import NeighbourSearch, radii_changed
from ..simulate import SimState, System, init, reallocate, run, slot_history, wall_slot_history
from ..state import State
from .generate import solid_volume


@dataclasses.dataclass
class Compaction:
    """Outcome of :func:`expand_radii` / :func:`expand_to_stress`."""

    sim: SimState
    porosity: float
    unbalanced_force_ratio: float
    wall_stress: float  # mean normal stress on the walls [Pa] (compression positive)
    max_overlap_ratio: float  # largest delta / R_min of the pair
    factor: float  # radius multiplier applied to the input state

    @property
    def void_ratio(self) -> float:
        return self.porosity / (1.0 - self.porosity)


def _size_exponent(state) -> int:
    """3 for spheres (mass ~ r^3, also spheres in a 2D plane), 2 for disks of given thickness."""
    r = np.asarray(state.radius, float)
    disks = np.allclose(np.asarray(state.inertia), 0.5 * np.asarray(state.mass) * r**2, rtol=1e-6, atol=0.0)
    return 2 if disks else 3


def state_solid_volume(state) -> float:
    """Volume (spheres, also in a 2D plane) or area (2D disks) of a State's particles
    (:func:`jaxdem.specimen.generate.solid_volume` takes radii and a dimension)."""
    return solid_volume(state.radius, _size_exponent(state))


def _with_radii(sim, scaled: State):
    """``sim`` with the radii, masses and inertias of ``scaled``; the list rebuilt at the next step (its wall table
    and near part measured gaps with the old radii: :func:`jaxdem.neighbours.radii_changed`)."""
    state = sim.state.replace(radius=scaled.radius, mass=scaled.mass, inertia=scaled.inertia)
    return sim.replace(state=state, neighbours=radii_changed(sim.neighbours))


def _scaled(state, factor: float):
    """Radii times ``factor`` at constant density: mass ~ r^3 (spheres) or r^2 (disks), I ~ m r^2."""
    k = _size_exponent(state)
    return state.replace(radius=state.radius * factor, mass=state.mass * factor**k, inertia=state.inertia * factor ** (k + 2))


@jax.jit
def _measures(system, sim: SimState):
    state = sim.state
    inter = interactions(system, state, sim.neighbours.idx, slot_history(sim), wall_slot_history(sim), 0.0)
    pc = inter.particle
    contact = jnp.sqrt(dot(pc.force, pc.force))
    in_contact = pc.overlap > 0
    n_contacts = jnp.sum(in_contact)
    mean_contact = jnp.sum(jnp.where(in_contact, contact, 0.0)) / jnp.maximum(n_contacts, 1)
    free = ~state.driven
    mean_net = jnp.sum(jnp.where(free, jnp.sqrt(dot(state.force, state.force)), 0.0)) / jnp.maximum(jnp.sum(free), 1)
    ratio = jnp.where(n_contacts > 0, mean_net / jnp.maximum(mean_contact, 1e-300), jnp.inf)
    j = jnp.where(sim.neighbours.idx < state.count, sim.neighbours.idx, 0)
    r_pair = jnp.minimum(state.radius[:, None], state.radius[j])
    worst = jnp.max(jnp.where(in_contact, pc.overlap / r_pair, 0.0), initial=0.0)
    if inter.wall is not None:
        worst = jnp.maximum(worst, jnp.max(jnp.where(inter.wall.overlap > 0, inter.wall.overlap / state.radius[:, None], 0.0), initial=0.0))
    return ratio, worst, inter.wall_force


def _wall_stress(walls, wall_force, lower, upper) -> float:
    """Mean normal stress on the faces of an axis-aligned box [Pa], compression positive."""
    if walls is None or wall_force is None:
        return 0.0
    extent = np.asarray(upper, float) - np.asarray(lower, float)
    normal = np.asarray(walls.normal)
    force = np.asarray(wall_force)
    stresses = []
    for w in range(len(normal)):
        axis = int(np.argmax(np.abs(normal[w])))
        area = np.prod(np.delete(extent, axis))
        stresses.append(-float(force[w] @ normal[w]) / area)  # particles push against the inward normal
    return float(np.mean(stresses))


def _relax(system, sim, steps: int, freeze_every: int):
    for _ in range(max(1, steps // freeze_every)):
        sim, _ = run(system, sim, freeze_every)
        state = sim.state
        sim = sim.replace(state=state.replace(velocity=jnp.zeros_like(state.velocity), angular_velocity=jnp.zeros_like(state.angular_velocity)))
    return sim


def _report(system, sim, volume, lower, upper, factor) -> Compaction:
    ratio, worst, wall_force = _measures(system, sim)
    porosity = 1.0 - state_solid_volume(sim.state) / volume
    return Compaction(sim, porosity, float(ratio), _wall_stress(sim.state.walls, wall_force, lower, upper), float(worst), factor)


def _search(state, factor_max: float, search: NeighbourSearch | None, box) -> NeighbourSearch:
    if search is not None:
        return search
    return NeighbourSearch.for_particles(state.position, np.asarray(state.radius) * factor_max, box=box)


def _check_box(lower, upper, state):
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if lower.shape != (state.dim,) or upper.shape != (state.dim,) or not np.all(upper > lower):
        raise ValueError(f"lower/upper must be {state.dim} coordinates with upper > lower; got {lower}, {upper}")
    if state.walls is None:
        raise ValueError("radius expansion in a box needs the box walls on the state (jaxdem.box_walls(lower, upper))")
    return lower, upper


def expand_radii(system: System, state: State, lower, upper, porosity: float, stages: int = 10, relax_steps: int = 1000,
                 freeze_every: int = 50, settle_rounds: int = 20, ratio_tolerance: float = 1e-2,
                 search: NeighbourSearch | None = None) -> Compaction:
    """Grow the radii of ``state`` (in the rigid box ``lower``..``upper``) to the target ``porosity``.

    Args:
      system: laws, materials (the friction here is the compaction friction), dt, gravity (usually None).
      lower: box corner [m].
      upper: opposite box corner [m].
      state: a loose state inside the box, e.g. from :func:`jaxdem.specimen.generate.random_packing`,
        with ``walls=jaxdem.box_walls(lower, upper)``.
      porosity: target n in (0, 1); it must be below the state's current porosity.
      stages: growth steps (geometric in the radius factor).
      relax_steps: relaxation steps after each growth step.
      freeze_every: the kinetic-damping interval (velocities zeroed).
      settle_rounds: extra relaxation rounds (of ``relax_steps``) at the end ...
      ratio_tolerance: ... until the unbalanced-force ratio is below this.
      search: neighbour search (default: one sized for the final radii).
    Returns:
      a :class:`Compaction` with the relaxed state, porosity, unbalanced-force ratio, wall stress.
    """
    lower, upper = _check_box(lower, upper, state)
    volume = float(np.prod(upper - lower))
    current = 1.0 - state_solid_volume(state) / volume
    if not 0.0 < porosity < current:
        raise ValueError(f"porosity must be in (0, {current:.4f}) (the current porosity: expansion only densifies); got {porosity}")
    k = _size_exponent(state)
    final = ((1.0 - porosity) / (1.0 - current)) ** (1.0 / k)
    sim = init(system, state, _search(state, final, search, upper - lower), check=False)
    r0, m0, i0 = state.radius, state.mass, state.inertia
    for stage in range(1, stages + 1):
        s = final ** (stage / stages)
        scaled = _scaled(state.replace(radius=r0, mass=m0, inertia=i0), s)
        sim = _with_radii(sim, scaled)
        sim = _relax(system, sim, relax_steps, freeze_every)
    report = _report(system, sim, volume, lower, upper, final)
    for _ in range(settle_rounds):
        if report.unbalanced_force_ratio < ratio_tolerance:
            break
        sim = _relax(system, report.sim, relax_steps, freeze_every)
        report = _report(system, sim, volume, lower, upper, final)
    return report


def expand_to_stress(system: System, state: State, lower, upper, stress: float, rtol: float = 0.02, growth: float = 0.01,
                     relax_steps: int = 1000, freeze_every: int = 50, iterations: int = 20,
                     settle_rounds: int = 5, ratio_tolerance: float = 1e-2, search: NeighbourSearch | None = None) -> Compaction:
    """Grow the radii until the relaxed mean wall stress is ``stress`` [Pa] within ``rtol``.

    The radii grow by ``growth`` (relative) per step, each step relaxed, until the
    relaxed wall stress first exceeds the target; the factor is then bisected
    between the last two steps, each trial relaxed from the previous one (radii
    change by the bisection step only), so the stress is that of an equilibrated
    assembly.
    """
    lower, upper = _check_box(lower, upper, state)
    if not stress > 0:
        raise ValueError(f"stress must be > 0 Pa; got {stress}")
    if not 0 < growth < 0.1:
        raise ValueError(f"growth must be in (0, 0.1) (a relative radius increment per step); got {growth}")
    volume = float(np.prod(upper - lower))
    solid = state_solid_volume(state) / volume
    limit = (0.95 / solid) ** (1.0 / _size_exponent(state))  # a solid fraction of 0.95: beyond any packing
    sim = init(system, state, _search(state, limit, search, upper - lower), check=False)
    base = state

    def at(sim, factor):
        scaled = _scaled(base, factor)
        sim = _with_radii(sim, scaled)
        report = _report(system, _relax(system, sim, relax_steps, freeze_every), volume, lower, upper, factor)
        for _ in range(settle_rounds):  # judge the stress of an equilibrated assembly only
            if report.unbalanced_force_ratio < ratio_tolerance:
                break
            report = _report(system, _relax(system, report.sim, relax_steps, freeze_every), volume, lower, upper, factor)
        return report

    low, factor, report = 1.0, 1.0, None
    while True:  # grow until the target is passed
        factor = min(limit, factor * (1.0 + growth))
        report = at(sim if report is None else report.sim, factor)
        if report.wall_stress >= stress or factor >= limit:
            break
        low = factor
    high = factor
    for _ in range(iterations):
        if abs(report.wall_stress - stress) <= rtol * stress and report.unbalanced_force_ratio < ratio_tolerance:
            return report
        if report.wall_stress < stress:
            low = report.factor
        else:
            high = report.factor
        report = at(report.sim, 0.5 * (low + high))
    if abs(report.wall_stress - stress) <= rtol * stress and report.unbalanced_force_ratio < ratio_tolerance:
        return report
    raise RuntimeError(f"expand_to_stress did not reach {stress:g} Pa within {rtol:.0%} in {iterations} bisection steps "
                       f"(last: {report.wall_stress:g} Pa at factor {report.factor:.6f}, unbalanced-force ratio "
                       f"{report.unbalanced_force_ratio:.3g}); increase relax_steps or iterations")


def deposit(system: System, state: State, layers: int = 4, interval_steps: int = 2000, settle_steps: int = 20000,
            search: NeighbourSearch | None = None, kinetic_tolerance: float = 1e-6, chunk_steps: int = 1000):
    """Pluviate ``state`` (particles above a container given by ``state.walls``) under gravity.

    The particles are released in ``layers`` batches from the lowest up, one every
    ``interval_steps``; then the run continues until the kinetic energy per unit
    weight-height (KE / (m g d_mean)) falls below ``kinetic_tolerance`` or
    ``settle_steps`` have passed.

    Returns:
      the final :class:`~jaxdem.simulate.SimState`.
    """
    if system.gravity is None:
        raise ValueError("deposition needs System.gravity")
    if layers < 1:
        raise ValueError(f"layers must be >= 1; got {layers}")
    up = -np.asarray(system.gravity, float) / np.linalg.norm(np.asarray(system.gravity, float))
    height = np.asarray(state.position) @ up
    edges = np.quantile(height, np.linspace(0, 1, layers + 1))
    batch = np.clip(np.searchsorted(edges, height, side="right") - 1, 0, layers - 1)
    held = state.replace(driven=jnp.asarray(batch > 0), velocity=jnp.zeros_like(state.velocity))
    sim = init(system, held, search, check=False)
    for k in range(1, layers):
        sim, _ = run(system, sim, interval_steps)
        sim = sim.replace(state=sim.state.replace(driven=jnp.asarray(batch > k)))
    g = float(np.linalg.norm(np.asarray(system.gravity)))
    scale = float(np.sum(np.asarray(state.mass)) * g * 2 * np.mean(np.asarray(state.radius)))
    for _ in range(max(1, settle_steps // chunk_steps)):
        sim, _ = run(system, sim, chunk_steps)
        ke = 0.5 * float(jnp.sum(sim.state.mass[:, None] * sim.state.velocity**2))
        if ke / scale < kinetic_tolerance:
            break
    return sim


@dataclasses.dataclass
class Layered:
    """Outcome of :func:`layered_compaction`: the final state and each layer's porosity."""

    sim: SimState
    layer_tops: np.ndarray  # (L,) final height of each layer's top, i H / L [m]
    targets: np.ndarray  # (L,) porosity layer i is compacted to if the layers below are at their final thickness
    porosity: np.ndarray  # (L,) porosity of each final slab at the end (particle volume in the slab / slab volume)
    under_compaction: np.ndarray = None  # (L,) U_i of each layer
    lid_heights: np.ndarray = None  # (L,) the lid height each layer is compacted to, (H / L)(i - 1 + 1 + U_i) [m]
    profiles: np.ndarray = None  # (L, L) porosity of the final slabs after each layer's stage (row k: after layer k + 1; NaN above the lid)
    lid_stress: np.ndarray = None  # (L,) lid stress at the end of each stage's relaxation [Pa] (2D: force per length [N/m])
    unbalanced_force_ratio: np.ndarray = None  # (L,) at the end of each stage's relaxation
    inertial_number: np.ndarray = None  # (L,) I = (v / h_i) d_mean sqrt(rho / p) as the lid arrives at h_i (2D: rho per solid area, p per length)


def slab_porosity(state, edges, axis: int = -1, area: float = 1.0) -> np.ndarray:
    """Porosity of the slabs between consecutive ``edges`` along ``axis``; each particle is split
    exactly between the slabs it crosses (spherical caps in 3D, circular segments of disks in 2D).

    ``area`` is the slab's cross-section: an area in 3D, a width in 2D."""
    x = np.asarray(state.position)[:, axis]
    r = np.asarray(state.radius)
    dim = np.asarray(state.position).shape[1]
    edges = np.asarray(edges, float)

    def below(h):  # the part of each particle below the plane (line) at height h
        a = np.clip(h - (x - r), 0.0, 2 * r)
        if dim == 2:  # circular segment of height a: r^2 acos((r - a)/r) - (r - a) sqrt(2 r a - a^2)
            return r**2 * np.arccos(np.clip((r - a) / r, -1.0, 1.0)) - (r - a) * np.sqrt(np.maximum(2 * r * a - a**2, 0.0))
        return np.pi * a**2 * (3 * r - a) / 3.0  # spherical cap

    solid = np.array([np.sum(below(hi) - below(lo)) for lo, hi in itertools.pairwise(edges)])
    return 1.0 - solid / (area * np.diff(edges))


def under_compaction_heights(height: float, layers: int, under_compaction, under_compaction_top: float = 0.0):
    """Ladd's (1978) under-compaction criterion as Jiang et al. (2003) apply it: U_i and the lid heights.

        U_i = U_1 - (U_1 - U_L) (i - 1) / (L - 1),        h_i = (H / L) [(i - 1) + (1 + U_i)],

    i = 1..L from the bottom: layer i (of equal mass, 1 / L of the specimen) is compacted to
    the height h_i, i.e. to a thickness (1 + U_i) H / L if the layers below already had their
    final thickness H / L. ``under_compaction`` may also be a sequence of L values U_i (a
    non-linear criterion). Returns ``(U, h)``, two (L,) arrays.
    """
    if layers < 2:
        raise ValueError(f"layers must be >= 2; got {layers}")
    if np.ndim(under_compaction) == 0:
        u1 = float(under_compaction)
        u = u1 - (u1 - float(under_compaction_top)) * np.arange(layers) / (layers - 1)
    else:
        u = np.asarray(under_compaction, float)
        if u.shape != (layers,):
            raise ValueError(f"under_compaction must be a number U_1 or {layers} values U_i (one per layer); got shape {u.shape}")
    if not np.all(np.isfinite(u) & (u > -1) & (u < 1)):
        raise ValueError(f"under-compaction ratios U_i must be in (-1, 1); got {u}")
    return u, height / layers * (np.arange(layers) + 1 + u)


def layered_compaction(key, size, materials, model, width, height: float, layers: int, porosity: float,
                       under_compaction=0.0, dt: float = 1e-5, lid_speed: float = 0.2,
                       relax_steps: int = 1000, freeze_every: int = 50, under_compaction_top: float = 0.0,
                       unload_steps: int | None = None, particles_per_layer: int | None = None) -> Layered:
    """Jiang et al.'s multi-layer under-compaction method (UCM, book 7.2.3) in a rigid box.

    The specimen (final height H, target porosity n_p) is built in L layers of equal
    mass: each holds the particles of a slab H / L at porosity n_p. Layer i is generated
    loose (RSA) above the layers already placed and compacted by the lid, moving at
    ``lid_speed``, to the height (Ladd 1978; :func:`under_compaction_heights`)

        h_i = (H / L) [(i - 1) + (1 + U_i)],    U_i = U_1 - (U_1 - U_L) (i - 1) / (L - 1),

    then relaxed with the lid held there (kinetic damping, see :func:`expand_radii`).
    The lid then lifts for the next layer and the stack rebounds (``unload_steps``).
    The lid pushes on the whole stack: since h_i - h_(i-1) = (1 + U_i - U_(i-1)) H / L
    < H / L when U decreases upwards, each later layer can reach its own target only
    by compressing the layers below, which were left looser (U_i > 0) for that purpose;
    the last layer (U_L = 0) brings the lid to H, so the mean porosity of the
    specimen is n_p exactly. ``U_1 = 0`` is plain layer-by-layer compaction (every
    layer to its final slab top i H / L). No gravity (the lid does the work).

    Args:
      key: ``jax.random`` key (sizes and positions).
      size: a size distribution from :mod:`jaxdem.specimen.psd`.
      materials: the compaction materials (the friction here is the compaction friction);
        model: the contact model.
      width: (dim - 1,) horizontal extent of the box [m] (its lower corner is the origin):
        two numbers for spheres in 3D, one for disks in 2D (porosity = area fraction).
      height: final height H [m]; layers: L; porosity: the target n_p.
      under_compaction: U_1, the under-compaction ratio of the bottom layer, or L values
        U_i (a non-linear criterion, as Jiang et al. 2003 recommend); choose it by a scan
        (docs/specimens.md: 2D disks, 5 layers).
      under_compaction_top: U_L (0, as in Ladd 1978 and Jiang et al. 2003).
      unload_steps: relaxation after lifting the lid, before the next layer is placed
        (default ``relax_steps // 2``).
      particles_per_layer: ``None`` (default): sizes are drawn until the layer's solid
        is reached (to within half a particle) and then scaled by a common factor (within
        half a particle's share) to hold it exactly. A number M: exactly M sizes per layer,
        scaled by one common factor to the layer's solid (the factor scatters by about
        CV(r^dim) / (dim sqrt(M)), a few per cent); every seed then has the same particle
        counts, so one compilation serves them all.
    Returns:
      :class:`Layered`; ``profiles`` records the final-slab porosities after every stage
      (the densification of the lower layers by the later compaction).
    References:
      Jiang, Konrad & Leroueil (2003) Computers and Geotechnics 30:579-597;
      Ladd (1978) Geotechnical Testing Journal 1(1):16-23.
    """
    from ..simulate import System
    from ..state import State, box_walls
    from .generate import Box, random_packing

    width = np.atleast_1d(np.asarray(width, float))
    dim = width.size + 1
    if not 0 < porosity < 1:
        raise ValueError(f"porosity must be in (0, 1); got {porosity}")
    if not lid_speed > 0:
        raise ValueError(f"lid_speed must be > 0 m/s; got {lid_speed}")
    if particles_per_layer is not None and particles_per_layer < 1:
        raise ValueError(f"particles_per_layer must be None or >= 1; got {particles_per_layer}")
    u, lid_heights = under_compaction_heights(height, layers, under_compaction, under_compaction_top)
    if np.any(np.diff(lid_heights) <= 0):
        raise ValueError(f"the lid heights h_i must increase layer by layer; got {lid_heights} (U_i decreases too fast)")
    area = float(np.prod(width))
    tops = height * np.arange(1, layers + 1) / layers
    targets = 1.0 - (1.0 - porosity) / (1.0 + u)
    need = (1 - porosity) * area * height / layers  # equal mass: the solid of one final slab
    loose_fraction = 0.4 if dim == 2 else 0.25  # RSA solid fraction of a new layer (2D RSA jams at 0.547, 3D at 0.38)
    unload = relax_steps // 2 if unload_steps is None else int(unload_steps)
    system = System(model=model, materials=materials, dt=jnp.asarray(dt))
    box = list(width) + [height * (1 + 1.5 / (loose_fraction * layers))]  # above the highest RSA region (static: one box)
    pos, rad = np.zeros((0, dim)), np.zeros(0)
    profiles = np.full((layers, layers), np.nan)
    stress, ratio, inertial = np.zeros(layers), np.zeros(layers), np.zeros(layers)
    sim, top_wall = None, 2 * dim - 1
    capacity = 16 if dim == 2 else 40  # neighbour slots per particle (more if a stage needs them)
    for i in range(layers):
        key, k_size, k_pos = jax.random.split(key, 3)
        if particles_per_layer is None:
            new = np.zeros(0)
            while solid_volume(new, dim) < need:  # draw sizes until the layer's solid volume (area) is reached
                k_size, sub = jax.random.split(k_size)
                new = np.concatenate([new, size.sample(sub, 64)])
            cum = np.cumsum(np.array([solid_volume(r, dim) for r in new]))
            count = int(np.searchsorted(cum, need)) + 1  # the first count reaching the layer's solid, or one fewer if nearer
            count -= int(count > 1 and need - cum[count - 2] < cum[count - 1] - need)
            new = new[:count]
        else:
            new = np.asarray(size.sample(k_size, particles_per_layer), float)
        new = new * (need / solid_volume(new, dim)) ** (1.0 / dim)  # one common factor: every layer holds the same solid exactly
        start = (pos[:, -1] + rad).max() if len(rad) else 0.0
        loose = need / (loose_fraction * area)
        region = Box(tuple([0.0] * (dim - 1) + [start]), tuple(list(width) + [start + loose]))
        placed = random_packing(k_pos, new, region)
        pos, rad = np.concatenate([pos, placed]), np.concatenate([rad, new])
        lid = start + loose
        state = State.create(pos, rad, materials, walls=box_walls([0.0] * dim, list(width) + [lid]))
        search = NeighbourSearch.for_particles(pos, rad, box=box)
        sim = init(system, state, search, check=i == 0)
        # one list width for every stage and seed (one compilation per N), the pair and wall tables at their
        # largest size (never full: no overflow re-runs)
        sim = reallocate(sim, max(capacity - sim.neighbours.idx.shape[1], 0), extra_pairs=10 * capacity * state.count,
                         extra_walls=10 * state.count * state.walls.count)
        w = sim.state.walls  # the lid moves down at lid_speed to h_i, in chunks of freeze_every steps (one compiled chunk)
        sim = sim.replace(state=sim.state.replace(walls=w.replace(velocity=w.velocity.at[top_wall, -1].set(-lid_speed))))
        chunks = int(np.ceil((lid - lid_heights[i]) / (lid_speed * dt * freeze_every)))
        for _ in range(max(chunks - 1, 0)):
            sim, _ = run(system, sim, freeze_every)
        w = sim.state.walls  # the last chunk is cut at h_i: hold the lid exactly there
        sim = sim.replace(state=sim.state.replace(walls=w.replace(velocity=jnp.zeros_like(w.velocity), point=w.point.at[top_wall, -1].set(lid_heights[i]))))
        _, _, wall_force = _measures(system, sim)
        p_arrival = max(float(np.asarray(wall_force)[top_wall, -1]), 0.0) / area  # the particles push the lid up
        rho = float(np.sum(np.asarray(sim.state.mass))) / solid_volume(rad, dim)  # mass per solid volume (per solid area in 2D)
        d_mean = 2 * float(np.mean(rad))
        inertial[i] = lid_speed / lid_heights[i] * d_mean * np.sqrt(rho / p_arrival) if p_arrival > 0 else np.inf
        sim = _relax(system, sim, relax_steps, freeze_every)
        r_i, _, wall_force = _measures(system, sim)
        ratio[i] = float(r_i)
        stress[i] = float(np.asarray(wall_force)[top_wall, -1]) / area
        profiles[i, : i + 1] = slab_porosity(sim.state, np.concatenate([[0.0], tops[: i + 1]]), area=area)
        if i < layers - 1:  # lift the lid (unload) and let the stack rebound before the next layer is placed
            w = sim.state.walls
            sim = sim.replace(state=sim.state.replace(walls=w.replace(point=w.point.at[top_wall, -1].set(box[-1]))))
            sim = _relax(system, sim, unload, freeze_every)
        pos = np.asarray(sim.state.position)
    edges = np.concatenate([[0.0], tops])
    return Layered(sim, tops, targets, slab_porosity(sim.state, edges, area=area), u, lid_heights, profiles, stress, ratio, inertial)


@dataclasses.dataclass
class PeriodicCompaction:
    """Outcome of :func:`compact_periodic`."""

    lab: object  # the jaxdem.lab.LabState, ready for a lab test (drained_triaxial, ...)
    stress: np.ndarray  # (dim, dim) Love-Weber stress of the cell [Pa], compression positive
    porosity: float
    coordination: float  # 2 contacts / N
    unbalanced_force_ratio: float
    steps: int  # steps the compaction took

    @property
    def sim(self) -> SimState:
        return self.lab.sim

    @property
    def mean_stress(self) -> float:
        return float(np.trace(self.stress) / self.stress.shape[0])

    @property
    def void_ratio(self) -> float:
        return self.porosity / (1.0 - self.porosity)


def compact_periodic(system: System, state: State, stress: float, friction: float | None = None, damping: float | None = 0.2,
                     strain_per_step: float = 1e-5, tolerance: float = 0.01, record_every: int = 500, max_steps: int = 500_000,
                     search: NeighbourSearch | None = None) -> PeriodicCompaction:
    """Compact a periodic specimen isotropically to the mean stress ``stress`` [Pa] by shrinking its cell.

    Args:
      system: the scene's laws, materials and dt.
      state: a ``State`` with a periodic ``cell`` (e.g. from
        :func:`jaxdem.specimen.random_packing` in ``Box(..., periodic=True)``).
      friction: inter-particle friction during compaction only (0 -> dense, the
        physical value or more -> loose); ``None`` keeps the material's.
      damping: Cundall local damping coefficient used while compacting (``None``: the system's own).
      strain_per_step: the largest cell strain increment per step (the servo's rate limit).
      tolerance: relative stress tolerance on every axis and the unbalanced-force ratio limit.
        The servo controls the normal stresses (the cell stays a box); the
        shear stresses of a small random specimen are what its fabric gives
        (about 10 % of p at 60 spheres).
    Returns:
      :class:`PeriodicCompaction`; ``.lab`` continues into any test of :mod:`jaxdem.lab.scenes`.
    Raises:
      RuntimeError: not in equilibrium at the target after ``max_steps``.
    """
    from ..damping import LocalDamping
    from ..lab.runner import begin
    from ..lab.scenes import DENSE_FRACTION, consolidate

    if state.cell is None:
        raise ValueError("compact_periodic needs a periodic State.cell (State.create(..., cell=jaxdem.Cell.create(sides))); "
                         "for a wall box use expand_to_stress")
    if not np.isfinite(stress) or stress <= 0:
        raise ValueError(f"stress must be a finite target mean stress > 0 Pa; got {stress}")
    if not 0 < strain_per_step < 0.01:
        raise ValueError(f"strain_per_step must be in (0, 0.01); got {strain_per_step}")
    if damping is not None:
        system = system.replace(damping=LocalDamping(damping))
    if search is None:
        search = NeighbourSearch.for_particles(state.position, state.radius, cell=state.cell, capacity_multiplier=1.5,
                                               dense_fraction=DENSE_FRACTION[state.dim])  # sized for the compacted state
    lab = begin(system, init(system, state, search))
    lab, rec = consolidate(system, lab, stress, friction=friction, max_rate=strain_per_step / float(system.dt),
                           record_every=record_every, max_steps=max_steps, tolerance=tolerance)

    final = lab.sim.state
    volume = abs(float(np.linalg.det(np.asarray(final.cell.shape))))  # area in 2D: porosity is the area fraction of voids
    return PeriodicCompaction(
        lab=lab, stress=np.asarray(rec["stress"][-1]), porosity=1.0 - solid_volume(final.radius, final.dim) / volume,
        coordination=2.0 * float(rec["contacts"][-1]) / final.count, unbalanced_force_ratio=float(rec["unbalanced"][-1]),
        steps=len(rec["time"]) * record_every,
    )
