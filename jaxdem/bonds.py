"""Bonds: tensile, shear and bending strength between chosen particle pairs (O'Sullivan 2011 §3.8, §4.3).

A bond joins two particles whatever the neighbour list does: the bonded
pairs are a fixed (B, 2) index array with per-bond state (intact flag and the
accumulated bond forces and moments) held in :class:`BondState`, carried in
the :class:`~jaxdem.simulate.SimState` and evaluated as an extra force pass
after the contacts (scatter-added into the particles). The contact law keeps
acting in parallel, so bonded particles still repel when pressed together.

Laws (one bond at a time, incremental as in PFC; Potyondy & Cundall 2004):

* :class:`ParallelBond` -- a cylinder (3D) or a unit-thickness strip (2D) of
  cement of radius R_b = lambda min(R_i, R_j) between the particles, with
  normal and shear stiffnesses per unit area kbar_n, kbar_s [Pa/m]:

      dF_n = -kbar_n A (v . n) dt            (tension positive)
      dF_s = -kbar_s A v_t dt
      dM_b = -kbar_n I (w_i - w_j)_t dt      (bending)
      dM_t = -kbar_s J ((w_i - w_j) . n) dt  (twisting, 3D)

  A = pi R_b^2, I = pi R_b^4 / 4, J = 2 I (3D); A = 2 R_b, I = 2 R_b^3 / 3 (2D,
  unit thickness). v is the relative velocity of the two particles at the
  bond centre (the contact point, including both spins). The stored vectors
  are carried into the current tangent plane each step. The bond breaks for
  good when the largest tensile stress sigma = F_n/A + |M_b| R_b / I reaches
  the tensile strength, or the largest shear stress
  tau = |F_s|/A + |M_t| R_b / J reaches the shear strength.
* :class:`ContactBond` -- PFC's contact bond: a point bond with stiffnesses
  k_n, k_s [N/m] that carries force but no moment, breaking when the
  tensile normal force reaches its normal strength or |F_s| its shear strength [N].

On the particles: F_i = F_n n + F_s, T_i = a_i n x F_s + M_b + M_t n and
F_j = -F_i, T_j = a_j n x F_s - M_b - M_t n (a_i, a_j the distances to the
bond centre): momentum and angular momentum are conserved.

Closed forms (``tests/test_bonds.py``): a chain of n bonded spheres of
spacing d is a beam with EA = kbar_n A d and EI = kbar_n I d; under an
axial tip load P it stretches (n - 1) P / (kbar_n A) = P L / EA; as a
cantilever with a transverse tip load P it deflects
sum_b P L_b^2 / (kbar_n I) + (n - 1) P / (kbar_s A) (L_b the lever arm of
bond b), which tends to P L^3 / 3EI plus the shear term.

References:
  D. O. Potyondy, P. A. Cundall (2004) Int. J. Rock Mech. Min. Sci. 41:1329-1364.
  O'Sullivan (2011) §3.8 (tensile contacts), §4.3 (crushable agglomerates).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from . import compensated
from ._pytree import pytree_dataclass, static_field
from ._validate import require
from .contact.geometry import cross, dot, sphere_sphere
from .contact.tangential import _norm, rotate_into_plane, tangent_part
from .state import State


def _positive(name, value):
    require(name, value, lambda v: (v > 0) & np.isfinite(v), "finite and > 0")


@pytree_dataclass
class ParallelBond:
    """Potyondy & Cundall (2004) parallel bond (see the module docstring).

    Attributes:
      normal_stiffness: kbar_n [Pa/m], normal stiffness per unit bond area (array leaf).
      shear_stiffness: kbar_s [Pa/m].
      tensile_strength: sigma_c [Pa].
      shear_strength: tau_c [Pa].
      radius_ratio: lambda, bond radius over the smaller particle radius.
    """

    normal_stiffness: Array
    shear_stiffness: Array
    tensile_strength: Array
    shear_strength: Array
    radius_ratio: Array = 1.0
    moments: bool = static_field(default=True)

    def validate(self) -> None:
        for name in ("normal_stiffness", "shear_stiffness", "tensile_strength", "shear_strength", "radius_ratio"):
            _positive(f"ParallelBond.{name}", getattr(self, name))

    def section(self, ri: Array, rj: Array, dim: int):
        """(R_b, A, I, J) of the bond cross-section; unit thickness in 2D."""
        rb = jnp.asarray(self.radius_ratio) * jnp.minimum(ri, rj)
        if dim == 3:
            inertia = jnp.pi * rb**4 / 4
            return rb, jnp.pi * rb**2, inertia, 2 * inertia
        return rb, 2 * rb, 2 * rb**3 / 3, jnp.ones_like(rb)


@pytree_dataclass
class ContactBond:
    """PFC contact bond: a point bond carrying force (no moment) up to its strengths.

    Attributes:
      normal_stiffness: k_n [N/m] (array leaf).
      shear_stiffness: k_s [N/m].
      tensile_strength: largest tensile normal force [N].
      shear_strength: largest shear force [N].
    """

    normal_stiffness: Array
    shear_stiffness: Array
    tensile_strength: Array
    shear_strength: Array
    moments: bool = static_field(default=False)

    def validate(self) -> None:
        for name in ("normal_stiffness", "shear_stiffness", "tensile_strength", "shear_strength"):
            _positive(f"ContactBond.{name}", getattr(self, name))

    def section(self, ri: Array, rj: Array, dim: int):
        one = jnp.ones_like(ri)
        return 0 * one, one, one, one


@pytree_dataclass
class BondState:
    """Bonded pairs and their state (B bonds; part of the SimState).

    Attributes:
      pairs: (B, 2) int particle indices (i, j).
      intact: (B,) bool, False once broken (never restored).
      normal_force: (B,) F_n [N], tension positive.
      shear_force: (B, dim) F_s on i [N].
      bending: (B, rot) bending moment M_b on i [N m] (tangent vector in 3D).
      twisting: (B,) twisting moment M_t on i about n [N m] (zero in 2D).
    """

    pairs: Array
    intact: Array
    normal_force: Array
    shear_force: Array
    bending: Array
    twisting: Array

    @classmethod
    def create(cls, pairs, dim: int, dtype=float) -> BondState:
        pairs = np.asarray(pairs, dtype=np.int32).reshape(-1, 2)
        if np.any(pairs[:, 0] == pairs[:, 1]):
            raise ValueError("bond pairs must join two different particles; got a pair (i, i)")
        b = pairs.shape[0]
        z = jnp.zeros(b, dtype)
        return cls(jnp.asarray(pairs), jnp.ones(b, bool), z, jnp.zeros((b, dim), dtype), jnp.zeros((b, 3 if dim == 3 else 1), dtype), z)

    @property
    def count(self) -> int:
        return self.pairs.shape[0]

    @property
    def broken(self) -> Array:
        return jnp.sum(~self.intact)


def bond_pairs(position, radius, gap: float = 0.0) -> np.ndarray:
    """Pairs (i < j) whose surfaces are closer than ``gap`` times the smaller radius (host-side, k-d tree)."""
    from scipy.spatial import cKDTree

    x, r = np.asarray(position), np.broadcast_to(np.asarray(radius, float), (len(position),))
    if gap < 0:
        raise ValueError(f"gap must be >= 0 (a fraction of the smaller radius); got {gap}")
    pairs = cKDTree(x).query_pairs(2 * r.max() * (1 + gap), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int32)
    d = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)
    ri, rj = r[pairs[:, 0]], r[pairs[:, 1]]
    keep = d - ri - rj <= gap * np.minimum(ri, rj)
    return pairs[keep].astype(np.int32)


def agglomerate(radius: float, particle_radius: float, dim: int = 3, centre=None, spacing: float = 1.0) -> np.ndarray:
    """Centres of a crushable agglomerate: a close-packed lattice (FCC in 3D, hexagonal in 2D) cut to a sphere.

    Neighbours are ``2 spacing particle_radius`` apart; bond them with
    ``bond_pairs(x, particle_radius, gap)`` (O'Sullivan 2011 §4.3; the
    lattice agglomerates of Robertson & Bolton / McDowell & Harireche).
    """
    if particle_radius <= 0 or radius < particle_radius:
        raise ValueError(f"need 0 < particle_radius <= radius; got particle_radius={particle_radius}, radius={radius}")
    a = 2 * particle_radius * spacing
    m = int(np.ceil(radius / a)) + 2
    k = np.arange(-m, m + 1)
    if dim == 3:  # FCC: cube corners and face centres, neighbour distance a
        c = a * np.sqrt(2)
        base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * c
        grid = np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3) * c
        pts = (grid[:, None] + base[None]).reshape(-1, 3)
    elif dim == 2:
        grid = np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2).astype(float)
        pts = np.stack([a * (grid[:, 0] + 0.5 * grid[:, 1]), a * np.sqrt(3) / 2 * grid[:, 1]], -1)
    else:
        raise ValueError(f"dim must be 2 or 3; got {dim}")
    pts = pts[np.linalg.norm(pts, axis=1) <= radius - particle_radius + 1e-9 * radius]
    return pts + (np.zeros(dim) if centre is None else np.asarray(centre, float))


def bond_forces(law, bonds: BondState, state: State, dt):
    """One step of every bond: updated :class:`BondState`, and the bond forces (N, dim) and torques (N, rot).

    ``dt`` is the increment (0 evaluates the stored forces without advancing them).
    """
    i, j = bonds.pairs[:, 0], bonds.pairs[:, 1]
    dim = state.dim
    dx = compensated.difference(state.position, state.position_residual, i, j)
    if state.cell is not None:
        dx = state.cell.minimum_image(dx)
    w = state.angular_velocity
    c = sphere_sphere(dx, state.velocity[i] - state.velocity[j], w[i], w[j], state.radius[i], state.radius[j], state.mass[i], state.mass[j],
                      bonds.intact, rotation=True)
    n = c.normal
    rb, area, inertia, polar = law.section(state.radius[i], state.radius[j], dim)
    kn, ks = jnp.asarray(law.normal_stiffness), jnp.asarray(law.shear_stiffness)
    fn = bonds.normal_force - kn * area * dot(c.velocity, n) * dt
    fs = rotate_into_plane(bonds.shear_force, n) - (ks * area)[:, None] * tangent_part(c.velocity, n) * dt
    mb, mt = bonds.bending, bonds.twisting
    sigma, tau = fn / area, _norm(fs) / area
    if law.moments:
        if dim == 3:
            mb = rotate_into_plane(mb, n) - (kn * inertia)[:, None] * tangent_part(c.spin, n) * dt
            mt = mt - ks * polar * dot(c.spin, n) * dt
            tau = tau + jnp.abs(mt) * rb / polar
        else:
            mb = mb - (kn * inertia)[:, None] * c.spin * dt
        sigma = sigma + _norm(mb) * rb / inertia
    intact = bonds.intact & (sigma < law.tensile_strength) & (tau < law.shear_strength)
    keep = intact[:, None]
    fn, mt = jnp.where(intact, fn, 0.0), jnp.where(intact, mt, 0.0)
    fs, mb = jnp.where(keep, fs, 0.0), jnp.where(keep, mb, 0.0)
    f_i = fn[:, None] * n + fs
    lever = cross(n, fs)
    couple = mb + (mt[:, None] * n if dim == 3 else 0.0)
    t_i = c.arm[:, None] * lever + couple
    t_j = (_norm(dx) - c.arm)[:, None] * lever - couple
    force = jnp.zeros_like(state.position).at[i].add(f_i).at[j].add(-f_i)
    torque = jnp.zeros_like(w).at[i].add(t_i).at[j].add(t_j)
    return BondState(bonds.pairs, intact, fn, fs, mb, mt), force, torque
