"""Rigid clumps of overlapping spheres (O'Sullivan 2011 §4.2; rigid-body rotation §2.8).

A clump is a rigid body made of member spheres. The members are ordinary
particles of the :class:`~jaxdem.state.State` -- contact detection, neighbour
lists, walls and contact laws are unchanged -- and ``State.clumps`` (a
:class:`Clumps`, ``None`` by default so that nothing here is traced) carries
the bodies and which body each particle belongs to. Members of one clump
never interact (their pairs are masked in :mod:`jaxdem.forces`).

**A step** (hooked into the velocity-Verlet kicks and drift of
:mod:`jaxdem.integrate`):

* half kick: the member forces and torques are summed onto their bodies,
  F_b = sum F_i, T_b = sum (r_i x F_i + T_i) with r_i = x_i - X_b;
  v_b += dt/2 F_b / M and, in the principal (body) frame,
  pi += dt/2 R^T T_b with pi = I omega_body the body angular momentum;
* drift: X_b += dt v_b; the free rotation over dt by the symmetric splitting
  of the rigid-rotor kinetic energy T = sum_k pi_k^2 / 2 I_k into exact
  rotations about the principal axes,

      R_1(dt/2) R_2(dt/2) R_3(dt) R_2(dt/2) R_1(dt/2),

  where R_k(h) turns the body by phi = h pi_k / I_k about its axis k
  (q <- q (cos phi/2, sin phi/2 e_k)) and the body-frame angular momentum by
  -phi (Dullweber, Leimkuhler & McLachlan 1997, J. Chem. Phys. 107, 5840;
  the free-rotor part of NO_SQUISH, Miller et al. 2002, J. Chem. Phys. 116,
  8649). With the kicks this is a symmetric (time-reversible) splitting of
  exact flows: symplectic, second order in dt, and it conserves the world
  angular momentum R pi exactly in the absence of torque (each sub-rotation
  leaves R pi unchanged); the kinetic energy error is bounded and O(dt^2);
* members follow: x_i = X_b + R(q_b) s_i, v_i = v_b + omega_b x r_i,
  omega_i = omega_b (s_i: the member's offset in the body frame).

In 2D the body angle theta advances by dt omega (the free rotation about
the out-of-plane axis is exact) and I is the moment about that axis.

**Geometry** (:func:`geometry`, host-side) of a clump of density rho:
``method="exact"`` is exact for members that do not overlap (sum of
2/5 m r^2 plus the parallel-axis terms) and for two overlapping spheres
(the union cut at the radical plane into two truncated spheres, each
integrated in closed form -- the lens is counted once); ``"voxel"``
integrates rho over the union on a grid of ``resolution^3`` cells (any
number of overlapping members; PFC's density-over-the-clump-volume
convention); ``"sum"`` sums the member spheres ignoring their overlap
(YADE's default clump inertia). The tensor is diagonalised: the
eigenvectors are the body frame, the eigenvalues the principal moments.

**Member masses** are lumped masses m_i (sum m_i = M, sum m_i r_i = 0, as
close as possible to the members' volume shares) so that uniform gravity,
applied to each member as m_i g by :mod:`jaxdem.forces`, gives exactly the
weight M g at the centre of mass and no spurious torque; they also enter the
contact effective mass m* of the dashpots.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import quaternion
from ._pytree import pytree_dataclass
from .contact.geometry import cross, spin_cross

METHODS = ("exact", "voxel", "sum")


@pytree_dataclass
class Clumps:
    """B rigid bodies made of member particles.

    Attributes:
      body: (N,) int body of each particle, -1 for a free particle.
      offset: (N, dim) position of each member's centre in its body frame [m] (0 for free particles).
      position: (B, dim) centres of mass [m].
      velocity: (B, dim) [m/s].
      orientation: (B, 4) unit quaternion body -> world (3D) or (B, 1) angle [rad] (2D).
      angular_velocity: (B, 3) or (B, 1) world frame [rad/s].
      mass: (B,) [kg].
      inertia: (B, 3) principal moments (3D) or (B, 1) moment about z (2D) [kg m^2].
    """

    body: Array
    offset: Array
    position: Array
    velocity: Array
    orientation: Array
    angular_velocity: Array
    mass: Array
    inertia: Array

    @property
    def count(self) -> int:
        return self.position.shape[0]

    def apart(self, j: Array, i: Array | None = None) -> Array:
        """True where particles i and j are not members of the same clump: (N, K) for a neighbour
        list ``j`` (i its row), or per pair given ``i``."""
        bi, bj = (self.body[:, None] if i is None else self.body[i]), self.body[j]
        return (bi < 0) | (bi != bj)


# ----------------------------------------------------------------------------
# geometry (host, NumPy)


def _truncated_sphere(radius: float, cut: float) -> np.ndarray:
    """Integrals over the part z <= cut of a ball of ``radius`` centred at 0 (cut in [-R, R]):
    volume, int z, int z^2, int (x^2 + y^2) dV (discs of radius^2 R^2 - z^2)."""
    def antiderivatives(z):
        r2 = radius * radius
        return np.array([r2 * z - z**3 / 3, r2 * z**2 / 2 - z**4 / 4, r2 * z**3 / 3 - z**5 / 5,
                         0.5 * (r2 * r2 * z - 2 * r2 * z**3 / 3 + z**5 / 5)])
    return np.pi * (antiderivatives(cut) - antiderivatives(-radius))


def two_sphere_union(a: float, b: float, d: float) -> dict:
    """Volume, centroid and second moments of the union of balls of radii a (at 0) and b (at d e_z).

    The union is cut by the radical plane z = h = (d^2 + a^2 - b^2) / (2 d) into
    the part of ball a below h and the part of ball b above it, each a truncated
    ball integrated exactly (the lens is counted once). Members that do not
    overlap give the two full balls; a ball inside the other gives the larger one.

    Returns:
      dict with ``volume``, ``centroid`` (distance from a's centre along e_z),
      ``axial`` = int (x^2 + y^2) dV and ``perpendicular`` = int (x^2 + (z - Z)^2) dV
      about the centroid Z, all per unit density.
    """
    if d >= a + b or d <= abs(a - b):  # apart (no lens) or one inside the other
        if d <= abs(a - b):
            big = max(a, b)
            parts = [(_truncated_sphere(big, big), 0.0 if a >= b else d, 1.0)]
        else:
            parts = [(_truncated_sphere(a, a), 0.0, 1.0), (_truncated_sphere(b, b), d, -1.0)]
    else:
        h = (d * d + a * a - b * b) / (2 * d)
        parts = [(_truncated_sphere(a, h), 0.0, 1.0), (_truncated_sphere(b, d - h), d, -1.0)]
    volume = sum(p[0][0] for p in parts)
    first = sum(centre * p[0] + sign * p[1] for p, centre, sign in parts)  # int z dV (b's part mirrored: z = d - z')
    second = sum(centre**2 * p[0] + 2 * centre * sign * p[1] + p[2] for p, centre, sign in parts)  # int z^2 dV
    axial = sum(p[3] for p, _, _ in parts)
    z = first / volume
    return {"volume": volume, "centroid": z, "axial": axial, "perpendicular": 0.5 * axial + second - volume * z * z}


def _overlapping(centres: np.ndarray, radii: np.ndarray) -> bool:
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    gap = d - radii[:, None] - radii[None]
    np.fill_diagonal(gap, np.inf)
    return bool(np.any(gap < 0))


def _sum_of_spheres(centres, radii, density):
    """Each member 2/5 m r^2 about its centre plus m (|r|^2 1 - r r) (parallel axes), overlaps not removed."""
    m = density * 4 / 3 * np.pi * radii**3
    com = m @ centres / m.sum()
    r = centres - com
    tensor = np.eye(3) * np.sum(0.4 * m * radii**2 + m * np.sum(r * r, axis=1)) - np.einsum("i,ij,ik->jk", m, r, r)
    return m.sum(), com, tensor


def _voxels(centres, radii, density, resolution: int):
    lo = (centres - radii[:, None]).min(0)
    hi = (centres + radii[:, None]).max(0)
    h = (hi - lo) / resolution
    axes = [lo[k] + h[k] * (np.arange(resolution) + 0.5) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    inside = np.zeros(len(grid), bool)
    for c, r in zip(centres, radii):
        inside |= np.sum((grid - c) ** 2, axis=1) <= r * r
    p = grid[inside]
    dm = density * np.prod(h)
    mass = dm * len(p)
    com = p.mean(0)
    r = p - com
    tensor = dm * (np.eye(3) * np.sum(r * r) - r.T @ r)
    return mass, com, tensor


def geometry(centres, radii, density: float, method: str = "exact", resolution: int = 96) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia tensor (about the centre of mass) of a clump of spheres.

    Args:
      centres: (n, 3) member centres [m] (2D: (n, 2), taken in the plane z = 0).
      radii: (n,) [m].
      density: [kg/m^3].
      method: ``"exact"`` (non-overlapping members, or two overlapping ones:
        lens-corrected closed form), ``"voxel"`` (grid integration of the
        union, any overlaps; error ~ 1/resolution), ``"sum"`` (members summed,
        overlaps counted twice, as YADE does by default).
      resolution: voxels per side for ``"voxel"``.
    Returns:
      (mass [kg], centre of mass (dim,) [m], inertia tensor (3, 3) [kg m^2]).
    """
    centres = np.asarray(centres, float)
    radii = np.asarray(radii, float)
    dim = centres.shape[1]
    c3 = np.pad(centres, ((0, 0), (0, 3 - dim)))
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    if method == "sum" or (method == "exact" and not _overlapping(c3, radii)):
        mass, com, tensor = _sum_of_spheres(c3, radii, density)
    elif method == "exact":
        if len(radii) != 2:
            raise ValueError(f"method='exact' handles non-overlapping members or two overlapping spheres; this clump has {len(radii)} "
                             "members that overlap: use method='voxel' (union integrated on a grid) or 'sum' (overlaps counted twice)")
        axis = c3[1] - c3[0]
        d = float(np.linalg.norm(axis))
        u = two_sphere_union(radii[0], radii[1], d)
        e = axis / d
        mass = density * u["volume"]
        com = c3[0] + u["centroid"] * e
        i_axial, i_perp = density * u["axial"], density * u["perpendicular"]
        tensor = i_perp * np.eye(3) + (i_axial - i_perp) * np.outer(e, e)
    else:
        mass, com, tensor = _voxels(c3, radii, density, int(resolution))
    return float(mass), com[:dim], tensor


def principal_axes(tensor) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments (3,) ascending and the rotation Q (3, 3) whose columns are the axes (det Q = +1)."""
    moments, axes = np.linalg.eigh(np.asarray(tensor, float))
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    return moments, axes


def _lumped_masses(share: np.ndarray, offsets: np.ndarray, mass: float, where: str) -> np.ndarray:
    """The masses closest to ``share`` with sum m = mass and sum m r = 0 (least-norm correction)."""
    a = np.vstack([np.ones(len(share)), offsets.T])
    b = np.concatenate([[mass], np.zeros(offsets.shape[1])])
    m = share - np.linalg.pinv(a) @ (a @ share - b)
    if np.any(m <= 0) or not np.allclose(a @ m, b, rtol=1e-9, atol=1e-9 * mass * (1 + np.abs(offsets).max())):
        raise ValueError(f"{where}: the members cannot carry positive masses that put the centre of mass where the clump's is "
                         "(a member far outside the others' union?)")
    return m


# ----------------------------------------------------------------------------
# building a State with clumps


def attach(state, materials, body, method: str = "exact", resolution: int = 96, angular_velocity=None):
    """Group particles of ``state`` into rigid clumps.

    The member spheres are placed by the caller (e.g. with :func:`place`); each
    body's mass, centre of mass and principal inertia are computed from its
    members (:func:`geometry`), its velocity is the mass-weighted mean of the
    members' and its spin is ``angular_velocity``; the members are then set to
    move rigidly with it.

    Args:
      state: particles (free spheres and members alike), no periodic cell.
      materials: the material table (member densities).
      body: (N,) int, the clump of each particle (0 .. B-1), -1 for a free sphere.
      method: see :func:`geometry`.
      resolution: see :func:`geometry`.
      angular_velocity: (B, 3) or (B, 1) initial spins [rad/s] (default 0).
    Returns:
      the State with ``clumps`` set and member masses lumped (module doc).
    """
    body = np.asarray(body, dtype=np.int64)
    n, dim = state.count, state.dim
    if body.shape != (n,):
        raise ValueError(f"body must have one entry per particle, shape ({n},); got {body.shape}")
    if state.cell is not None:
        raise ValueError("clumps in a periodic cell are not supported; pass a State with cell=None")
    count = int(body.max()) + 1 if n else 0
    if np.any(body < -1) or count < 1 or set(np.unique(body[body >= 0])) != set(range(count)):
        raise ValueError("body must hold -1 (a free sphere) or clump indices 0 .. B-1, every clump with at least one member")
    if np.any(np.asarray(state.driven)[body >= 0]):
        raise ValueError("clump members cannot be driven particles (State.driven must be False for them)")
    x = np.asarray(state.position, float)
    r = np.asarray(state.radius, float)
    v = np.asarray(state.velocity, float)
    rho = np.asarray(materials.density)[np.asarray(state.material)]
    sphere_mass = 4 / 3 * np.pi * rho * r**3
    if dim == 2 and not np.allclose(np.asarray(state.mass), sphere_mass, rtol=1e-6):
        raise ValueError("2D clumps are made of spheres moving in the plane: create the State without thickness")
    mass = np.asarray(state.mass, float).copy()
    offset = np.zeros((n, dim))
    rot = 1 if dim == 2 else 3
    com, vel, q, mb, inertia = (np.zeros((count, dim)), np.zeros((count, dim)), np.zeros((count, 1 if dim == 2 else 4)),
                                np.zeros(count), np.zeros((count, rot)))
    for k in range(count):
        members = np.flatnonzero(body == k)
        where = f"clump {k}"
        if np.ptp(rho[members]) > 1e-12 * rho[members].max():
            raise ValueError(f"{where}: all members of a clump must have the same density")
        m, c, tensor = geometry(x[members], r[members], float(rho[members[0]]), method, resolution)
        if dim == 2:
            axes, moments, q[k] = np.eye(2), np.array([tensor[2, 2]]), 0.0
        else:
            moments, axes = principal_axes(tensor)
            q[k] = quaternion.from_matrix(axes)
        s = (x[members] - c) @ axes  # body-frame offsets
        offset[members] = s
        mass[members] = _lumped_masses(sphere_mass[members] * m / sphere_mass[members].sum(), x[members] - c, m, where)
        com[k], mb[k], inertia[k] = c, m, moments
        vel[k] = mass[members] @ v[members] / m
    w = np.zeros((count, rot)) if angular_velocity is None else np.broadcast_to(np.asarray(angular_velocity, float), (count, rot))
    dtype = state.position.dtype
    clumps = Clumps(jnp.asarray(body, jnp.int32), jnp.asarray(offset, dtype), jnp.asarray(com, dtype), jnp.asarray(vel, dtype),
                    jnp.asarray(q, dtype), jnp.asarray(w, dtype), jnp.asarray(mb, dtype), jnp.asarray(inertia, dtype))
    # compensated positions (jaxdem.compensated) do not reach clumps: init refuses a clump scene too far from the origin
    return follow(state.replace(mass=jnp.asarray(mass, dtype), clumps=clumps, position_residual=None))


def place(centres, radii, positions, orientations=None, key=None):
    """Member spheres of B copies of one clump shape.

    Args:
      centres: (n, dim) member centres of the shape, relative to any origin [m].
      radii: (n,) [m].
      positions: (B, dim) where each copy's origin goes [m].
      orientations: (B, 4) quaternions (3D) or (B,) angles (2D) turning each copy;
        default: uniformly random from ``key`` (a ``jax.random`` key), or none
        (every copy as given) when ``key`` is None too.
    Returns:
      (B n, dim) member positions, (B n,) radii and (B n,) body indices, for
      ``State.create`` and :func:`attach`.
    """
    centres = np.asarray(centres, float)
    positions = np.atleast_2d(np.asarray(positions, float))
    b, dim = positions.shape
    if orientations is None and key is not None:
        if dim == 3:
            g = np.asarray(jax.random.normal(key, (b, 4)))
            orientations = g / np.linalg.norm(g, axis=1, keepdims=True)
        else:
            orientations = np.asarray(jax.random.uniform(key, (b,), minval=0.0, maxval=2 * np.pi))
    if orientations is None:
        turned = np.broadcast_to(centres, (b,) + centres.shape)
    elif dim == 3:
        turned = np.asarray(quaternion.rotate(jnp.asarray(orientations, float)[:, None], jnp.asarray(centres)[None]))
    else:
        t = np.asarray(orientations, float).reshape(b)
        rot = np.stack([np.stack([np.cos(t), -np.sin(t)], -1), np.stack([np.sin(t), np.cos(t)], -1)], -2)
        turned = np.einsum("bij,nj->bni", rot, centres)
    x = (positions[:, None] + turned).reshape(-1, dim)
    return x, np.tile(np.asarray(radii, float), b), np.repeat(np.arange(b), len(centres))


# ----------------------------------------------------------------------------
# dynamics (pure; called from jaxdem.integrate when State.clumps is set)


def _rotate(orientation: Array, v: Array) -> Array:
    """Body -> world: the quaternion rotation (3D) or the rotation by theta (2D)."""
    if orientation.shape[-1] == 4:
        return quaternion.rotate(orientation, v)
    c, s = jnp.cos(orientation[..., 0]), jnp.sin(orientation[..., 0])
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def _gather(c: Clumps, values: Array) -> Array:
    """Per-body values at each particle (body 0's for free particles; mask them)."""
    return values[jnp.maximum(c.body, 0)]


def arms(state) -> Array:
    """(N, dim) r_i = R(q_b) s_i, from each member's body centre to its centre (0 for free particles)."""
    c = state.clumps
    return jnp.where((c.body >= 0)[:, None], _rotate(_gather(c, c.orientation), c.offset), 0.0)


def follow(state):
    """Members at x_i = X_b + r_i, moving with v_i = v_b + w_b x r_i, spinning at w_b."""
    c = state.clumps
    member = (c.body >= 0)[:, None]
    r = arms(state)
    w = _gather(c, c.angular_velocity)
    return state.replace(
        position=jnp.where(member, _gather(c, c.position) + r, state.position),
        velocity=jnp.where(member, _gather(c, c.velocity) + spin_cross(w, r), state.velocity),
        angular_velocity=jnp.where(member, w, state.angular_velocity),
    )


def resultants(state) -> tuple[Array, Array]:
    """Force (B, dim) and torque about the centre of mass (B, rot) on each body from its members'."""
    c = state.clumps
    seg = jnp.where(c.body >= 0, c.body, c.count)  # free particles go to a dropped extra segment
    force = jax.ops.segment_sum(state.force, seg, c.count + 1)[: c.count]
    moment = cross(arms(state), state.force) + state.torque
    return force, jax.ops.segment_sum(moment, seg, c.count + 1)[: c.count]


def half_kick(state, dt):
    """v_b += dt/2 F_b/M; body-frame angular momentum pi += dt/2 R^T T_b; then the members follow."""
    c = state.clumps
    force, torque = resultants(state)
    velocity = c.velocity + (0.5 * dt / c.mass)[:, None] * force
    if c.orientation.shape[-1] == 1:
        spin = c.angular_velocity + 0.5 * dt * torque / c.inertia
    else:
        q = c.orientation
        pi = c.inertia * quaternion.rotate_inverse(q, c.angular_velocity) + 0.5 * dt * quaternion.rotate_inverse(q, torque)
        spin = quaternion.rotate(q, pi / c.inertia)
    return follow(state.replace(clumps=c.replace(velocity=velocity, angular_velocity=spin)))


#: the symmetric splitting of the free rotor: (principal axis, fraction of dt)
SPLITTING = ((0, 0.5), (1, 0.5), (2, 1.0), (1, 0.5), (0, 0.5))


def free_rotation(q: Array, pi: Array, inertia: Array, dt) -> tuple[Array, Array]:
    """Torque-free rotation over dt: R_1(dt/2) R_2(dt/2) R_3(dt) R_2(dt/2) R_1(dt/2) (module doc).

    Args:
      q: (B, 4) orientations body -> world; pi: (B, 3) body-frame angular momenta;
      inertia: (B, 3) principal moments.
    """
    for axis, fraction in SPLITTING:
        phi = fraction * dt * pi[:, axis] / inertia[:, axis]
        q = quaternion.multiply(q, quaternion.about_axis(axis, phi))
        pi = quaternion.rotate(quaternion.about_axis(axis, -phi), pi)
    return quaternion.normalise(q), pi


def drift(state, dt):
    """X_b += dt v_b, the free rotation over dt, then the members follow."""
    c = state.clumps
    position = c.position + dt * c.velocity
    if c.orientation.shape[-1] == 1:
        orientation, spin = c.orientation + dt * c.angular_velocity, c.angular_velocity
    else:
        pi = c.inertia * quaternion.rotate_inverse(c.orientation, c.angular_velocity)
        orientation, pi = free_rotation(c.orientation, pi, c.inertia, dt)
        spin = quaternion.rotate(orientation, pi / c.inertia)
    return follow(state.replace(clumps=c.replace(position=position, orientation=orientation, angular_velocity=spin)))


def kinetic_energy(state) -> tuple[Array, Array]:
    """(translational, rotational) kinetic energy [J] of the free particles and the bodies."""
    c = state.clumps
    free = (c.body < 0)[:, None]
    trans = 0.5 * jnp.sum(jnp.where(free, state.mass[:, None] * state.velocity**2, 0.0)) + 0.5 * jnp.sum(c.mass[:, None] * c.velocity**2)
    rot = 0.5 * jnp.sum(jnp.where(free, state.inertia[:, None] * state.angular_velocity**2, 0.0))
    if c.orientation.shape[-1] == 1:
        return trans, rot + 0.5 * jnp.sum(c.inertia * c.angular_velocity**2)
    w_body = quaternion.rotate_inverse(c.orientation, c.angular_velocity)
    return trans, rot + 0.5 * jnp.sum(c.inertia * w_body**2)


def angular_momentum(state) -> Array:
    """(B, 3) world-frame angular momentum of each body about its centre of mass (3D)."""
    c = state.clumps
    return quaternion.rotate(c.orientation, c.inertia * quaternion.rotate_inverse(c.orientation, c.angular_velocity))
