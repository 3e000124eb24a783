"""Materials and the mixing rules that turn two bodies into one contact.

A :class:`Materials` table holds one row per material; each particle and each
wall carries an integer material index. All values are array leaves, so
``jax.grad`` reaches E, nu, density, friction and restitution.

Mixing rules (Johnson 1985, ch. 4; the same as LIGGGHTS ``model hertz``):

    1/E* = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j
    1/G* = 2(2 - nu_i)(1 + nu_i)/E_i + 2(2 - nu_j)(1 + nu_j)/E_j
    R*   = R_i R_j / (R_i + R_j)          (R* = R_i against a plane)
    m*   = m_i m_j / (m_i + m_j)          (m* = m_i against a wall)

A rigid body is the limit E -> inf (its compliance term vanishes): give a wall
``young=jnp.inf``. For two bodies of one material E* = E / (2(1 - nu^2)) and
G* = E / (4(2 - nu)(1 + nu)).

Friction and restitution are pair properties (LIGGGHTS ``peratomtypepair``):
they are stored as (M, M) tables. Passing one value per material fills the
table with the arithmetic mean of the two materials' values; pass an (M, M)
table to set unlike pairs explicitly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from ._pytree import pytree_dataclass
from ._validate import is_concrete, require


class PairMaterial(NamedTuple):
    """Effective properties of one contact (shapes broadcast over contacts)."""

    young: Array  # E*, Pa
    shear: Array  # G*, Pa
    friction: Array  # Coulomb mu
    restitution: Array  # normal coefficient of restitution e


@pytree_dataclass
class Materials:
    """Table of M materials.

    Attributes:
      young: (M,) Young's modulus E [Pa]; ``inf`` for a rigid body.
      poisson: (M,) Poisson's ratio nu in (-1, 0.5).
      density: (M,) density [kg/m^3] (used to derive particle masses).
      friction: (M, M) Coulomb friction coefficient mu >= 0 per pair.
      restitution: (M, M) normal coefficient of restitution e in (0, 1].
    """

    young: Array
    poisson: Array
    density: Array
    friction: Array
    restitution: Array

    @classmethod
    def create(cls, young, poisson, density, friction=0.0, restitution=1.0) -> "Materials":
        """Build and validate a table; scalars make a one-material table."""
        young = jnp.atleast_1d(jnp.asarray(young, dtype=float))
        if young.ndim != 1:
            raise ValueError(f"Materials.young must be a number or one value per material (M,); got shape {young.shape}")
        m = young.shape[0]
        poisson = _per_material("Materials.poisson", poisson, m)
        density = _per_material("Materials.density", density, m)
        friction = _pair_table("Materials.friction", friction, m)
        restitution = _pair_table("Materials.restitution", restitution, m)
        mats = cls(young, poisson, density, friction, restitution)
        mats.validate()
        return mats

    @property
    def count(self) -> int:
        return self.young.shape[0]

    def validate(self) -> None:
        require("Materials.young", self.young, lambda e: e > 0, "> 0 Pa (inf for a rigid body)")
        require("Materials.poisson", self.poisson, lambda v: (v > -1) & (v < 0.5), "in (-1, 0.5)")
        require("Materials.density", self.density, lambda r: (r > 0) & np.isfinite(r), "finite and > 0 kg/m^3")
        require("Materials.friction", self.friction, lambda u: (u >= 0) & np.isfinite(u), "finite and >= 0")
        require("Materials.restitution", self.restitution, lambda e: (e > 0) & (e <= 1), "in (0, 1]")

    def pair(self, mi: Array, mj: Array) -> PairMaterial:
        """Effective properties for material indices ``mi`` and ``mj``.

        With a single material the result is a set of scalars (no per-contact
        gathers: a one-material scene does not pay for mixing).
        """
        if self.count == 1:
            mi = mj = 0
        ei, ej = self.young[mi], self.young[mj]
        vi, vj = self.poisson[mi], self.poisson[mj]
        young = 1.0 / ((1 - vi**2) / ei + (1 - vj**2) / ej)
        shear = 1.0 / (2 * (2 - vi) * (1 + vi) / ei + 2 * (2 - vj) * (1 + vj) / ej)
        return PairMaterial(young, shear, self.friction[mi, mj], self.restitution[mi, mj])


def _per_material(name: str, value, m: int) -> Array:
    value = jnp.asarray(value, dtype=float)
    if value.shape not in ((), (m,)):
        raise ValueError(f"{name} must be a number or one value per material ({m},); got shape {value.shape}")
    return jnp.broadcast_to(value, (m,))


def _pair_table(name: str, value, m: int) -> Array:
    """A per-pair property: a number, one per material (pairs take the mean), or a symmetric (M, M) table."""
    value = jnp.asarray(value, dtype=float)
    if value.ndim == 2:
        if value.shape != (m, m):
            raise ValueError(f"{name} as a pair table must have shape ({m}, {m}); got {value.shape}")
        table = np.asarray(value) if is_concrete(value) else None  # traced (a calibrated table): checked when built concretely
        if table is not None and not np.array_equal(table, table.T, equal_nan=True):
            raise ValueError(f"{name} as a pair table must be symmetric (the pair (a, b) is the pair (b, a)); got {table.tolist()}")
        return value
    if value.shape not in ((), (m,)):
        raise ValueError(f"{name} must be a number, one value per material ({m},) or a ({m}, {m}) pair table; got shape {value.shape}")
    per_material = jnp.broadcast_to(value, (m,))
    return 0.5 * (per_material[:, None] + per_material[None, :])

