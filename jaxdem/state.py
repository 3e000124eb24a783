"""Particle and wall state: plain data, one pytree.

Disks (``dim == 2``) and spheres (``dim == 3``) share every array; only the
number of rotational components differs (1 in 2D, 3 in 3D). A sphere has
m = 4/3 rho pi R^3, I = 2/5 m R^2. In 2D the default particle is a sphere
whose centre moves in the plane (LAMMPS/LIGGGHTS ``enforce2d``), so that the
same contact laws (Hertz forces in N) keep their units; ``thickness=t`` makes
it a cylinder instead, m = rho pi R^2 t, I = m R^2 / 2 (PFC2D uses t = 1 m
with forces per unit length).

``force`` and ``torque`` are stored because velocity Verlet needs the
acceleration at the start of the step (O'Sullivan 2011, eqs. 2.7-2.11).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import Array

from . import compensated
from ._pytree import pytree_dataclass
from ._validate import indices, require, require_finite
from .cell import Cell
from .materials import Materials
from .quaternion import angle


def rotation_dim(dim: int) -> int:
    """Number of angular-velocity components: 1 for disks, 3 for spheres."""
    return 1 if dim == 2 else 3


def initial_orientation(n: int, dim: int) -> Array:
    """No rotation yet: (n, 1) zero angles in 2D, (n, 4) identity quaternions in 3D."""
    if dim == 2:
        return jnp.zeros((n, 1))
    return jnp.tile(jnp.asarray([1.0, 0.0, 0.0, 0.0]), (n, 1))


def rotation_angle(orientation) -> Array:
    """The accumulated rotation angle of each particle [rad], (N,).

    2D: the signed angle theta (unbounded: turns accumulate). 3D: the angle of
    the net rotation, 2 atan2(|q_xyz|, q_w) in [0, 2 pi] (:func:`jaxdem.quaternion.angle`).
    """
    orientation = jnp.asarray(orientation)
    return orientation[..., 0] if orientation.shape[-1] == 1 else angle(orientation)


@pytree_dataclass
class Planes:
    """Infinite rigid planes, each fixed or translating at constant velocity.

    Attributes:
      point: (W, dim) a point on each plane [m].
      normal: (W, dim) unit normal pointing into the region the particles occupy.
      velocity: (W, dim) prescribed translational velocity [m/s].
      material: (W,) material index (``young=inf`` in the table makes it rigid).
      point_residual: (W, dim) what the rounding of ``point`` left out, or
        ``None`` (the default; :mod:`jaxdem.compensated`).
    """

    point: Array
    normal: Array
    velocity: Array
    material: Array
    point_residual: Array | None = None

    @classmethod
    def create(cls, point, normal, velocity=None, material=0) -> "Planes":
        point = jnp.atleast_2d(jnp.asarray(point, dtype=float))
        normal = jnp.atleast_2d(jnp.asarray(normal, dtype=float))
        if point.shape != normal.shape:
            raise ValueError(f"Planes.point {point.shape} and Planes.normal {normal.shape} must have the same shape")
        require_finite("Planes.point", point)
        require_finite("Planes.normal", normal)
        norm = np.linalg.norm(np.asarray(normal), axis=-1)
        require("Planes.normal", norm, lambda n: n > 0, "a non-zero vector")
        normal = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
        velocity = jnp.zeros_like(point) if velocity is None else jnp.asarray(velocity, dtype=float)
        if velocity.shape not in (point.shape, point.shape[1:]):
            raise ValueError(f"Planes.velocity must have shape {point.shape[1:]} (all planes) or {point.shape} (one each); got {velocity.shape}")
        velocity = jnp.broadcast_to(velocity, point.shape)
        require_finite("Planes.velocity", velocity)
        indices("Planes.material", material)
        material = jnp.broadcast_to(jnp.asarray(material, dtype=jnp.int32), point.shape[:1])
        require("Planes.material", material, lambda m: m >= 0, "an index >= 0 into the Materials table")
        return cls(point, normal, velocity, material)

    @property
    def count(self) -> int:
        return self.point.shape[0]


def box_walls(lower, upper, open_top: bool = False, material=0) -> Planes:
    """The 2*dim planes of an axis-aligned box, normals pointing inwards.

    With ``open_top`` the plane at ``upper[-1]`` (the top, along the last axis)
    is left out, as in the settle benchmark.
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.ndim != 1 or lower.shape != upper.shape or lower.shape[0] not in (2, 3):
        raise ValueError(f"box_walls: lower and upper must be points of the same dimension (2 or 3); got shapes {lower.shape} and {upper.shape}")
    walled = slice(None, -1) if open_top else slice(None)  # an open top's upper[-1] is not a wall
    if not np.all(np.isfinite(lower) & np.isfinite(upper)) or not np.all(upper[walled] > lower[walled]):
        raise ValueError(f"box_walls: upper must exceed lower on every walled axis (finite); got lower {lower.tolist()}, upper {upper.tolist()}")
    dim = lower.shape[0]
    points, normals = [], []
    for axis in range(dim):
        e = np.eye(dim)[axis]
        points.append(lower * e), normals.append(e)
        if not (open_top and axis == dim - 1):
            points.append(upper * e), normals.append(-e)
    return Planes.create(np.array(points), np.array(normals), material=material)


@pytree_dataclass
class State:
    """Dynamic state of N particles (and the walls, which may move).

    Attributes:
      position: (N, dim) centres [m].
      velocity: (N, dim) [m/s].
      angular_velocity: (N, 1) in 2D, (N, 3) in 3D [rad/s].
      force: (N, dim) total force at ``position`` [N].
      torque: (N, 1) or (N, 3) total torque [N m].
      radius: (N,) [m].
      mass: (N,) [kg].
      inertia: (N,) scalar moment of inertia [kg m^2].
      material: (N,) int material index.
      driven: (N,) bool; a driven particle keeps its velocity and spin (zero
        for a fixed one) whatever the forces; it still exerts forces.
      walls: planes, or ``None`` for a scene without walls.
      cell: periodic :class:`~jaxdem.cell.Cell`, or ``None`` for free space.
        With a cell, ``position`` is kept wrapped into it and ``velocity`` is
        the velocity relative to the cell's homogeneous flow.
      orientation: accumulated rotation, or ``None`` (the default: not
        tracked, nothing compiled). 2D: (N, 1) angle theta [rad], theta += dt w;
        3D: (N, 4) unit quaternion (w, x, y, z), q <- exp(dt w / 2) q each step
        (:mod:`jaxdem.quaternion`). Spheres need no orientation for their
        dynamics; it is recorded to show particle rotations (O'Sullivan ch. 8).
      clumps: rigid :class:`~jaxdem.clump.Clumps` made of some of the
        particles (:func:`jaxdem.clump.attach`), or ``None`` (nothing traced).
      position_residual: (N, dim) what the rounding of ``position`` left out,
        so that a centre is ``position + position_residual`` (float32 scenes far
        from the origin, :mod:`jaxdem.compensated`), or ``None`` (the default:
        nothing traced).
    """

    position: Array
    velocity: Array
    angular_velocity: Array
    force: Array
    torque: Array
    radius: Array
    mass: Array
    inertia: Array
    material: Array
    driven: Array
    walls: Planes | None = None
    cell: Cell | None = None
    orientation: Array | None = None
    clumps: Any = None  # jaxdem.clump.Clumps
    position_residual: Array | None = None

    @property
    def dim(self) -> int:
        return self.position.shape[-1]

    @property
    def count(self) -> int:
        return self.position.shape[-2]

    @classmethod
    def create(
        cls,
        position,
        radius,
        materials: Materials,
        material=0,
        velocity=None,
        angular_velocity=None,
        driven=None,
        walls: Planes | None = None,
        thickness: float | None = None,
        cell: Cell | None = None,
        orientation: bool = False,
    ) -> "State":
        """Particles with masses and inertias derived from the material density.

        ``orientation=True`` tracks each particle's accumulated rotation
        (starting from zero / the identity quaternion); see :attr:`orientation`.
        """
        given = position
        position = jnp.asarray(position, dtype=float)
        if position.ndim != 2 or position.shape[1] not in (2, 3):
            raise ValueError(f"position must have shape (N, 2) or (N, 3); got {position.shape}")
        n, dim = position.shape
        radius = _per_particle("radius", radius, n, (), float)
        indices("material", material)
        material = _per_particle("material", material, n, (), jnp.int32)
        require("material", material, lambda m: (m >= 0) & (m < materials.count), f"an index in [0, {materials.count})")
        if walls is not None:
            require("walls.material", walls.material, lambda m: (m >= 0) & (m < materials.count), f"an index in [0, {materials.count})")
        require("radius", radius, lambda r: (r > 0) & np.isfinite(r), "finite and > 0 m")
        rho = materials.density[material]
        if thickness is None:
            mass = 4.0 / 3.0 * jnp.pi * rho * radius**3
            inertia = 0.4 * mass * radius**2
        else:
            if dim != 2:
                raise ValueError("thickness applies to 2D disks only; leave it None in 3D")
            require("thickness", thickness, lambda t: (t > 0) & np.isfinite(t), "finite and > 0 m")
            mass = jnp.pi * rho * radius**2 * thickness
            inertia = 0.5 * mass * radius**2
        r = rotation_dim(dim)
        velocity = jnp.zeros_like(position) if velocity is None else _per_particle("velocity", velocity, n, (dim,), float)
        angular_velocity = jnp.zeros((n, r)) if angular_velocity is None else _per_particle("angular_velocity", angular_velocity, n, (r,), float)
        driven = jnp.zeros(n, bool) if driven is None else _per_particle("driven", driven, n, (), bool)
        if walls is not None and walls.point.shape[1] != dim:
            raise ValueError(f"walls are {walls.point.shape[1]}-dimensional but particles are {dim}-dimensional")
        if cell is not None:
            if cell.dim != dim:
                raise ValueError(f"the cell is {cell.dim}-dimensional but particles are {dim}-dimensional")
            if walls is not None:
                raise ValueError("a periodic cell and walls cannot be combined; pass walls=None or cell=None")
            position = cell.fractional(position) @ cell.shape.T
        rotated = initial_orientation(n, dim) if orientation else None
        state = cls(position, velocity, angular_velocity, jnp.zeros_like(position), jnp.zeros((n, r)), radius, mass, inertia, material, driven, walls,
                    cell, rotated)
        state.validate()
        if cell is None and np.asarray(given).dtype.itemsize > position.dtype.itemsize and compensated.needed(state):
            state = compensated.enable(state, position=given)  # keep what float32 cut off
        return state

    def validate(self) -> None:
        """Raise if any particle array holds NaN/inf or a non-physical value."""
        for name in ("position", "velocity", "angular_velocity"):
            require_finite(f"State.{name}", getattr(self, name))
        if self.walls is not None:
            require_finite("Planes.point", self.walls.point)
            require_finite("Planes.velocity", self.walls.velocity)
        if self.position_residual is not None:
            if tuple(self.position_residual.shape) != tuple(self.position.shape):
                raise ValueError(f"State.position_residual must have the shape of State.position {tuple(self.position.shape)}; "
                                 f"got {tuple(self.position_residual.shape)}")
            require_finite("State.position_residual", self.position_residual)
        if self.orientation is not None:
            want = (self.count, 1 if self.dim == 2 else 4)
            if tuple(self.orientation.shape) != want:
                raise ValueError(f"State.orientation must have shape {want} (2D: an angle, 3D: a quaternion); got {tuple(self.orientation.shape)}")
            require_finite("State.orientation", self.orientation)
        require("State.radius", self.radius, lambda r: (r > 0) & np.isfinite(r), "finite and > 0 m")
        require("State.mass", self.mass, lambda m: (m > 0) & np.isfinite(m), "finite and > 0 kg")
        require("State.inertia", self.inertia, lambda i: (i > 0) & np.isfinite(i), "finite and > 0 kg m^2")


def _per_particle(name: str, value, n: int, tail: tuple, dtype) -> Array:
    """``value`` as an (n,) + tail array: given once for all particles (shape ``tail`` or (1,) + tail, NumPy's
    broadcasting) or per particle ((n,) + tail); any other shape is refused, naming ``name``."""
    value = jnp.asarray(value, dtype=dtype)
    if value.shape not in (tail, (1,) + tail, (n,) + tail):
        allowed = " or ".join(str(s) for s in dict.fromkeys([tail, (1,) + tail, (n,) + tail]))
        raise ValueError(f"{name} must have shape {allowed} (one value for all {n} particles, or one each); got {value.shape}")
    return jnp.broadcast_to(value, (n,) + tail)


def overlaps(state: State) -> tuple[int, float]:
    """Number of overlapping pairs (particle-particle and particle-wall) and the largest delta/R.

    Host-side (scipy k-d tree); used to report the initial state.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(state.position)
    r = np.asarray(state.radius)
    if state.cell is None:
        pairs = cKDTree(x).query_pairs(2.0 * float(r.max()), output_type="ndarray")
    else:  # search in fractional space scaled by the widths, then take the minimum image
        s = np.asarray(state.cell.fractional(state.position)) % 1.0
        reach = 2.0 * float(r.max()) * float(np.linalg.norm(np.linalg.inv(np.asarray(state.cell.shape))))
        pairs = cKDTree(np.minimum(s, np.nextafter(1.0, 0.0)), boxsize=1.0).query_pairs(min(reach, 0.5), output_type="ndarray")
    count, worst = 0, 0.0
    if len(pairs) and state.clumps is not None:  # members of one clump overlap by design
        body = np.asarray(state.clumps.body)
        pairs = pairs[(body[pairs[:, 0]] < 0) | (body[pairs[:, 0]] != body[pairs[:, 1]])]
    if len(pairs):
        dx = x[pairs[:, 0]] - x[pairs[:, 1]]
        if state.cell is not None:
            dx = np.asarray(state.cell.minimum_image(dx))
        d = np.linalg.norm(dx, axis=1)
        delta = r[pairs[:, 0]] + r[pairs[:, 1]] - d
        hit = delta > 0
        count += int(hit.sum())
        if hit.any():
            worst = max(worst, float(np.max(delta[hit] / np.minimum(r[pairs[hit, 0]], r[pairs[hit, 1]]))))
    if state.walls is not None:
        s = np.einsum("nwd,wd->nw", x[:, None] - np.asarray(state.walls.point)[None], np.asarray(state.walls.normal))
        delta = r[:, None] - s
        hit = delta > 0
        count += int(hit.sum())
        if hit.any():
            worst = max(worst, float(np.max((delta / r[:, None])[hit])))
    return count, worst
