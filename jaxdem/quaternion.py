"""Unit quaternions q = (w, x, y, z) for orientations in 3D (O'Sullivan 2011 §2.8).

A rotation by angle phi about the unit axis n is q = (cos phi/2, sin phi/2 n);
a vector turns as v' = q v q* = R(q) v. The orientation of a body spinning at
the world-frame angular velocity omega obeys dq/dt = (1/2) (0, omega) q, whose
exact solution for omega constant over a step is q(t + dt) = exp(dt omega / 2) q
with exp((0, u)) = (cos|u|, sin|u| u/|u|).

All functions broadcast over leading axes and are gradient-safe at zero
rotation (``jnp.sinc`` has a finite derivative at 0).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

IDENTITY = (1.0, 0.0, 0.0, 0.0)


def multiply(p: Array, q: Array) -> Array:
    """Hamilton product p q, (..., 4)."""
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - jnp.sum(pv * qv, axis=-1, keepdims=True)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w, v], axis=-1)


def conjugate(q: Array) -> Array:
    """q* = (w, -x, -y, -z): the inverse of a unit quaternion."""
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def exp(u: Array) -> Array:
    """exp((0, u)) = (cos|u|, sin|u| u / |u|) for a 3-vector u (..., 3) -> (..., 4).

    |u| is evaluated as sqrt(max(u.u, tiny)) (a clamp, not a select: finite
    gradient at u = 0, where cos and sinc are flat).
    """
    angle = jnp.sqrt(jnp.maximum(jnp.sum(u * u, axis=-1, keepdims=True), jnp.finfo(u.dtype).tiny))
    return jnp.concatenate([jnp.cos(angle), jnp.sinc(angle / jnp.pi) * u], axis=-1)


def about_axis(axis: int, angle: Array) -> Array:
    """The rotation by ``angle`` (...,) about coordinate axis ``axis`` (0, 1, 2), (..., 4)."""
    half = 0.5 * angle
    parts = [jnp.cos(half)] + [jnp.sin(half) if k == axis else jnp.zeros_like(half) for k in range(3)]
    return jnp.stack(parts, axis=-1)


def normalise(q: Array) -> Array:
    return q / jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))


def integrate(q: Array, omega: Array, dt) -> Array:
    """One step of dq/dt = (1/2)(0, omega) q at constant world-frame omega, renormalised.

    q(t + dt) = exp(dt omega / 2) q(t): exact for constant omega (a fixed axis).
    """
    return normalise(multiply(exp(0.5 * dt * omega), q))


def rotate(q: Array, v: Array) -> Array:
    """R(q) v: the body-frame vector v (..., 3) in the world frame."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def rotate_inverse(q: Array, v: Array) -> Array:
    """R(q)^T v: the world-frame vector v in the body frame."""
    return rotate(conjugate(q), v)


def matrix(q: Array) -> Array:
    """The rotation matrix R(q), (..., 3, 3)."""
    return jnp.stack([rotate(q, e) for e in jnp.eye(3, dtype=q.dtype)], axis=-1)


def from_matrix(r) -> Array:
    """A unit quaternion of the proper rotation matrix ``r`` (3, 3) (host-side, NumPy; Shepperd's method)."""
    import numpy as np

    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0] * 4
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)


def angle(q: Array) -> Array:
    """Rotation angle of q, 2 atan2(|(x, y, z)|, w) in [0, 2 pi] (...,).

    Integrated continuously from the identity, q passes through w < 0 after a
    half turn, so a rotation about a fixed axis is reported up to 2 pi.
    """
    return 2.0 * jnp.arctan2(jnp.sqrt(jnp.sum(q[..., 1:] ** 2, axis=-1)), q[..., 0])
