"""Velocity Verlet for translation and rotation (O'Sullivan 2011 §2.3, eqs. 2.7-2.11).

    v(t + dt/2) = v(t) + dt/2 F(t)/m             (half kick)
    x(t + dt)   = x(t) + dt v(t + dt/2)           (drift)
    v(t + dt)   = v(t + dt/2) + dt/2 F(t + dt)/m  (half kick)

and the same for the angular velocity of a sphere (w += dt/2 T/I; spheres
and disks need no orientation for their dynamics). When the state tracks an
orientation, the drift also advances it with the half-step spin: theta += dt w
in 2D, q <- exp(dt w/2) q in 3D (exact for a spin constant over the step;
:func:`jaxdem.quaternion.integrate`). Forces that depend on velocity (dashpots)
are evaluated with the half-step velocity, as in LIGGGHTS ``nve/sphere``.
The scheme is second-order accurate and symplectic without damping; it is
the book's central-difference (leapfrog) scheme written at whole steps.

Driven particles keep their velocity and spin; walls translate with theirs.
In a periodic cell the drift also deforms the cell (:func:`jaxdem.cell.drift`).
With compensated positions (float32 far from the origin) the drift is an
error-free sum (:mod:`jaxdem.compensated`).
"""

from __future__ import annotations

import jax.numpy as jnp

from . import clump, compensated, quaternion
from .cell import drift as periodic_drift
from .state import State


def advance_orientation(orientation, angular_velocity, dt):
    """theta + dt w (2D, (N, 1)) or exp(dt w / 2) q renormalised (3D, (N, 4))."""
    if orientation.shape[-1] == 1:
        return orientation + dt * angular_velocity
    return quaternion.integrate(orientation, angular_velocity, dt)


def half_kick(state: State, dt, rotation: bool) -> State:
    free = ~state.driven[:, None]
    velocity = jnp.where(free, state.velocity + (0.5 * dt / state.mass)[:, None] * state.force, state.velocity)
    if not rotation:
        return _clumps(state.replace(velocity=velocity), clump.half_kick, dt)
    spin = jnp.where(free, state.angular_velocity + (0.5 * dt / state.inertia)[:, None] * state.torque, state.angular_velocity)
    return _clumps(state.replace(velocity=velocity, angular_velocity=spin), clump.half_kick, dt)


def _clumps(state: State, update, dt) -> State:
    """Rigid clumps (if any) integrated as bodies; their members are overwritten (:mod:`jaxdem.clump`)."""
    return state if state.clumps is None else update(state, dt)


def drift(state: State, dt, rotation: bool) -> State:
    del rotation  # spheres need no orientation
    if state.cell is not None:  # fluctuating velocity + affine motion of the cell (jaxdem.cell)
        position, cell = periodic_drift(state.position, state.velocity, state.cell, dt)
        orientation = None if state.orientation is None else advance_orientation(state.orientation, state.angular_velocity, dt)
        return state.replace(position=position, cell=cell, orientation=orientation)
    if state.position_residual is None:
        state = state.replace(position=state.position + dt * state.velocity)
    else:  # float32 far from the origin: no step lost to rounding (jaxdem.compensated)
        position, residual = compensated.drift(state.position, state.position_residual, dt * state.velocity)
        state = state.replace(position=position, position_residual=residual)
    if state.orientation is not None:
        state = state.replace(orientation=advance_orientation(state.orientation, state.angular_velocity, dt))
    if state.walls is not None:
        walls = state.walls
        if walls.point_residual is None:
            walls = walls.replace(point=walls.point + dt * walls.velocity)
        else:
            point, residual = compensated.drift(walls.point, walls.point_residual, dt * walls.velocity)
            walls = walls.replace(point=point, point_residual=residual)
        state = state.replace(walls=walls)
    return _clumps(state, clump.drift, dt)
