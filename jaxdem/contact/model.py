"""A contact model is a composition of one-pair laws.

    model = ContactModel(normal=Hertz(), tangential=Mindlin())

The model evaluates, for one contact seen from body i, the normal law, then
the tangential law (which needs the normal force for its Coulomb limit), and
returns the force and torque on i, the updated history and the energy terms.
Rolling resistance and cohesion slot in as further optional fields evaluated
in the same place (LIGGGHTS' fixed order: normal, cohesion, tangential,
rolling). A field left at ``None`` is not compiled at all.
"""

from __future__ import annotations

from typing import NamedTuple, Union

import jax.numpy as jnp
from jax import Array

from .._pytree import pytree_dataclass
from ..materials import PairMaterial
from .geometry import Contact, cross
from .normal import Hertz, LinearSpringDashpot
from .tangential import LinearCoulomb, Mindlin

NormalLaw = Union[Hertz, LinearSpringDashpot]
TangentialLaw = Union[Mindlin, LinearCoulomb]


class ContactOutput(NamedTuple):
    force: Array  # (dim,) total contact force on i [N]
    torque: Array  # (rot,) torque on i about its centre [N m]; shape (0,) without friction
    history: Array  # (dim,) updated tangential history
    overlap: Array  # () overlap delta, zero when not in contact [m]
    normal_force: Array  # () signed normal force magnitude (positive = repulsive) [N]
    normal_energy: Array  # () elastic energy in the normal spring [J]
    tangential_energy: Array  # () elastic energy in the tangential spring [J]
    normal_damping_force: Array  # (dim,) dashpot part of the normal force on i [N]
    tangential_damping_force: Array  # (dim,) dashpot part of the tangential force on i [N]
    tangential_spring_force: Array  # (dim,) spring part of the tangential force on i [N]
    normal_stiffness: Array  # () tangent normal stiffness dF_n/d(delta), zero when not in contact [N/m]


@pytree_dataclass
class ContactModel:
    """Normal law x tangential law (x rolling, cohesion ... in later laws).

    Attributes:
      normal: :class:`~jaxdem.contact.normal.Hertz` or
        :class:`~jaxdem.contact.normal.LinearSpringDashpot`.
      tangential: :class:`~jaxdem.contact.tangential.Mindlin`,
        :class:`~jaxdem.contact.tangential.LinearCoulomb`, or ``None`` for
        frictionless contacts (then rotation is not integrated at all).
    """

    normal: NormalLaw
    tangential: TangentialLaw | None = None

    @property
    def needs_rotation(self) -> bool:
        return self.tangential is not None

    def stored_energy(self, c: Contact, mat: PairMaterial, history: Array) -> tuple[Array, Array]:
        """Elastic energy (normal, tangential) held by the contact in its current state.

        U_t = k_t |xi|^2 / 2 from the stored history, without re-applying the slider.
        """
        fn = self.normal(c, mat)
        if self.tangential is None:
            return fn.energy, jnp.zeros_like(fn.energy)
        k_t = self.tangential.stiffness(c, mat, fn)
        return fn.energy, jnp.where(c.active, 0.5 * k_t * jnp.sum(history * history, axis=-1), 0.0)

    def __call__(self, c: Contact, mat: PairMaterial, history: Array, dt) -> ContactOutput:
        fn = self.normal(c, mat)
        normal_damping = -(fn.total - fn.elastic)[..., None] * c.normal  # what the end-of-contact rule left
        force = -fn.total[..., None] * c.normal
        zero = jnp.zeros_like(fn.total)
        overlap = jnp.where(c.active, c.overlap, zero)
        stiffness = jnp.where(c.active, fn.stiffness, zero)
        if self.tangential is None:
            torque = jnp.zeros(force.shape[:-1] + (0,), force.dtype)
            zeros = jnp.zeros_like(force)
            return ContactOutput(force, torque, history, overlap, fn.total, fn.energy, zero, normal_damping, zeros, zeros, stiffness)
        ft = self.tangential(c, mat, fn, history, dt)
        torque = c.arm[..., None] * cross(c.normal, ft.force)
        return ContactOutput(
            force + ft.force, torque, ft.history, overlap, fn.total, fn.energy, ft.energy, normal_damping, ft.damping_force, ft.spring_force,
            stiffness,
        )
