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
    normal_damping_work: Array  # () dissipated by the normal dashpot this step [J]
    tangential_damping_work: Array  # () dissipated by the tangential dashpot this step [J]
    tangential_spring_work: Array  # () work done on the tangential spring this step [J]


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

    def __call__(self, c: Contact, mat: PairMaterial, history: Array, dt) -> ContactOutput:
        fn = self.normal(c, mat)
        rate = jnp.sum(c.velocity * c.normal, axis=-1)
        normal_damping = jnp.where(c.active, (fn.total - fn.elastic) * rate * dt, 0.0)
        force = -fn.total[..., None] * c.normal
        zero = jnp.zeros_like(fn.total)
        overlap = jnp.where(c.active, c.overlap, zero)
        if self.tangential is None:
            torque = jnp.zeros(force.shape[:-1] + (0,), force.dtype)
            return ContactOutput(force, torque, history, overlap, fn.total, fn.energy, zero, normal_damping, zero, zero)
        ft = self.tangential(c, mat, fn, history, dt)
        torque = c.arm[..., None] * cross(c.normal, ft.force)
        return ContactOutput(
            force + ft.force, torque, ft.history, overlap, fn.total, fn.energy, ft.energy, normal_damping, ft.damping_work, ft.spring_work
        )
