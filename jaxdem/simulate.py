"""The time step and the runner.

A step (velocity Verlet, O'Sullivan 2011 eqs. 2.7-2.11, in the form
LIGGGHTS' ``nve/sphere`` uses) reads as its phases:

1. half kick: v += dt/2 F/m, w += dt/2 T/I          (:mod:`jaxdem.integrate`)
2. drift: x += dt v; moving walls advance
3. neighbour list update (jax-md; rebuild inside jit when a particle moved
   skin/2) and remap of the contact history on rebuild (:mod:`jaxdem.neighbours`)
4. forces and torques at the new positions with the half-step velocities;
   the tangential springs advance by v_t dt                 (:mod:`jaxdem.forces`)
5. half kick with the new forces
6. energy ledger (if tracked) and error flags

``step`` is pure and jit-able; :func:`run` drives it in ``lax.scan`` chunks on
the host, records every ``record_every`` steps, checks the error flags after
each chunk, and on neighbour-list overflow reallocates and re-runs the chunk.
"""

from __future__ import annotations

import dataclasses
import logging
from functools import partial
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import compensated
from . import neighbours as nl
from ._pytree import pytree_dataclass, static_field
from ._validate import count as _count, require_finite
from .contact.model import ContactModel
from .damping import validate as damping_validate
from .errors import EXCESSIVE_OVERLAP, NEIGHBOUR_OVERFLOW, NON_FINITE, RUNAWAY_SPIN, UNSTABLE_STEP, SimulationError
from .forces import Interactions, compact_pairs, interactions, listed_pairs, listed_wall_pairs, particle_pairs, wall_pairs
from .integrate import drift, half_kick
from .materials import Materials
from .state import State, overlaps
from .timestep import check_step

log = logging.getLogger("jaxdem")

#: a contact whose overlap exceeds this fraction of the smaller radius raises an error
MAX_OVERLAP_RATIO = 0.5
#: a particle that turns more than this many radians in one step raises an error: its surface slips |omega| R dt
#: per step, more than a contact patch of radius sqrt(R delta) ~ 0.1 R at delta / R ~ 1e-2, so the tangential
#: history is not resolved (the float32 settle of 2026-12-12 spun particles at 1e4-1e5 rad/s, dt = 1e-5 s,
#: unnoticed by the other checks; docs/performance.md)
MAX_ROTATION_PER_STEP = 0.1


@pytree_dataclass
class System:
    """Everything about a scene that is not its state: laws, materials, dt, gravity.

    All numbers are array leaves (``jax.grad`` reaches E, mu, e, dt, g ...);
    ``gravity=None`` and ``track_energy=False`` compile none of their code.

    Attributes:
      model: the contact model, e.g. ``ContactModel(Hertz(), Mindlin())``.
      materials: material table.
      dt: time step [s].
      gravity: (dim,) acceleration [m/s^2] or ``None``.
      applied_force: (N, dim) constant external force on each particle [N], or ``None``.
      track_energy: accumulate the work of dashpots, sliding and boundaries.
      damping: :class:`~jaxdem.damping.LocalDamping`,
        :class:`~jaxdem.damping.ViscousDamping` or ``None`` (quasi-static runs).
      bonds: :class:`~jaxdem.bonds.ParallelBond`, :class:`~jaxdem.bonds.ContactBond`
        or ``None``; the bonded pairs and their state are the SimState's ``bonds``.
    """

    model: ContactModel
    materials: Materials
    dt: Array
    gravity: Array | None = None
    applied_force: Array | None = None
    track_energy: bool = static_field(default=False)
    damping: Any = None
    bonds: Any = None


@pytree_dataclass
class Ledger:
    """Cumulative work [J] since the start of the run (all scalars).

    Each field includes the whole work dt F_k . v_k of the latest force
    evaluation, of which only half has reached the kinetic energy when the
    step ends (the other half arrives with the next step's first half kick);
    ``last`` keeps that latest increment so :func:`jaxdem.energies` can report
    the balance at whole steps to O(dt^2) instead of O(dt).
    """

    normal_damping: Array  # dissipated by normal dashpots
    tangential_damping: Array  # dissipated by tangential dashpots
    tangential_spring_work: Array  # done on the tangential springs (stored + slid)
    boundary_work: Array  # done on the particles by moving walls, driven particles and applied forces
    last: Array  # (4,) the latest step's increments of the four fields above

    @classmethod
    def zero(cls, dtype=float) -> "Ledger":
        z = jnp.zeros((), dtype)
        return cls(z, z, z, z, jnp.zeros(4, dtype))

    def at_whole_step(self) -> tuple[Array, Array, Array, Array]:
        """The four fields with the half of the latest increment not yet in the kinetic energy removed."""
        h = 0.5 * self.last
        return self.normal_damping - h[0], self.tangential_damping - h[1], self.tangential_spring_work - h[2], self.boundary_work - h[3]


@pytree_dataclass
class SimState:
    """The carry of the time loop."""

    state: State
    neighbours: Any  # jax_md.partition.NeighborList or neighbours.AllPairs
    history: Array  # contact history (H = model.history_width(dim), dim for Hertz-Mindlin): (P, H) per listed pair when the
    # contacts are evaluated once per pair (forces.compact_pairs), else (N, K, H) per neighbour slot; slot_history(sim) views it per slot
    wall_history: Array | None  # (Q, H) per WallTable entry when the list has one, else (N, W, H); wall_slot_history(sim) views it per pair
    wall_force: Array | None  # (W, dim) force of the particles on each wall
    time: Array
    step: Array
    ledger: Ledger | None
    error: Array  # int32 bit set of jaxdem.errors codes
    error_step: Array  # first step at which an error bit was set (-1: none)
    error_particle: Array  # a particle that set it at that step (-1: none, or only the neighbour list overflowed)
    search: nl.NeighbourSearch | None = static_field(default=None)  # host-side builder, for reallocation
    bonds: Any = None  # jaxdem.bonds.BondState (bonded pairs and their forces), or None


def init(system: System, state: State, search: nl.NeighbourSearch | None = None, check: bool = True, bonds=None) -> SimState:
    """Allocate the neighbour list and contact history and evaluate the initial forces.

    Validates the state and refuses a dt above the stable limit
    (:func:`jaxdem.timestep.check_step`); reports initial overlaps in the log.
    ``bonds`` (a :class:`~jaxdem.bonds.BondState`) goes with a ``System.bonds`` law.
    """
    if (bonds is None) != (system.bonds is None):
        raise ValueError("bonds: pass init(..., bonds=BondState.create(pairs, dim)) exactly when System.bonds is a bond law")
    if bonds is not None:
        if not system.model.needs_rotation:
            raise ValueError("bonds need a contact model that integrates rotation (give it a tangential or rolling law)")
        if system.track_energy:
            raise ValueError("track_energy=True is not supported yet with bonds (the bond springs are not booked in the energy ledger)")
        if bonds.count and (int(np.max(np.asarray(bonds.pairs))) >= state.count or int(np.min(np.asarray(bonds.pairs))) < 0):
            raise ValueError(f"bonds.pairs must index particles in [0, {state.count})")
        if check:
            system.bonds.validate()
    if system.applied_force is not None and jnp.shape(system.applied_force) != state.position.shape:
        raise ValueError(f"System.applied_force must have the shape of the positions {state.position.shape}; got {jnp.shape(system.applied_force)}")
    if system.gravity is not None and jnp.shape(system.gravity) != (state.dim,):
        raise ValueError(f"System.gravity must have shape ({state.dim},); got {jnp.shape(system.gravity)}")
    if jnp.ndim(system.dt) != 0:
        raise ValueError(f"System.dt must be a number (one time step); got shape {jnp.shape(system.dt)}")
    if check:
        for name, value in (("System.gravity", system.gravity), ("System.applied_force", system.applied_force)):
            if value is not None:
                require_finite(name, value)
    damping_validate(system.damping)
    if system.track_energy and (system.damping is not None or state.cell is not None):
        raise ValueError("track_energy=True cannot be combined with System.damping or a periodic State.cell (their work is not booked)")
    if system.track_energy and not system.model.is_core(state.dim):
        laws = ", ".join(type(law).__name__ for law in system.model.laws)
        raise ValueError(f"track_energy=True is not supported yet for this contact model ({laws}): the energy ledger books only "
                         "Hertz/linear normal and Mindlin/linear-Coulomb tangential laws, not rolling torques or hysteretic laws")
    if check:
        system.model.validate()
        state.validate()
        system.materials.validate()
        check_step(float(system.dt), system, state, bonds)
        state = compensate_if_needed(state)
        check_resolution(state)
        count, worst = overlaps(state)
        if count:
            log.warning("initial state has %d overlapping pairs; largest overlap delta/R = %.3g", count, worst)
    if search is None:
        search = nl.NeighbourSearch.for_particles(state.position, state.radius, cell=state.cell)
    if search.periodic != (state.cell is not None) and not search.brute_force:
        raise ValueError("the NeighbourSearch must be built with cell=state.cell for a periodic state (and without one otherwise)")
    nbrs = search.allocate(state.position, cell=state.cell, walls=state.walls, radius=state.radius)
    dim = state.dim
    width = system.model.history_width(dim)  # dim for Hertz/linear x Mindlin/Coulomb (contact.model)
    pairs = nl.pairs_of(nbrs)
    compact = compact_pairs(system, state, pairs)
    if not compact:  # a model evaluated per slot reads neither the table's order nor a per-pair history
        nbrs = nl.without_near_part(nbrs)
    rows = (pairs.capacity,) if compact else nbrs.idx.shape  # the layout: see SimState.history
    history = jnp.zeros(rows + (width,), state.position.dtype)
    table = nl.walls_of(nbrs)
    wall_rows = None if state.walls is None else (table.capacity,) if table is not None else (state.count, state.walls.count)
    wall_history = None if wall_rows is None else jnp.zeros(wall_rows + (width,), state.position.dtype)
    sim = SimState(
        state, nbrs, history, wall_history, None, jnp.zeros((), state.position.dtype), jnp.zeros((), jnp.int32),
        Ledger.zero(state.position.dtype) if system.track_energy else None, jnp.zeros((), jnp.int32), -jnp.ones((), jnp.int32),
        -jnp.ones((), jnp.int32), search, bonds,
    )
    return _refresh(system, sim)


def wall_slot_history(sim: SimState) -> Array | None:
    """The wall-contact history of ``sim`` per particle-wall pair, (N, W, H), whichever layout it is stored in."""
    if sim.wall_history is None:
        return None
    return nl.wall_slot_history(nl.walls_of(sim.neighbours), sim.wall_history)


def slot_history(sim: SimState) -> Array:
    """The contact history of ``sim`` per neighbour slot, (N, K, H), whichever layout it is stored in (``SimState.history``).

    Slot (i, k) holds contact (i, idx[i, k]) seen from i; empty slots are zero.
    """
    return nl.slot_history(nl.pairs_of(sim.neighbours), sim.history)


MAX_RESOLUTION_RATIO = compensated.MAX_RESOLUTION_RATIO
COMPENSATED_RESOLUTION_RATIO = compensated.COMPENSATED_RESOLUTION_RATIO


def compensate_if_needed(state: State) -> State:
    """``state`` with compensated positions (:func:`jaxdem.compensated.enable`) where its coordinates' spacing
    exceeds :data:`MAX_RESOLUTION_RATIO` R_min and the scene allows them (free space, no clumps); else unchanged."""
    if state.position_residual is not None or state.cell is not None or state.clumps is not None:
        return state
    if not compensated.needed(state):
        return state
    extent, spacing, r_min = compensated.resolution(state)
    log.info("%s coordinates reach |x| = %.3g m (spacing %.3g m = %.2g R_min): compensated positions switched on "
             "(jaxdem.compensated)", np.dtype(state.position.dtype).name, extent, spacing, spacing / r_min)
    return compensated.enable(state)


def check_resolution(state: State) -> None:
    """Refuse coordinates whose float spacing is too coarse for the smallest particle.

    A contact's overlap is a difference of coordinates: at |x| the float spacing
    is eps |x| (float32: eps = 1.2e-7), so far from the origin a step's motion
    and a contact's overlap are lost to round-off (a 0.1 m/s impact at |x| = 1 m
    never happens in float32 at dt = 1e-7 s, shared/NOTES.md). Plain coordinates
    are refused where spacing(max |x|) > :data:`MAX_RESOLUTION_RATIO` R_min, i.e. in
    float32 a scene larger than about 80 R_min from the origin (float64 allows
    4.5e10 R_min); compensated ones (:mod:`jaxdem.compensated`, which ``init``
    switches on beyond that in free space) where it exceeds
    :data:`COMPENSATED_RESOLUTION_RATIO` R_min, about 8,000 R_min in float32.
    """
    dtype = state.position.dtype
    extent, spacing, r_min = compensated.resolution(state)
    ratio = MAX_RESOLUTION_RATIO if state.position_residual is None else COMPENSATED_RESOLUTION_RATIO
    if spacing > ratio * r_min:
        if state.position_residual is not None:
            how = "compensated positions (jaxdem.compensated) reach that far"
        elif state.cell is not None or state.clumps is not None:
            how = "compensated positions, which reach farther, are not available with a periodic cell or clumps"
        else:
            how = "these coordinates are not compensated (jaxdem.compensated)"
        raise ValueError(
            f"State.position: {np.dtype(dtype).name} coordinates reach |x| = {extent:.3g} m, where their spacing "
            f"({spacing:.3g} m) exceeds {ratio:g} of the smallest radius ({r_min:.3g} m): overlaps and small steps "
            f"would be lost to round-off ({how}). Use float64 (jax_enable_x64) or move the scene's origin into it "
            f"(|x| <= {ratio * r_min / np.finfo(dtype).eps:.3g} m)"
        )


@jax.jit
def _refresh(system: System, sim: SimState) -> SimState:
    """Recompute forces at the current state without advancing the history."""
    inter = interactions(system, sim.state, sim.neighbours.idx, sim.history, wall_slot_history(sim), 0.0, sim.bonds, nl.pairs_of(sim.neighbours))
    state = sim.state.replace(force=inter.force, torque=_torque(system, sim.state, inter))
    return sim.replace(state=state, wall_force=inter.wall_force)


def _torque(system, state, inter: Interactions):
    return inter.torque if system.model.needs_rotation else state.torque


def step(system: System, sim: SimState) -> SimState:
    """Advance one time step (pure; see the module docstring for the phases)."""
    return advance(system, sim)[0]


def _drifted(system: System, sim: SimState) -> State:
    """The state after the first half kick and the drift of a step (positions x_{k+1}, velocities v_{k+1/2})."""
    rotation = system.model.needs_rotation
    return drift(half_kick(sim.state, system.dt, rotation), system.dt, rotation)


def advance(system: System, sim: SimState, list_update: str = "auto") -> tuple[SimState, Interactions]:
    """:func:`step`, also returning the step's :class:`~jaxdem.forces.Interactions` (for measurements).

    ``list_update``: ``"auto"`` rebuilds the neighbour list inside the step when it is stale (one conditional,
    :func:`neighbours.update`, which also orders a near part);
    ``"keep"`` and ``"rebuild"`` (non-periodic cell lists only, :func:`neighbours.split_update`) skip the
    test and keep or rebuild it, for a runner that takes the decision outside the step (:func:`_chunk`).
    """
    dt = system.dt
    rotation = system.model.needs_rotation
    state = _drifted(system, sim)
    wall_history = sim.wall_history
    compact_walls = wall_history is not None and nl.per_pair(wall_history)
    if list_update == "keep":
        nbrs, history = sim.neighbours, sim.history
    elif list_update == "rebuild":
        nbrs, history = nl.rebuild(sim.neighbours, state.position, sim.history, state.walls, state.radius)
        if compact_walls:
            wall_history = nl.carry_wall_history(nl.walls_of(sim.neighbours), nl.walls_of(nbrs), wall_history)
    else:
        if state.cell is None:
            nbrs, history = nl.update(sim.neighbours, state.position, sim.history, state.walls, state.radius)
        else:
            reach = sim.search.cutoff + sim.search.skin
            nbrs, history = nl.update_periodic(sim.neighbours, state.position, sim.history, state.cell, reach, sim.search.skin,
                                               state.walls, state.radius)
        if compact_walls:  # per wall-table entry: moved when the rebuilt table differs
            old, new = nl.walls_of(sim.neighbours), nl.walls_of(nbrs)
            wall_history = jax.lax.cond(nl.wall_table_changed(old, new), lambda h: nl.carry_wall_history(old, new, h), lambda h: h,
                                        wall_history)
    inter = interactions(system, state, nbrs.idx, history, wall_history, dt, sim.bonds, nl.pairs_of(nbrs), nl.walls_of(nbrs),
                         _pair_alarm(state, dt))
    state = state.replace(force=inter.force, torque=_torque(system, state, inter))
    state = half_kick(state, dt, rotation)
    ledger = sim.ledger
    if system.track_energy:
        ledger = _account(system, ledger, state, nbrs, inter, dt)
    error, particle = _errors(state, nbrs, inter, dt)
    first = (sim.error == 0) & (error != 0)
    return SimState(
        state, nbrs, inter.history, inter.wall_history, inter.wall_force, sim.time + dt, sim.step + 1, ledger,
        sim.error | error, jnp.where(first, sim.step + 1, sim.error_step), jnp.where(first, particle, sim.error_particle),
        sim.search, inter.bonds,
    ), inter


def _account(system: System, ledger: Ledger, state: State, nbrs, inter: Interactions, dt) -> Ledger:
    """Add this step's dissipated and boundary work.

    In velocity Verlet a force F_k evaluated at step k does exactly the work
    dt F_k . v_k on the kinetic energy, with v_k the *full-step* velocity (the
    half kicks on either side average to it). So each dashpot's dissipation is
    dt F_damp . v_rel(k), with the contact-point relative velocity recomputed
    from the velocities at the end of the step. Particle pairs appear twice
    in the (N, K) slots (weight 1/2), once in a pair table.
    """
    idx = nbrs.idx
    def works(out, vel, weight):
        power = lambda f: weight * dt * jnp.sum(f * vel)
        return power(out.normal_damping_force), power(out.tangential_damping_force), power(out.tangential_spring_force)

    if inter.pairs is not None:  # once per listed pair (the same sums, each pair once)
        v = listed_pairs(system, state, idx, nbrs.pairs.slot)[0].velocity
        nd, td, ts = works(inter.pairs.output, v, -1.0)
    else:
        v = particle_pairs(system, state, idx)[0].velocity
        nd, td, ts = works(inter.particle, v, -0.5)
    bw = jnp.zeros((), nd.dtype)
    if inter.wall is not None:
        walls = state.walls
        if inter.listed_walls is not None:
            vw = listed_wall_pairs(system, state, nbrs.walls)[0].velocity
            a, b, c = works(inter.listed_walls.output, vw, -1.0)
            bw = bw + dt * jnp.sum(inter.listed_walls.output.force * walls.velocity[inter.listed_walls.wall])
        else:
            vw = wall_pairs(system, state)[0].velocity
            a, b, c = works(inter.wall, vw, -1.0)
            bw = bw + dt * jnp.sum(inter.wall.force * walls.velocity[None])
        nd, td, ts = nd + a, td + b, ts + c
    bw = bw - dt * jnp.sum(jnp.where(state.driven[:, None], inter.contact_force * state.velocity, 0.0))
    if system.applied_force is not None:
        bw = bw + dt * jnp.sum(jnp.where(state.driven[:, None], 0.0, system.applied_force * state.velocity))
    return Ledger(
        ledger.normal_damping + nd, ledger.tangential_damping + td, ledger.tangential_spring_work + ts, ledger.boundary_work + bw,
        jnp.stack([nd, td, ts, bw]),
    )


def _inverse_masses(state: State) -> tuple[Array, Array]:
    """1/m and 1/I per particle, zero for a driven particle (its motion is prescribed: an infinite mass)."""
    return jnp.where(state.driven, 0.0, 1.0 / state.mass), jnp.where(state.driven, 0.0, 1.0 / state.inertia)


def _unstable(dt, k, gamma, w, scale=1.0) -> Array:
    """Whether dt exceeds the critical step of a spring k with a dashpot gamma on a mass scale / w.

    The central-difference limit with a dashpot, dt_crit = (2 / omega) (sqrt(1 + zeta^2) - zeta),
    omega^2 = k w, zeta = gamma sqrt(w / k) / 2 (O'Sullivan 2011 §2.4; what :func:`jaxdem.timestep.stable_step`
    takes at the reference overlap), is dt w (dt k + 2 gamma) > 4 squared out: no root and no divide per pair.
    ``gamma`` None: no dashpot. ``scale``: w given times it (so that a caller need not divide).
    """
    return dt * w * (dt * k + (0.0 if gamma is None else 2.0 * gamma)) > 4.0 * scale


def _sticking_unstable(dt, out, r_i, r_j, w_i, w_j, j_i, j_j) -> Array:
    """:func:`_unstable` for a contact's sticking tangential spring and its dashpot (``out``: a ContactOutput).

    The spring moves both centres and turns both particles about their contact arms
    a_i = (d^2 + R_i^2 - R_j^2) / (2 d), d = R_i + R_j - delta (a_j likewise), so
    1/m_t = w_i + w_j + a_i^2 j_i + a_j^2 j_j (w = 1/m, j = 1/I: zero for a driven particle), written
    times (2 d)^2, without a divide. k_t and gamma_t are zero where the contact slides or is open.
    """
    d = r_i + r_j - out.overlap
    four_d2 = 4.0 * d * d
    moment = (d * d + r_i * r_i - r_j * r_j) ** 2 * j_i + (d * d + r_j * r_j - r_i * r_i) ** 2 * j_j  # (2 d a)^2 / I summed
    return _unstable(dt, out.tangential_stiffness, out.tangential_dashpot, (w_i + w_j) * four_d2 + moment, scale=four_d2)


def _sticking_unstable_on_wall(dt, out, r, w, j) -> Array:
    """:func:`_sticking_unstable` for a particle on a rigid wall: arm R - delta, 1/m_t = 1/m + (R - delta)^2 / I."""
    arm = r - out.overlap
    return _unstable(dt, out.tangential_stiffness, out.tangential_dashpot, w + arm * arm * j)


def _pair_alarm(state: State, dt):
    """The per-pair checks of :func:`_errors` as ``alarm(i, j, output) -> (code, first)``, two int32 scalars:
    the error bits (an overlap deeper than MAX_OVERLAP_RATIO of the smaller radius, a contact stiffness that
    puts dt above the pair's critical step) and the lower particle of the first pair that set one (N: none).

    Evaluated by :func:`jaxdem.forces.interactions` on each block of a pair table as it goes, so that a
    blocked table's loop stacks none of the per-pair arrays it reads. Padding pairs are inactive: zero
    overlap and stiffness.
    """
    inverse_mass, inverse_inertia = _inverse_masses(state)
    # one gather of each pair side's (R, 1/m[, 1/I]) row; XLA drops the table the model does not read
    masses = jnp.stack([state.radius, inverse_mass], axis=-1)
    masses_and_inertias = jnp.stack([state.radius, inverse_mass, inverse_inertia], axis=-1)

    def alarm(i, j, out):
        sticking = out.tangential_stiffness is not None and state.clumps is None
        props = masses_and_inertias if sticking else masses
        p_i, p_j = props[i], props[j]
        deep = out.overlap > MAX_OVERLAP_RATIO * jnp.minimum(p_i[:, 0], p_j[:, 0])
        unstable = jnp.zeros_like(deep)
        if state.clumps is None:  # on m* = 1 / (1/m_i + 1/m_j)
            unstable = _unstable(dt, out.normal_stiffness, out.normal_dashpot, p_i[:, 1] + p_j[:, 1])
        if sticking:
            unstable = unstable | _sticking_unstable(dt, out, p_i[:, 0], p_j[:, 0], p_i[:, 1], p_j[:, 1], p_i[:, 2], p_j[:, 2])
        code = jnp.where(jnp.any(deep), EXCESSIVE_OVERLAP, 0) | jnp.where(jnp.any(unstable), UNSTABLE_STEP, 0)
        return code.astype(jnp.int32), jnp.min(jnp.where(deep | unstable, i, state.count)).astype(jnp.int32)

    return alarm


def _errors(state: State, nbrs, inter: Interactions, dt) -> tuple[Array, Array]:
    """This step's error bits, and the first particle that set one of them (-1: none).

    Per particle: non-finite position or velocity; an overlap deeper than
    MAX_OVERLAP_RATIO of the smaller radius; a contact whose normal spring or sticking tangential spring, with
    its dashpot, puts dt above its critical step, dt w (dt k + 2 gamma) > 4 (:func:`_unstable`, book §2.4;
    w = 1/m* or 1/m_t with driven particles and walls as infinite masses; not checked for clump members, whose
    body is heavier than the sphere); a spin that turns the particle more than MAX_ROTATION_PER_STEP per step.
    """
    finite = jnp.all(jnp.isfinite(state.position), axis=-1) & jnp.all(jnp.isfinite(state.velocity), axis=-1)
    finite = finite & jnp.all(jnp.isfinite(state.angular_velocity.reshape(state.count, -1)), axis=-1)
    r = state.radius
    inverse_mass, inverse_inertia = _inverse_masses(state)
    first_pair = jnp.asarray(state.count)  # with a pair table: the lower particle of the first failing pair (N: none)
    deep_pairs = unstable_pairs = jnp.array(False)
    if inter.pairs is None:
        j = jnp.where(nbrs.idx < state.count, nbrs.idx, 0)
        too_deep = jnp.any(inter.particle.overlap > MAX_OVERLAP_RATIO * jnp.minimum(r[:, None], r[j]), axis=-1)
        unstable = jnp.zeros(state.count, bool)
        if state.clumps is None:
            out = inter.particle
            unstable = _unstable(dt, out.normal_stiffness, out.normal_dashpot, inverse_mass[:, None] + inverse_mass[j])
            if out.tangential_stiffness is not None:
                unstable = unstable | _sticking_unstable(dt, out, r[:, None], r[j], inverse_mass[:, None], inverse_mass[j], inverse_inertia[:, None],
                                                         inverse_inertia[j])
            unstable = jnp.any(unstable, axis=-1)
    else:  # the same checks once per listed pair (the pair's lower index is reported), reduced as they were evaluated
        code, first_pair = inter.pair_alarm  # advance() passes _pair_alarm to interactions()
        deep_pairs, unstable_pairs = (code & EXCESSIVE_OVERLAP) != 0, (code & UNSTABLE_STEP) != 0
        too_deep = unstable = jnp.zeros(state.count, bool)
    if inter.listed_walls is not None:  # once per listed particle-wall pair
        p, out = inter.listed_walls.particle, inter.listed_walls.output
        p0 = jnp.where(p < state.count, p, 0)
        deep_wall = out.overlap > MAX_OVERLAP_RATIO * r[p0]
        unstable_wall = jnp.zeros_like(deep_wall)
        if state.clumps is None:
            unstable_wall = _unstable(dt, out.normal_stiffness, out.normal_dashpot, inverse_mass[p0])
            if out.tangential_stiffness is not None:
                unstable_wall = unstable_wall | _sticking_unstable_on_wall(dt, out, r[p0], inverse_mass[p0], inverse_inertia[p0])
        first_pair = jnp.minimum(first_pair, jnp.min(jnp.where(deep_wall | unstable_wall, p, state.count)))
        deep_pairs, unstable_pairs = deep_pairs | jnp.any(deep_wall), unstable_pairs | jnp.any(unstable_wall)
    elif inter.wall is not None:
        too_deep = too_deep | jnp.any(inter.wall.overlap > MAX_OVERLAP_RATIO * r[:, None], axis=-1)
        if state.clumps is None:
            unstable = unstable | jnp.any(_unstable(dt, inter.wall.normal_stiffness, inter.wall.normal_dashpot, inverse_mass[:, None]), axis=-1)
            if inter.wall.tangential_stiffness is not None:
                unstable = unstable | jnp.any(_sticking_unstable_on_wall(dt, inter.wall, r[:, None], inverse_mass[:, None], inverse_inertia[:, None]), axis=-1)
    spin = state.angular_velocity.reshape(state.count, -1)
    spinning = jnp.zeros(state.count, bool)
    if spin.shape[1]:  # written out: a reduction over a short last axis is slow on XLA:CPU
        spinning = sum(spin[:, c] * spin[:, c] for c in range(spin.shape[1])) * (dt * dt) > MAX_ROTATION_PER_STEP**2
    bad = ~finite | too_deep | unstable | spinning
    code = (
        jnp.where(nbrs.did_buffer_overflow, NEIGHBOUR_OVERFLOW, 0)
        | jnp.where(jnp.all(finite), 0, NON_FINITE)
        | jnp.where(jnp.any(too_deep) | deep_pairs, EXCESSIVE_OVERLAP, 0)
        | jnp.where(jnp.any(unstable) | unstable_pairs, UNSTABLE_STEP, 0)
        | jnp.where(jnp.any(spinning), RUNAWAY_SPIN, 0)
    ).astype(jnp.int32)
    first = jnp.minimum(jnp.where(jnp.any(bad), jnp.argmax(bad), state.count), first_pair)
    return code, jnp.where(first < state.count, first, -1).astype(jnp.int32)


def rollout(system: System, sim: SimState, n_steps: int, checkpoint_every: int | None = None) -> SimState:
    """``n_steps`` steps in one ``lax.scan`` (pure: for ``jit``, ``grad`` and ``vmap``).

    No overflow handling: allocate the neighbour list with enough capacity
    (``reallocate(sim, extra_slots, extra_pairs, extra_walls)``: a cell list's pair
    and wall tables are sized for today's contacts with 25 % head-room (rounded up), so a
    rollout that compacts a loose state needs more) and check
    ``NEIGHBOUR_OVERFLOW`` in the returned ``error``.
    With ``checkpoint_every`` the scan runs in checkpointed blocks so that
    reverse-mode memory grows with n_steps / checkpoint_every.
    """
    n_steps = _count("n_steps", n_steps, minimum=0)
    checkpoint_every = None if checkpoint_every is None else _count("checkpoint_every", checkpoint_every)
    if checkpoint_every is None:
        return jax.lax.scan(lambda s, _: (step(system, s), None), sim, None, length=n_steps)[0]
    blocks, rest = divmod(n_steps, checkpoint_every)

    @jax.checkpoint
    def block(s):
        return jax.lax.scan(lambda c, _: (step(system, c), None), s, None, length=checkpoint_every)[0]

    sim = jax.lax.scan(lambda s, _: (block(s), None), sim, None, length=blocks)[0]
    return rollout(system, sim, rest) if rest else sim


# ----------------------------------------------------------------------------
# host-side runner


def _contacts(system, sim) -> dict:
    inter = interactions(system, sim.state, sim.neighbours.idx, sim.history, wall_slot_history(sim), 0.0, pairs=nl.pairs_of(sim.neighbours))
    pc = inter.particle
    out = {"contact_index": sim.neighbours.idx, "contact_overlap": pc.overlap, "contact_normal_force": pc.normal_force, "contact_force": pc.force}
    if inter.wall is not None:
        out.update(wall_overlap=inter.wall.overlap, wall_contact_force=inter.wall.force)
    return out


def _observe(system: System, sim: SimState, fields: tuple[str, ...]) -> dict:
    from .energy import energies

    out = {}
    for name in fields:
        if name == "energy":
            out.update({f"energy_{k}": v for k, v in energies(system, sim).items()})
        elif name == "contacts":
            out.update(_contacts(system, sim))
        elif name == "wall_force":
            out["wall_force"] = sim.wall_force
        elif name == "wall_position":
            out["wall_position"] = sim.state.walls.point
        else:
            out[name] = getattr(sim.state, name)
    return out


RECORDABLE = ("position", "velocity", "angular_velocity", "force", "torque", "wall_force", "wall_position", "energy", "contacts", "orientation")


def recorded_loop(advance: Callable, observe: Callable, carry, n_records: int, n_run):
    """``n_run`` (traced, <= ``n_records``) times: ``carry = advance(carry)``, then ``observe(carry)`` into row k
    of buffers with ``n_records`` rows (the rows past ``n_run`` stay zero).

    The number of records run is data, not shape, so a runner's last, shorter
    chunk reuses the compiled program of the full ones instead of compiling
    another (~5 s for a lab stage).
    """
    shapes = jax.eval_shape(observe, carry)
    rows = jax.tree.map(lambda a: jnp.zeros((n_records,) + a.shape, a.dtype), shapes)

    def one_record(k, c):
        c, rows = c
        c = advance(c)
        rows = jax.tree.map(lambda b, o: jax.lax.dynamic_update_index_in_dim(b, o, k, 0), rows, observe(c))
        return c, rows

    return jax.lax.fori_loop(0, n_run, one_record, (carry, rows))


def _steps_with_rebuilds_outside(system: System, sim: SimState, n_steps: int) -> SimState:
    """``n_steps`` steps with the neighbour-list decision taken between steps instead of inside each.

    Two nested ``while_loop``s: the inner one takes steps while the list stays valid for the next step's
    drifted positions (the list is then a loop invariant, read in place), the outer one takes the next step
    with an unconditional rebuild. In the step's own ``lax.cond`` the branch that keeps the list copies it
    and the history every step, because XLA gives a conditional's outputs their own buffers (docs/design.md).
    The same operations in the same order as :func:`step`'s, so the same trajectory. Not differentiable
    (``while_loop``): :func:`rollout` keeps the ``scan``.
    """
    end = sim.step + n_steps

    def stale(s):
        d = _drifted(system, s)
        return nl.needs_rebuild(s.neighbours, d.position, d.walls, d.radius)

    def near_stale(s):
        return nl.near_stale(s.neighbours, _drifted(system, s).position)

    def keep(s):
        return advance(system, s, "keep")[0]

    def ordered(s):  # the near part ordered at the next step's drifted positions, which that step recomputes
        d = _drifted(system, s)
        nbrs, history = nl.order_near(s.neighbours, d.position, d.radius, s.history)
        return s.replace(neighbours=nbrs, history=history)

    def rebuilt(s):
        return advance(system, s, "rebuild")[0]

    def some_steps(s):
        if nl.pairs_of(s.neighbours) is None or nl.pairs_of(s.neighbours).near is None:
            s = jax.lax.while_loop(lambda s: (s.step < end) & ~stale(s), keep, s)
        else:  # with a near part, ordered again between steps (a loop of one pass: the list stays a loop invariant in keep's)
            s = jax.lax.while_loop(lambda s: (s.step < end) & ~stale(s) & ~near_stale(s), keep, s)
            s = jax.lax.while_loop(lambda s: (s.step < end) & ~stale(s) & near_stale(s), ordered, s)
        return jax.lax.while_loop(lambda s: (s.step < end) & stale(s), rebuilt, s)

    return jax.lax.while_loop(lambda s: s.step < end, some_steps, sim)


@partial(jax.jit, static_argnames=("n_records", "every", "fields"))
def _chunk(system: System, sim: SimState, n_records: int, every: int, fields: tuple[str, ...], n_run):
    """``n_run`` records of ``every`` steps each, in a program with room for ``n_records`` (:func:`recorded_loop`)."""
    def advance(s):
        if nl.split_update(s.neighbours) and s.state.cell is None:
            return _steps_with_rebuilds_outside(system, s, every)
        return jax.lax.scan(lambda c, _: (step(system, c), None), s, None, length=every)[0]

    return recorded_loop(advance, lambda s: (s.time, s.step, _observe(system, s, fields)), sim, n_records, n_run)


@dataclasses.dataclass
class Trajectory:
    """Records of a run, on the host: ``time`` and ``step`` of shape (T,), and one
    array per recorded field with a leading time axis."""

    time: np.ndarray
    step: np.ndarray
    fields: dict

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]


def _stack(chunks: list[dict]) -> dict:
    if not chunks:
        return {}
    out = {}
    for name in chunks[0]:
        parts = [c[name] for c in chunks]
        if name.startswith("contact_"):  # per-slot arrays: K may have grown on reallocation
            k = max(p.shape[2] for p in parts)
            fill = -1 if name == "contact_index" else 0
            parts = [np.pad(p, [(0, 0), (0, 0), (0, k - p.shape[2])] + [(0, 0)] * (p.ndim - 3), constant_values=fill) for p in parts]
        out[name] = np.concatenate(parts)
    return out


def _host(obs: dict) -> dict:
    """A chunk's records on the host; empty neighbour slots (index N) become -1."""
    out = jax.tree.map(np.asarray, obs)
    if "contact_index" in out:
        idx = out["contact_index"]
        out["contact_index"] = np.where(idx >= idx.shape[1], -1, idx)
    return out


def _trajectory(times: list, steps: list, chunks: list) -> Trajectory:
    return Trajectory(np.concatenate(times) if times else np.zeros(0), np.concatenate(steps) if steps else np.zeros(0, int), _stack(chunks))


def reallocate(sim: SimState, extra_capacity: int, extra_pairs: int = 0, extra_walls: int = 0, extra_cells: int = 0) -> SimState:
    """A larger neighbour list at the current positions, with the history carried over.

    ``extra_capacity`` slots per row, ``extra_pairs`` pairs in the compact pair
    table, ``extra_walls`` in the wall table and ``extra_cells`` places per grid cell,
    beyond the head-room the search allocates for today's state.
    """
    if sim.search is None:
        raise ValueError("this SimState has no NeighbourSearch; create it with jaxdem.init")
    def allocate(slots, pairs, walls, cells):
        return sim.search.allocate(sim.state.position, extra_capacity=slots, cell=sim.state.cell, extra_pairs=pairs,
                                   walls=sim.state.walls, radius=sim.state.radius, extra_walls=walls, extra_cells=cells)

    new = allocate(extra_capacity, extra_pairs, extra_walls, extra_cells)
    # a reallocation never shrinks the list: its sizes then depend on the state and the request, not on what the
    # runner asked for before (a resumed run reallocates exactly as the uninterrupted one did)
    old = sim.neighbours
    grow = [max(old.idx.shape[1] - new.idx.shape[1], 0), 0, 0, max(getattr(old, "cell_capacity", 0) - getattr(new, "cell_capacity", 0), 0)]
    for k, name in ((1, "pairs"), (2, "walls")):
        a, b = getattr(old, name, None), getattr(new, name, None)
        if a is not None and b is not None:
            grow[k] = max(a.capacity - b.capacity, 0)
    if any(grow):
        new = allocate(extra_capacity + grow[0], extra_pairs + grow[1], extra_walls + grow[2], extra_cells + grow[3])
    new = nl.near_part_like(new, old)  # the run's pytree keeps its structure (checkpoints, a resumed run's template)
    history = jax.jit(nl.carry_history)(sim.neighbours, new, sim.history)
    wall_history = sim.wall_history
    if wall_history is not None:
        wall_history = jax.jit(nl.carry_wall_history)(nl.walls_of(sim.neighbours), nl.walls_of(new), wall_history)
    return sim.replace(neighbours=new, history=history, wall_history=wall_history, error=jnp.zeros((), jnp.int32), error_step=-jnp.ones((), jnp.int32),
                       error_particle=-jnp.ones((), jnp.int32))


#: re-runs of one chunk after an overflow before the runner gives up (each grows a capacity at least 25 %)
MAX_REALLOCATIONS = 16


def count_reallocation(retries: int, sim: SimState, new: SimState) -> int:
    """Host-side, for a runner: one more reallocation of the chunk that starts at ``sim`` (``new``: its overflowed
    end); a RuntimeError once the chunk has overflowed again after :data:`MAX_REALLOCATIONS` of them."""
    retries += 1
    if retries > MAX_REALLOCATIONS:
        nb = new.neighbours
        sizes = f"K = {nb.idx.shape[1]}" + (f", cell capacity {nb.cell_capacity}" if hasattr(nb, "cell_capacity") else "")
        raise RuntimeError(f"the neighbour list still overflowed after {MAX_REALLOCATIONS} reallocations in the chunk from step "
                           f"{int(sim.step)}, each larger ({sizes}): a particle may have left the scene's box, or "
                           "the state is far denser than its packing; check the state, or allocate larger lists")
    return retries


def run(
    system: System,
    sim: SimState,
    n_steps: int,
    record_every: int | None = None,
    record: Sequence[str] = (),
    records_per_chunk: int | None = None,
    callback: Callable[[Trajectory, SimState], None] | None = None,
    progress: bool = False,
) -> tuple[SimState, Trajectory]:
    """Run ``n_steps`` steps, recording ``record`` every ``record_every`` steps.

    The loop runs on the device in chunks of ``records_per_chunk`` records; after
    each chunk the host checks the error flags. A neighbour-list overflow makes
    the runner reallocate a larger list at the chunk's start and re-run the
    chunk, so no step is lost. Any other error raises :class:`SimulationError`
    naming the step, with the records completed so far in its ``trajectory``
    attribute. ``callback(chunk, sim)`` receives each completed chunk's records
    and the state after it (for writing and checkpointing as the run goes).

    Args:
      record: names from :data:`RECORDABLE`.
      record_every: steps between records (default: ``n_steps``, one record at the end).
    Returns:
      The final :class:`SimState` and the :class:`Trajectory`.
    """
    if isinstance(record, str):
        raise ValueError(f"record must be a sequence of field names, e.g. ({record!r},); got the string {record!r}")
    fields = tuple(record)
    unknown = [f for f in fields if f not in RECORDABLE]
    if unknown:
        raise ValueError(f"record: unknown field(s) {unknown}; allowed: {list(RECORDABLE)}")
    if "orientation" in fields and sim.state.orientation is None:
        raise ValueError("record: 'orientation' needs a State that tracks it (State.create(..., orientation=True))")
    walled = [f for f in fields if f in ("wall_force", "wall_position")]
    if walled and sim.state.walls is None:
        raise ValueError(f"record: {walled} need walls; this state has none")
    n_steps = _count("n_steps", n_steps, minimum=0)
    record_every = None if record_every is None else _count("record_every", record_every)
    records_per_chunk = None if records_per_chunk is None else _count("records_per_chunk", records_per_chunk)
    every = int(record_every or n_steps or 1)
    total_records, rest = divmod(n_steps, every)
    if rest:
        raise ValueError(f"n_steps ({n_steps}) must be a multiple of record_every ({every})")
    per_chunk = int(records_per_chunk or max(1, min(total_records, max(1, 10_000 // every))))
    times, steps, chunks = [], [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_steps, unit="step", desc="jaxdem", dynamic_ncols=True)
    done, extra, extra_pairs, extra_walls, extra_cells, retries = 0, 0, 0, 0, 0, 0
    while done < total_records:
        n = min(per_chunk, total_records - done)  # the last chunk reuses the full chunks' program
        new, (t, k, obs) = _chunk(system, sim, per_chunk, every, fields, n)
        t, k, obs = t[:n], k[:n], jax.tree.map(lambda a: a[:n], obs)
        code = int(new.error)
        if code & NEIGHBOUR_OVERFLOW:
            retries = count_reallocation(retries, sim, new)
            if nl.capacity_overflow(new.neighbours):  # a row, a cell or the pair table is full: more slots
                extra, extra_pairs, extra_walls, extra_cells = nl.grown_capacity(new.neighbours, extra, extra_pairs, extra_walls, extra_cells)
            else:  # a deforming periodic cell outgrew its grid within the chunk: a new grid, shorter chunks
                if n == 1:
                    raise RuntimeError(f"the neighbour grid became too fine within one record ({every} steps); lower record_every")
                per_chunk = max(1, n // 2)
            log.info("neighbour list overflow in steps %d-%d: reallocating (K = %d + %d) and re-running the chunk",
                     int(sim.step), int(sim.step) + n * every, sim.neighbours.idx.shape[1], extra)
            sim = reallocate(sim, extra, extra_pairs, extra_walls, extra_cells)
            continue
        retries = 0
        if code:
            err = SimulationError(code, int(new.error_step), int(new.error_particle))
            err.trajectory = _trajectory(times, steps, chunks)
            raise err
        sim = new
        chunk = _host(obs)
        times.append(np.asarray(t)), steps.append(np.asarray(k)), chunks.append(chunk)
        if callback is not None:
            callback(Trajectory(np.asarray(t), np.asarray(k), chunk), sim)
        done += n
        if bar is not None:
            bar.set_postfix_str(f"t = {float(sim.time):.4g} s", refresh=False)
            bar.update(n * every)
    if bar is not None:
        bar.close()
    return sim, _trajectory(times, steps, chunks)
