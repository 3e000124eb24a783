"""A contact model is a composition of one-pair laws.

    model = ContactModel(normal=Hertz(), tangential=Mindlin())

The model evaluates, for one contact seen from body i, the normal law, then
the tangential law (which needs the normal force for its Coulomb limit), and
returns the force and torque on i, the updated history and the energy terms.
Rolling resistance (:mod:`jaxdem.contact.rolling`) is a further optional
field evaluated after them (LIGGGHTS' fixed order: normal, cohesion,
tangential, rolling). A field left at ``None`` is not compiled at all.

History layout. Each neighbour slot (and each particle-wall pair) holds one
flat vector of :meth:`ContactModel.history_width` numbers; every law declares
its width (``law.history_width(dim)``) and reads its own block:

    [ tangential (max(dim, width_t)) | normal (width_n) | rolling (width_r) ]

The tangential block always has at least ``dim`` entries, so Hertz + Mindlin
keeps the (N, K, dim) history it always had (results unchanged). The
neighbour-list remap, the wall histories and checkpoints treat the vector as
a whole, so a new law with history needs no change there.
"""

from __future__ import annotations

from typing import NamedTuple, Union

import jax.numpy as jnp
from jax import Array

from .._pytree import pytree_dataclass
from ..materials import PairMaterial
from .geometry import Contact, cross, dot
from .normal import Hertz, LinearSpringDashpot, Thornton
from .rolling import ConstantTorque, Jiang, RollingSpring
from .tangential import LinearCoulomb, Mindlin, MindlinDeresiewicz

NormalLaw = Union[Hertz, LinearSpringDashpot, Thornton]
TangentialLaw = Union[Mindlin, LinearCoulomb, MindlinDeresiewicz]
RollingLaw = ConstantTorque | RollingSpring | Jiang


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
    rolling_torque: Array | None = None  # (rot,) rolling + twisting part of ``torque`` (None without a rolling law)
    #: () the tangential spring's stiffness where it sticks, 0 where it slides or the contact is open [N/m]
    #: (:attr:`jaxdem.contact.tangential.TangentialForce.stiffness`; None without friction or for a law without one)
    tangential_stiffness: Array | None = None
    #: () the dashpot coefficients [N s/m], zero off contact (tangential: zero where the spring slides); with the
    #: stiffnesses they set the runner's stable-step alarm dt (dt k + 2 gamma) / m > 4 (book §2.4). None: no dashpot
    normal_dashpot: Array | None = None
    tangential_dashpot: Array | None = None


@pytree_dataclass
class ContactModel:
    """Normal law x tangential law x rolling law (cohesion ... in later laws).

    Attributes:
      normal: :class:`~jaxdem.contact.normal.Hertz`,
        :class:`~jaxdem.contact.normal.LinearSpringDashpot` or
        :class:`~jaxdem.contact.normal.Thornton` (elasto-plastic).
      tangential: :class:`~jaxdem.contact.tangential.Mindlin`,
        :class:`~jaxdem.contact.tangential.LinearCoulomb`,
        :class:`~jaxdem.contact.tangential.MindlinDeresiewicz`, or ``None`` for
        frictionless contacts (then rotation is not integrated at all).
      rolling: :class:`~jaxdem.contact.rolling.ConstantTorque`,
        :class:`~jaxdem.contact.rolling.RollingSpring`,
        :class:`~jaxdem.contact.rolling.Jiang` (rolling and twisting
        resistance), or ``None``.
    """

    normal: NormalLaw
    tangential: TangentialLaw | None = None
    rolling: RollingLaw | None = None

    @property
    def needs_rotation(self) -> bool:
        return self.tangential is not None or self.rolling is not None

    @property
    def laws(self) -> tuple:
        return tuple(law for law in (self.normal, self.tangential, self.rolling) if law is not None)

    def validate(self) -> None:
        """Raise if a law parameter is out of range (host-side, concrete values)."""
        for law in self.laws:
            if hasattr(law, "validate"):
                law.validate()

    def is_core(self, dim: int) -> bool:
        """True for the normal x tangential models that keep only the tangential spring.

        Only these are covered by the energy ledger (``System(track_energy=True)``);
        rolling torques and the hysteretic laws are not booked there yet.
        """
        return self.rolling is None and self.history_width(dim) == dim

    def _blocks(self, dim: int) -> tuple[int, int, int]:
        t = dim if self.tangential is None else max(dim, self.tangential.history_width(dim))
        n = self.normal.history_width(dim)
        r = 0 if self.rolling is None else self.rolling.history_width(dim)
        return t, n, r

    def history_width(self, dim: int) -> int:
        """Entries of per-contact history for a ``dim``-dimensional scene (see the module docstring)."""
        return sum(self._blocks(dim))

    def _split(self, history: Array, dim: int) -> tuple[Array, Array, Array]:
        t, n, r = self._blocks(dim)
        return history[..., :t], history[..., t:t + n], history[..., t + n:t + n + r]

    def _normal(self, c: Contact, mat: PairMaterial, history: Array):
        """(NormalForce, updated normal history) for a law with or without history."""
        if self.normal.history_width(c.normal.shape[-1]) == 0:
            return self.normal(c, mat), history
        return self.normal(c, mat, history), self.normal.next_history(c, mat, history)

    def stored_energy(self, c: Contact, mat: PairMaterial, history: Array) -> tuple[Array, Array]:
        """Elastic energy (normal, tangential) held by the contact in its current state.

        U_t = k_t |xi|^2 / 2 from the stored history, without re-applying the slider.
        """
        dim = c.normal.shape[-1]
        h_t, h_n, _ = self._split(history, dim)
        fn = self._normal(c, mat, h_n)[0]
        history = h_t[..., :dim]
        if self.tangential is None:
            return fn.energy, jnp.zeros_like(fn.energy)
        k_t = self.tangential.stiffness(c, mat, fn)
        return fn.energy, jnp.where(c.active, 0.5 * k_t * dot(history, history), 0.0)

    def __call__(self, c: Contact, mat: PairMaterial, history: Array, dt) -> ContactOutput:
        if not self.is_core(c.normal.shape[-1]):
            return self._extended(c, mat, history, dt)
        fn = self.normal(c, mat)
        normal_damping = -(fn.total - fn.elastic)[..., None] * c.normal  # what the end-of-contact rule left
        force = -fn.total[..., None] * c.normal
        zero = jnp.zeros_like(fn.total)
        overlap = jnp.where(c.active, c.overlap, zero)
        stiffness = jnp.where(c.active, fn.stiffness, zero)
        dashpot = None if fn.dashpot is None else jnp.where(c.active, fn.dashpot, zero)
        if self.tangential is None:
            torque = jnp.zeros(force.shape[:-1] + (0,), force.dtype)
            zeros = jnp.zeros_like(force)
            return ContactOutput(force, torque, history, overlap, fn.total, fn.energy, zero, normal_damping, zeros, zeros, stiffness,
                                 normal_dashpot=dashpot)
        ft = self.tangential(c, mat, fn, history, dt)
        torque = c.arm[..., None] * cross(c.normal, ft.force)
        return ContactOutput(
            force + ft.force, torque, ft.history, overlap, fn.total, fn.energy, ft.energy, normal_damping, ft.damping_force, ft.spring_force,
            stiffness, tangential_stiffness=ft.stiffness, normal_dashpot=dashpot, tangential_dashpot=ft.dashpot,
        )

    def _extended(self, c: Contact, mat: PairMaterial, history: Array, dt) -> ContactOutput:
        """__call__ for models whose laws keep more history than the tangential spring (block layout)."""
        dim = c.normal.shape[-1]
        h_t, h_n, h_r = self._split(history, dim)
        fn, h_n = self._normal(c, mat, h_n)
        force = -fn.total[..., None] * c.normal
        zero = jnp.zeros_like(fn.total)
        zeros = jnp.zeros_like(force)
        overlap = jnp.where(c.active, c.overlap, zero)
        stiffness = jnp.where(c.active, fn.stiffness, zero)
        dashpot = None if fn.dashpot is None else jnp.where(c.active, fn.dashpot, zero)
        torque = jnp.zeros(force.shape[:-1] + ((1 if dim == 2 else 3) if self.needs_rotation else 0,), force.dtype)
        ft_energy, ft_damp, ft_spring, ft_stiffness, ft_dashpot = zero, zeros, zeros, None, None
        if self.tangential is not None:
            ft = self.tangential(c, mat, fn, h_t, dt)
            h_t, ft_energy, ft_damp, ft_spring, ft_stiffness, ft_dashpot = ft.history, ft.energy, ft.damping_force, ft.spring_force, ft.stiffness, ft.dashpot
            force = force + ft.force
            torque = torque + c.arm[..., None] * cross(c.normal, ft.force)
        rolling_torque = None
        if self.rolling is not None:
            rt = self.rolling(c, mat, fn, h_r, dt)
            h_r, rolling_torque = rt.history, rt.torque
            torque = torque + rt.torque
        normal_damping = -(fn.total - fn.elastic)[..., None] * c.normal
        history = jnp.concatenate([h_t, h_n, h_r], axis=-1)
        return ContactOutput(
            force, torque, history, overlap, fn.total, fn.energy, ft_energy, normal_damping, ft_damp, ft_spring, stiffness, rolling_torque,
            ft_stiffness, dashpot, ft_dashpot,
        )
