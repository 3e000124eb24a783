"""Geometry and kinematics of one contact, as seen from body i.

Every contact law in :mod:`jaxdem.contact` reads a :class:`Contact`; how it was
made -- sphere against sphere, sphere against plane -- is decided here, so the
laws are written once and serve particles and walls alike.

Conventions (body i against body j):

* ``normal`` n is the unit vector from i's centre towards j (for a wall: minus
  the wall's inward normal);
* ``overlap`` delta = R_i + R_j - |x_j - x_i| (sphere-sphere), R_i - s
  (sphere-plane at distance s); in contact when delta > 0;
* ``velocity`` is the velocity of i's surface relative to j's at the contact
  point, v = (v_i - v_j) + w_i x (a_i n) + w_j x (a_j n), with a_i, a_j the
  distances from the centres to the contact point; its normal part
  v.n = d(delta)/dt is the approach rate;
* ``arm`` a_i, so that the torque on i of a contact force F is a_i n x F;
* ``spin`` w_i - w_j, the relative angular velocity (``None`` when rotation is
  not integrated); rolling and twisting laws read it (against a wall, w_i);
* ``rolling_inertia`` I_r, the inertia of the relative rolling mode, each body
  turning about the contact point: 1/I_r = 1/(I_i + m_i a_i^2) + 1/(I_j + m_j a_j^2)
  (Ai et al. 2011, eq. 13; a wall adds nothing), the same for both rows of a
  pair; computed only when the bodies' inertias are passed (rolling laws).

The contact point is where the plane through the intersection of the two
surfaces meets the line of centres, a_i = (d^2 + R_i^2 - R_j^2) / (2 d), which is
the middle of the overlap, R_i - delta/2, for equal spheres (for unequal ones
they differ by delta (R_i - R_j) / (2 d); LIGGGHTS uses R_i - delta/2). Against a
wall the arm is the centre's distance to the plane, s = R_i - delta (LIGGGHTS:
R_i - delta/2; a 0.06 % difference in the Kharaz rebound spin).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array


class Contact(NamedTuple):
    normal: Array  # (dim,) unit, from i towards j
    overlap: Array  # () delta [m]
    velocity: Array  # (dim,) relative surface velocity of i w.r.t. j at the contact point
    arm: Array  # () distance from i's centre to the contact point [m]
    radius: Array  # () effective radius R*
    mass: Array  # () effective mass m*
    active: Array  # () bool: a real body pair that overlaps
    spin: Array | None = None  # (rot,) relative angular velocity w_i - w_j [rad/s] (None without rotation)
    rolling_inertia: Array | None = None  # () I_r of the relative rolling mode [kg m^2] (rolling laws; None: not computed)


#: overlaps below this fraction of R* are evaluated at the floor (see clamped_overlap)
OVERLAP_FLOOR = 1e-12


def clamped_overlap(c: Contact) -> Array:
    """max(delta, 1e-12 R*): the overlap at which a law evaluates sqrt(delta) etc.

    A clamp rather than a select: it is continuous at delta = 0 (so two copies
    of the contact predicate that XLA rounds differently cannot disagree by
    more than a negligible force), and its gradient stays finite off contact
    (a floor at the smallest float underflows to zero on CPUs that flush
    denormals, and sqrt'(0) = inf turns masked gradients into NaN).
    """
    return jnp.maximum(c.overlap, OVERLAP_FLOOR * c.radius)


# Vector algebra on the last axis (length 2 or 3) is written out component by component. XLA:CPU compiles
# a reduction over a minor axis of length 3 (jnp.sum(a * b, axis=-1), jnp.linalg.norm, jnp.cross) into a
# slow inner loop; the written-out form fuses into one elementwise kernel (measured on the contact kernel's
# pattern of normals, projections, norms and a cross product: 5x faster, docs/performance.md).


@jax.custom_jvp
def dot(a: Array, b: Array) -> Array:
    """a . b over the last axis (no keepdims): sum_k a_k b_k, written out.

    Its tangent is the reduction form (``custom_jvp``): differentiated, the
    written-out form made forward-mode Jacobians through a lab rollout 2x
    slower (measured on the twin calibration), while the reduction form
    keeps them at their old cost.
    """
    out = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * b[..., k]
    return out


@dot.defjvp
def _dot_jvp(primals, tangents):
    a, b = primals
    ta, tb = tangents
    return dot(a, b), jnp.sum(ta * b + a * tb, axis=-1)


def cross(a: Array, b: Array) -> Array:
    """a x b for 3-vectors; for 2D, a and b are in-plane and the result is (1,)."""
    if a.shape[-1] == 3:
        return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                          a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                          a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)
    return (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])[..., None]


def spin_cross(w: Array, r: Array) -> Array:
    """w x r where w is (3,) in 3D or (1,) (about the out-of-plane axis) in 2D."""
    if r.shape[-1] == 3:
        return cross(w, r)
    return w[..., 0:1] * jnp.stack([-r[..., 1], r[..., 0]], axis=-1)


def _safe_norm(v: Array, valid: Array) -> Array:
    r2 = dot(v, v)
    return jnp.sqrt(jnp.where(valid, r2, 1.0))


def sphere_sphere(dx, dv, wi, wj, ri, rj, mi, mj, valid, rotation: bool = True, inertia=None) -> Contact:
    """Contact between spheres (disks) i and j; ``valid`` masks padding slots.

    Args:
      dx: branch vector x_j - x_i (the minimum image in a periodic cell).
      dv: relative velocity of the centres v_i - v_j (in a deforming cell it
        includes the affine part -L dx, see :mod:`jaxdem.cell`).
      inertia: (I_i, I_j), the moments of inertia, to compute ``rolling_inertia``; or ``None``.
    """
    valid = valid & (dot(dx, dx) > 0)
    dist = _safe_norm(dx, valid)
    inverse = 1.0 / dist  # one reciprocal for n and the arm (a float64 divide costs ~10 multiplies)
    n = dx * inverse[..., None]
    overlap = ri + rj - dist
    arm_i = (dist**2 + ri**2 - rj**2) * (0.5 * inverse)
    v = dv
    spin = None
    if rotation:
        arm_j = dist - arm_i
        v = v + spin_cross(wi, arm_i[..., None] * n) + spin_cross(wj, arm_j[..., None] * n)
        spin = wi - wj
    rolling_inertia = None
    if rotation and inertia is not None:
        about_i, about_j = inertia[0] + mi * arm_i**2, inertia[1] + mj * arm_j**2  # each body about the contact point
        rolling_inertia = about_i * about_j / (about_i + about_j)
    active = valid & (overlap > 0)
    return Contact(n, jnp.where(valid, overlap, 0.0), v, arm_i, ri * rj / (ri + rj), mi * mj / (mi + mj), active, spin, rolling_inertia)


def sphere_plane(xi, vi, wi, ri, mi, point, wall_normal, wall_velocity, rotation: bool = True, residual=None, inertia=None) -> Contact:
    """Contact between sphere i and an infinite plane (a rigid, non-rotating body).

    ``inertia``: I_i, to compute ``rolling_inertia`` = I_i + m_i s^2; or ``None``. ``residual``: with compensated positions (:mod:`jaxdem.compensated`), the
    sphere's position residual minus the wall point's; the centre's distance to
    the plane is then ((x_i - p) + residual) . n.
    """
    d = xi - point
    s = dot(d if residual is None else d + residual, wall_normal)
    n = -jnp.broadcast_to(wall_normal, jnp.broadcast_shapes(xi.shape, wall_normal.shape))
    overlap = ri - s
    v = vi - wall_velocity
    spin = None
    if rotation:
        v = v + spin_cross(wi, s[..., None] * n)
        spin = wi
    rolling_inertia = inertia + mi * s**2 if rotation and inertia is not None else None
    return Contact(n, overlap, v, s, ri, mi, overlap > 0, spin, rolling_inertia)
