"""From state to forces: every contact of every particle, then the sums.

One force evaluation gathers, for each particle i and each neighbour slot k,
the pair (i, idx[i, k]); builds its :class:`~jaxdem.contact.geometry.Contact`;
evaluates the contact model on the whole (N, K) array at once (the law is
written for one pair and broadcasts); and sums over k. Walls are handled the
same way on an (N, W) array. Nothing is scattered: the list is full, so the
force on i is a row sum (Newton's third law holds because row j computes the
mirror contact).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from .contact.geometry import Contact, sphere_plane, sphere_sphere
from .contact.model import ContactOutput
from .materials import PairMaterial
from .state import State


class Interactions(NamedTuple):
    force: Array  # (N, dim) contact + body forces on each particle
    torque: Array  # (N, rot) or (N, 0) without friction
    history: Array  # (N, K, dim) updated tangential history of particle contacts
    wall_history: Array | None  # (N, W, dim)
    particle: ContactOutput  # per slot, (N, K, ...)
    wall: ContactOutput | None  # per particle-wall pair, (N, W, ...)
    wall_force: Array | None  # (W, dim) force exerted by the particles on each wall
    bonds: Any = None  # updated jaxdem.bonds.BondState, or None without bonds


def branch_vectors(state: State, idx: Array) -> tuple[Array, Array, Array]:
    """Branch vectors d = x_j - x_i and centre velocities v_i - v_j of every slot, (N, K, dim).

    In a periodic cell d is the minimum image and the relative velocity
    includes the affine velocity difference across it, -L d (:mod:`jaxdem.cell`).
    Also returns the gather index (padding slots point at particle 0).
    """
    j = jnp.where(idx < state.count, idx, 0)
    dx = state.position[j] - state.position[:, None]
    dv = state.velocity[:, None] - state.velocity[j]
    if state.cell is not None:
        dx = state.cell.minimum_image(dx)
        dv = dv - state.cell.affine_velocity(dx)
    return dx, dv, j


def particle_pairs(system, state: State, idx: Array) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of every (particle, neighbour slot) pair, (N, K)."""
    dx, dv, j = branch_vectors(state, idx)
    w = state.angular_velocity
    valid = idx < state.count
    if state.clumps is not None:  # members of one rigid clump never interact
        valid = valid & state.clumps.apart(j)
    c = sphere_sphere(
        dx, dv, w[:, None], w[j], state.radius[:, None], state.radius[j], state.mass[:, None], state.mass[j],
        valid, system.model.needs_rotation,
    )
    return c, system.materials.pair(state.material[:, None], state.material[j])


def wall_pairs(system, state: State) -> tuple[Contact, PairMaterial]:
    """Contacts and effective materials of every (particle, wall) pair, (N, W)."""
    walls = state.walls
    c = sphere_plane(
        state.position[:, None], state.velocity[:, None], state.angular_velocity[:, None], state.radius[:, None], state.mass[:, None],
        walls.point[None], walls.normal[None], walls.velocity[None], system.model.needs_rotation,
    )
    return c, system.materials.pair(state.material[:, None], walls.material[None, :])


def particle_contacts(system, state: State, idx: Array, history: Array, dt) -> ContactOutput:
    """Contact model on every (particle, neighbour slot) pair; (N, K, ...) outputs."""
    c, mat = particle_pairs(system, state, idx)
    return system.model(c, mat, history, dt)


def wall_contacts(system, state: State, wall_history: Array, dt) -> ContactOutput:
    """Contact model on every (particle, wall) pair; (N, W, ...) outputs."""
    c, mat = wall_pairs(system, state)
    return system.model(c, mat, wall_history, dt)


def interactions(system, state: State, idx: Array, history: Array, wall_history: Array | None, dt, bonds=None) -> Interactions:
    """All forces and torques on the particles at ``state``.

    ``dt`` is the history increment: the step's dt, or 0 to evaluate forces
    without advancing the tangential springs (initialisation, measurement).
    ``bonds`` is the :class:`~jaxdem.bonds.BondState` of a system with a bond
    law (``System.bonds``); its forces are added after the contacts.
    """
    pc = particle_contacts(system, state, idx, history, dt)
    force = jnp.sum(pc.force, axis=1)
    torque = jnp.sum(pc.torque, axis=1)
    wc, wall_force = None, None
    if state.walls is not None:
        wc = wall_contacts(system, state, wall_history, dt)
        force = force + jnp.sum(wc.force, axis=1)
        torque = torque + jnp.sum(wc.torque, axis=1)
        wall_force = -jnp.sum(wc.force, axis=0)
        wall_history = wc.history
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
    return Interactions(force, torque, pc.history, wall_history, pc, wc, wall_force, bonds)
