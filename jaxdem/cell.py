"""Periodic cells: a fixed periodic box or a deformable one (O'Sullivan 2011 §5.3).

A periodic cell is the parallelepiped spanned by the columns of its shape
matrix h (dim x dim): a point is x = h s with fractional coordinates s in
[0, 1)^dim, and the images of x are x + h n for integer n. The cell deforms
with an imposed homogeneous velocity gradient L,

    dh/dt = L h,          h(t + dt) = exp(dt L) h(t),

so that the homogeneous (affine) flow is u(x) = L x. h and L are upper
triangular (the form jax-md's ``periodic_general`` neighbour list accepts):
normal components L_aa stretch axis a, a shear component L_ab (a < b) makes
the velocity along a grow with the coordinate along b -- simple shear
u_x = gamma_dot z is L[0, 2] = gamma_dot. This is the Lees-Edwards
boundary written as a deforming cell: the image of a particle across the b
faces moves at the relative velocity L h[:, b].

**Velocities.** ``State.velocity`` holds the *fluctuating* velocity
v' = dx/dt - L x (the velocity relative to the homogeneous flow), so a cell
at rest and a sheared cell start from the same state. The drift is

    s <- s + dt h^-1 v',   h <- exp(dt L) h,   x = h s  (s wrapped into [0, 1)),

which moves particles with v' = 0 exactly affinely. The fluctuating velocity
is integrated with m dv'/dt = F: the inertial terms of the homogeneous flow,
-m (L v' + (dL/dt + L^2) x), are dropped, as PFC and YADE do (they are
O(strain rate x v') in a quasi-static test, and the x-dependent part is not
periodic).

**Contacts across the boundary** use the minimum-image branch vector
d = h (ds - round(ds)), ds = s_j - s_i, and the relative velocity of the two
centres includes the affine velocity difference across the branch:
v_i - v_j = v'_i - v'_j - L d. Every contact -- interior or across a face --
is therefore the same contact in the homogeneous flow field.

**Limits.** The fractional minimum image is the true nearest image while
the cell is not too skewed (|h_ab / h_bb| <= 1/2) and the contact range is
below half of every cell width; :func:`check` refuses a cell that violates
the second at creation.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from ._pytree import pytree_dataclass
from ._validate import is_concrete, require_finite


@pytree_dataclass
class Cell:
    """A periodic cell and its velocity gradient.

    Attributes:
      shape: (dim, dim) upper-triangular cell matrix h; its columns are the
        cell vectors [m].
      velocity_gradient: (dim, dim) upper-triangular L = grad u of the
        homogeneous flow [1/s] (zero: a fixed periodic box).
    """

    shape: Array
    velocity_gradient: Array

    @classmethod
    def create(cls, box, velocity_gradient=None) -> Cell:
        """A cell from side lengths ``box`` (dim,) or a full upper-triangular (dim, dim) matrix."""
        box = jnp.asarray(box, dtype=float)
        if box.ndim == 1:
            box = jnp.diag(box)
        if box.ndim != 2 or box.shape[0] != box.shape[1] or box.shape[0] not in (2, 3):
            raise ValueError(f"Cell box must be (dim,) side lengths or a (dim, dim) matrix with dim 2 or 3; got shape {box.shape}")
        dim = box.shape[0]
        lg = jnp.zeros((dim, dim)) if velocity_gradient is None else jnp.asarray(velocity_gradient, dtype=float)
        if lg.shape != (dim, dim):
            raise ValueError(f"Cell.velocity_gradient must have shape ({dim}, {dim}); got {lg.shape}")
        cell = cls(box, lg)
        cell.validate()
        return cell

    @property
    def dim(self) -> int:
        return self.shape.shape[-1]

    def validate(self) -> None:
        """Refuse a cell that is not upper triangular or not right-handed (concrete values only)."""
        if not is_concrete(self.shape):
            return
        require_finite("Cell.shape", self.shape)
        require_finite("Cell.velocity_gradient", self.velocity_gradient)
        h, lg = np.asarray(self.shape), np.asarray(self.velocity_gradient)
        if np.any(np.tril(h, -1) != 0):
            raise ValueError(f"Cell.shape must be upper triangular (columns are the cell vectors); got {h.tolist()}")
        if np.any(np.diag(h) <= 0):
            raise ValueError(f"Cell.shape must have a positive diagonal (side lengths > 0 m); got {np.diag(h).tolist()}")
        if np.any(np.tril(lg, -1) != 0):
            raise ValueError(
                "Cell.velocity_gradient must be upper triangular: L[a, b] with a < b shears axis a along axis b; "
                f"got {lg.tolist()}"
            )

    def volume(self) -> Array:
        """det h [m^3] (area in 2D)."""
        return jnp.prod(jnp.diagonal(self.shape))

    def widths(self) -> Array:
        """Perpendicular widths of the cell, (dim,): the distance between opposite faces [m]."""
        return widths(self.shape)

    def fractional(self, x: Array) -> Array:
        """s = h^-1 x, wrapped into [0, 1)."""
        s = transform(inverse(self.shape), x)
        return s - jnp.floor(s)

    def minimum_image(self, dx: Array) -> Array:
        """The nearest image of displacement(s) ``dx`` (..., dim): h (ds - round(ds))."""
        ds = transform(inverse(self.shape), dx)
        return transform(self.shape, ds - jnp.round(ds))

    def affine_velocity(self, dx: Array) -> Array:
        """L dx: the homogeneous-flow velocity difference across ``dx`` (..., dim)."""
        return transform(self.velocity_gradient, dx)

    def deformed(self, dt) -> Cell:
        """The cell after dt: h <- exp(dt L) h (keeps det h = exp(dt tr L) det h)."""
        return self.replace(shape=step_exponential(dt * self.velocity_gradient) @ self.shape)


def inverse(h: Array) -> Array:
    """h^-1 of a (dim, dim) matrix, dim <= 3, in closed form (adjugate / determinant).

    XLA:CPU runs ``jnp.linalg.inv`` as LAPACK calls (an LU factorisation and
    triangular solves) whose fixed cost dominates for a 2x2 or 3x3 cell
    matrix, and forward-mode tangents add more solves; written out it is a
    handful of fused multiplications (measured: docs/performance.md).
    """
    dim = h.shape[-1]
    if dim == 1:
        return 1.0 / h
    if dim == 2:
        det = h[0, 0] * h[1, 1] - h[0, 1] * h[1, 0]
        return jnp.stack([jnp.stack([h[1, 1], -h[0, 1]]), jnp.stack([-h[1, 0], h[0, 0]])]) / det
    if dim != 3:
        raise ValueError(f"inverse: the cell matrix must be 1x1, 2x2 or 3x3; got {h.shape}")
    cof = jnp.stack([  # cof[a, b] = cofactor of h[b, a] (the adjugate)
        jnp.stack([h[1, 1] * h[2, 2] - h[1, 2] * h[2, 1], h[0, 2] * h[2, 1] - h[0, 1] * h[2, 2], h[0, 1] * h[1, 2] - h[0, 2] * h[1, 1]]),
        jnp.stack([h[1, 2] * h[2, 0] - h[1, 0] * h[2, 2], h[0, 0] * h[2, 2] - h[0, 2] * h[2, 0], h[0, 2] * h[1, 0] - h[0, 0] * h[1, 2]]),
        jnp.stack([h[1, 0] * h[2, 1] - h[1, 1] * h[2, 0], h[0, 1] * h[2, 0] - h[0, 0] * h[2, 1], h[0, 0] * h[1, 1] - h[0, 1] * h[1, 0]]),
    ])
    det = h[0, 0] * cof[0, 0] + h[0, 1] * cof[1, 0] + h[0, 2] * cof[2, 0]
    return cof / det


def widths(h: Array) -> Array:
    """Perpendicular widths of the cell spanned by the columns of h: 1 / |row a of h^-1|."""
    inv = inverse(h)
    return 1.0 / jnp.sqrt(jnp.sum(inv * inv, axis=1))


def transform(m: Array, v: Array) -> Array:
    """m v for every vector of ``v`` (..., dim), i.e. ``v @ m.T``, written out over the dim x dim entries of m.

    A matrix product of many short vectors with a 2x2 or 3x3 matrix is a
    slow contraction on XLA:CPU; written out it fuses with its neighbours.
    """
    dim = m.shape[-1]
    return jnp.stack([sum(m[a, b] * v[..., b] for b in range(dim)) for a in range(dim)], axis=-1)


#: order of the Taylor series of exp(dt L); its remainder is below |dt L|^9 / 9! (< 1e-16 for |dt L| < 0.02)
EXP_ORDER = 8


def step_exponential(a: Array) -> Array:
    """exp(a) for the small per-step increment a = dt L, by its Taylor series to :data:`EXP_ORDER`.

    A DEM strain increment is ~1e-4 at most, where the series is exact to
    round-off; it is much cheaper to compile than a general ``expm``.
    """
    eye = jnp.eye(a.shape[-1], dtype=a.dtype)
    term, total = eye, eye
    for k in range(1, EXP_ORDER + 1):
        term = term @ a / k
        total = total + term
    return total


def drift(position: Array, velocity: Array, cell: Cell, dt) -> tuple[Array, Cell]:
    """Advance positions with the fluctuating velocity and the cell with L (see module doc).

    Returns the new positions, wrapped into the new cell, and the new cell.
    """
    s = transform(inverse(cell.shape), position + dt * velocity)
    s = s - jnp.floor(s)
    new = cell.deformed(dt)
    return transform(new.shape, s), new


def check(cell: Cell, reach: float) -> None:
    """Refuse a cell whose narrowest width is below twice the contact reach (minimum image fails)."""
    width = float(jnp.min(cell.widths()))
    if width <= 2.0 * reach:
        raise ValueError(
            f"periodic cell too small: its narrowest width {width:.4g} m must exceed twice the neighbour range "
            f"(2 R_max + skin = {reach:.4g} m) for the minimum-image convention"
        )
