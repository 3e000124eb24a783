"""Stress in the sample, measured inside ``jit`` (O'Sullivan 2011 §9.4).

Sign convention: soil mechanics, **compression positive**.

**Love-Weber (contacts).** For an assembly in static equilibrium occupying
the volume V,

    sigma_ij = (1/V) sum_c f^c_i l^c_j,

with f^c the force that body p exerts on body q at contact c and l^c the
branch vector from p's centre to q's (the minimum image in a periodic cell).
In jaxdem's full neighbour list each pair appears in both rows; with f_ik the
force on i in slot k and d_ik = x_j - x_i,

    sigma = -(1 / (2V)) sum_i sum_k f_ik (x) d_ik.

A particle-wall contact contributes -(1/V) f_iw (x) (s n), the force on the
particle times the vector from its centre to the contact point. The kinetic
part (1/V) sum_p m_p v'_p (x) v'_p is returned separately (it is the momentum
flux of the fluctuating velocities; it vanishes in a quasi-static test and
a wall senses it as extra force only in a dynamic gas).

**Boundary stress (walls).** For an axis-aligned box from
:func:`jaxdem.box_walls` the normal stress on axis a is the mean of the two
walls' normal forces over the face area: sigma_aa = -(F_w . n_w) / A_a.

In 2D the "volume" is the cell area (stress in N/m) unless a thickness is
given (PFC2D: t = 1 m).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..contact.geometry import dot
from ..forces import branch_vectors, wall_residual


def _volume(state, thickness):
    v = state.cell.volume() if state.cell is not None else box_volume(state.walls)
    return v if thickness is None else v * thickness


def contact_stress(state, idx: Array, particle_force: Array, wall_force: Array | None = None, volume=None, thickness=None) -> Array:
    """Love-Weber stress (dim, dim) from the contact forces of one force evaluation.

    Args:
      state: the :class:`~jaxdem.State` the forces were evaluated at.
      idx: (N, K) neighbour slots.
      particle_force: (N, K, dim) force on i in each slot (``ContactOutput.force``).
      wall_force: (N, W, dim) force of each wall on each particle, or ``None``.
      volume: V [m^3]; default the cell volume det h, or the wall box's volume.
    """
    return contact_stress_from_branches(state, branch_vectors(state, idx)[0], particle_force, wall_force, volume, thickness)


def contact_stress_from_branches(state, d: Array, particle_force: Array, wall_force: Array | None = None, volume=None,
                                 thickness=None) -> Array:
    """:func:`contact_stress` with the (N, K, dim) branch vectors ``d`` already gathered (one gather for several stresses)."""
    volume = _volume(state, thickness) if volume is None else volume
    sigma = -0.5 * jnp.einsum("nki,nkj->ij", particle_force, d)
    if wall_force is not None:
        walls = state.walls
        d = state.position[:, None] - walls.point[None]
        residual = wall_residual(state)
        s = dot(d if residual is None else d + residual, walls.normal[None])  # (N, W) distance
        arm = -s[..., None] * walls.normal[None]  # centre -> contact point
        sigma = sigma - jnp.einsum("nwi,nwj->ij", wall_force, arm)
    return sigma / volume


def elastic_force(out) -> Array:
    """The spring part of a ContactOutput's force (dashpots removed), per pair."""
    return out.force - out.normal_damping_force - out.tangential_damping_force


def kinetic_stress(state, volume=None, thickness=None) -> Array:
    """(1/V) sum_p m_p v'_p (x) v'_p, (dim, dim) [Pa]."""
    volume = _volume(state, thickness) if volume is None else volume
    return jnp.einsum("n,ni,nj->ij", state.mass, state.velocity, state.velocity) / volume


def box_extent(walls) -> Array:
    """(dim,) distance between the two walls of each axis of a closed box from :func:`jaxdem.box_walls`."""
    dim = walls.point.shape[1]
    lower, upper = walls.point[0::2], walls.point[1::2]
    return jnp.sum((upper - lower) * jnp.eye(dim), axis=1)


def box_volume(walls) -> Array:
    return jnp.prod(box_extent(walls))


def face_areas(walls) -> Array:
    """(dim,) area of the faces normal to each axis (length in 2D)."""
    ext = box_extent(walls)
    return jnp.prod(ext) / ext


def boundary_stress(walls, wall_force: Array, thickness=None) -> Array:
    """(dim,) normal stress on each axis of a closed box from the forces on its walls [Pa].

    ``wall_force`` (2 dim, dim) is the force the particles exert on each wall
    (``SimState.wall_force``); the two walls of an axis are averaged.
    """
    per_wall = -jnp.sum(wall_force * walls.normal, axis=-1)  # (2 dim,) compressive normal force
    area = face_areas(walls) * (1.0 if thickness is None else thickness)
    return 0.5 * (per_wall[0::2] + per_wall[1::2]) / area


class Invariants(NamedTuple):
    p: Array  # mean stress tr(sigma)/dim
    q: Array  # deviator: sqrt(3/2 s:s) in 3D (= sigma_1 - sigma_3 in a triaxial test), sigma_1 - sigma_2 in 2D
    principal: Array  # (dim,) principal stresses, largest first


def invariants(sigma: Array) -> Invariants:
    """p, q and the principal stresses of the symmetric part of ``sigma`` (compression positive)."""
    sym = 0.5 * (sigma + jnp.swapaxes(sigma, -1, -2))
    dim = sym.shape[-1]
    p = jnp.trace(sym, axis1=-2, axis2=-1) / dim
    principal = jnp.linalg.eigvalsh(sym)[..., ::-1]
    if dim == 3:
        s = sym - p[..., None, None] * jnp.eye(3)
        q = jnp.sqrt(1.5 * jnp.sum(s * s, axis=(-2, -1)))
    else:
        q = principal[..., 0] - principal[..., 1]
    return Invariants(p, q, principal)
