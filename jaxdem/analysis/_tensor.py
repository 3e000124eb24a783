"""Small tensor helpers shared by the measures; pure, on NumPy or JAX arrays.

Every kernel in :mod:`jaxdem.analysis` takes its array namespace from its
inputs (:func:`namespace`): NumPy arrays are computed in NumPy (float64, no
device transfer), JAX arrays and tracers in ``jax.numpy``, so the same
function serves host-side post-processing and in-``jit`` use (a stress servo).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def namespace(*arrays):
    """``jax.numpy`` if any argument is a JAX array (or tracer), else ``numpy``."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def symmetric(t):
    """(t + t^T) / 2 over the last two axes."""
    return 0.5 * (t + _swap(t))


def _swap(t):
    return namespace(t).swapaxes(t, -1, -2)


def trace(t):
    xp = namespace(t)
    return xp.trace(t, axis1=-2, axis2=-1)


def deviator(t):
    """t - (tr t / d) I."""
    xp = namespace(t)
    d = t.shape[-1]
    return t - (trace(t) / d)[..., None, None] * xp.eye(d, dtype=t.dtype)


def principal(t):
    """Principal values (descending) and directions (columns) of the symmetric part of ``t``.

    Returns:
      values (..., d) with values[..., 0] the major one; vectors (..., d, d)
      with vectors[..., :, k] the direction of values[..., k], sign fixed so
      that its largest-magnitude component is positive.
    """
    xp = namespace(t)
    w, v = xp.linalg.eigh(symmetric(t))
    w, v = w[..., ::-1], v[..., ::-1]
    pick = xp.argmax(xp.abs(v), axis=-2)[..., None, :]
    sign = xp.sign(xp.take_along_axis(v, pick, axis=-2))
    return w, v * xp.where(sign == 0, 1.0, sign)


def symmetric_eigenvalues(t):
    """Eigenvalues (descending) of symmetric 2x2 or 3x3 tensors in closed form (vectorised).

    2D: mean +- sqrt(((a - b)/2)^2 + c^2). 3D: the trigonometric solution of the
    characteristic cubic (Smith 1961). Much faster than a LAPACK call per matrix for
    millions of small tensors; accurate to round-off relative to the largest value.
    """
    xp = namespace(t)
    if t.shape[-1] == 2:
        mean = 0.5 * (t[..., 0, 0] + t[..., 1, 1])
        radius = xp.sqrt((0.5 * (t[..., 0, 0] - t[..., 1, 1])) ** 2 + t[..., 0, 1] ** 2)
        return xp.stack([mean + radius, mean - radius], axis=-1)
    q = trace(t) / 3.0
    off = t[..., 0, 1] ** 2 + t[..., 0, 2] ** 2 + t[..., 1, 2] ** 2
    diag = (t[..., 0, 0] - q) ** 2 + (t[..., 1, 1] - q) ** 2 + (t[..., 2, 2] - q) ** 2
    p = xp.sqrt((diag + 2.0 * off) / 6.0)
    safe = xp.where(p > 0, p, 1.0)
    b = (t - q[..., None, None] * xp.eye(3, dtype=t.dtype)) / safe[..., None, None]
    r = xp.clip(0.5 * xp.linalg.det(b), -1.0, 1.0)
    phi = xp.arccos(r) / 3.0
    first = q + 2.0 * p * xp.cos(phi)
    third = q + 2.0 * p * xp.cos(phi + 2.0 * xp.pi / 3.0)
    return xp.stack([first, 3.0 * q - first - third, third], axis=-1)


def in_plane_angle(vector):
    """Angle [rad] of a 2D direction in [0, pi) (an axis, not an arrow)."""
    xp = namespace(vector)
    return xp.mod(xp.arctan2(vector[..., 1], vector[..., 0]), xp.pi)
