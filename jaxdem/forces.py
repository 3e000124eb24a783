"""From state to forces: every contact of every particle, then the sums.

Without a compact table, one force evaluation gathers, for each particle i and
each neighbour slot k, the pair (i, idx[i, k]); builds its
:class:`~jaxdem.contact.geometry.Contact`; evaluates the contact model on the
whole (N, K) array at once (the law is written for one pair and broadcasts);
and sums over k: the list is full, so the force on i is a row sum (Newton's
third law holds because row j holds the mirror contact). Walls are handled the
same way on an (N, W) array.

With the compact pair table of a cell list (:class:`~jaxdem.neighbours.PairTable`)
the model runs on each listed pair once and one scatter-add sums its forces and
torques into both particles (:func:`_sum_over_pairs`); its outputs -- seen from i for
i's slot, from j (force, history and dashpots reversed, the torque about j's
centre) for j's slot -- are gathered into the (N, K) layout where a consumer
(records, error checks, energy ledger, stress) reads them. The
tangential history is then stored per pair, (P, H) (:mod:`jaxdem.neighbours`):
the step reads and writes it without a gather. On a
settling 1,024-sphere pack that evaluates the kernel on ~2,700 pairs instead
of 16,384 slots (docs/performance.md).

Every contact model evaluation goes through :func:`jaxdem._fusion.evaluated_once`,
its own XLA computation: fused into its consumers, XLA:CPU recomputed each
pair's force once per output component (~18 times; docs/design.md).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from . import compensated
from . import neighbours as nl
from ._fusion import evaluated_once
from .contact.geometry import Contact, cross, sphere_plane, sphere_sphere
from .contact.model import ContactOutput
from .materials import PairMaterial
from .state import State


class Interactions(NamedTuple):
    force: Array  # (N, dim) contact + body forces on each particle
    torque: Array  # (N, rot) or (N, 0) without friction
    history: Array  # updated tangential history of particle contacts, in the layout it came in: (P, H) per listed pair or (N, K, H)
    wall_history: Array | None  # updated wall-contact history, in the layout it came in: (Q, H) per WallTable entry or (N, W, H)
    particle: ContactOutput  # per slot, (N, K, ...)
    wall: ContactOutput | None  # per particle-wall pair, (N, W, ...)
    wall_force: Array | None  # (W, dim) force exerted by the particles on each wall
    bonds: Any = None  # updated jaxdem.bonds.BondState, or None without bonds
    pairs: "PairContacts | None" = None  # the same particle contacts once per listed pair (with a PairTable)
    listed_walls: "ListedWallContacts | None" = None  # the wall contacts once per listed pair (with a WallTable)
    contact_force: Array | None = None  # (N, dim) the particle and wall contact forces alone
    pair_alarm: Any = None  # the reduction ``pair_alarm`` of interactions() gave over the pair table, or None


class PairContacts(NamedTuple):
    """The particle contacts of a :class:`~jaxdem.neighbours.PairTable`, once per listed pair, seen from i."""

    i: Array  # (P,) first particle (padding: 0)
    j: Array  # (P,) second particle, j > i (padding: 0)
    listed: Array  # (P,) bool, a real pair
    output: ContactOutput  # (P, ...)


def branch_vectors(state: State, idx: Array) -> tuple[Array, Array, Array]:
    """Branch vectors d = x_j - x_i and centre velocities v_i - v_j of every slot, (N, K, dim).

    In a periodic cell d is the minimum image and the relative velocity
    includes the affine velocity difference across it, -L d (:mod:`jaxdem.cell`).
    Also returns the gather index (padding slots point at particle 0).
    """
    j = jnp.where(idx < state.count, idx, 0)
    dx = compensated.difference(state.position, state.position_residual, (slice(None), None), j)  # x[:, None]: each row's particle
    dx, dv = _periodic_image(state, dx, state.velocity[:, None] - state.velocity[j])
    return dx, dv, j


def _periodic_image(state: State, dx: Array, dv: Array) -> tuple[Array, Array]:
    """In a periodic cell: the minimum image of the branch vectors ``dx`` and the affine velocity difference across it."""
    if state.cell is None:
        return dx, dv
    dx = state.cell.minimum_image(dx)
    return dx, dv - state.cell.affine_velocity(dx)


def _inertias(system, state: State, i, j=None):
    """The moments of inertia of bodies i (and j) where the model has a rolling law (for ``Contact.rolling_inertia``), else None."""
    if system.model.rolling is None:
        return None
    return state.inertia[i] if j is None else (state.inertia[i], state.inertia[j])


def wall_residual(state: State, p=None, w=None) -> Array | None:
    """Position residuals of particles ``p`` minus those of wall points ``w`` (:mod:`jaxdem.compensated`), or None.

    Without ``p`` and ``w``: every particle with every wall, (N, W, dim)."""
    if state.position_residual is None:
        return None
    walls = state.walls
    r_wall = jnp.zeros_like(walls.point) if walls.point_residual is None else walls.point_residual
    if p is None:
        return state.position_residual[:, None] - r_wall[None]
    return state.position_residual[p] - r_wall[w]


def particle_pairs(system, state: State, idx: Array) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of every (particle, neighbour slot) pair, (N, K)."""
    dx, dv, j = branch_vectors(state, idx)
    w = state.angular_velocity
    valid = idx < state.count
    if state.clumps is not None:  # members of one rigid clump never interact
        valid = valid & state.clumps.apart(j)
    c = sphere_sphere(
        dx, dv, w[:, None], w[j], state.radius[:, None], state.radius[j], state.mass[:, None], state.mass[j],
        valid, system.model.needs_rotation, _inertias(system, state, (slice(None), None), j),
    )
    return c, system.materials.pair(state.material[:, None], state.material[j])


def wall_pairs(system, state: State) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of every (particle, wall) pair, (N, W)."""
    walls = state.walls
    c = sphere_plane(
        state.position[:, None], state.velocity[:, None], state.angular_velocity[:, None], state.radius[:, None], state.mass[:, None],
        walls.point[None], walls.normal[None], walls.velocity[None], system.model.needs_rotation,
        residual=wall_residual(state), inertia=_inertias(system, state, (slice(None), None)),
    )
    return c, system.materials.pair(state.material[:, None], walls.material[None, :])


def listed_pairs(system, state: State, idx: Array, slot: Array) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of the pairs (i, idx[i, k]) of flat slots ``slot`` = i K + k (P,), seen from i.

    Slots past the end (N K) are padding.
    """
    listed, i, j, _ = nl.slot_pairs(idx, slot)
    return _pairs_of(system, state, listed, i, j)


def _pairs_of(system, state: State, listed: Array, i: Array, j: Array) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of the pairs (i, j), (P,), seen from i (``listed``: real pairs)."""
    dx, dv = _periodic_image(state, compensated.difference(state.position, state.position_residual, i, j), state.velocity[i] - state.velocity[j])
    if state.clumps is not None:  # members of one rigid clump never interact
        listed = listed & state.clumps.apart(j, i)
    w = state.angular_velocity
    c = sphere_sphere(dx, dv, w[i], w[j], state.radius[i], state.radius[j], state.mass[i], state.mass[j], listed, system.model.needs_rotation,
                      _inertias(system, state, i, j))
    return c, system.materials.pair(state.material[i], state.material[j])


#: pairs per block of a pair table evaluated block by block (:func:`_pairs_in_blocks`), and the table length from
#: which it is: in-process A/B on settled states, both precisions, 2026-12-22 (docs/design.md, "Large pair tables
#: are evaluated in blocks"): the 31k settle's 117k pairs 10.2 ms per step in blocks of 16,384 against 11.8 whole
#: (float64; float32 7.8 against 10.0), the 16k settle's 60k pairs 4.7 ms in blocks against 3.4 whole (float64),
#: the 8k settle's 31k pairs 2.6 against 1.9; blocks of 8,192 and 12,288 within a few % of 16,384, 4,096 slower
#: (experiments/pair_blocks.py)
PAIR_BLOCK = 16384
PAIR_BLOCKS_FROM = 6 * PAIR_BLOCK
#: the backends whose pair tables are evaluated in blocks: the blocks keep a block's per-pair intermediates in a
#: CPU core's cache. An accelerator has no such cache to fit and would pay each block as an iteration of a device
#: loop (on a GPU a host round-trip for the loop's predicate and another for the skip's), so there the table is
#: evaluated whole (not measured on a GPU: none was lent to the session that wrote this, docs/design.md).
BLOCKED_BACKENDS = ("cpu",)
#: whether a block of padding only is skipped (:func:`_pairs_in_blocks`; off only to measure what it saves)
SKIP_EMPTY_BLOCKS = True


def _listed_pair_model(system, state: State, idx: Array, slot: Array, history: Array, dt):
    """The model on the pairs of flat slots ``slot``: (output seen from i, torque about j or None, listed, i, j)."""
    listed, i, j, _ = nl.slot_pairs(idx, slot)
    c, mat = _pairs_of(system, state, listed, i, j)

    def model(c, mat, history):
        out = system.model(c, mat, history, dt)
        if not system.model.needs_rotation:
            return out, None
        return out, (state.radius[i] + state.radius[j] - c.overlap - c.arm)[..., None] * cross(c.normal, out.force)

    out, torque_j = evaluated_once(model, (c, mat, history), slot[0])
    return out, torque_j, listed, i, j


def _sum_over_pairs(sums: Array, out: ContactOutput, torque_j: Array | None, i: Array, j: Array) -> Array:
    """``sums`` (N, dim [+ rot]) plus each pair's force on i and j (F, -F) and, with rotation, its torques (T_i, T_j).

    One scatter-add of the (2P, 6) rows [F, T_i; -F, T_j] (3D; the force alone without rotation): cheaper on
    XLA:CPU than row sums of the (N, K) layout or four separate sums (docs/performance.md).
    """
    if torque_j is None:
        rows = jnp.concatenate([out.force, -out.force])
    else:
        rows = jnp.concatenate([jnp.concatenate([out.force, out.torque], 1), jnp.concatenate([-out.force, torque_j], 1)])
    return sums.at[jnp.concatenate([i, j])].add(rows)


def _pairs_in_blocks(system, state: State, idx: Array, slot: Array, history: Array, dt, alarm=None, near=None):
    """:func:`_listed_pair_model` on the pair table, the sums of its forces and torques on the particles, and
    ``alarm`` reduced over the table: ``(output seen from i, torque about j or None, listed, i, j, sums,
    alarm)``, ``sums`` (N, dim [+ rot]).

    ``alarm(i, j, output)`` (or None) returns ``(code, first)``, two int32 scalars combined over blocks by
    bitwise or and minimum: the runner's per-pair error checks, reduced inside the loop so that the loop
    stacks no per-pair array for them (31k settle, float64: ~3 % of the step).

    On a CPU (:data:`BLOCKED_BACKENDS`) a table of at least :data:`PAIR_BLOCKS_FROM` pairs is evaluated in blocks of :data:`PAIR_BLOCK` pairs, in a
    ``lax.scan`` that carries the sums: the gathers, the geometry, the law and the scatter-add of one block,
    then the next. XLA:CPU splits the law into a few dozen loop fusions, each reading several per-pair
    intermediates that the one before wrote; past ~100k pairs those arrays no longer stay in cache (float64,
    settled packs, the whole step's time per pair-table entry: 62 ns at 31k pairs, 57 at 60k, 100 at 117k; 87 at
    117k in blocks). The
    scan's stacked outputs are written block by block (dynamic-update-slices); XLA drops the ones no consumer
    reads, so with the sums inside the scan a settle step stacks none. The history is carried instead: each block
    reads its slice of the table's history and writes its new history back in place (31k settle, float64: 3-5 %
    of the step against stacking it, docs/performance.md). Below
    :data:`PAIR_BLOCKS_FROM` the loop costs more than it saves. A table allocated by
    :mod:`jaxdem.neighbours` has whole blocks; another is padded to whole blocks (padding pairs are not listed
    and add zero to particle 0) and the outputs cut back to it. The table is compacted, its listed pairs
    first, so a block whose first pair is padding is padding only: a ``lax.cond`` skips it (zero outputs, the
    model's own for pairs that are not listed). A table sized for a scene's densest state is mostly padding
    before that state forms (the 31k settle at step 2,000: 48k listed pairs of 131k, 4.2 against 6.8 ms per
    step in float32; settled, 112.5k: 8.3 against 9.3 ms in float64).

    ``near`` (an int32 scalar or None): the table's first ``near`` pairs are the only ones that can touch
    (:func:`jaxdem.neighbours.near_first`), so the blocks that start past them are skipped too.
    """
    n, dim = state.position.shape
    width = dim + (state.angular_velocity.shape[1] if system.model.needs_rotation else 0)
    sums = jnp.zeros((n, width), state.position.dtype)
    p = slot.shape[0]
    blocks = -(-p // PAIR_BLOCK)
    if blocks <= 1 or p < PAIR_BLOCKS_FROM or jax.default_backend() not in BLOCKED_BACKENDS:
        out, torque_j, listed, i, j = _listed_pair_model(system, state, idx, slot, history, dt)
        return out, torque_j, listed, i, j, _sum_over_pairs(sums, out, torque_j, i, j), None if alarm is None else alarm(i, j, out)
    pad = blocks * PAIR_BLOCK - p
    slot = jnp.pad(slot, (0, pad), constant_values=idx.size).reshape(blocks, PAIR_BLOCK)
    history = jnp.pad(history, ((0, pad),) + ((0, 0),) * (history.ndim - 1))

    def evaluated(carry, a):
        # the block's history is read from the carried table and its new history written back in place, so the
        # loop neither stacks it into a zeroed (blocks, PAIR_BLOCK, H) output nor copies that back afterwards
        sums, raised, history = carry
        slot_b, start = a[0], a[1] * PAIR_BLOCK
        out, torque_j, listed, i, j = _listed_pair_model(system, state, idx, slot_b, jax.lax.dynamic_slice_in_dim(history, start, PAIR_BLOCK), dt)
        if alarm is not None:
            code, first = alarm(i, j, out)
            raised = (raised[0] | code, jnp.minimum(raised[1], first))
        history = jax.lax.dynamic_update_slice_in_dim(history, out.history, start, 0)
        sums = _sum_over_pairs(sums, out, torque_j, i, j)
        return (sums, raised, history), (out._replace(history=None), torque_j, listed, i, j)  # the history: carried

    def block(carry, a):
        if not SKIP_EMPTY_BLOCKS:
            return evaluated(carry, a)
        # the table is compacted (its listed pairs first), so a block whose first pair is padding is all padding:
        # its outputs are those of pairs that are not listed, zero (its history is zero already), and it adds
        # nothing to the sums
        empty = jax.tree.map(lambda t: jnp.zeros(t.shape, t.dtype), jax.eval_shape(evaluated, carry, a)[1])
        evaluate = a[0][0] < idx.size
        if near is None:
            return jax.lax.cond(evaluate, evaluated, lambda carry, a: (carry, empty), carry, a)
        # the blocks past the near part hold listed pairs that cannot touch: the model's outputs for them are zero,
        # as for padding (their i, j and listed flag are the table's)
        skipped = lambda carry, a: (carry, empty[:2] + nl.slot_pairs(idx, a[0])[:3])
        return jax.lax.cond(evaluate & (a[1] * PAIR_BLOCK < near), evaluated, skipped, carry, a)

    none = None if alarm is None else (jnp.int32(0), jnp.int32(n))
    (sums, raised, history), per_block = jax.lax.scan(block, (sums, none, history), (slot, jnp.arange(blocks)))
    out, torque_j, listed, i, j = jax.tree.map(lambda a: a.reshape((blocks * PAIR_BLOCK,) + a.shape[2:])[:p], per_block)
    return out._replace(history=history[:p]), torque_j, listed, i, j, sums, raised


def _pair_contacts(system, state: State, idx: Array, pairs, history: Array, dt, alarm=None):
    """The contact model once per listed pair (a :class:`~jaxdem.neighbours.PairTable`).

    Seen from j the contact has normal -n, relative velocity -v and arm a_j = d - a_i
    (d = R_i + R_j - delta), so the force, the spring history and both dashpot forces
    reverse, the scalars are unchanged, and the torque about j's centre is
    a_j n x F (for the core normal x tangential laws; other models take the
    per-slot path).

    ``history`` is per pair, (P, H), in the table's order.

    Returns the per-slot outputs (gathered from the pairs; XLA drops the ones no
    consumer reads), the per-pair outputs, the sums over contacts of force
    and torque on each particle (one segment sum, cheaper on CPU than row sums
    of the (N, K) arrays), and ``alarm`` reduced over the pairs (:func:`_pairs_in_blocks`).
    """
    _check_layout(history, True)
    n = idx.shape[0]
    # the near part's bound holds for the plain positions the list was ordered at; with compensated positions
    # (coordinates far from the origin in float32) their rounding could exceed it, so every block is evaluated
    near = pairs.near if state.position_residual is None else None
    out, torque_j, listed, i, j, sums, raised = _pairs_in_blocks(system, state, idx, pairs.slot, history, dt, alarm, near)
    odd = lambda a: nl.spread_pairs(pairs, a, -a)
    even = lambda a: nl.spread_pairs(pairs, a, a)
    force = sums[:, :state.dim]
    if system.model.needs_rotation:
        torque = sums[:, state.dim:]
        slot_torque = nl.spread_pairs(pairs, out.torque, torque_j)
    else:
        torque = jnp.zeros((n, 0), force.dtype)
        slot_torque = even(out.torque)
    per_slot = ContactOutput(
        odd(out.force), slot_torque, odd(out.history), even(out.overlap), even(out.normal_force), even(out.normal_energy),
        even(out.tangential_energy), odd(out.normal_damping_force), odd(out.tangential_damping_force), odd(out.tangential_spring_force),
        even(out.normal_stiffness),
        **{name: None if a is None else even(a) for name, a in
           (("tangential_stiffness", out.tangential_stiffness), ("normal_dashpot", out.normal_dashpot), ("tangential_dashpot", out.tangential_dashpot))},
    )
    return per_slot, PairContacts(i, j, listed, out), force, torque, raised


def compact_pairs(system, state: State, pairs) -> bool:
    """Whether the contacts are evaluated once per pair: a :class:`~jaxdem.neighbours.PairTable` and a core model.

    The contact history is then stored per pair, (P, H), otherwise per slot, (N, K, H).
    """
    return pairs is not None and system.model.is_core(state.dim)


def _check_layout(history: Array, compact: bool) -> None:
    """Trace-time check that ``history`` has the layout of the path that reads it."""
    if nl.per_pair(history) != compact:
        want, got = ("(P, H) per listed pair", "(N, K, H) per slot") if compact else ("(N, K, H) per slot", "(P, H) per listed pair")
        raise ValueError(f"history must be {want} for this neighbour list and model; got shape {history.shape} ({got}). "
                         "Pass the list's pair table (neighbours.pairs_of(sim.neighbours)) with a SimState's history, "
                         "or convert it with neighbours.slot_history")


def particle_contacts(system, state: State, idx: Array, history: Array, dt, pairs=None) -> ContactOutput:
    """Contact model on every (particle, neighbour slot) pair; (N, K, ...) outputs.

    With a :class:`~jaxdem.neighbours.PairTable` ``pairs`` (and a core normal x
    tangential model) the model runs once per listed pair (:func:`_pair_contacts`).
    """
    if compact_pairs(system, state, pairs):
        return _pair_contacts(system, state, idx, pairs, history, dt)[0]
    _check_layout(history, False)
    c, mat = particle_pairs(system, state, idx)
    if idx.size == 0:
        return system.model(c, mat, history, dt)
    return evaluated_once(lambda c, mat, h: system.model(c, mat, h, dt), (c, mat, history), idx[0, 0])


def wall_contacts(system, state: State, wall_history: Array, dt) -> ContactOutput:
    """Contact model on every (particle, wall) pair; (N, W, ...) outputs."""
    if nl.per_pair(wall_history):
        raise ValueError(f"wall_history must be (N, W, H) per particle-wall pair without a WallTable; got shape {wall_history.shape}. "
                         "Convert a SimState's with jaxdem.wall_slot_history")
    c, mat = wall_pairs(system, state)
    # material indices are validated non-negative (State.create): the witness of the fusion boundary
    return evaluated_once(lambda c, mat, h: system.model(c, mat, h, dt), (c, mat, wall_history), state.material[0])


class ListedWallContacts(NamedTuple):
    """The wall contacts of a :class:`~jaxdem.neighbours.WallTable`, once per listed particle-wall pair."""

    particle: Array  # (Q,) particle (padding: N)
    wall: Array  # (Q,) wall (padding: 0)
    output: ContactOutput  # (Q, ...)


def listed_wall_pairs(system, state: State, table) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of the particle-wall pairs of a :class:`~jaxdem.neighbours.WallTable`, (Q,)."""
    listed = table.particle < state.count
    p = jnp.where(listed, table.particle, 0)
    walls = state.walls
    c = sphere_plane(
        state.position[p], state.velocity[p], state.angular_velocity[p], state.radius[p], state.mass[p],
        walls.point[table.wall], walls.normal[table.wall], walls.velocity[table.wall], system.model.needs_rotation,
        residual=wall_residual(state, p, table.wall), inertia=_inertias(system, state, p),
    )
    return c._replace(active=c.active & listed), system.materials.pair(state.material[p], walls.material[table.wall])


def _listed_wall_contacts(system, state: State, table, wall_history: Array, dt):
    """The contact model on the particle-wall pairs of ``table``.

    Returns the (N, W) outputs gathered from the table (zero where not listed:
    those pairs are farther apart than the skin), the per-pair outputs, the
    sums over walls of force and torque on each particle, and the force on each wall.
    ``wall_history`` is per table entry, (Q, H), and so is the updated one (``output.history``).
    """
    n, w = state.count, state.walls.count
    listed = table.particle < n
    c, mat = listed_wall_pairs(system, state, table)

    def model(c, mat, history):
        out = system.model(c, mat, history, dt)
        return jax.tree.map(lambda a: jnp.where(listed.reshape(listed.shape + (1,) * (a.ndim - 1)), a, 0), out)

    if not nl.per_pair(wall_history):
        raise ValueError(f"wall_history must be (Q, H) per wall-table entry with a WallTable; got shape {wall_history.shape}. "
                         "Pass a SimState's wall_history with the list's table, or convert it with neighbours.wall_slot_history")
    out = evaluated_once(model, (c, mat, wall_history), table.wall[0])

    per_wall = jax.tree.map(lambda a: nl.spread_walls(table, a), out)
    sums = jax.ops.segment_sum(jnp.concatenate([out.force, out.torque], 1), table.particle, n)
    wall_force = -jax.ops.segment_sum(out.force, table.wall, w)
    return per_wall, ListedWallContacts(table.particle, table.wall, out), sums[:, :state.dim], sums[:, state.dim:], wall_force


def interactions(system, state: State, idx: Array, history: Array, wall_history: Array | None, dt, bonds=None, pairs=None,
                 walls=None, pair_alarm=None) -> Interactions:
    """All forces and torques on the particles at ``state``.

    ``dt`` is the history increment: the step's dt, or 0 to evaluate forces
    without advancing the tangential springs (initialisation, measurement).
    ``bonds`` is the :class:`~jaxdem.bonds.BondState` of a system with a bond
    law (``System.bonds``); its forces are added after the contacts.
    ``pairs`` and ``walls`` are the neighbour list's :class:`~jaxdem.neighbours.PairTable`
    and :class:`~jaxdem.neighbours.WallTable`, if it has them. ``pair_alarm(i, j, output)``
    (optional) is reduced over a pair table's pairs as the contacts are evaluated
    (:func:`_pairs_in_blocks`) and returned as ``Interactions.pair_alarm``.
    """
    per_pair, raised = None, None
    if compact_pairs(system, state, pairs):
        pc, per_pair, force, torque, raised = _pair_contacts(system, state, idx, pairs, history, dt, pair_alarm)
        history = per_pair.output.history
    else:
        pc = particle_contacts(system, state, idx, history, dt)
        force = jnp.sum(pc.force, axis=1)
        torque = jnp.sum(pc.torque, axis=1)
        history = pc.history
    wc, wall_force, listed_walls = None, None, None
    if state.walls is not None and walls is not None:
        wc, listed_walls, f_w, t_w, wall_force = _listed_wall_contacts(system, state, walls, wall_history, dt)
        force, torque = force + f_w, torque + t_w
        wall_history = listed_walls.output.history
    elif state.walls is not None:
        wc = wall_contacts(system, state, wall_history, dt)
        force = force + jnp.sum(wc.force, axis=1)
        torque = torque + jnp.sum(wc.torque, axis=1)
        wall_force = -jnp.sum(wc.force, axis=0)
        wall_history = wc.history
    contact_force = force
    if bonds is not None and system.bonds is not None:
        from .bonds import bond_forces

        bonds, f_b, t_b = bond_forces(system.bonds, bonds, state, dt)
        force, torque = force + f_b, torque + t_b
    if system.gravity is not None:
        force = force + state.mass[:, None] * system.gravity
    if system.applied_force is not None:
        force = force + system.applied_force
    if system.damping is not None:
        force, torque = system.damping(force, torque, state.velocity, state.angular_velocity, state.mass, state.inertia)
    return Interactions(force, torque, history, wall_history, pc, wc, wall_force, bonds, per_pair, listed_walls, contact_force, raised)
